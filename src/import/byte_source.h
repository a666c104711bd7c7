// Sequential byte streams that importers read voxel data from: a plain file region or a gzip stream.
#pragma once
#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>

namespace matryoshka {

class ByteSource {
 public:
  virtual ~ByteSource() = default;
  // Reads exactly `size` bytes or throws an Error that says how many bytes the input was short.
  virtual void read_exactly(void* out, uint64_t size) = 0;
  virtual void skip(uint64_t size);
  // Called after the last read: checks that the input is intact to its end (gzip: the stream end
  // and its CRC-32 trailer, which read_exactly never reaches when it stops at the last voxel).
  virtual void finish() {}
  const std::string& path() const { return path_; }

 protected:
  explicit ByteSource(std::string path) : path_(std::move(path)) {}
  std::string path_;
};

// Bytes [offset, end of file) of a file; checks up front that `needed` bytes are there.
std::unique_ptr<ByteSource> open_file_source(const std::string& path, uint64_t offset, uint64_t needed);
// A gzip (or zlib) stream starting at `offset` of a file.
std::unique_ptr<ByteSource> open_gzip_source(const std::string& path, uint64_t offset);

}  // namespace matryoshka
