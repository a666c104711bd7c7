// Shared helpers for the test suite: scratch directories, the shared data folder, the CLI runner.
#pragma once
#include <gtest/gtest.h>

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace matryoshka::testing {

// A fresh directory under the system temp dir, removed when the object dies.
class ScratchDirectory {
 public:
  ScratchDirectory();
  ~ScratchDirectory();
  std::string path(const std::string& name) const { return (root_ / name).string(); }
  const std::filesystem::path& root() const { return root_; }

 private:
  std::filesystem::path root_;
};

// ../shared/data (or $MATRYOSHKA_DATA); empty when absent.
std::string shared_data_directory();
// The path of a file under the shared data folder, or "" when it is not there.
std::string shared_data_file(const std::string& relative);
#define MATRYOSHKA_REQUIRE_SHARED(path_variable, relative)                          \
  const std::string path_variable = ::matryoshka::testing::shared_data_file(relative); \
  if (path_variable.empty()) GTEST_SKIP() << "shared data absent: " << relative

struct CommandResult {
  int exit_code = -1;
  std::string out, err;
};
// Runs the matryoshka CLI with `arguments` (shell-quoted by the caller), capturing stdout/stderr.
CommandResult run_cli(const std::string& arguments);
// Runs a shell command line the same way (stdin from /dev/null).
CommandResult run_command(const std::string& command_line);

// SHA-256 of a byte range, as lowercase hex (an independent check against PROVENANCE files).
std::string sha256_hex(const void* data, size_t size);
// Bitwise CRC-32 (reflected 0xEDB88320), independent of core/checksum: tests reseal hand-edited
// headers with it.
uint32_t reference_crc32(const uint8_t* p, size_t n);

}  // namespace matryoshka::testing
