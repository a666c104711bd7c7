// An output file written beside its target and moved into place on commit, so an interrupted or
// failed run never leaves a half-written file at the target path, and a killed one (kill -9,
// OOM killer, power loss aside) leaves nothing at all: on Linux the file is created unnamed
// (O_TMPFILE), so the kernel frees it when the process dies, and gets a name only on commit. Where
// the file system cannot do that, it is created under a name carrying the owner's pid,
// ".NAME.tmp.PID.XXXXXX", and the next OutputFile in that directory removes every such file whose
// process is gone (the same sweep covers the instant between naming and renaming on commit).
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
  // The named temporary ("" while an O_TMPFILE file has no name).
  const std::string& temporary_path() const { return temporary_; }
  bool anonymous() const { return anonymous_; }
  uint64_t bytes_written() const { return bytes_written_; }

 private:
  std::string target_;
  std::string temporary_;
  int fd_ = -1;
  uint64_t size_ = 0;
  uint64_t bytes_written_ = 0;
  bool committed_ = false;
  bool anonymous_ = false;  // O_TMPFILE: no name until commit
  int slot_ = -1;  // index in the interrupt-cleanup registry
};

// Removes every uncommitted temporary file on SIGINT/SIGTERM/SIGHUP, then exits 130.
void install_interrupt_cleanup();

// Removes ".NAME.tmp.PID.XXXXXX" files in `directory` whose process no longer exists; returns
// how many. Run by every OutputFile for its own directory.
int sweep_stale_temporaries(const std::string& directory);

// Forces the named-temporary path (as on a file system without O_TMPFILE), for tests.
void set_output_file_force_named(bool force);

}  // namespace matryoshka
