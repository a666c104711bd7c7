// A one-line progress meter on stderr, shown only when stderr is a terminal; or, for library
// callers (the Python module), reported to an observer instead.
#pragma once
#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>

#include "core/error.h"

namespace matryoshka {

// What an observer throws to stop the work it watches (the viewer on shutdown): unwinding removes
// the unfinished output like any other error.
class Cancelled : public Error {
 public:
  explicit Cancelled(const std::string& label) : Error(label + ": cancelled") {}
};

class Progress {
 public:
  Progress(std::string label, uint64_t total);
  ~Progress();
  void advance(uint64_t amount = 1);  // thread-safe
  void finish();

  static void set_enabled(bool enabled);  // e.g. --quiet

  // Receives (label, done, total) at the first advance, then at most 10 times a second, and once
  // at the end, from whichever thread advances the meter. It may throw to abort the work (the
  // exception propagates out of advance() and finish(); one thrown from the destructor is dropped). Each meter takes the observer of the thread that creates it, set by ObserverScope.
  using Observer = std::function<void(const std::string& label, uint64_t done, uint64_t total)>;
  class ObserverScope {
   public:
    explicit ObserverScope(Observer observer);  // for meters created on this thread while alive
    ~ObserverScope();
    ObserverScope(const ObserverScope&) = delete;
    ObserverScope& operator=(const ObserverScope&) = delete;

   private:
    std::shared_ptr<const Observer> previous_;
  };

 private:
  void draw(bool final_line);
  std::string label_;
  uint64_t total_;
  std::atomic<uint64_t> done_{0};
  std::chrono::steady_clock::time_point start_;
  std::chrono::steady_clock::time_point last_draw_;
  std::mutex draw_mutex_;
  std::shared_ptr<const Observer> observer_;
  bool active_;
  bool draw_to_terminal_;
  bool finished_ = false;
};

}  // namespace matryoshka
