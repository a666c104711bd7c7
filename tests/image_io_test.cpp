// PNG encoding: encode_png is the file write_png writes, and libpng decodes it to to_rgba8's pixels.
#include <gtest/gtest.h>
#include <png.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <iterator>
#include <vector>

#include "render/image_io.h"
#include "test_support.h"

namespace matryoshka {
namespace {

TEST(ImageIo, EncodedPngIsTheWrittenFileAndDecodesToTheCompositedPixels) {
  Image image(7, 5);
  for (uint64_t p = 0; p < 35; ++p) {
    const float a = float(p % 5) / 4.0f;
    image.rgba[4 * p + 0] = a * float(p % 7) / 6.0f;
    image.rgba[4 * p + 1] = a * 0.5f;
    image.rgba[4 * p + 2] = a * float(p) / 34.0f;
    image.rgba[4 * p + 3] = a;
  }
  const float background[4] = {0.1f, 0.2f, 0.3f, 0.5f};
  const std::vector<uint8_t> bytes = encode_png(image, background);
  testing::ScratchDirectory dir;
  write_png(dir.path("x.png"), image, background);
  std::ifstream in(dir.path("x.png"), std::ios::binary);
  const std::vector<uint8_t> file((std::istreambuf_iterator<char>(in)), {});
  EXPECT_EQ(bytes, file);

  png_image decoded{};
  decoded.version = PNG_IMAGE_VERSION;
  ASSERT_TRUE(png_image_begin_read_from_memory(&decoded, bytes.data(), bytes.size()));
  decoded.format = PNG_FORMAT_RGBA;
  ASSERT_EQ(decoded.width, 7u);
  ASSERT_EQ(decoded.height, 5u);
  std::vector<uint8_t> pixels(PNG_IMAGE_SIZE(decoded));
  ASSERT_TRUE(png_image_finish_read(&decoded, nullptr, pixels.data(), 0, nullptr));
  EXPECT_EQ(pixels, to_rgba8(image, background));
}

TEST(ImageIo, UnitToByteRoundsAsLround) {
  // Every float of [0, 1] (about a billion) takes a few seconds; every 61st of them, and all
  // floats near each of the 255 halfway points n - 0.5 (where rounding could differ), suffice here.
  auto reference = [](float f) { return uint8_t(std::lround(std::clamp(f, 0.0f, 1.0f) * 255.0f)); };
  for (uint32_t bits = 0; bits <= 0x3f800000u; bits += 61) {
    float f;
    std::memcpy(&f, &bits, 4);
    ASSERT_EQ(unit_to_byte(f), reference(f)) << f;
  }
  for (int n = 1; n <= 255; ++n) {
    float f = (n - 0.5f) / 255.0f;
    for (int k = 0; k < 200; ++k) f = std::nextafter(f, 0.0f);
    for (int k = 0; k < 400; ++k, f = std::nextafter(f, 2.0f)) ASSERT_EQ(unit_to_byte(f), reference(f)) << f;
  }
  for (float f : {-1.0f, -0.0f, 1.0f, 1.5f, 1e30f, -1e30f, std::numeric_limits<float>::quiet_NaN(),
                  std::numeric_limits<float>::infinity()})
    EXPECT_EQ(unit_to_byte(f), reference(f)) << f;
}

}  // namespace
}  // namespace matryoshka
