// "Over" and the fold + binary-swap schedule.
#include "distributed/composite.h"

#include <algorithm>
#include <limits>

#include "core/error.h"

namespace matryoshka {

void composite_over(const float* f, const double* fd, float* b, double* bd, uint64_t count, float threshold) {
  for (uint64_t i = 0; i < count; ++i) {
    const float* fp = f + 4 * i;
    float* bp = b + 4 * i;
    if (fp[3] >= threshold) {
      std::copy(fp, fp + 4, bp);
      bd[i] = fd[i];
      continue;
    }
    const float t = 1 - fp[3];
    for (int c = 0; c < 4; ++c) bp[c] = fp[c] + t * bp[c];
    if (fd[i] != std::numeric_limits<double>::infinity()) bd[i] = fd[i];
  }
}

void composite_under(float* f, double* fd, const float* b, const double* bd, uint64_t count, float threshold) {
  for (uint64_t i = 0; i < count; ++i) {
    float* fp = f + 4 * i;
    if (fp[3] >= threshold) continue;
    const float t = 1 - fp[3];
    const float* bp = b + 4 * i;
    for (int c = 0; c < 4; ++c) fp[c] = fp[c] + t * bp[c];
    if (fd[i] == std::numeric_limits<double>::infinity()) fd[i] = bd[i];
  }
}

CompositePlan composite_plan(const std::vector<uint32_t>& order, uint32_t rank, uint64_t pixels) {
  const uint32_t n = uint32_t(order.size());
  uint32_t position = n;
  for (uint32_t p = 0; p < n; ++p)
    if (order[p] == rank) position = p;
  if (position == n) throw Error("internal: rank " + std::to_string(rank) + " is not in the compositing order", 1);
  uint32_t P = 1, rounds = 0;
  while (P * 2 <= n) P *= 2, ++rounds;
  const uint32_t folded = n - P;  // pairs that fold first
  CompositePlan plan;
  uint32_t virtual_position;
  if (position < 2 * folded) {
    if (position % 2) {  // the back one of a pair: hands its image over and is done
      plan.steps.push_back({SwapStep::send_all, 0, order[position - 1], true, {0, pixels}, {0, 0}});
      return plan;
    }
    plan.steps.push_back({SwapStep::receive_all, 0, order[position + 1], false, {0, 0}, {0, pixels}});
    virtual_position = position / 2;
  } else {
    virtual_position = position - folded;
  }
  // Virtual position v sits at order position v*2 when v < folded, else v + folded.
  auto rank_of = [&](uint32_t v) { return order[v < folded ? 2 * v : v + folded]; };
  PixelRange mine{0, pixels};
  for (uint32_t k = 0; k < rounds; ++k) {
    const uint32_t bit = 1u << k, partner = virtual_position ^ bit;
    const uint64_t mid = mine.begin + mine.size() / 2;
    const PixelRange low{mine.begin, mid}, high{mid, mine.end};
    const bool in_front = (virtual_position & bit) == 0;  // lower positions are nearer the viewer
    SwapStep s;
    s.kind = SwapStep::exchange;
    s.round = k + 1;
    s.partner = rank_of(partner);
    s.partner_in_front = !in_front;
    s.keep = in_front ? low : high;
    s.send = in_front ? high : low;
    plan.steps.push_back(s);
    mine = s.keep;
  }
  plan.has_result = true;
  plan.result = mine;
  return plan;
}

Image composite_in_process(std::vector<Image>& images, const std::vector<uint32_t>& order, float threshold) {
  const uint32_t n = uint32_t(images.size());
  const uint64_t pixels = uint64_t(images[0].width) * images[0].height;
  std::vector<CompositePlan> plans;
  uint32_t rounds = 0;
  for (uint32_t r = 0; r < n; ++r) {
    plans.push_back(composite_plan(order, r, pixels));
    for (const SwapStep& s : plans.back().steps) rounds = std::max(rounds, s.round);
  }
  for (uint32_t round = 0; round <= rounds; ++round) {
    // Everything sent in a round is the sender's state before the round: copy first, then merge.
    struct Message {
      uint32_t to;
      bool sender_in_front;
      PixelRange range;
      std::vector<float> rgba;
      std::vector<double> depth;
    };
    std::vector<Message> messages;
    for (uint32_t r = 0; r < n; ++r)
      for (const SwapStep& s : plans[r].steps) {
        if (s.round != round || s.kind == SwapStep::receive_all) continue;
        Message m{s.partner, !s.partner_in_front, s.send, {}, {}};
        m.rgba.assign(images[r].rgba.begin() + 4 * s.send.begin, images[r].rgba.begin() + 4 * s.send.end);
        m.depth.assign(images[r].depth.begin() + s.send.begin, images[r].depth.begin() + s.send.end);
        messages.push_back(std::move(m));
      }
    for (const Message& m : messages) {
      Image& to = images[m.to];
      float* rgba = to.rgba.data() + 4 * m.range.begin;
      double* depth = to.depth.data() + m.range.begin;
      if (m.sender_in_front) composite_over(m.rgba.data(), m.depth.data(), rgba, depth, m.range.size(), threshold);
      else composite_under(rgba, depth, m.rgba.data(), m.depth.data(), m.range.size(), threshold);
    }
  }
  Image out(images[0].width, images[0].height);
  for (uint32_t r = 0; r < n; ++r) {
    if (!plans[r].has_result) continue;
    const PixelRange g = plans[r].result;
    std::copy(images[r].rgba.begin() + 4 * g.begin, images[r].rgba.begin() + 4 * g.end, out.rgba.begin() + 4 * g.begin);
    std::copy(images[r].depth.begin() + g.begin, images[r].depth.begin() + g.end, out.depth.begin() + g.begin);
  }
  return out;
}

}  // namespace matryoshka
