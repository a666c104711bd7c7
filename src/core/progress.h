// A one-line progress meter on stderr, shown only when stderr is a terminal.
#pragma once
#include <atomic>
#include <chrono>
#include <cstdint>
#include <mutex>
#include <string>

namespace matryoshka {

class Progress {
 public:
  Progress(std::string label, uint64_t total);
  ~Progress();
  void advance(uint64_t amount = 1);  // thread-safe
  void finish();

  static void set_enabled(bool enabled);  // e.g. --quiet

 private:
  void draw(bool final_line);
  std::string label_;
  uint64_t total_;
  std::atomic<uint64_t> done_{0};
  std::chrono::steady_clock::time_point start_;
  std::chrono::steady_clock::time_point last_draw_;
  std::mutex draw_mutex_;
  bool active_;
  bool finished_ = false;
};

}  // namespace matryoshka
