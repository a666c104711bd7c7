// Downsampling a volume brick by brick: each output brick reads the box of finer voxels it
// depends on, filters it separably along x, y, z (formats/levels.md gives the rules), and the
// bricks of a batch are written in index order so the file does not depend on the batching.
#include "lod/pyramid_build.h"

#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <type_traits>

#include "core/error.h"
#include "core/output_file.h"
#include "core/progress.h"
#include "core/resource_usage.h"
#include "volume/brick_accessor.h"
#include "volume/volume_writer.h"

namespace matryoshka {

nlohmann::json PyramidReport::to_json() const {
  nlohmann::json list = nlohmann::json::array();
  uint64_t level_bytes = 0;
  for (const PyramidLevelReport& l : levels) {
    list.push_back({{"level", l.level}, {"dims", l.dims}, {"volume_bytes", l.volume_bytes}, {"tree_bytes", l.tree_bytes},
                    {"tree_variant", l.tree_variant}, {"downsample_seconds", l.downsample_seconds},
                    {"tree_seconds", l.tree_seconds}});
    level_bytes += l.volume_bytes + l.tree_bytes;
  }
  return {{"manifest", manifest},
          {"rule", downsample_rule_name(rule)},
          {"levels", list},
          {"level0_volume_bytes", level0_bytes},
          {"pyramid_bytes", level_bytes},
          {"pyramid_bytes_ratio", level0_bytes ? double(level_bytes) / double(level0_bytes) : 0.0},
          {"seconds", seconds},
          {"peak_resident_bytes", peak_resident_bytes},
          {"bytes_read", bytes_read},
          {"storage_bytes_read", storage_bytes_read}};
}

std::vector<Dims> pyramid_dims(const Dims& level0, uint32_t count) {
  if (count < 1 || count > kMaxLevels)
    throw Error("--levels " + std::to_string(count) + ": expected 1.." + std::to_string(kMaxLevels), 2);
  std::vector<Dims> dims;
  Dims d = level0;
  for (uint32_t k = 1; k <= count; ++k) {
    const Dims next = coarser_dims(d);
    if (next == d)
      throw Error("--levels " + std::to_string(count) + ": level " + std::to_string(k) +
                      " would have as many cells as level " + std::to_string(k - 1) + " (" + std::to_string(d[0]) +
                      "x" + std::to_string(d[1]) + "x" + std::to_string(d[2]) + " voxels); at most " +
                      std::to_string(k - 1) + " levels for this volume",
                  2);
    dims.push_back(next);
    d = next;
  }
  return dims;
}

namespace {

// Accumulators: exact integer sums for integer voxels, doubles for floating-point ones.
template <typename T>
using Accumulator = std::conditional_t<std::is_floating_point_v<T>, double, int64_t>;

template <typename T>
struct BrickDownsampler {
  const Volume& fine;
  const BrickGrid& coarse_grid;
  DownsampleRule rule;
  BrickAccessor accessor;
  std::vector<Accumulator<T>> a, b;  // the box of finer voxels, then the filter passes

  BrickDownsampler(const Volume& f, const BrickGrid& g, DownsampleRule r) : fine(f), coarse_grid(g), rule(r), accessor(f) {}

  // Copies the finer voxels at positions[0] x positions[1] x positions[2] (each list increasing)
  // into `a`, x fastest.
  void read_box(const std::array<std::vector<uint64_t>, 3>& positions, std::array<uint64_t, 3>& n) {
    for (int ax = 0; ax < 3; ++ax) n[ax] = positions[ax].size();
    a.resize(n[0] * n[1] * n[2]);
    const BrickGrid& g = fine.grid();
    std::array<uint64_t, 3> b0, b1;
    for (int ax = 0; ax < 3; ++ax) {
      b0[ax] = g.brick_of(ax, positions[ax].front());
      // The last position from the lowest brick that stores it (as its apron, when it is a brick's
      // first plane), so no brick is mapped in for nothing.
      const uint64_t back = positions[ax].back();
      b1[ax] = std::max(b0[ax], g.brick_of(ax, back > 0 ? back - 1 : 0));
    }
    for (uint64_t bz = b0[2]; bz <= b1[2]; ++bz)
      for (uint64_t by = b0[1]; by <= b1[1]; ++by)
        for (uint64_t bx = b0[0]; bx <= b1[0]; ++bx) {
          const BrickView& v = accessor.get(bx, by, bz);
          const T* voxels = reinterpret_cast<const T*>(v.data);
          // This brick's share: every position it stores (its apron included), except its first
          // plane when the brick below is read too and already supplied it. Taking the apron from
          // the lower brick keeps subsampling to 2x2x2 bricks per output brick: reading one plane of
          // a neighbour would fault in all of its pages.
          std::array<uint64_t, 3> from, to;
          bool empty = false;
          const uint64_t bc[3] = {bx, by, bz};
          for (int ax = 0; ax < 3; ++ax) {
            const uint64_t first = v.origin[ax] + (bc[ax] > b0[ax] ? 1 : 0);
            const uint64_t end = v.origin[ax] + v.extent[ax];
            const auto& p = positions[ax];
            from[ax] = uint64_t(std::lower_bound(p.begin(), p.end(), first) - p.begin());
            to[ax] = uint64_t(std::lower_bound(p.begin(), p.end(), end) - p.begin());
            if (from[ax] >= to[ax]) empty = true;
          }
          if (empty) continue;
          for (uint64_t k = from[2]; k < to[2]; ++k)
            for (uint64_t j = from[1]; j < to[1]; ++j) {
              const T* row = voxels + ((positions[2][k] - v.origin[2]) * v.extent[1] + (positions[1][j] - v.origin[1])) *
                                          v.extent[0] - v.origin[0];
              Accumulator<T>* out = a.data() + (k * n[1] + j) * n[0];
              for (uint64_t i = from[0]; i < to[0]; ++i) out[i] = Accumulator<T>(row[positions[0][i]]);
            }
        }
  }

  // One separable pass along `axis`: out[c] = combine(in[p(2g-1)], in[p(2g)], in[p(2g+1)]) with
  // g = origin + c and positions clamped to the box (which is the volume, clamped).
  template <typename Combine>
  void pass(int axis, std::array<uint64_t, 3>& n, uint64_t count, uint64_t origin, uint64_t lo, Combine combine) {
    std::array<uint64_t, 3> m = n;
    m[axis] = count;
    b.resize(m[0] * m[1] * m[2]);
    const uint64_t stride = axis == 0 ? 1 : axis == 1 ? n[0] : n[0] * n[1];
    const int64_t last = int64_t(n[axis]) - 1;
    for (uint64_t z = 0; z < m[2]; ++z)
      for (uint64_t y = 0; y < m[1]; ++y)
        for (uint64_t x = 0; x < m[0]; ++x) {
          const uint64_t c = axis == 0 ? x : axis == 1 ? y : z;
          const uint64_t base = axis == 0 ? (z * n[1] + y) * n[0] : axis == 1 ? z * n[1] * n[0] + x : y * n[0] + x;
          // 2g lies past the last finer voxel when the cell count is odd: all three taps clamp.
          const int64_t g2 = int64_t(2 * (origin + c)) - int64_t(lo);
          const int64_t centre = std::min(g2, last);
          const int64_t l = std::min(std::max<int64_t>(g2 - 1, 0), last), r = std::min(g2 + 1, last);
          b[(z * m[1] + y) * m[0] + x] = combine(a[base + l * stride], a[base + centre * stride], a[base + r * stride]);
        }
    a.swap(b);
    n = m;
  }

  void run(uint64_t bx, uint64_t by, uint64_t bz, T* out) {
    const std::array<uint64_t, 3> origin = coarse_grid.origin(bx, by, bz);
    const std::array<uint32_t, 3> extent = coarse_grid.extent(bx, by, bz);
    const Dims& fd = fine.dims();
    std::array<uint64_t, 3> lo, n;
    std::array<std::vector<uint64_t>, 3> positions;
    if (rule == DownsampleRule::subsample) {
      // Coarse voxel g takes finer voxel min(2g, last): odd cell counts repeat the last plane.
      for (int ax = 0; ax < 3; ++ax)
        for (uint64_t i = 0; i < extent[ax]; ++i) positions[ax].push_back(std::min(2 * (origin[ax] + i), fd[ax] - 1));
      read_box(positions, n);
      for (uint64_t i = 0; i < a.size(); ++i) out[i] = T(a[i]);
      return;
    }
    for (int ax = 0; ax < 3; ++ax) {
      lo[ax] = std::min(2 * origin[ax] - (origin[ax] > 0), fd[ax] - 1);
      const uint64_t hi = std::min(2 * (origin[ax] + extent[ax] - 1) + 1, fd[ax] - 1);
      for (uint64_t p = lo[ax]; p <= hi; ++p) positions[ax].push_back(p);
    }
    read_box(positions, n);
    using A = Accumulator<T>;
    for (int ax = 0; ax < 3; ++ax) {
      if (rule == DownsampleRule::average)
        pass(ax, n, extent[ax], origin[ax], lo[ax], [](A l, A c, A r) { return l + 2 * c + r; });
      else
        pass(ax, n, extent[ax], origin[ax], lo[ax], [](A l, A c, A r) { return std::max(l, std::max(c, r)); });
    }
    const uint64_t count = uint64_t(extent[0]) * extent[1] * extent[2];
    for (uint64_t i = 0; i < count; ++i) {
      if (rule == DownsampleRule::max) out[i] = T(a[i]);
      else if constexpr (std::is_floating_point_v<T>) out[i] = T(a[i] / 64.0);
      else {
        // Round half up: floor((s + 32) / 64), a floor division for negative sums too.
        const int64_t s = a[i] + 32;
        out[i] = T(s >= 0 ? s / 64 : -((-s + 63) / 64));
      }
    }
  }
};

}  // namespace

void downsample_volume(const Volume& finer, const std::string& output, DownsampleRule rule, uint64_t memory_budget,
                       bool show_progress) {
  const VolumeHeader& h = finer.header();
  VolumeDescription d;
  d.dims = coarser_dims(h.dims);
  d.type = h.type;
  for (int a = 0; a < 3; ++a) d.spacing[a] = h.spacing[a] * 2;
  d.origin = h.origin;
  d.brick_edge = h.brick_edge;
  d.encoding = finer.brick_entry(0).encoding;
  d.quantized = (h.flags & kFlagQuantized) != 0;
  d.quantization_scale = h.quantization_scale;
  d.quantization_offset = h.quantization_offset;
  // Free disk: the level's raw voxels are the most it can take (zstd only shrinks them).
  const uint64_t need = checked_multiply(d.dims[0] * d.dims[1], d.dims[2] * voxel_size(d.type), "level size");
  std::error_code ec;
  const auto space = std::filesystem::space(std::filesystem::absolute(output).parent_path(), ec);
  if (!ec && space.available < need + need / 8)
    throw Error(output + ": needs about " + std::to_string(need >> 20) + " MiB, the disk has " +
                std::to_string(space.available >> 20) + " MiB free");
  VolumeWriter writer(output, d);
  const BrickGrid& grid = writer.grid();
  const uint64_t bricks = grid.brick_count();
  const uint64_t brick_bytes = uint64_t(d.brick_edge + 1) * (d.brick_edge + 1) * (d.brick_edge + 1) * voxel_size(d.type);
  const uint64_t budget = memory_budget ? memory_budget : default_memory_budget();
  // A few thousand bricks keep both threads busy; more would only hold memory.
  const uint64_t batch = std::clamp<uint64_t>(budget / 4 / brick_bytes, 1, std::min<uint64_t>(bricks, 4096));
  std::vector<uint8_t> buffer(batch * brick_bytes);
  Progress progress("downsample " + std::filesystem::path(output).filename().string(), show_progress ? bricks : 0);
  dispatch_voxel_type(d.type, [&](auto tag) {
    using T = decltype(tag);
    tbb::enumerable_thread_specific<BrickDownsampler<T>> workers([&] { return BrickDownsampler<T>(finer, grid, rule); });
    for (uint64_t first = 0; first < bricks; first += batch) {
      const uint64_t count = std::min(batch, bricks - first);
      tbb::parallel_for(uint64_t(0), count, [&](uint64_t i) {
        const auto c = grid.coords(first + i);
        workers.local().run(c[0], c[1], c[2], reinterpret_cast<T*>(buffer.data() + i * brick_bytes));
        progress.advance();
      });
      for (uint64_t i = 0; i < count; ++i) {
        const auto c = grid.coords(first + i);
        writer.write_brick(c[0], c[1], c[2], buffer.data() + i * brick_bytes);
      }
    }
  });
  writer.finish();
  progress.finish();
}

PyramidReport build_pyramid(const Volume& level0, const PyramidOptions& options) {
  const double start = now_seconds();
  const std::vector<Dims> dims = pyramid_dims(level0.dims(), options.levels);
  PyramidReport report;
  report.rule = options.rule;
  report.manifest = levels_manifest_path(level0.path());
  report.level0_bytes = level0.file_size();
  std::error_code ec;
  std::filesystem::remove(report.manifest, ec);

  LevelsManifest manifest;
  manifest.volume_file = std::filesystem::path(level0.path()).filename().string();
  manifest.volume_fingerprint = level0.fingerprint();
  manifest.volume_dims = level0.dims();
  manifest.rule = options.rule;
  const uint64_t budget = options.memory_budget ? options.memory_budget : default_memory_budget();
  std::unique_ptr<Volume> finer;
  for (uint32_t k = 1; k <= options.levels; ++k) {
    PyramidLevelReport lr;
    lr.level = k;
    lr.dims = dims[k - 1];
    const std::string volume_path = level_volume_path(level0.path(), k);
    const std::string tree_path = level_tree_path(level0.path(), k);
    double t = now_seconds();
    downsample_volume(finer ? *finer : level0, volume_path, options.rule, budget, options.show_progress);
    lr.downsample_seconds = now_seconds() - t;
    VolumeOpenOptions open;
    open.cache_bytes = brick_cache_bytes_for(budget);
    auto level = std::make_unique<Volume>(volume_path, open);
    lr.volume_bytes = level->file_size();
    TreeBuildOptions tree = options.tree;
    tree.memory_budget = budget;
    tree.show_progress = options.show_progress;
    if (level->cell_count() > options.compact_above_cells && tree.variant != TreeVariant::compact) {
      tree.variant = TreeVariant::compact;
      tree.metacell_edge = 0;
    }
    t = now_seconds();
    const TreeBuildReport tr = build_tree(*level, tree_path, tree);
    lr.tree_seconds = now_seconds() - t;
    lr.tree_bytes = tr.tree_bytes;
    lr.tree_variant = tree_variant_name(tr.variant);
    LevelEntry e;
    e.level = k;
    e.scale = 1u << k;
    e.dims = level->dims();
    e.volume_file = std::filesystem::path(volume_path).filename().string();
    e.tree_file = std::filesystem::path(tree_path).filename().string();
    e.volume_fingerprint = level->fingerprint();
    e.tree_variant = lr.tree_variant;
    manifest.levels.push_back(e);
    report.levels.push_back(lr);
    finer = std::move(level);
  }
  const std::string text = manifest.to_json().dump(2) + "\n";
  OutputFile out(report.manifest);
  out.append(text.data(), text.size());
  out.commit();
  report.seconds = now_seconds() - start;
  const ResourceUsage usage = current_resource_usage();
  report.peak_resident_bytes = usage.peak_resident_bytes;
  report.bytes_read = usage.bytes_read;
  report.storage_bytes_read = usage.storage_bytes_read;
  return report;
}

}  // namespace matryoshka
