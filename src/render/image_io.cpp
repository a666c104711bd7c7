#include "render/image_io.h"

#include <png.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <limits>
#include <sstream>

#include "core/huge_pages.h"

#include "core/error.h"
#include "core/output_file.h"

namespace matryoshka {

Image::Image(uint32_t w, uint32_t h) : width(w), height(h) {
  reserve_in_huge_pages(rgba, uint64_t(w) * h * 4);
  reserve_in_huge_pages(depth, uint64_t(w) * h);
  MappedRoom rgba_room, depth_room;  // every page is written just below
  fault_in_ahead(rgba, uint64_t(w) * h * 4, rgba_room);
  fault_in_ahead(depth, uint64_t(w) * h, depth_room);
  rgba.assign(uint64_t(w) * h * 4, 0.0f);
  depth.assign(uint64_t(w) * h, std::numeric_limits<double>::infinity());
}

void to_rgba8(const Image& image, const float bg[4], uint8_t* out) {
  tbb::parallel_for(tbb::blocked_range<uint32_t>(0, image.height, 16), [&](const tbb::blocked_range<uint32_t>& rows) {
    for (uint64_t p = uint64_t(rows.begin()) * image.width; p < uint64_t(rows.end()) * image.width; ++p) {
      const float* c = image.rgba.data() + 4 * p;
      const float a = c[3];
      const float out_a = a + (1 - a) * bg[3];
      for (int k = 0; k < 3; ++k) {
        const float premultiplied = c[k] + (1 - a) * bg[k] * bg[3];
        out[4 * p + k] = unit_to_byte(out_a > 0 ? premultiplied / out_a : 0.0f);
      }
      out[4 * p + 3] = unit_to_byte(out_a);
    }
  });
}

std::vector<uint8_t> to_rgba8(const Image& image, const float bg[4]) {
  std::vector<uint8_t> out(uint64_t(image.width) * image.height * 4);
  to_rgba8(image, bg, out.data());
  return out;
}

namespace {
void png_write_to_bytes(png_structp png, png_bytep data, png_size_t length) {
  auto* bytes = static_cast<std::vector<uint8_t>*>(png_get_io_ptr(png));
  bytes->insert(bytes->end(), data, data + length);
}
void png_flush_output(png_structp) {}
}  // namespace

std::vector<uint8_t> encode_png(const uint8_t* pixels, uint32_t width, uint32_t height, int compression_level) {
  std::vector<uint8_t> bytes;
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
  png_infop info = png ? png_create_info_struct(png) : nullptr;
  if (!png || !info) throw Error("libpng initialisation failed");
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_write_struct(&png, &info);
    throw Error("libpng failed while encoding a " + std::to_string(width) + "x" + std::to_string(height) + " image");
  }
  png_set_write_fn(png, &bytes, png_write_to_bytes, png_flush_output);
  if (compression_level >= 0) {
    png_set_compression_level(png, compression_level);
    png_set_filter(png, PNG_FILTER_TYPE_BASE, PNG_FILTER_SUB);  // one cheap filter, not libpng's per-row search
  }
  png_set_IHDR(png, info, width, height, 8, PNG_COLOR_TYPE_RGBA, PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT,
               PNG_FILTER_TYPE_DEFAULT);
  png_write_info(png, info);
  for (uint32_t j = 0; j < height; ++j) png_write_row(png, const_cast<png_bytep>(pixels + uint64_t(j) * width * 4));
  png_write_end(png, nullptr);
  png_destroy_write_struct(&png, &info);
  return bytes;
}

std::vector<uint8_t> encode_png(const Image& image, const float background[4], int compression_level) {
  return encode_png(to_rgba8(image, background).data(), image.width, image.height, compression_level);
}

void write_png(const std::string& path, const uint8_t* rgba8, uint32_t width, uint32_t height) {
  std::vector<uint8_t> bytes;
  try {
    bytes = encode_png(rgba8, width, height);
  } catch (const Error& e) {
    fail(path, e.what());
  }
  OutputFile out(path);
  out.append(bytes.data(), bytes.size());
  out.commit();
}

void write_png(const std::string& path, const Image& image, const float background[4]) {
  write_png(path, to_rgba8(image, background).data(), image.width, image.height);
}

void write_pfm(const std::string& path, const std::vector<double>& values, uint32_t width, uint32_t height) {
  OutputFile out(path);
  const std::string header = "Pf\n" + std::to_string(width) + " " + std::to_string(height) + "\n-1.0\n";
  out.append(header.data(), header.size());
  std::vector<float> row_values(width);
  for (uint32_t row = height; row-- > 0;) {
    for (uint32_t i = 0; i < width; ++i) row_values[i] = float(values[uint64_t(row) * width + i]);
    out.append(row_values.data(), uint64_t(width) * 4);
  }
  out.commit();
}

std::vector<float> read_pfm(const std::string& path, uint32_t& width, uint32_t& height) {
  std::ifstream in(path, std::ios::binary);
  std::string magic;
  double scale;
  in >> magic >> width >> height >> scale;
  in.get();
  if (magic != "Pf" || scale >= 0) fail(path, "not a little-endian single-channel PFM");
  std::vector<float> values(uint64_t(width) * height);
  for (uint32_t row = height; row-- > 0;)
    in.read(reinterpret_cast<char*>(values.data() + uint64_t(row) * width), std::streamsize(width) * 4);
  if (!in) fail(path, "PFM truncated");
  return values;
}

}  // namespace matryoshka
