// Counts the voxel buffers an importer holds, so tests can check it kept to its memory budget.
#pragma once
#include <atomic>
#include <cstdint>
#include <vector>

namespace matryoshka {

class BufferMeter {
 public:
  void acquire(uint64_t bytes) {
    const uint64_t now = current_.fetch_add(bytes) + bytes;
    uint64_t seen = peak_.load();
    while (now > seen && !peak_.compare_exchange_weak(seen, now)) {
    }
  }
  void release(uint64_t bytes) { current_.fetch_sub(bytes); }
  uint64_t peak() const { return peak_.load(); }
  uint64_t current() const { return current_.load(); }

 private:
  std::atomic<uint64_t> current_{0}, peak_{0};
};

// A vector whose capacity is charged to a meter while it lives.
template <typename T>
class MeteredBuffer {
 public:
  MeteredBuffer(BufferMeter& meter, uint64_t count) : meter_(meter), data_(count) {
    meter_.acquire(bytes());
  }
  ~MeteredBuffer() { meter_.release(bytes()); }
  MeteredBuffer(const MeteredBuffer&) = delete;
  MeteredBuffer& operator=(const MeteredBuffer&) = delete;

  T* data() { return data_.data(); }
  const T* data() const { return data_.data(); }
  uint64_t size() const { return data_.size(); }
  uint64_t bytes() const { return uint64_t(data_.size()) * sizeof(T); }
  T& operator[](uint64_t i) { return data_[i]; }
  const T& operator[](uint64_t i) const { return data_[i]; }

 private:
  BufferMeter& meter_;
  std::vector<T> data_;
};

}  // namespace matryoshka
