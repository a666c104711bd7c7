// A small raster canvas for benchmark plots written as PNG: lines, dots and text in a built-in
// 5x7 font, so a plot needs no plotting or font library.
#pragma once
#include <array>
#include <cstdint>
#include <string>

#include "render/image_io.h"

namespace matryoshka {

using Rgb = std::array<float, 3>;

class PlotCanvas {
 public:
  PlotCanvas(uint32_t width, uint32_t height);  // white
  uint32_t width() const { return image_.width; }
  uint32_t height() const { return image_.height; }

  void line(double x0, double y0, double x1, double y1, Rgb colour, int thickness = 1);
  void dot(double x, double y, double radius, Rgb colour);
  // Text with its top-left corner at (x, y), glyphs 5x7 scaled by `scale` (letters in any case
  // are drawn lowercase; characters without a glyph are drawn as blanks). align: -1 left, 0
  // centre, 1 right of x.
  void text(double x, double y, const std::string& text, Rgb colour, int scale = 2, int align = -1);
  static double text_width(const std::string& text, int scale = 2) { return double(text.size()) * 6 * scale; }

  // Writes the canvas as an 8-bit RGBA PNG (temporary name, then renamed into place).
  void write(const std::string& path) const;
  const Image& image() const { return image_; }

 private:
  void set(int64_t x, int64_t y, Rgb colour);
  Image image_;
};

}  // namespace matryoshka
