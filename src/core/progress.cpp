// Progress drawing is throttled to 10 lines a second and carriage-return overwritten.
#include "core/progress.h"

#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <memory>

namespace matryoshka {
namespace {
std::atomic<bool> g_enabled{true};
std::mutex g_observer_mutex;
std::shared_ptr<const ProgressObserver> g_observer;  // copied out under the mutex, called outside it

std::shared_ptr<const ProgressObserver> current_observer() {
  std::lock_guard<std::mutex> lock(g_observer_mutex);
  return g_observer;
}
}  // namespace

void Progress::set_enabled(bool enabled) { g_enabled.store(enabled); }

ProgressObserver Progress::set_observer(ProgressObserver observer) {
  std::lock_guard<std::mutex> lock(g_observer_mutex);
  ProgressObserver previous = g_observer ? *g_observer : ProgressObserver();
  g_observer = observer ? std::make_shared<const ProgressObserver>(std::move(observer)) : nullptr;
  return previous;
}

void Progress::notify(double fraction) {
  const auto observer = current_observer();
  if (observer && !(*observer)(label_, fraction)) cancelled_.store(true);
}

Progress::Progress(std::string label, uint64_t total)
    : label_(std::move(label)), total_(total ? total : 1) {
  active_ = g_enabled.load() && ::isatty(2);
  start_ = last_draw_ = std::chrono::steady_clock::now();
}

Progress::~Progress() { finish(); }

void Progress::advance(uint64_t amount) {
  const uint64_t done = done_.fetch_add(amount, std::memory_order_relaxed) + amount;
  const auto now = std::chrono::steady_clock::now();
  const int64_t now_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(now - start_).count();
  int64_t last = last_notify_ns_.load(std::memory_order_relaxed);
  if (now_ns - last >= 100'000'000 && last_notify_ns_.compare_exchange_strong(last, now_ns))
    notify(std::min(1.0, double(done) / total_));
  if (cancelled_.load(std::memory_order_relaxed)) throw Cancelled(label_);
  if (!active_) return;
  if (now - last_draw_ < std::chrono::milliseconds(100)) return;
  std::unique_lock<std::mutex> lock(draw_mutex_, std::try_to_lock);
  if (!lock.owns_lock()) return;
  last_draw_ = now;
  draw(false);
}

void Progress::draw(bool final_line) {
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
  // The observer hears the real fraction: a meter unwound by an error did not finish its work.
  if (!cancelled_.load()) notify(std::min(1.0, double(done_.load()) / total_));
  if (active_) {
    std::lock_guard<std::mutex> lock(draw_mutex_);
    done_.store(total_);
    draw(true);
  }
}

}  // namespace matryoshka
