// Sort-last compositing of the ranks' partial images (premultiplied RGBA + first-hit depth) in
// the blocks' front-to-back order: the "over" operator and the binary-swap schedule, with the
// fold that makes any rank count work. No MPI here: src/distributed/mpi_render.cpp runs the plan
// over MPI, tests run it in one process.
#pragma once
#include <cstdint>
#include <vector>

#include "render/image_io.h"

namespace matryoshka {

// back := front over back, pixel by pixel, for `count` pixels. The single-process renderer stops
// adding to a pixel once its alpha reaches `opaque_threshold`, so a front pixel at or past it
// hides the back entirely; a front pixel with alpha 0 and colour 0 leaves the back exactly as it
// is. Depth is the front's first hit when it has one, else the back's.
void composite_over(const float* front_rgba, const double* front_depth, float* back_rgba, double* back_depth,
                    uint64_t count, float opaque_threshold);
// The same with the result in the front buffers (front := front over back).
void composite_under(float* front_rgba, double* front_depth, const float* back_rgba, const double* back_depth,
                     uint64_t count, float opaque_threshold);

struct PixelRange {
  uint64_t begin = 0, end = 0;
  uint64_t size() const { return end - begin; }
};

// One step of a rank's part in the schedule. Steps of the same round run at the same time.
struct SwapStep {
  enum Kind { send_all, receive_all, exchange } kind = exchange;
  uint32_t round = 0;        // 0: the fold; 1..log2(P): binary-swap rounds
  uint32_t partner = 0;      // the rank exchanged with
  bool partner_in_front = false;
  PixelRange send, keep;     // exchange: send `send`, receive the partner's `keep` and composite it
};

struct CompositePlan {
  std::vector<SwapStep> steps;
  bool has_result = false;  // holds a finished piece of the image at the end
  PixelRange result;
};

// The plan of `rank` for blocks ordered front to back by `order` (a permutation of the ranks),
// over an image of `pixels` pixels. With P the largest power of two <= N, the first 2(N - P)
// ranks in visibility order fold pairwise (the back one sends its whole image to the front one),
// then P ranks run binary swap, each pair a front and a back group of consecutive blocks, so
// every "over" combines neighbours in visibility order and the result is the ordered composite.
CompositePlan composite_plan(const std::vector<uint32_t>& order, uint32_t rank, uint64_t pixels);

// Runs every rank's plan in one process on `images` (one per rank, modified) and returns the
// composited image: the reference the MPI run is tested against, and the tests' way to check the
// schedule for every rank count.
Image composite_in_process(std::vector<Image>& images, const std::vector<uint32_t>& order, float opaque_threshold);

}  // namespace matryoshka
