// A read-only memory map of a whole file; the only way our readers look at file bytes.
#pragma once
#include <cstdint>
#include <string>

namespace matryoshka {

class MappedFile {
 public:
  MappedFile() = default;
  // Opens and maps `path`; an empty file maps to size 0 with a null data pointer.
  explicit MappedFile(const std::string& path);
  ~MappedFile();
  MappedFile(MappedFile&& other) noexcept;
  MappedFile& operator=(MappedFile&& other) noexcept;
  MappedFile(const MappedFile&) = delete;
  MappedFile& operator=(const MappedFile&) = delete;

  const uint8_t* data() const { return data_; }
  uint64_t size() const { return size_; }
  const std::string& path() const { return path_; }

  // Access hints (madvise); failures are ignored because they only affect speed.
  void advise_sequential() const;
  void advise_random() const;
  void advise_will_need(uint64_t offset, uint64_t length) const;
  void advise_dont_need(uint64_t offset, uint64_t length) const;

 private:
  std::string path_;
  const uint8_t* data_ = nullptr;
  uint64_t size_ = 0;
};

}  // namespace matryoshka
