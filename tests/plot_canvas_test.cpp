// The plot canvas's font: every character the benchmark plots print has a glyph (a missing one
// is drawn blank, which is how the level-of-detail plot's "> 2/255" lost its sign).
#include <gtest/gtest.h>

#include <string>

#include "bench/plot_canvas.h"

namespace matryoshka {
namespace {

uint64_t inked_pixels(const PlotCanvas& c) {
  uint64_t n = 0;
  const Image& im = c.image();
  for (uint64_t p = 0; p < uint64_t(im.width) * im.height; ++p) n += im.rgba[4 * p] < 0.5f;
  return n;
}

TEST(PlotCanvas, EveryCharacterOfThePlotsLabelsHasAGlyph) {
  const std::string used = "abcdefghijklmnopqrstuvwxyz0123456789%()<>/.,:-+=";
  for (char ch : used) {
    PlotCanvas c(16, 16);
    c.text(1, 1, std::string(1, ch), Rgb{0, 0, 0}, 1);
    EXPECT_GT(inked_pixels(c), 0u) << "no glyph for '" << ch << "'";
  }
  PlotCanvas blank(16, 16);
  blank.text(1, 1, " ", Rgb{0, 0, 0}, 1);
  EXPECT_EQ(inked_pixels(blank), 0u);
}

TEST(PlotCanvas, TextWidthIsWhereTheGlyphsEnd) {
  PlotCanvas c(200, 20);
  c.text(0, 0, "level 3 (auto)", Rgb{0, 0, 0}, 2);
  const Image& im = c.image();
  uint32_t last = 0;
  for (uint32_t y = 0; y < im.height; ++y)
    for (uint32_t x = 0; x < im.width; ++x)
      if (im.rgba[4 * (uint64_t(y) * im.width + x)] < 0.5f) last = std::max(last, x);
  EXPECT_LT(double(last), PlotCanvas::text_width("level 3 (auto)", 2));
  EXPECT_GT(double(last), PlotCanvas::text_width("level 3 (auto)", 2) - 12);
}

}  // namespace
}  // namespace matryoshka
