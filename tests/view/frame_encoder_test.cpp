// Frames on the wire: the PNG bytes equal the file write_png writes; JPEG decodes (libturbojpeg's
// own decoder) to the same size and close to the composited pixels.
#include <gtest/gtest.h>

#include <turbojpeg.h>

#include <cmath>
#include <fstream>
#include <iterator>

#include "render/image_io.h"
#include "test_support.h"
#include "view/frame_encoder.h"

namespace matryoshka {
namespace {

// `holes`: every third pixel transparent (exercises compositing; too busy for a JPEG bound).
Image gradient_image(uint32_t w, uint32_t h, bool holes = true) {
  Image image(w, h);
  for (uint32_t j = 0; j < h; ++j)
    for (uint32_t i = 0; i < w; ++i) {
      float* p = image.pixel(i, j);
      const float a = holes && (i + j) % 3 == 0 ? 0.0f : 1.0f;
      p[0] = a * float(i) / w;
      p[1] = a * float(j) / h;
      p[2] = a * 0.5f;
      p[3] = a;
    }
  return image;
}

TEST(FrameEncoder, PngBytesEqualTheFileWritePngWrites) {
  testing::ScratchDirectory dir;
  const Image image = gradient_image(37, 21);
  const float background[4] = {0.08f, 0.08f, 0.1f, 1};
  write_png(dir.path("a.png"), image, background);
  std::ifstream in(dir.path("a.png"), std::ios::binary);
  const std::vector<uint8_t> file((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  EXPECT_EQ(encode_png(image, background), file);
  // A faster zlib level changes the bytes, not the pixels: the IHDR is the same and the size differs.
  const std::vector<uint8_t> fast = encode_frame(FrameFormat::png, image, background);
  ASSERT_GT(fast.size(), 33u);
  EXPECT_TRUE(std::equal(fast.begin(), fast.begin() + 33, file.begin()));
}

TEST(FrameEncoder, JpegDecodesToTheCompositedPixels) {
  const Image image = gradient_image(64, 48, false);
  const float background[4] = {0.2f, 0.3f, 0.4f, 1};
  const std::vector<uint8_t> jpeg = encode_jpeg(image, background, 95);
  tjhandle d = tjInitDecompress();
  int w = 0, h = 0, sub = 0, space = 0;
  ASSERT_EQ(tjDecompressHeader3(d, jpeg.data(), jpeg.size(), &w, &h, &sub, &space), 0);
  EXPECT_EQ(w, 64);
  EXPECT_EQ(h, 48);
  std::vector<uint8_t> rgb(size_t(w) * h * 3);
  ASSERT_EQ(tjDecompress2(d, jpeg.data(), jpeg.size(), rgb.data(), w, 0, h, TJPF_RGB, 0), 0);
  tjDestroy(d);
  const std::vector<uint8_t> expected = to_rgba8(image, background);
  double error = 0;
  for (size_t p = 0; p < size_t(w) * h; ++p)
    for (int k = 0; k < 3; ++k) error += std::abs(int(rgb[3 * p + k]) - int(expected[4 * p + k]));
  EXPECT_LT(error / (double(w) * h * 3), 2.0);  // mean absolute error in 8-bit steps
}

}  // namespace
}  // namespace matryoshka
