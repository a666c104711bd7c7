// Tree construction.
//
// Pass 0 (float volumes only) samples values for the code boundaries. Pass 1 counts, for every
// node, how many entries fall on each code of its low list and its high list ("cursors"); prefix
// sums give each cursor its first output position, so every entry's final place is known before
// anything is written. Scatter passes then regenerate the records in the same deterministic
// order (bricks in file order, records in Morton order within a brick) and keep those landing
// in the current window of positions; a window is as large as the memory budget allows, so an
// in-memory build is the one-window case of the same code.
#include "tree/tree_build.h"

#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_pipeline.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <bit>
#include <cmath>
#include <cstring>
#include <exception>
#include <filesystem>
#include <mutex>
#include <vector>

#include "core/byte_order.h"
#include "core/checksum.h"
#include "core/error.h"
#include "core/output_file.h"
#include "core/parallel.h"
#include "core/progress.h"
#include "core/resource_usage.h"
#include "core/memory_cap.h"
#include "tree/cell_range.h"
#include "tree/tree_shape.h"
#include "tree/value_codes.h"

namespace matryoshka {

uint64_t default_memory_budget() { return available_memory_bytes() / 4; }

nlohmann::json TreeBuildReport::to_json() const {
  nlohmann::json j = {{"output", output}, {"tree", tree_variant_name(variant)}, {"cells", cells}, {"records", records},
          {"nodes", nodes}, {"buckets", buckets}, {"bytes", tree_bytes},
          {"bytes_per_cell", cells ? double(tree_bytes) / double(cells) : 0.0},
          {"scatter_passes", scatter_passes}, {"volume_passes", volume_passes}, {"memory_budget", memory_budget}, {"seconds", seconds},
          {"cells_per_second", seconds > 0 ? double(cells) / seconds : 0.0},
          {"peak_resident_bytes", peak_resident_bytes}, {"bytes_read", bytes_read}, {"bytes_written", bytes_written},
          {"storage_bytes_read", storage_bytes_read}};
  if (variant == TreeVariant::compact) j["metacell_edge"] = metacell_edge;
  return j;
}

namespace {

constexpr uint64_t kBucketMinimum = 32;  // entries a mixed bucket gathers before it closes

struct Record {
  uint32_t low, high;  // codes
  uint64_t ref;
  uint32_t order_low, order_high;  // ordered trees: 3-bit cell indices by min asc / by max desc
};

// Everything that maps a record to its two cursors.
struct CursorMap {
  TreeShape shape;
  std::vector<uint64_t> low_base, high_base;  // per position p (index p)
  uint64_t low_cursors = 0, high_cursors = 0;

  explicit CursorMap(uint32_t codes) : shape(TreeShape::make(codes)) {
    low_base.resize(codes + 1);
    high_base.resize(codes + 1);
    for (uint32_t p = 1; p <= codes; ++p) {
      low_base[p] = low_cursors;
      low_cursors += (p - 1) - shape.lowest_code(p) + 2;  // codes lowest..c-1, constant, c
      high_base[p] = high_cursors;
      high_cursors += shape.highest_code(p) - (p - 1) + 1;  // codes highest..c (descending)
    }
  }
  void cursors(const Record& r, uint32_t& node, uint64_t& low_cursor, uint64_t& high_cursor) const {
    node = TreeShape::node_of(r.low, r.high);
    const uint32_t c = node - 1;
    const uint64_t base = low_base[node] + (r.low - shape.lowest_code(node));
    low_cursor = base + (r.low == c && r.high != c ? 1 : 0);
    high_cursor = high_base[node] + (shape.highest_code(node) - r.high);
  }
};

// Packs the eight 3-bit indices of `order` into 24 bits, first cell in the lowest bits.
uint32_t pack_order(const uint8_t order[8]) {
  uint32_t v = 0;
  for (int i = 0; i < 8; ++i) v |= uint32_t(order[i]) << (3 * i);
  return v;
}

template <typename T>
uint32_t low_code(const ValueCodes& codes, T v) {
  if constexpr (std::is_integral_v<T>) return uint32_t(int64_t(v) - codes.offset());
  else return codes.lower(double(v));
}
template <typename T>
uint32_t high_code(const ValueCodes& codes, T v) {
  if constexpr (std::is_integral_v<T>) return uint32_t(int64_t(v) - codes.offset());
  else return codes.upper(double(v));
}

struct RecordContext {
  const Volume* volume;
  TreeVariant variant;
  const ValueCodes* codes;
  TreeGeometry geometry;
  Dims cells;
  bool range_limited = false;
  bool with_orders = true;  // the counting pass needs codes only
  double range_low = 0, range_high = 0;
  const std::vector<uint8_t>* bricks = nullptr;  // TreeBuildOptions::bricks (null: all)
};

// The codes assume every value lies in the volume header's [value_min, value_max] (integer codes
// are offsets into that range); a volume whose statistics lie would index outside the cursor
// arrays, so refuse it instead (the volume reader does not check statistics against voxels).
template <typename T>
void check_in_code_range(const RecordContext& ctx, T mn, T mx) {
  const ValueCodes& c = *ctx.codes;
  if (!(double(mn) >= c.value(0) && double(mx) <= c.value(c.count() - 1)))
    fail(ctx.volume->path(), "voxel values outside the header's value_min..value_max (statistics do not match the voxels)");
}

// A stable insertion sort for the <= 8 cells of a group: the same order as std::stable_sort,
// without the temporary buffer it allocates on every call (which dominated ordered builds).
template <typename Less>
void stable_sort_small(uint8_t* a, int n, Less less) {
  for (int i = 1; i < n; ++i) {
    const uint8_t v = a[i];
    int j = i;
    for (; j > 0 && less(v, a[j - 1]); --j) a[j] = a[j - 1];
    a[j] = v;
  }
}

// The metacells of one brick (compact trees): each metacell's range is over the voxels of its
// cells, [x0, x0 + E] per axis clipped to the brick. Voxel rows are reduced once per metacell
// column, then rows are combined per metacell, so each voxel is read once (plus the shared planes).
template <typename T, typename Keep>
void metacell_records(const RecordContext& ctx, const BrickView& view, const uint64_t begin[3], const uint64_t end[3],
                      Keep&& keep, std::vector<Record>& out) {
  const uint32_t edge = ctx.geometry.record_edge;
  const T* voxels = reinterpret_cast<const T*>(view.data);
  const uint64_t ex = view.extent[0], ey = view.extent[1], ez = view.extent[2];
  uint64_t count[3];
  for (int a = 0; a < 3; ++a) count[a] = (end[a] - begin[a] + edge - 1) / edge;
  thread_local std::vector<T> row_low, row_high;
  row_low.resize(ey * ez * count[0]);
  row_high.resize(ey * ez * count[0]);
  for (uint64_t lz = 0; lz < ez; ++lz)
    for (uint64_t ly = 0; ly < ey; ++ly) {
      const T* row = voxels + (lz * ey + ly) * ex;
      for (uint64_t i = 0; i < count[0]; ++i) {
        const uint64_t x0 = i * edge, x1 = std::min<uint64_t>(x0 + edge, ex - 1);
        T mn = row[x0], mx = row[x0];
        for (uint64_t x = x0 + 1; x <= x1; ++x) mn = std::min(mn, row[x]), mx = std::max(mx, row[x]);
        row_low[(lz * ey + ly) * count[0] + i] = mn;
        row_high[(lz * ey + ly) * count[0] + i] = mx;
      }
    }
  out.reserve(count[0] * count[1] * count[2]);
  for (uint64_t k = 0; k < count[2]; ++k)
    for (uint64_t j = 0; j < count[1]; ++j)
      for (uint64_t i = 0; i < count[0]; ++i) {
        const uint64_t y0 = j * edge, y1 = std::min<uint64_t>(y0 + edge, ey - 1);
        const uint64_t z0 = k * edge, z1 = std::min<uint64_t>(z0 + edge, ez - 1);
        T mn = std::numeric_limits<T>::max(), mx = std::numeric_limits<T>::lowest();
        for (uint64_t lz = z0; lz <= z1; ++lz)
          for (uint64_t ly = y0; ly <= y1; ++ly) {
            const uint64_t at = (lz * ey + ly) * count[0] + i;
            mn = std::min(mn, row_low[at]);
            mx = std::max(mx, row_high[at]);
          }
        if (!keep(mn, mx)) continue;
        check_in_code_range(ctx, mn, mx);
        out.push_back({low_code(*ctx.codes, mn), high_code(*ctx.codes, mx),
                       ctx.geometry.pack(begin[0] / edge + i, begin[1] / edge + j, begin[2] / edge + k), 0, 0});
      }
}

// Visits (i, j, k) for 0 <= i < n[0], j < n[1], k < n[2] in Morton order (x in the lowest bit of
// each triple): octants of a power-of-two cube in child order dx + 2 dy + 4 dz, empty ones pruned.
// Records are generated in this order within a brick, so the entries of equal codes that a query
// reads one after the other are spatial neighbours (formats/tree.md, "Entry order").
template <typename F>
void morton_visit(uint64_t x0, uint64_t y0, uint64_t z0, uint64_t side, const uint64_t n[3], F& f) {
  if (x0 >= n[0] || y0 >= n[1] || z0 >= n[2]) return;
  if (side == 2) {
    for (uint32_t c = 0; c < 8; ++c) {
      const uint64_t x = x0 + (c & 1), y = y0 + ((c >> 1) & 1), z = z0 + (c >> 2);
      if (x < n[0] && y < n[1] && z < n[2]) f(x, y, z);
    }
    return;
  }
  if (side == 1) {
    f(x0, y0, z0);
    return;
  }
  const uint64_t h = side / 2;
  for (uint32_t c = 0; c < 8; ++c) morton_visit(x0 + (c & 1) * h, y0 + ((c >> 1) & 1) * h, z0 + (c >> 2) * h, h, n, f);
}
template <typename F>
void for_each_in_morton_order(const uint64_t n[3], F&& f) {
  morton_visit(0, 0, 0, std::bit_ceil(std::max({n[0], n[1], n[2], uint64_t(1)})), n, f);
}

// All records whose cells (or groups) the brick owns, in Morton order of their coordinates
// relative to the brick's first record.
template <typename T>
void brick_records(const RecordContext& ctx, uint64_t brick_index, std::vector<Record>& out) {
  out.clear();
  const Volume& volume = *ctx.volume;
  const BrickGrid& grid = volume.grid();
  const auto b = grid.coords(brick_index);
  const BrickView view = volume.brick(brick_index);
  const BrickCells<T> cells(view);
  uint64_t begin[3], end[3];
  for (int a = 0; a < 3; ++a) {
    begin[a] = b[a] * grid.edge;
    end[a] = std::min<uint64_t>(begin[a] + grid.edge, ctx.cells[a]);
  }
  if (begin[0] >= end[0] || begin[1] >= end[1] || begin[2] >= end[2]) return;
  auto keep = [&](T mn, T mx) {
    return !ctx.range_limited || (double(mx) >= ctx.range_low && double(mn) <= ctx.range_high);
  };
  if (ctx.variant == TreeVariant::normal) {
    const uint64_t n[3] = {end[0] - begin[0], end[1] - begin[1], end[2] - begin[2]};
    out.reserve(n[0] * n[1] * n[2]);
    for_each_in_morton_order(n, [&](uint64_t lx, uint64_t ly, uint64_t lz) {
      const CellRange<T> r = cells.cell(lx, ly, lz);
      if (!keep(r.min, r.max)) return;
      check_in_code_range(ctx, r.min, r.max);
      out.push_back({low_code(*ctx.codes, r.min), high_code(*ctx.codes, r.max),
                     ctx.geometry.pack(begin[0] + lx, begin[1] + ly, begin[2] + lz), 0, 0});
    });
    return;
  }
  if (ctx.variant == TreeVariant::compact) {
    metacell_records<T>(ctx, view, begin, end, keep, out);
    return;
  }
  const bool ordered = ctx.variant == TreeVariant::ordered && ctx.with_orders;
  // Bricks own an even number of cells per axis but the last, so groups never straddle bricks.
  const uint64_t groups[3] = {(end[0] - begin[0] + 1) / 2, (end[1] - begin[1] + 1) / 2, (end[2] - begin[2] + 1) / 2};
  out.reserve(groups[0] * groups[1] * groups[2]);
  for_each_in_morton_order(groups, [&](uint64_t gi, uint64_t gj, uint64_t gk) {
    const uint64_t x = begin[0] + 2 * gi, y = begin[1] + 2 * gj, z = begin[2] + 2 * gk;
    GroupCells<T> g;
    read_group<T>(view, x - begin[0], y - begin[1], z - begin[2], x + 1 < ctx.cells[0], y + 1 < ctx.cells[1],
                  z + 1 < ctx.cells[2], g);
    T mn = std::numeric_limits<T>::max(), mx = std::numeric_limits<T>::lowest();
    uint8_t index[8];
    int n = 0;
    for (int k = 0; k < 8; ++k)
      if (g.valid & (1u << k)) {
        mn = std::min(mn, g.cells[k].min);
        mx = std::max(mx, g.cells[k].max);
        index[n++] = uint8_t(k);
      }
    if (!keep(mn, mx)) return;
    check_in_code_range(ctx, mn, mx);
    Record r{low_code(*ctx.codes, mn), high_code(*ctx.codes, mx), ctx.geometry.pack(x / 2, y / 2, z / 2), 0, 0};
    if (ordered) {
      // Valid cells first, sorted; absent cells fill the tail (the query stops before them).
      uint8_t by_min[8], by_max[8];
      std::copy(index, index + n, by_min);
      std::copy(index, index + n, by_max);
      stable_sort_small(by_min, n, [&](uint8_t p, uint8_t q) { return g.cells[p].min < g.cells[q].min; });
      stable_sort_small(by_max, n, [&](uint8_t p, uint8_t q) { return g.cells[p].max > g.cells[q].max; });
      for (int k = 0, fill = n; k < 8; ++k)
        if (!(g.valid & (1u << k))) by_min[fill] = by_max[fill] = uint8_t(k), ++fill;
      r.order_low = pack_order(by_min);
      r.order_high = pack_order(by_max);
    }
    out.push_back(r);
  });
}

void records_for_brick(const RecordContext& ctx, uint64_t brick, std::vector<Record>& out) {
  if (ctx.bricks && !(*ctx.bricks)[brick]) {
    out.clear();
    return;
  }
  dispatch_voxel_type(ctx.volume->type(), [&](auto tag) { brick_records<decltype(tag)>(ctx, brick, out); });
}

// Groups a list's per-code counts into buckets (see formats/tree.md, "Buckets").
void make_buckets(const std::vector<std::pair<uint32_t, uint64_t>>& code_counts, std::vector<BucketRecord>& out) {
  uint64_t position = 0;
  bool open = false;
  BucketRecord current;
  uint64_t in_current = 0;
  for (const auto& [code, count] : code_counts) {
    if (count == 0) continue;
    if (count >= kBucketMinimum && open) {
      out.push_back(current);
      open = false;
    }
    if (!open) {
      current = BucketRecord{code, code, 0};
      in_current = 0;
      open = true;
    }
    current.last_code = code;
    position += count;
    in_current += count;
    current.end = position;
    if (in_current >= kBucketMinimum) {
      out.push_back(current);
      open = false;
    }
  }
  if (open) out.push_back(current);
}

}  // namespace

TreeBuildReport build_tree_file(const std::string& volume_path, const std::string& output,
                                const TreeBuildOptions& options) {
  VolumeOpenOptions open_options;
  open_options.cache_bytes =
      brick_cache_bytes_for(options.memory_budget ? options.memory_budget : default_memory_budget());
  Volume volume(volume_path, open_options);
  return build_tree(volume, output, options);
}

TreeBuildReport build_tree(const Volume& volume, const std::string& output, const TreeBuildOptions& options) {
  const double start_time = now_seconds();
  const ResourceUsage usage_before = current_resource_usage();
  ThreadLimit thread_limit(options.threads);
  TreeBuildReport report;
  report.output = output;
  report.variant = options.variant;
  report.cells = volume.cell_count();
  report.memory_budget = options.memory_budget ? options.memory_budget : default_memory_budget();

  const ValueCodes codes = ValueCodes::for_volume(volume);
  RecordContext ctx;
  ctx.volume = &volume;
  ctx.variant = options.variant;
  ctx.codes = &codes;
  uint32_t metacell_edge = 0;
  if (options.variant == TreeVariant::compact) {
    metacell_edge = options.metacell_edge ? options.metacell_edge : kDefaultMetacellEdge;
    // A usage error (exit code 2), raised before any file is created.
    if (!valid_metacell_edge(metacell_edge))
      throw Error(output + ": --metacell " + std::to_string(metacell_edge) + ": expected a power of two in " +
                      std::to_string(kMinMetacellEdge) + ".." + std::to_string(kMaxMetacellEdge),
                  2);
    // A metacell must lie inside one brick; a volume with smaller bricks gets smaller metacells.
    if (metacell_edge > volume.grid().edge) {
      if (volume.grid().edge < kMinMetacellEdge)
        fail(volume.path(), "bricks of " + std::to_string(volume.grid().edge) + " cells are too small for a compact tree (at least " +
                                std::to_string(kMinMetacellEdge) + "); rewrite the volume with larger bricks");
      metacell_edge = volume.grid().edge;
    }
  }
  report.metacell_edge = metacell_edge;
  ctx.geometry = TreeGeometry::make(volume.dims(), options.variant, metacell_edge);
  if (ctx.geometry.ref_bytes > 8) fail(volume.path(), "too large for a tree: cell coordinates need more than 64 bits");
  ctx.cells = volume.cell_dims();
  if (!options.bricks.empty()) {
    if (options.bricks.size() != volume.grid().brick_count())
      fail(output, "internal: the brick selection has " + std::to_string(options.bricks.size()) + " flags for " +
                       std::to_string(volume.grid().brick_count()) + " bricks");
    ctx.bricks = &options.bricks;
  }
  if (options.range_low || options.range_high) {
    ctx.range_limited = true;
    ctx.range_low = options.range_low.value_or(volume.header().value_min);
    ctx.range_high = options.range_high.value_or(volume.header().value_max);
    if (!(ctx.range_low <= ctx.range_high)) fail(output, "--range needs LO <= HI");
  }
  const CursorMap map(codes.count());
  const uint64_t bricks = volume.grid().brick_count();
  volume.advise_sequential();

  // Pass 1: counts per cursor. When the records are much smaller than the volume and fit in half
  // the budget (compact trees: 24 bytes per 512 cells), the pass keeps them and the scatter below
  // reads them instead of the volume: one pass over a volume larger than RAM instead of two. For
  // the paper's trees, whose records outweigh the voxels, re-reading the volume is cheaper.
  uint64_t record_bound = 1;
  for (int a = 0; a < 3; ++a) record_bound *= ctx.geometry.record_dims[a];
  uint64_t volume_bytes = 0;  // stored bytes of all bricks: what one pass over the volume reads
  for (uint64_t b = 0; b < bricks; ++b)
    if (!ctx.bricks || (*ctx.bricks)[b]) volume_bytes += volume.brick_entry(b).stored_bytes;
  const bool keep_records = record_bound <= report.memory_budget / 2 / sizeof(Record) &&
                            record_bound * sizeof(Record) <= volume_bytes / 4;
  std::vector<std::vector<Record>> kept(keep_records ? bricks : 0);
  RecordContext counting_ctx = ctx;
  counting_ctx.with_orders = keep_records;
  std::vector<uint64_t> low_counts(map.low_cursors, 0), high_counts(map.high_cursors, 0);
  {
    Progress progress("preprocess: counting", bricks);
    struct Local {
      std::vector<uint64_t> low, high;
      std::vector<Record> records;
    };
    tbb::enumerable_thread_specific<Local> locals([&] {
      return Local{std::vector<uint64_t>(map.low_cursors, 0), std::vector<uint64_t>(map.high_cursors, 0), {}};
    });
    tbb::parallel_for(tbb::blocked_range<uint64_t>(0, bricks, 1), [&](const tbb::blocked_range<uint64_t>& range) {
      Local& local = locals.local();
      for (uint64_t brick = range.begin(); brick < range.end(); ++brick) {
        std::vector<Record>& records = keep_records ? kept[brick] : local.records;
        records_for_brick(counting_ctx, brick, records);
        for (const Record& r : records) {
          uint32_t node;
          uint64_t lc, hc;
          map.cursors(r, node, lc, hc);
          ++local.low[lc];
          ++local.high[hc];
        }
        if (keep_records) records.shrink_to_fit();
        progress.advance();
      }
    });
    for (const Local& local : locals) {
      for (uint64_t i = 0; i < map.low_cursors; ++i) low_counts[i] += local.low[i];
      for (uint64_t i = 0; i < map.high_cursors; ++i) high_counts[i] += local.high[i];
    }
  }

  // Layout: node ranges, cursor start positions, buckets.
  const uint32_t m = codes.count();
  std::vector<NodeRecord> nodes(m);
  std::vector<BucketRecord> buckets;
  std::vector<uint64_t> low_position(map.low_cursors), high_position(map.high_cursors);
  uint64_t total = 0;
  for (uint32_t p = 1; p <= m; ++p) {
    NodeRecord& node = nodes[p - 1];
    const uint32_t c = p - 1, lowest = map.shape.lowest_code(p), highest = map.shape.highest_code(p);
    node.start = total;
    uint64_t offset = 0;
    std::vector<std::pair<uint32_t, uint64_t>> code_counts;
    for (uint32_t code = lowest; code <= c; ++code) {
      const uint64_t base = map.low_base[p] + (code - lowest);
      if (code == c) {
        node.constant_begin = offset;
        node.constant_count = low_counts[base];
        low_position[base] = total + offset;
        offset += low_counts[base];
        low_position[base + 1] = total + offset;
        offset += low_counts[base + 1];
        code_counts.push_back({code, low_counts[base] + low_counts[base + 1]});
      } else {
        low_position[base] = total + offset;
        offset += low_counts[base];
        code_counts.push_back({code, low_counts[base]});
      }
    }
    node.count = offset;
    node.low_bucket_begin = buckets.size();
    make_buckets(code_counts, buckets);
    node.low_bucket_count = uint32_t(buckets.size() - node.low_bucket_begin);
    code_counts.clear();
    uint64_t high_offset = 0;
    for (uint32_t code = highest + 1; code-- > c;) {
      const uint64_t cursor = map.high_base[p] + (highest - code);
      high_position[cursor] = total + high_offset;
      high_offset += high_counts[cursor];
      code_counts.push_back({code, high_counts[cursor]});
    }
    if (high_offset != offset) fail(output, "internal: low and high lists of a node differ in length");
    node.high_bucket_begin = buckets.size();
    make_buckets(code_counts, buckets);
    node.high_bucket_count = uint32_t(buckets.size() - node.high_bucket_begin);
    total += offset;
  }
  const uint64_t records = total;
  report.records = records;
  report.nodes = m;
  report.buckets = buckets.size();

  // Header and section layout.
  TreeHeader h;
  h.variant = options.variant;
  // The lowest minor version that describes the file, so readers of 1.0 read every 1.0 tree.
  h.version_minor = options.variant == TreeVariant::compact ? 1 : 0;
  h.metacell_edge = metacell_edge;
  h.ref_bytes = ctx.geometry.ref_bytes;
  h.voxel_type = volume.type();
  h.code_mode = codes.exact() ? 0 : 1;
  h.code_offset = codes.exact() ? codes.offset() : 0;
  h.code_count = m;
  h.dims = volume.dims();
  h.volume_fingerprint = volume.fingerprint();
  h.volume_file_size = volume.file_size();
  {
    const std::string name = std::filesystem::path(volume.path()).filename().string();
    if (name.size() < kVolumeNameBytes) h.volume_name = name;
  }
  h.record_count = records;
  h.node_count = m;
  h.range_low = ctx.range_limited ? ctx.range_low : volume.header().value_min;
  h.range_high = ctx.range_limited ? ctx.range_high : volume.header().value_max;
  h.coordinate_bits = ctx.geometry.bits;
  h.flags = ctx.range_limited ? kTreeFlagRangeLimited : 0;
  const bool ordered = options.variant == TreeVariant::ordered;
  const uint64_t ref_bytes = h.ref_bytes;
  const uint64_t refs_size = records * ref_bytes + kSectionPadding;
  const uint64_t orders_size = ordered ? records * kOrderBytes + kSectionPadding : 0;
  const uint64_t chunk = h.chunk_bytes;
  const uint64_t chunk_count = 2 * ((refs_size + chunk - 1) / chunk) + 2 * ((orders_size + chunk - 1) / chunk);
  const uint64_t sizes[kSectionCount] = {uint64_t(m) * kNodeRecordSize, buckets.size() * kBucketRecordSize,
                                         codes.exact() ? 0 : uint64_t(m) * 8, chunk_count * 4,
                                         refs_size, refs_size, orders_size, orders_size};
  uint64_t cursor = kTreeHeaderSize;
  for (int s = 0; s < kSectionCount; ++s) {
    cursor = (cursor + 63) / 64 * 64;
    h.sections[s].offset = cursor;
    h.sections[s].bytes = sizes[s];
    cursor += sizes[s];
  }
  h.file_size = (cursor + 63) / 64 * 64;

  OutputFile out(output);
  out.resize(h.file_size);
  {
    std::vector<uint8_t> bytes(sizes[kSectionNodes]);
    for (uint32_t i = 0; i < m; ++i) encode_node(nodes[i], bytes.data() + uint64_t(i) * kNodeRecordSize);
    h.sections[kSectionNodes].crc = crc32(bytes.data(), bytes.size());
    out.write_at(h.sections[kSectionNodes].offset, bytes.data(), bytes.size());
    bytes.assign(sizes[kSectionBuckets], 0);
    for (uint64_t i = 0; i < buckets.size(); ++i) encode_bucket(buckets[i], bytes.data() + i * kBucketRecordSize);
    h.sections[kSectionBuckets].crc = crc32(bytes.data(), bytes.size());
    out.write_at(h.sections[kSectionBuckets].offset, bytes.data(), bytes.size());
    if (!codes.exact()) {
      bytes.assign(sizes[kSectionBoundaries], 0);
      for (uint32_t i = 0; i < m; ++i) store_le<double>(bytes.data() + 8 * uint64_t(i), codes.boundaries()[i]);
      h.sections[kSectionBoundaries].crc = crc32(bytes.data(), bytes.size());
      out.write_at(h.sections[kSectionBoundaries].offset, bytes.data(), bytes.size());
    } else {
      h.sections[kSectionBoundaries].crc = crc32(nullptr, 0);
    }
  }

  // Scatter passes: a window of entry positions per pass, sized to the memory budget.
  const uint64_t per_entry = 2 * ref_bytes + (ordered ? 2 * kOrderBytes : 0);
  // The cursor copies plus a reserve for everything else (pipeline batches, buffers); the reserve
  // is capped at an eighth of the budget so small budgets still get usable windows.
  const uint64_t kept_bytes = keep_records ? records * sizeof(Record) + bricks * sizeof(std::vector<Record>) : 0;
  const uint64_t fixed = (map.low_cursors + map.high_cursors) * 16 + kept_bytes +
                         std::min<uint64_t>(64ull << 20, report.memory_budget / 8);
  const uint64_t window_budget = report.memory_budget > fixed + (64 << 10) ? report.memory_budget - fixed : (64 << 10);
  const uint64_t window = std::max<uint64_t>(1024, window_budget / per_entry);
  const uint64_t passes = std::max<uint64_t>(1, (records + window - 1) / window);
  report.scatter_passes = uint32_t(passes);
  std::vector<uint8_t> low_refs, high_refs, low_orders, high_orders;
  {
    Progress progress("preprocess: writing", bricks * passes);
    for (uint64_t pass = 0; pass < passes; ++pass) {
      const uint64_t w0 = pass * window, w1 = std::min(records, w0 + window);
      const uint64_t n = w1 - w0;
      low_refs.assign(n * ref_bytes + 8, 0);
      high_refs.assign(n * ref_bytes + 8, 0);
      if (ordered) {
        low_orders.assign(n * kOrderBytes + 8, 0);
        high_orders.assign(n * kOrderBytes + 8, 0);
      }
      std::vector<uint64_t> low_next = low_position, high_next = high_position;
      auto scatter = [&](const Record& r) {
        uint32_t node;
        uint64_t lc, hc;
        map.cursors(r, node, lc, hc);
        const uint64_t lp = low_next[lc]++, hp = high_next[hc]++;
        if (lp >= w0 && lp < w1) {
          store_uint(low_refs.data() + (lp - w0) * ref_bytes, r.ref, unsigned(ref_bytes));
          if (ordered) store_uint(low_orders.data() + (lp - w0) * kOrderBytes, r.order_low, kOrderBytes);
        }
        if (hp >= w0 && hp < w1) {
          store_uint(high_refs.data() + (hp - w0) * ref_bytes, r.ref, unsigned(ref_bytes));
          if (ordered) store_uint(high_orders.data() + (hp - w0) * kOrderBytes, r.order_high, kOrderBytes);
        }
      };
      if (keep_records) {
        for (uint64_t b = 0; b < bricks; ++b) {
          for (const Record& r : kept[b]) scatter(r);
          progress.advance();
        }
      } else {
        uint64_t next_brick = 0;
        struct Batch {
          uint64_t first = 0, count = 0;
          std::vector<std::vector<Record>> records;
        };
        const uint64_t per_batch = 8;
        // A stage's exception (a build stopped through its progress callback, a read error) is
        // kept and the pipeline drained rather than cancelled: TBB drops the batches in flight
        // at a cancellation without destroying them, which leaked their records.
        std::exception_ptr failure;
        std::atomic<bool> failed{false};
        std::mutex failure_mutex;
        auto guarded = [&](auto&& work) {
          if (failed.load(std::memory_order_relaxed)) return;
          try {
            work();
          } catch (...) {
            std::lock_guard<std::mutex> lock(failure_mutex);
            if (!failure) failure = std::current_exception();
            failed = true;
          }
        };
        tbb::parallel_pipeline(
            4,
            tbb::make_filter<void, Batch>(tbb::filter_mode::serial_in_order,
                                          [&](tbb::flow_control& fc) -> Batch {
                                            Batch batch;
                                            if (next_brick >= bricks || failed.load()) {
                                              fc.stop();
                                              return batch;
                                            }
                                            batch.first = next_brick;
                                            batch.count = std::min(per_batch, bricks - next_brick);
                                            next_brick += batch.count;
                                            return batch;
                                          }) &
                tbb::make_filter<Batch, Batch>(tbb::filter_mode::parallel,
                                               [&](Batch batch) {
                                                 guarded([&] {
                                                   batch.records.resize(batch.count);
                                                   for (uint64_t i = 0; i < batch.count; ++i)
                                                     records_for_brick(ctx, batch.first + i, batch.records[i]);
                                                 });
                                                 return batch;
                                               }) &
                tbb::make_filter<Batch, void>(tbb::filter_mode::serial_in_order, [&](Batch batch) {
                  guarded([&] {
                    for (const auto& list : batch.records)
                      for (const Record& r : list) scatter(r);
                    progress.advance(batch.count);
                  });
                }));
        if (failure) std::rethrow_exception(failure);
      }
      out.write_at(h.sections[kSectionLowRefs].offset + w0 * ref_bytes, low_refs.data(), n * ref_bytes);
      out.write_at(h.sections[kSectionHighRefs].offset + w0 * ref_bytes, high_refs.data(), n * ref_bytes);
      if (ordered) {
        out.write_at(h.sections[kSectionLowOrders].offset + w0 * kOrderBytes, low_orders.data(), n * kOrderBytes);
        out.write_at(h.sections[kSectionHighOrders].offset + w0 * kOrderBytes, high_orders.data(), n * kOrderBytes);
      }
    }
  }
  kept = {};
  low_refs = {};
  high_refs = {};
  low_orders = {};
  high_orders = {};

  // Chunk checksums of the big sections, read back from the temporary file.
  {
    std::vector<uint8_t> crcs(chunk_count * 4);
    std::vector<uint8_t> buffer(chunk);
    uint64_t k = 0;
    for (int s = kFirstChunkedSection; s < kSectionCount; ++s) {
      for (uint64_t at = 0; at < h.sections[s].bytes; at += chunk) {
        const uint64_t n = std::min<uint64_t>(chunk, h.sections[s].bytes - at);
        out.read_at(h.sections[s].offset + at, buffer.data(), n);
        store_le<uint32_t>(crcs.data() + 4 * k++, crc32(buffer.data(), n));
      }
    }
    h.sections[kSectionChunkCrcs].crc = crc32(crcs.data(), crcs.size());
    out.write_at(h.sections[kSectionChunkCrcs].offset, crcs.data(), crcs.size());
  }
  uint8_t header[kTreeHeaderSize];
  encode_tree_header(h, header);
  out.write_at(0, header, sizeof header);
  out.commit();

  const ResourceUsage usage_after = current_resource_usage();
  report.tree_bytes = h.file_size;
  report.seconds = now_seconds() - start_time;
  report.peak_resident_bytes = usage_after.peak_resident_bytes;
  // The volume is read through the map, which /proc/self/io does not count: report what the
  // passes read (every brick once per pass) and what reached the disk.
  const uint64_t volume_passes = 1 + (keep_records ? 0 : passes) + (codes.exact() ? 0 : 1);
  report.volume_passes = uint32_t(volume_passes);
  report.bytes_read = volume_bytes * volume_passes + (usage_after.bytes_read - usage_before.bytes_read);
  report.storage_bytes_read = usage_after.storage_bytes_read - usage_before.storage_bytes_read;
  report.bytes_written = out.bytes_written();
  return report;
}

}  // namespace matryoshka
