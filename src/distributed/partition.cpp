// The k-d split of the brick grid, the blocks' visibility order, and partition.json.
#include "distributed/partition.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <functional>

#include "core/error.h"

namespace matryoshka {

namespace {

bool is_count(const nlohmann::json& v) { return v.is_number_unsigned() || (v.is_number_integer() && v.get<int64_t>() >= 0); }

// Cells of bricks [b0, b1) along an axis.
uint64_t axis_cells(const BrickGrid& grid, int axis, uint64_t b0, uint64_t b1) {
  const uint64_t cells = grid.dims[axis] > 0 ? grid.dims[axis] - 1 : 0;
  const uint64_t lo = std::min<uint64_t>(b0 * grid.edge, cells), hi = std::min<uint64_t>(b1 * grid.edge, cells);
  return hi - lo;
}

// A node's cut: bricks with index < plane on `axis` go to the low side (axis < 0: none possible).
struct Cut {
  int axis = -1;
  uint64_t plane = 0;
};

// The k-d recursion both splits share: `choose(box, n)` cuts a node of n ranks. Returns the child
// reference of the subtree holding ranks [r0, r0 + n).
template <typename Choose>
int64_t split_node(Partition& out, const BrickBox& box, uint32_t r0, uint32_t n, const Choose& choose) {
  if (n == 1) {
    out.blocks[r0] = box;
    return -int64_t(r0) - 1;
  }
  const Cut cut = choose(box, n);
  if (cut.axis < 0)
    throw Error("cannot split a block of " + std::to_string(box.brick_count()) + " bricks between " + std::to_string(n) + " ranks",
                2);
  const size_t index = out.nodes.size();
  out.nodes.push_back({cut.axis, cut.plane, 0, 0});
  BrickBox low = box, high = box;
  low.high[cut.axis] = cut.plane;
  high.low[cut.axis] = cut.plane;
  const int64_t l = split_node(out, low, r0, n / 2, choose);
  const int64_t h = split_node(out, high, r0 + n / 2, n - n / 2, choose);
  out.nodes[index].low = l;
  out.nodes[index].high = h;
  return int64_t(index);
}

// Whether the plane gives each side at least as many bricks as ranks.
bool admissible(const BrickBox& box, int a, uint64_t p, uint32_t n) {
  const uint64_t cross = box.brick_count() / (box.high[a] - box.low[a]);  // bricks per plane
  return (p - box.low[a]) * cross >= n / 2 && (box.high[a] - p) * cross >= n - n / 2;
}

// The cell split: the longest axis that can be cut, at the plane closest to the ranks' ratio.
Cut cut_on_cells(const BrickGrid& grid, const BrickBox& box, uint32_t n) {
  const double want = double(n / 2) / n;
  Cut best;
  uint64_t best_cells = 0;
  for (int a = 0; a < 3; ++a) {
    if (box.high[a] - box.low[a] < 2) continue;
    const uint64_t total = axis_cells(grid, a, box.low[a], box.high[a]);
    uint64_t plane = 0;
    double error = 2;
    for (uint64_t p = box.low[a] + 1; p < box.high[a]; ++p) {
      if (!admissible(box, a, p, n)) continue;
      const double e = std::fabs(double(axis_cells(grid, a, box.low[a], p)) / double(std::max<uint64_t>(1, total)) - want);
      if (e < error) error = e, plane = p;
    }
    if (plane == 0) continue;
    // Prefer the longest axis: it keeps blocks compact (less surface, less ghost, fewer pixels).
    if (best.axis < 0 || total > best_cells) best = {a, plane}, best_cells = total;
  }
  return best;
}

// Per axis, the weight of each brick plane of the box (the bricks' cells when `weights` is null).
std::array<std::vector<uint64_t>, 3> plane_sums(const BrickGrid& grid, const std::vector<uint64_t>* weights, const BrickBox& box) {
  std::array<std::vector<uint64_t>, 3> sums;
  for (int a = 0; a < 3; ++a) sums[a].assign(box.high[a] - box.low[a], 0);
  for (uint64_t z = box.low[2]; z < box.high[2]; ++z)
    for (uint64_t y = box.low[1]; y < box.high[1]; ++y)
      for (uint64_t x = box.low[0]; x < box.high[0]; ++x) {
        const uint64_t w = weights ? (*weights)[grid.index(x, y, z)] : owned_cell_count(grid, x, y, z);
        sums[0][x - box.low[0]] += w;
        sums[1][y - box.low[1]] += w;
        sums[2][z - box.low[2]] += w;
      }
  return sums;
}

// The weighted split: on each axis the plane closest to the ranks' ratio of the node's weight; the
// axis that comes closest, or the longest within kAxisTolerance of it. No weight: cells.
Cut cut_on_weights(const BrickGrid& grid, const std::vector<uint64_t>& weights, const BrickBox& box, uint32_t n) {
  const double want = double(n / 2) / n;
  auto sums = plane_sums(grid, &weights, box);
  uint64_t total = 0;
  for (uint64_t w : sums[0]) total += w;
  if (total == 0) {  // nothing active here: keep the blocks compact by balancing cells
    sums = plane_sums(grid, nullptr, box);
    for (uint64_t w : sums[0]) total += w;
  }
  double error[3] = {2, 2, 2};
  uint64_t plane[3] = {0, 0, 0};
  for (int a = 0; a < 3; ++a) {
    if (box.high[a] - box.low[a] < 2) continue;
    uint64_t low_weight = 0;
    for (uint64_t p = box.low[a] + 1; p < box.high[a]; ++p) {
      low_weight += sums[a][p - 1 - box.low[a]];
      if (!admissible(box, a, p, n)) continue;
      const double e = std::fabs(double(low_weight) / double(std::max<uint64_t>(1, total)) - want);
      if (e < error[a]) error[a] = e, plane[a] = p;
    }
  }
  const double closest = std::min({error[0], error[1], error[2]});
  Cut best;
  for (int a = 0; a < 3; ++a)
    if (plane[a] != 0 && error[a] <= closest + kAxisTolerance &&
        (best.axis < 0 || axis_cells(grid, a, box.low[a], box.high[a]) > axis_cells(grid, best.axis, box.low[best.axis], box.high[best.axis])))
      best = {a, plane[a]};
  return best;
}

uint64_t get_u64(const nlohmann::json& j, const char* key, const std::string& path, const std::string& where) {
  if (!j.contains(key) || !is_count(j[key]))
    throw Error(path + ": " + where + key + ": expected a non-negative integer", 1);
  return j[key].get<uint64_t>();
}

std::array<uint64_t, 3> get_triple(const nlohmann::json& j, const char* key, const std::string& path, const std::string& where) {
  if (!j.contains(key) || !j[key].is_array() || j[key].size() != 3)
    throw Error(path + ": " + where + key + ": expected 3 non-negative integers", 1);
  std::array<uint64_t, 3> v;
  for (int a = 0; a < 3; ++a) {
    if (!is_count(j[key][a])) throw Error(path + ": " + where + key + ": expected 3 non-negative integers", 1);
    v[a] = j[key][a].get<uint64_t>();
  }
  return v;
}

}  // namespace

uint64_t owned_cell_count(const BrickGrid& grid, uint64_t x, uint64_t y, uint64_t z) {
  return axis_cells(grid, 0, x, x + 1) * axis_cells(grid, 1, y, y + 1) * axis_cells(grid, 2, z, z + 1);
}

Partition split_bricks(const BrickGrid& grid, uint32_t ranks) {
  if (ranks == 0) throw Error("a partition needs at least one rank", 2);
  if (grid.brick_count() < ranks)
    throw Error("the volume has " + std::to_string(grid.brick_count()) + " bricks, fewer than the " + std::to_string(ranks) +
                    " ranks: every rank needs a block of at least one brick (use fewer ranks or smaller bricks)",
                2);
  Partition p;
  p.ranks = ranks;
  p.blocks.resize(ranks);
  p.dims = grid.dims;
  p.brick_edge = grid.edge;
  BrickBox all;
  all.high = {grid.counts[0], grid.counts[1], grid.counts[2]};
  split_node(p, all, 0, ranks, [&](const BrickBox& box, uint32_t n) { return cut_on_cells(grid, box, n); });
  return p;
}

Partition split_bricks_weighted(const BrickGrid& grid, uint32_t ranks, const std::vector<uint64_t>& brick_weights) {
  if (brick_weights.size() != grid.brick_count())
    throw Error("internal: " + std::to_string(brick_weights.size()) + " brick weights for " + std::to_string(grid.brick_count()) +
                    " bricks",
                1);
  Partition p = split_bricks(grid, ranks);  // the argument checks, and the shape of the result
  p.nodes.clear();
  BrickBox all;
  all.high = {grid.counts[0], grid.counts[1], grid.counts[2]};
  split_node(p, all, 0, ranks, [&](const BrickBox& box, uint32_t n) { return cut_on_weights(grid, brick_weights, box, n); });
  p.block_weights.assign(ranks, 0);
  for (uint32_t r = 0; r < ranks; ++r) {
    const BrickBox& b = p.blocks[r];
    for (uint64_t z = b.low[2]; z < b.high[2]; ++z)
      for (uint64_t y = b.low[1]; y < b.high[1]; ++y)
        for (uint64_t x = b.low[0]; x < b.high[0]; ++x) p.block_weights[r] += brick_weights[grid.index(x, y, z)];
  }
  return p;
}

std::vector<uint32_t> Partition::order(const Vec3& dir) const {
  std::vector<uint32_t> out;
  out.reserve(ranks);
  if (nodes.empty()) {
    out.push_back(0);
    return out;
  }
  std::function<void(int64_t)> visit = [&](int64_t child) {
    if (child < 0) {
      out.push_back(uint32_t(-child - 1));
      return;
    }
    const KdNode& n = nodes[size_t(child)];
    // Rays going towards -axis enter the high side first.
    if (dir[n.axis] < 0) {
      visit(n.high);
      visit(n.low);
    } else {
      visit(n.low);
      visit(n.high);
    }
  };
  visit(0);
  return out;
}

std::array<uint64_t, 3> Partition::cell_low(uint32_t r) const {
  std::array<uint64_t, 3> c;
  for (int a = 0; a < 3; ++a) c[a] = std::min<uint64_t>(blocks[r].low[a] * brick_edge, dims[a] > 0 ? dims[a] - 1 : 0);
  return c;
}

std::array<uint64_t, 3> Partition::cell_high(uint32_t r) const {
  std::array<uint64_t, 3> c;
  for (int a = 0; a < 3; ++a) c[a] = std::min<uint64_t>(blocks[r].high[a] * brick_edge, dims[a] > 0 ? dims[a] - 1 : 0);
  return c;
}

uint64_t Partition::cell_count(uint32_t r) const {
  const auto lo = cell_low(r), hi = cell_high(r);
  return (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]);
}

std::vector<uint8_t> Partition::brick_flags(const BrickGrid& grid, uint32_t r) const {
  std::vector<uint8_t> flags(grid.brick_count(), 0);
  const BrickBox& b = blocks[r];
  for (uint64_t z = b.low[2]; z < b.high[2]; ++z)
    for (uint64_t y = b.low[1]; y < b.high[1]; ++y)
      for (uint64_t x = b.low[0]; x < b.high[0]; ++x) flags[grid.index(x, y, z)] = 1;
  return flags;
}

std::string block_tree_name(uint32_t r) {
  char name[64];
  std::snprintf(name, sizeof name, "block-%05u.tree", r);
  return name;
}

std::string block_ghost_name(uint32_t r) {
  char name[64];
  std::snprintf(name, sizeof name, "block-%05u.ghost", r);
  return name;
}

nlohmann::json Partition::to_json() const {
  nlohmann::json blocks_json = nlohmann::json::array(), nodes_json = nlohmann::json::array();
  for (uint32_t r = 0; r < ranks; ++r)
    blocks_json.push_back({{"rank", r},
                           {"brick_low", blocks[r].low},
                           {"brick_high", blocks[r].high},
                           {"cell_low", cell_low(r)},
                           {"cell_high", cell_high(r)},
                           {"cells", cell_count(r)},
                           {"tree", block_tree_name(r)},
                           {"ghost", block_ghost_name(r)}});
  for (const KdNode& n : nodes)
    nodes_json.push_back({{"axis", n.axis}, {"plane_brick", n.plane_brick}, {"low", n.low}, {"high", n.high}});
  nlohmann::json j = {{"format", "matryoshka-partition"},
          {"version", 1},
          {"ranks", ranks},
          {"volume", {{"name", volume_name}, {"fingerprint", volume_fingerprint}, {"dims", dims}, {"brick_edge", brick_edge}}},
          {"tree_variant", tree_variant},
          {"balance", balance},
          {"nodes", nodes_json},
          {"blocks", blocks_json}};
  if (balance != "cells") j["balance_isovalues"] = balance_isovalues;
  if (!block_weights.empty())
    for (uint32_t r = 0; r < ranks; ++r) j["blocks"][r]["weight"] = block_weights[r];
  return j;
}

Partition Partition::from_json(const nlohmann::json& j, const std::string& path) {
  if (!j.is_object() || j.value("format", "") != "matryoshka-partition")
    throw Error(path + ": format: expected \"matryoshka-partition\"", 1);
  if (get_u64(j, "version", path, "") != 1) throw Error(path + ": version: expected 1", 1);
  Partition p;
  const uint64_t ranks = get_u64(j, "ranks", path, "");
  if (ranks == 0 || ranks > (1u << 20)) throw Error(path + ": ranks: expected 1..2^20", 1);
  p.ranks = uint32_t(ranks);
  if (!j.contains("volume") || !j["volume"].is_object()) throw Error(path + ": volume: expected an object", 1);
  const auto& v = j["volume"];
  p.volume_name = v.value("name", "");
  p.volume_fingerprint = get_u64(v, "fingerprint", path, "volume.");
  p.dims = get_triple(v, "dims", path, "volume.");
  p.brick_edge = uint32_t(get_u64(v, "brick_edge", path, "volume."));
  if (p.brick_edge < 2 || (p.brick_edge & (p.brick_edge - 1)) || p.brick_edge > 256)
    throw Error(path + ": volume.brick_edge: expected a power of two in 2..256", 1);
  for (int a = 0; a < 3; ++a)
    if (p.dims[a] == 0 || p.dims[a] >= (1ull << 31)) throw Error(path + ": volume.dims: expected 1..2^31-1 per axis", 1);
  p.tree_variant = j.value("tree_variant", "");
  // Informative, and absent from the first partitions written: a missing one means cells.
  if (j.contains("balance")) {
    if (!j["balance"].is_string()) throw Error(path + ": balance: expected a string", 1);
    p.balance = j["balance"].get<std::string>();
  }
  if (j.contains("balance_isovalues")) {
    if (!j["balance_isovalues"].is_array()) throw Error(path + ": balance_isovalues: expected an array of numbers", 1);
    for (const auto& q : j["balance_isovalues"]) {
      if (!q.is_number()) throw Error(path + ": balance_isovalues: expected an array of numbers", 1);
      p.balance_isovalues.push_back(q.get<double>());
    }
  }
  const BrickGrid grid(p.dims, p.brick_edge);
  if (!j.contains("blocks") || !j["blocks"].is_array() || j["blocks"].size() != ranks)
    throw Error(path + ": blocks: expected " + std::to_string(ranks) + " blocks (one per rank)", 1);
  p.blocks.resize(ranks);
  std::vector<uint8_t> owner(grid.brick_count(), 0);
  for (uint32_t r = 0; r < ranks; ++r) {
    const auto& b = j["blocks"][r];
    const std::string where = "blocks[" + std::to_string(r) + "].";
    if (!b.is_object() || get_u64(b, "rank", path, where) != r) throw Error(path + ": " + where + "rank: expected " + std::to_string(r), 1);
    p.blocks[r].low = get_triple(b, "brick_low", path, where);
    p.blocks[r].high = get_triple(b, "brick_high", path, where);
    if (b.contains("weight")) {
      if (p.block_weights.size() != r) throw Error(path + ": " + where + "weight: expected on every block or on none", 1);
      p.block_weights.push_back(get_u64(b, "weight", path, where));
    }
    for (int a = 0; a < 3; ++a)
      if (!(p.blocks[r].low[a] < p.blocks[r].high[a] && p.blocks[r].high[a] <= grid.counts[a]))
        throw Error(path + ": " + where + "brick_low/brick_high: expected a non-empty box inside the " +
                        std::to_string(grid.counts[0]) + "x" + std::to_string(grid.counts[1]) + "x" +
                        std::to_string(grid.counts[2]) + " brick grid",
                    1);
    for (uint64_t z = p.blocks[r].low[2]; z < p.blocks[r].high[2]; ++z)
      for (uint64_t y = p.blocks[r].low[1]; y < p.blocks[r].high[1]; ++y)
        for (uint64_t x = p.blocks[r].low[0]; x < p.blocks[r].high[0]; ++x)
          if (owner[grid.index(x, y, z)]++)
            throw Error(path + ": " + where + "brick_low/brick_high: brick (" + std::to_string(x) + ", " + std::to_string(y) +
                            ", " + std::to_string(z) + ") is in two blocks",
                        1);
  }
  for (uint64_t b = 0; b < owner.size(); ++b)
    if (!owner[b]) throw Error(path + ": blocks: brick " + std::to_string(b) + " is in no block", 1);
  if (!p.block_weights.empty() && p.block_weights.size() != ranks)
    throw Error(path + ": blocks: weight: expected on every block or on none", 1);
  if (!j.contains("nodes") || !j["nodes"].is_array() || j["nodes"].size() != ranks - 1)
    throw Error(path + ": nodes: expected " + std::to_string(ranks - 1) + " k-d nodes", 1);
  for (size_t i = 0; i < j["nodes"].size(); ++i) {
    const auto& n = j["nodes"][i];
    const std::string where = "nodes[" + std::to_string(i) + "].";
    KdNode node;
    const uint64_t axis = get_u64(n, "axis", path, where);
    if (axis > 2) throw Error(path + ": " + where + "axis: expected 0, 1 or 2", 1);
    node.axis = int(axis);
    node.plane_brick = get_u64(n, "plane_brick", path, where);
    for (const char* key : {"low", "high"}) {
      if (!n.contains(key) || !n[key].is_number_integer()) throw Error(path + ": " + where + key + ": expected an integer", 1);
      const int64_t c = n[key].get<int64_t>();
      if (c >= 0 ? (c <= int64_t(i) || c >= int64_t(ranks - 1)) : (-c - 1 >= int64_t(ranks)))
        throw Error(path + ": " + where + key + ": expected a later node or a block", 1);
      (std::string(key) == "low" ? node.low : node.high) = c;
    }
    p.nodes.push_back(node);
  }
  // Every block reached once, and each on the side of every plane above it that the node says.
  std::vector<int> seen(ranks, 0);
  std::function<void(int64_t, BrickBox)> check = [&](int64_t child, BrickBox bound) {
    if (child < 0) {
      const uint32_t r = uint32_t(-child - 1);
      ++seen[r];
      for (int a = 0; a < 3; ++a)
        if (p.blocks[r].low[a] < bound.low[a] || p.blocks[r].high[a] > bound.high[a])
          throw Error(path + ": blocks[" + std::to_string(r) + "]: lies across a k-d plane above it", 1);
      return;
    }
    const KdNode& n = p.nodes[size_t(child)];
    BrickBox low = bound, high = bound;
    low.high[n.axis] = std::min(low.high[n.axis], n.plane_brick);
    high.low[n.axis] = std::max(high.low[n.axis], n.plane_brick);
    check(n.low, low);
    check(n.high, high);
  };
  BrickBox all;
  all.high = {grid.counts[0], grid.counts[1], grid.counts[2]};
  if (ranks == 1) ++seen[0];
  else check(0, all);
  for (uint32_t r = 0; r < ranks; ++r)
    if (seen[r] != 1) throw Error(path + ": nodes: block " + std::to_string(r) + " is reached " + std::to_string(seen[r]) + " times", 1);
  return p;
}

std::vector<GhostPart> ghost_parts(const BrickGrid& grid, const BrickBox& block) {
  // The block's voxels, grown by one and clipped to the volume.
  int64_t lo[3], hi[3];  // inclusive voxel bounds
  uint64_t b_lo[3], b_hi[3];  // bricks that can hold them (inclusive)
  for (int a = 0; a < 3; ++a) {
    const int64_t last = int64_t(grid.dims[a]) - 1;
    lo[a] = std::max<int64_t>(0, int64_t(block.low[a] * grid.edge) - 1);
    hi[a] = std::min<int64_t>(last, int64_t(block.high[a] * grid.edge) + 1);
    b_lo[a] = block.low[a] > 0 ? block.low[a] - 1 : 0;
    b_hi[a] = std::min<uint64_t>(block.high[a], grid.counts[a] - 1);
  }
  std::vector<GhostPart> parts;
  for (uint64_t z = b_lo[2]; z <= b_hi[2]; ++z)
    for (uint64_t y = b_lo[1]; y <= b_hi[1]; ++y)
      for (uint64_t x = b_lo[0]; x <= b_hi[0]; ++x) {
        if (block.contains(x, y, z)) continue;
        const auto o = grid.origin(x, y, z);
        const auto e = grid.extent(x, y, z);
        GhostPart part;
        part.brick = grid.index(x, y, z);
        bool empty = false;
        for (int a = 0; a < 3; ++a) {
          const int64_t from = std::max<int64_t>(lo[a], int64_t(o[a])), to = std::min<int64_t>(hi[a], int64_t(o[a]) + e[a] - 1);
          if (from > to) empty = true;
          part.origin[a] = uint64_t(from);
          part.extent[a] = empty ? 0 : uint32_t(to - from + 1);
        }
        if (!empty) parts.push_back(part);
      }
  return parts;
}

}  // namespace matryoshka
