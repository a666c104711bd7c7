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
// compression_level -1 is zlib's default, as files have; 0-9 trade size for speed (the viewer's
// still frames: level 1 and one cheap filter, the same pixels).
std::vector<uint8_t> encode_png(const Image& image, const float background[4], int compression_level = -1);
// The same from pixels already composited (to_rgba8's output: width * height * 4 bytes, top row first).
std::vector<uint8_t> encode_png(const uint8_t* rgba8, uint32_t width, uint32_t height, int compression_level = -1);
void write_png(const std::string& path, const uint8_t* rgba8, uint32_t width, uint32_t height);
// 8-bit RGBA after compositing, as written to the PNG (for tests and comparisons); rows in parallel.
std::vector<uint8_t> to_rgba8(const Image& image, const float background[4]);
void to_rgba8(const Image& image, const float background[4], uint8_t* out);  // into width * height * 4 bytes
// round(clamp(unit, 0, 1) * 255) as std::lround rounds it (halves away from zero), without the
// libm call: equal for every float (tests/image_io_test.cpp checks all of [0, 1]).
inline uint8_t unit_to_byte(float unit) {
  const float scaled = (unit < 0.0f ? 0.0f : unit > 1.0f ? 1.0f : unit) * 255.0f;
  return scaled > 0 ? uint8_t(int(double(scaled) + 0.5)) : uint8_t(0);  // NaN -> 0, as lround's cast gave
}
// Single-channel PFM ("Pf"), little-endian, rows bottom to top as the format requires.
void write_pfm(const std::string& path, const std::vector<double>& values, uint32_t width, uint32_t height);
std::vector<float> read_pfm(const std::string& path, uint32_t& width, uint32_t& height);

}  // namespace matryoshka
