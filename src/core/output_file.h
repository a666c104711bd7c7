// An output file written under a temporary name beside its target and renamed into place on
// commit, so an interrupted or failed run never leaves a half-written file at the target path.
#pragma once
#include <cstdint>
#include <string>

namespace matryoshka {

class OutputFile {
 public:
  explicit OutputFile(const std::string& target_path);
  ~OutputFile();  // removes the temporary file unless commit() succeeded
  OutputFile(const OutputFile&) = delete;
  OutputFile& operator=(const OutputFile&) = delete;

  // Appends at the current end; returns the offset the bytes were written at.
  uint64_t append(const void* data, uint64_t size);
  // Appends zero bytes until the end is a multiple of `alignment`.
  void pad_to(uint64_t alignment);
  void write_at(uint64_t offset, const void* data, uint64_t size);
  void read_at(uint64_t offset, void* data, uint64_t size) const;
  void resize(uint64_t size);
  uint64_t size() const { return size_; }
  int fd() const { return fd_; }

  // fsync, rename to the target, fsync the directory.
  void commit();

  const std::string& target_path() const { return target_; }
  const std::string& temporary_path() const { return temporary_; }
  uint64_t bytes_written() const { return bytes_written_; }

 private:
  std::string target_;
  std::string temporary_;
  int fd_ = -1;
  uint64_t size_ = 0;
  uint64_t bytes_written_ = 0;
  bool committed_ = false;
  int slot_ = -1;  // index in the interrupt-cleanup registry
};

// Removes every uncommitted temporary file on SIGINT/SIGTERM/SIGHUP, then exits 130.
void install_interrupt_cleanup();

}  // namespace matryoshka
