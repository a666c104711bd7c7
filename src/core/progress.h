// A one-line progress meter on stderr, shown only when stderr is a terminal, and reported to a
// process-wide observer (the viewer's progress bar, a Python callback) that may cancel the work.
#pragma once
#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <mutex>
#include <string>

#include "core/error.h"

namespace matryoshka {

// Thrown by Progress::advance once the observer has asked to stop; unwinding removes the
// unfinished output (OutputFile) like any other error.
class Cancelled : public Error {
 public:
  explicit Cancelled(const std::string& label) : Error(label + ": cancelled") {}
};

// Called with a meter's label and the fraction done, at most 10 times a second per meter and once
// when it finishes, from whichever thread advanced it. Returning false cancels the work.
using ProgressObserver = std::function<bool(const std::string& label, double fraction)>;

class Progress {
 public:
  Progress(std::string label, uint64_t total);
  ~Progress();
  void advance(uint64_t amount = 1);  // thread-safe
  void finish();

  static void set_enabled(bool enabled);  // e.g. --quiet
  // One observer for the process (empty: none); returns the previous one.
  static ProgressObserver set_observer(ProgressObserver observer);

 private:
  void draw(bool final_line);
  void notify(double fraction);
  std::string label_;
  uint64_t total_;
  std::atomic<uint64_t> done_{0};
  std::chrono::steady_clock::time_point start_;
  std::chrono::steady_clock::time_point last_draw_;
  std::atomic<int64_t> last_notify_ns_{INT64_MIN / 2};  // the first advance notifies at once
  std::atomic<bool> cancelled_{false};
  std::mutex draw_mutex_;
  bool active_;
  bool finished_ = false;
};

}  // namespace matryoshka
