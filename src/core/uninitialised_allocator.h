// An allocator whose resize leaves new elements of a trivial type unset (default-, not
// value-initialised), for buffers whose every slot a user reads it writes first: resizing such a
// buffer each frame otherwise zeroes what is about to be overwritten.
#pragma once
#include <memory>
#include <type_traits>
#include <utility>
#include <vector>

namespace matryoshka {

template <typename T>
struct UninitialisedAllocator : std::allocator<T> {
  template <typename U>
  struct rebind {
    using other = UninitialisedAllocator<U>;
  };
  UninitialisedAllocator() = default;
  template <typename U>
  UninitialisedAllocator(const UninitialisedAllocator<U>&) noexcept {}
  template <typename U>
  void construct(U* p) noexcept(std::is_nothrow_default_constructible_v<U>) {
    ::new (static_cast<void*>(p)) U;
  }
  template <typename U, typename... Args>
  void construct(U* p, Args&&... args) {
    ::new (static_cast<void*>(p)) U(std::forward<Args>(args)...);
  }
};

template <typename T>
using UninitialisedVector = std::vector<T, UninitialisedAllocator<T>>;

}  // namespace matryoshka
