#include "volume/brick_cache.h"

namespace matryoshka {

BrickCache::Brick BrickCache::find(uint64_t index) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = slots_.find(index);
  if (it == slots_.end()) return nullptr;
  recency_.splice(recency_.begin(), recency_, it->second.position);
  return it->second.brick;
}

BrickCache::Brick BrickCache::insert(uint64_t index, Brick brick) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = slots_.find(index);
  if (it != slots_.end()) return it->second.brick;
  recency_.push_front(index);
  held_ += brick->size();
  slots_.emplace(index, Slot{brick, recency_.begin()});
  while (held_ > capacity_ && recency_.size() > 1) {
    const uint64_t victim = recency_.back();
    recency_.pop_back();
    auto v = slots_.find(victim);
    held_ -= v->second.brick->size();
    slots_.erase(v);
  }
  return brick;
}

uint64_t BrickCache::held_bytes() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return held_;
}

}  // namespace matryoshka
