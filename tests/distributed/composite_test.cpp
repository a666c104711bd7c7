// The compositing schedule (fold + binary swap) run in one process for every rank count and
// visibility order, against the images composited one after another front to back.
#include <gtest/gtest.h>

#include <limits>
#include <numeric>
#include <random>

#include "distributed/composite.h"

namespace matryoshka {
namespace {

constexpr float kThreshold = 0.995f;
const double kInf = std::numeric_limits<double>::infinity();

// The reference: a pixel takes block after block front to back until it is opaque.
Image sequential(const std::vector<Image>& images, const std::vector<uint32_t>& order) {
  Image out(images[0].width, images[0].height);
  const uint64_t n = uint64_t(out.width) * out.height;
  for (uint64_t i = 0; i < n; ++i) {
    float c[4] = {0, 0, 0, 0};
    double d = kInf;
    for (uint32_t r : order) {
      if (c[3] >= kThreshold) break;
      const float* s = images[r].rgba.data() + 4 * i;
      const float t = 1 - c[3];
      for (int k = 0; k < 4; ++k) c[k] += t * s[k];
      if (d == kInf) d = images[r].depth[i];
    }
    std::copy(c, c + 4, out.rgba.begin() + 4 * i);
    out.depth[i] = d;
  }
  return out;
}

std::vector<Image> random_images(uint32_t n, uint32_t w, uint32_t h, bool opaque, std::mt19937& rng) {
  std::uniform_real_distribution<float> u(0, 1);
  std::vector<Image> images;
  for (uint32_t r = 0; r < n; ++r) {
    Image im(w, h);
    for (uint64_t i = 0; i < uint64_t(w) * h; ++i) {
      if (u(rng) < 0.4f) continue;  // no hit in this block: alpha 0, colour 0, depth +inf
      const float a = opaque ? 1.0f : 0.05f + 0.9f * u(rng);
      for (int k = 0; k < 3; ++k) im.rgba[4 * i + k] = a * u(rng);
      im.rgba[4 * i + 3] = a;
      im.depth[i] = 10 * r + u(rng);
    }
    images.push_back(std::move(im));
  }
  return images;
}

TEST(Composite, EveryRankCountAndOrderGivesTheSequentialComposite) {
  std::mt19937 rng(3);
  for (uint32_t n = 1; n <= 12; ++n)
    for (int trial = 0; trial < 4; ++trial) {
      std::vector<uint32_t> order(n);
      std::iota(order.begin(), order.end(), 0u);
      std::shuffle(order.begin(), order.end(), rng);
      const uint32_t w = 13 + trial, h = 7;  // odd pixel counts: uneven halves
      for (bool opaque : {true, false}) {
        std::vector<Image> images = random_images(n, w, h, opaque, rng);
        const Image want = sequential(images, order);
        const Image got = composite_in_process(images, order, kThreshold);
        EXPECT_EQ(got.depth, want.depth) << "n " << n;
        if (opaque) {
          // Alpha 0 or 1 only: "over" is exact, so the schedule must give the very same bits.
          EXPECT_EQ(got.rgba, want.rgba) << "n " << n;
        } else {
          // Floating-point "over" is associative up to rounding, and the opacity cut-off can
          // differ by at most the last (1 - threshold) of a pixel.
          for (size_t i = 0; i < got.rgba.size(); ++i) EXPECT_NEAR(got.rgba[i], want.rgba[i], 1.0f - kThreshold + 1e-5f) << i;
        }
      }
    }
}

TEST(Composite, PlanSendsEachPixelOnceOrTwicePerRound) {
  // Binary swap's volume: per round every participating rank sends half of what it holds.
  const uint64_t pixels = 1000;
  for (uint32_t n : {2u, 4u, 8u, 3u, 7u}) {
    std::vector<uint32_t> order(n);
    std::iota(order.begin(), order.end(), 0u);
    uint64_t sent = 0, result = 0;
    for (uint32_t r = 0; r < n; ++r) {
      const CompositePlan plan = composite_plan(order, r, pixels);
      for (const SwapStep& s : plan.steps) sent += s.send.size();
      if (plan.has_result) result += plan.result.size();
    }
    EXPECT_EQ(result, pixels) << "the pieces tile the image";
    uint32_t p = 1;
    while (p * 2 <= n) p *= 2;
    EXPECT_EQ(sent, (n - p) * pixels + p * (pixels - pixels / p)) << n;
  }
}

}  // namespace
}  // namespace matryoshka
