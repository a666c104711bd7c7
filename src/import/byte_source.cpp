// File and gzip byte sources. The file source validates the file length before reading.
#include "import/byte_source.h"

#include <sys/stat.h>
#include <zlib.h>

#include <cerrno>
#include <cstring>
#include <vector>

#include "core/error.h"

namespace matryoshka {

void ByteSource::skip(uint64_t size) {
  std::vector<uint8_t> scratch(1 << 16);
  while (size > 0) {
    const uint64_t n = size < scratch.size() ? size : scratch.size();
    read_exactly(scratch.data(), n);
    size -= n;
  }
}

namespace {

class FileSource : public ByteSource {
 public:
  FileSource(const std::string& path, uint64_t offset) : ByteSource(path) {
    file_ = std::fopen(path.c_str(), "rb");
    if (!file_) fail(path, std::string("cannot open: ") + std::strerror(errno));
    if (fseeko(file_, static_cast<off_t>(offset), SEEK_SET) != 0) fail(path, "cannot seek to data");
    position_ = offset;
  }
  ~FileSource() override {
    if (file_) std::fclose(file_);
  }
  void read_exactly(void* out, uint64_t size) override {
    const size_t n = std::fread(out, 1, size, file_);
    position_ += n;
    if (n != size)
      fail(path_, "file ended at byte " + std::to_string(position_) + ", " + std::to_string(size - n) +
                      " bytes short of the data the header describes");
  }
  void skip(uint64_t size) override {
    if (fseeko(file_, static_cast<off_t>(size), SEEK_CUR) != 0) fail(path_, "cannot seek");
    position_ += size;
  }

 private:
  FILE* file_ = nullptr;
  uint64_t position_ = 0;
};

class GzipSource : public ByteSource {
 public:
  GzipSource(const std::string& path, uint64_t offset) : ByteSource(path), in_(1 << 16) {
    file_ = std::fopen(path.c_str(), "rb");
    if (!file_) fail(path, std::string("cannot open: ") + std::strerror(errno));
    if (fseeko(file_, static_cast<off_t>(offset), SEEK_SET) != 0) fail(path, "cannot seek to data");
    std::memset(&stream_, 0, sizeof stream_);
    if (inflateInit2(&stream_, 15 + 32) != Z_OK) fail(path, "zlib initialisation failed");  // gzip or zlib
  }
  ~GzipSource() override {
    inflateEnd(&stream_);
    if (file_) std::fclose(file_);
  }
  void read_exactly(void* out, uint64_t size) override {
    auto* p = static_cast<uint8_t*>(out);
    while (size > 0) {
      if (stream_.avail_in == 0 && !input_ended_) {
        const size_t n = std::fread(in_.data(), 1, in_.size(), file_);
        if (n == 0) input_ended_ = true;
        stream_.next_in = in_.data();
        stream_.avail_in = static_cast<uInt>(n);
      }
      const uInt chunk = size > (1u << 30) ? (1u << 30) : static_cast<uInt>(size);
      stream_.next_out = p;
      stream_.avail_out = chunk;
      const int status = inflate(&stream_, Z_NO_FLUSH);
      const uInt produced = chunk - stream_.avail_out;
      p += produced;
      size -= produced;
      produced_ += produced;
      stream_ended_ = status == Z_STREAM_END;
      if (status == Z_STREAM_END && size > 0) {
        // Concatenated gzip members are legal; start the next one if input remains.
        if (stream_.avail_in == 0 && (input_ended_ || std::feof(file_)))
          fail(path_, "gzip data ended after " + std::to_string(produced_) + " bytes, " +
                          std::to_string(size) + " bytes short of what the header describes");
        inflateReset(&stream_);
        stream_ended_ = false;
      } else if (status != Z_OK && status != Z_STREAM_END && status != Z_BUF_ERROR) {
        fail(path_, std::string("gzip data corrupted: ") + (stream_.msg ? stream_.msg : "inflate error"));
      } else if (status == Z_BUF_ERROR && input_ended_ && stream_.avail_in == 0 && produced == 0) {
        fail(path_, "gzip data truncated after " + std::to_string(produced_) + " bytes");
      }
    }
  }

  void finish() override {
    // Inflate to the end of the member so zlib checks the trailer; any further output means the
    // stream holds more voxels than the header describes.
    uint8_t scratch[4096];
    while (!stream_ended_) {
      if (stream_.avail_in == 0 && !input_ended_) {
        const size_t n = std::fread(in_.data(), 1, in_.size(), file_);
        if (n == 0) input_ended_ = true;
        stream_.next_in = in_.data();
        stream_.avail_in = static_cast<uInt>(n);
      }
      stream_.next_out = scratch;
      stream_.avail_out = sizeof scratch;
      const int status = inflate(&stream_, Z_NO_FLUSH);
      if (stream_.avail_out != sizeof scratch)
        fail(path_, "gzip data is longer than the " + std::to_string(produced_) + " bytes the header describes");
      if (status == Z_STREAM_END) stream_ended_ = true;
      else if (status == Z_BUF_ERROR && input_ended_ && stream_.avail_in == 0)
        fail(path_, "gzip data truncated: the stream ends without its end marker and CRC after " +
                        std::to_string(produced_) + " bytes");
      else if (status != Z_OK && status != Z_BUF_ERROR)
        fail(path_, std::string("gzip data corrupted: ") + (stream_.msg ? stream_.msg : "inflate error"));
    }
  }

 private:
  FILE* file_ = nullptr;
  z_stream stream_;
  std::vector<uint8_t> in_;
  bool input_ended_ = false;
  bool stream_ended_ = false;
  uint64_t produced_ = 0;
};

}  // namespace

std::unique_ptr<ByteSource> open_file_source(const std::string& path, uint64_t offset, uint64_t needed) {
  struct stat st;
  if (::stat(path.c_str(), &st) != 0) fail(path, std::string("cannot open: ") + std::strerror(errno));
  const uint64_t size = static_cast<uint64_t>(st.st_size);
  if (offset > size || size - offset < needed)
    fail(path, "file has " + std::to_string(size) + " bytes; the header describes " + std::to_string(needed) +
                   " bytes of voxels after byte " + std::to_string(offset) +
                   " (wrong dims, type or skip?)");
  return std::make_unique<FileSource>(path, offset);
}

std::unique_ptr<ByteSource> open_gzip_source(const std::string& path, uint64_t offset) {
  return std::make_unique<GzipSource>(path, offset);
}

}  // namespace matryoshka
