// Whether this build runs under AddressSanitizer: its shadow memory and quarantine make data
// limits and resident-memory measurements meaningless, so the code and tests that rely on them
// ask here (gcc says so with __SANITIZE_ADDRESS__, clang with __has_feature).
#pragma once

namespace matryoshka {

#if defined(__SANITIZE_ADDRESS__)
inline constexpr bool kAddressSanitizer = true;
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
inline constexpr bool kAddressSanitizer = true;
#else
inline constexpr bool kAddressSanitizer = false;
#endif
#else
inline constexpr bool kAddressSanitizer = false;
#endif

// The same for ThreadSanitizer, whose shadow memory takes page faults of its own.
#if defined(__SANITIZE_THREAD__)
inline constexpr bool kThreadSanitizer = true;
#elif defined(__has_feature)
#if __has_feature(thread_sanitizer)
inline constexpr bool kThreadSanitizer = true;
#else
inline constexpr bool kThreadSanitizer = false;
#endif
#else
inline constexpr bool kThreadSanitizer = false;
#endif

}  // namespace matryoshka
