// Writing frames: RGBA PNG (8-bit, straight alpha) and PFM depth maps, both via temporary + rename.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

namespace matryoshka {

struct Image {
  uint32_t width = 0, height = 0;
  std::vector<float> rgba;   // premultiplied colour and coverage, row 0 at the top
  std::vector<double> depth;  // ray parameter t of the first hit, +inf where none (double: accuracy is measured on it)
  Image() = default;
  Image(uint32_t w, uint32_t h);
  float* pixel(uint32_t i, uint32_t j) { return rgba.data() + 4 * (uint64_t(j) * width + i); }
  const float* pixel(uint32_t i, uint32_t j) const { return rgba.data() + 4 * (uint64_t(j) * width + i); }
};

// Composites over `background` (straight RGBA) and writes an 8-bit RGBA PNG.
void write_png(const std::string& path, const Image& image, const float background[4]);
// The PNG file write_png writes, as bytes (for notebooks that show a frame without a file).
std::vector<uint8_t> encode_png(const Image& image, const float background[4]);
// 8-bit RGBA after compositing, as written to the PNG (for tests and comparisons).
std::vector<uint8_t> to_rgba8(const Image& image, const float background[4]);
// Single-channel PFM ("Pf"), little-endian, rows bottom to top as the format requires.
void write_pfm(const std::string& path, const std::vector<double>& values, uint32_t width, uint32_t height);
std::vector<float> read_pfm(const std::string& path, uint32_t& width, uint32_t& height);

}  // namespace matryoshka
