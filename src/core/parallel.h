// Thread-count control: every parallel algorithm in the library runs under TBB and honours this.
#pragma once
#include <memory>

namespace matryoshka {

// Limits TBB to `threads` workers for the lifetime of the returned object (0 = all cores).
class ThreadLimit {
 public:
  explicit ThreadLimit(int threads);
  ~ThreadLimit();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

int hardware_threads();

}  // namespace matryoshka
