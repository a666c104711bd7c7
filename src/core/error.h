// Error types: every failure a user can cause says which file, which field, what was expected.
#pragma once
#include <cstdint>
#include <stdexcept>
#include <string>

namespace matryoshka {

// A user-facing error. The message is one line, ready for stderr.
class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& message, int exit_code = 1)
      : std::runtime_error(message), exit_code_(exit_code) {}
  int exit_code() const { return exit_code_; }

 private:
  int exit_code_;
};

// A file whose contents break its format: names the file, the field and the byte offset.
class FormatError : public Error {
 public:
  FormatError(const std::string& file, const std::string& field, uint64_t offset,
              const std::string& expected, const std::string& found);
};

// Convenience for "file: what went wrong".
[[noreturn]] void fail(const std::string& file, const std::string& what);

[[noreturn]] inline void fail_format(const std::string& file, const std::string& field,
                                     uint64_t offset, const std::string& expected,
                                     const std::string& found) {
  throw FormatError(file, field, offset, expected, found);
}

// a * b, or an Error naming `what` when the product overflows 64 bits.
uint64_t checked_multiply(uint64_t a, uint64_t b, const char* what);
uint64_t checked_add(uint64_t a, uint64_t b, const char* what);

}  // namespace matryoshka
