// Progress drawing is throttled to 10 lines a second and carriage-return overwritten.
#include "core/progress.h"

#include <unistd.h>

#include <algorithm>
#include <cstdio>

namespace matryoshka {
namespace {
std::atomic<bool> g_enabled{true};
thread_local std::shared_ptr<const Progress::Observer> t_observer;
}  // namespace

void Progress::set_enabled(bool enabled) { g_enabled.store(enabled); }

Progress::ObserverScope::ObserverScope(Observer observer) : previous_(std::move(t_observer)) {
  t_observer = observer ? std::make_shared<const Observer>(std::move(observer)) : nullptr;
}
Progress::ObserverScope::~ObserverScope() { t_observer = std::move(previous_); }

Progress::Progress(std::string label, uint64_t total)
    : label_(std::move(label)), total_(total ? total : 1), observer_(t_observer) {
  draw_to_terminal_ = !observer_ && g_enabled.load() && ::isatty(2);
  active_ = observer_ || draw_to_terminal_;
  start_ = last_draw_ = std::chrono::steady_clock::now();
  if (observer_) last_draw_ -= std::chrono::seconds(1);  // an observer hears the first advance at once
}

Progress::~Progress() {
  try {
    finish();
  } catch (...) {  // an observer's exception cannot leave a destructor: dropped here (callers that need it keep it)
  }
}

void Progress::advance(uint64_t amount) {
  done_.fetch_add(amount, std::memory_order_relaxed);
  if (!active_) return;
  const auto now = std::chrono::steady_clock::now();
  if (now - last_draw_ < std::chrono::milliseconds(100)) return;
  std::unique_lock<std::mutex> lock(draw_mutex_, std::try_to_lock);
  if (!lock.owns_lock()) return;
  last_draw_ = now;
  draw(false);
}

void Progress::draw(bool final_line) {
  if (observer_) {
    (*observer_)(label_, std::min(done_.load(), total_), total_);
    return;
  }
  const double fraction = std::min(1.0, static_cast<double>(done_.load()) / total_);
  const double elapsed =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  std::fprintf(stderr, "\r%s %5.1f%% %6.1fs%s", label_.c_str(), 100.0 * fraction, elapsed,
               final_line ? "\n" : "");
  std::fflush(stderr);
}

void Progress::finish() {
  if (finished_) return;
  finished_ = true;
  if (active_) {
    std::lock_guard<std::mutex> lock(draw_mutex_);
    done_.store(total_);
    draw(true);
  }
}

}  // namespace matryoshka
