// A bounded, thread-safe cache of decompressed zstd bricks (least recently used goes first).
#pragma once
#include <cstdint>
#include <list>
#include <memory>
#include <mutex>
#include <unordered_map>
#include <vector>

namespace matryoshka {

class BrickCache {
 public:
  explicit BrickCache(uint64_t capacity_bytes) : capacity_(capacity_bytes) {}

  using Brick = std::shared_ptr<const std::vector<uint8_t>>;
  Brick find(uint64_t index);
  // Inserts (or returns the copy another thread inserted first) and evicts past the bound.
  // Evicted bricks stay alive while a caller still holds them.
  Brick insert(uint64_t index, Brick brick);
  uint64_t held_bytes() const;
  uint64_t capacity() const { return capacity_; }

 private:
  struct Slot {
    Brick brick;
    std::list<uint64_t>::iterator position;
  };
  mutable std::mutex mutex_;
  uint64_t capacity_;
  uint64_t held_ = 0;
  std::list<uint64_t> recency_;  // front = most recent
  std::unordered_map<uint64_t, Slot> slots_;
};

}  // namespace matryoshka
