// bench lod: for each isovalue, one session per level (forced), the same generic views, and
// every frame compared with level 0's frame of that view.
#include "bench/lod_bench.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <vector>

#include "bench/bench_util.h"
#include "bench/plot_canvas.h"
#include "bench/render_bench.h"
#include "core/error.h"
#include "core/output_file.h"
#include "core/parallel.h"
#include "core/resource_usage.h"
#include "lod/level_files.h"
#include "lod/pyramid_build.h"
#include "render/render_session.h"
#include "tree/tree_build.h"

namespace matryoshka {

FrameDifference compare_frames(const Image& a, const Image& b, const float background[4], double voxel_widths_per_t) {
  if (a.width != b.width || a.height != b.height) throw Error("compare_frames: images of different sizes");
  FrameDifference d;
  const std::vector<uint8_t> pa = to_rgba8(a, background), pb = to_rgba8(b, background);
  const uint64_t n = uint64_t(a.width) * a.height;
  d.pixels = n;
  double squared = 0;
  std::vector<uint8_t> missing(n, 0);
  for (uint64_t p = 0; p < n; ++p) {
    int worst = 0;
    for (int c = 0; c < 3; ++c) {
      const int e = int(pa[4 * p + c]) - int(pb[4 * p + c]);
      squared += double(e) * e;
      worst = std::max(worst, std::abs(e));
    }
    if (worst > 2) ++d.pixels_over_2;
    const bool ha = std::isfinite(a.depth[p]), hb = std::isfinite(b.depth[p]);
    if (ha != hb) ++d.silhouette_mismatch;
    if (ha && !hb) missing[p] = 1;
    if (ha && hb) d.depth_errors.push_back(std::fabs(a.depth[p] - b.depth[p]) * voxel_widths_per_t);
  }
  const double mse = squared / (3.0 * double(n));
  d.psnr = mse > 0 ? 10 * std::log10(255.0 * 255.0 / mse) : std::numeric_limits<double>::infinity();
  // Largest region the coarse level lost: flood fill over the pixels only level 0 hits.
  std::vector<uint64_t> stack;
  for (uint64_t p = 0; p < n; ++p) {
    if (missing[p] != 1) continue;
    uint64_t size = 0;
    missing[p] = 2;
    stack.push_back(p);
    while (!stack.empty()) {
      const uint64_t q = stack.back();
      stack.pop_back();
      ++size;
      const uint64_t x = q % a.width, y = q / a.width;
      const uint64_t next[4] = {x > 0 ? q - 1 : q, x + 1 < a.width ? q + 1 : q, y > 0 ? q - a.width : q,
                                y + 1 < a.height ? q + a.width : q};
      for (uint64_t r : next)
        if (missing[r] == 1) {
          missing[r] = 2;
          stack.push_back(r);
        }
    }
    d.largest_missing_region = std::max(d.largest_missing_region, size);
  }
  return d;
}

namespace {

double quantile(std::vector<double>& v, double q) {
  if (v.empty()) return 0;
  const size_t k = std::min(v.size() - 1, size_t(q * double(v.size() - 1) + 0.5));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[k];
}

void write_lod_plot(const nlohmann::json& report, const std::string& path);

}  // namespace

nlohmann::json run_lod_bench(const LodBenchOptions& o) {
  ThreadLimit limit(o.threads);
  if (o.isovalues.empty()) throw Error("bench lod needs --iso Q", 2);
  const std::string tree = o.tree.empty() ? default_tree_for_volume(o.volume) : o.tree;
  {
    Volume volume(o.volume);
    if (!std::filesystem::exists(tree)) {
      TreeBuildOptions t;
      t.variant = TreeVariant::compact;
      std::fprintf(stderr, "building %s (compact)\n", tree.c_str());
      build_tree(volume, tree, t);
    }
    if (o.build_levels && !std::filesystem::exists(levels_manifest_path(o.volume))) {
      PyramidOptions p;
      p.levels = o.build_levels;
      p.tree.variant = TreeVariant::compact;
      std::fprintf(stderr, "building %u levels of %s\n", o.build_levels, o.volume.c_str());
      build_pyramid(volume, p);
    }
  }
  std::vector<CameraSpec> views = generic_views(o.views, o.size);
  for (CameraSpec& v : views) v.zoom = o.zoom;
  nlohmann::json report = {{"benchmark", "lod"}, {"machine", machine_facts()}, {"volume", o.volume},
                           {"size", o.size},     {"views", o.views},            {"repeats", o.repeats},
                           {"zoom", o.zoom},     {"lod_pixels", o.lod_pixels},  {"isovalues", nlohmann::json::array()}};
  Table table({"isovalue", "level", "dims", "auto", "ms/frame", "speedup", "active cells", "PSNR dB", ">2/255 %",
               "silhouette %", "largest lost px", "depth med", "depth p99", "iso change s"});
  for (double q : o.isovalues) {
    Scene scene;
    scene.volume_path = o.volume;
    scene.tree_path = tree;
    scene.surfaces = {Surface{q}};
    scene.lod.pixels = o.lod_pixels;
    uint32_t level_count, auto_level;
    std::vector<std::string> warnings;
    {
      RenderSession probe(scene);
      level_count = probe.level_count();
      auto_level = probe.level_for(views[0]);
      warnings = probe.warnings();
    }
    nlohmann::json levels = nlohmann::json::array();
    std::vector<Image> reference(views.size());
    double level0_ms = 0;
    for (uint32_t k = 0; k < level_count; ++k) {
      Scene s = scene;
      s.lod.mode = LodMode::fixed;
      s.lod.level = k;
      RenderSession session(s);
      // Isovalue change on an open session: query, layers and the first frame.
      session.prepare();
      session.set_surfaces(s.surfaces);
      const double change_start = now_seconds();
      FrameResult f;
      session.render(views[0], f);
      const double change_seconds = now_seconds() - change_start;
      uint64_t active = 0;
      for (uint64_t a : session.active_cells()) active += a;
      std::vector<double> per_view, depth_errors;
      uint64_t pixels = 0, over = 0, silhouette = 0, largest = 0;
      double squared_sum = 0;  // mean squared error over views, for one PSNR
      for (size_t v = 0; v < views.size(); ++v) {
        std::vector<double> times;
        for (int r = 0; r < std::max(1, o.repeats); ++r) {
          session.render(views[v], f);
          times.push_back(f.seconds);
        }
        per_view.push_back(median_of(times));
        if (f.level != k) throw Error("bench lod: level " + std::to_string(k) + " fell back to level " + std::to_string(f.level));
        if (k == 0) {
          reference[v] = f.image;
          continue;
        }
        const double widths_per_t = length(f.camera.dir);
        FrameDifference d = compare_frames(reference[v], f.image, scene.background.data(), widths_per_t);
        pixels += d.pixels;
        over += d.pixels_over_2;
        silhouette += d.silhouette_mismatch;
        largest = std::max(largest, d.largest_missing_region);
        squared_sum += std::isfinite(d.psnr) ? 255.0 * 255.0 / std::pow(10, d.psnr / 10) * d.pixels : 0;
        depth_errors.insert(depth_errors.end(), d.depth_errors.begin(), d.depth_errors.end());
      }
      double ms = 1000 * median_of(per_view);
      if (k == 0) level0_ms = ms;
      const double psnr = k == 0 || squared_sum == 0 ? std::numeric_limits<double>::infinity()
                                                      : 10 * std::log10(255.0 * 255.0 * double(pixels) / squared_sum);
      const double depth_median = quantile(depth_errors, 0.5), depth_p99 = quantile(depth_errors, 0.99);
      const Dims dims = session.level_volume(k).dims();
      const double share_over = pixels ? 100.0 * double(over) / double(pixels) : 0;
      const double share_silhouette = pixels ? 100.0 * double(silhouette) / double(pixels) : 0;
      levels.push_back({{"level", k},
                        {"dims", dims},
                        {"auto", k == auto_level},
                        {"ms_per_frame", ms},
                        {"speedup", ms > 0 ? level0_ms / ms : 0.0},
                        {"ms_per_view", per_view},
                        {"active_cells", active},
                        {"psnr_db", std::isfinite(psnr) ? nlohmann::json(psnr) : nlohmann::json(nullptr)},
                        {"pixels_over_2_percent", share_over},
                        {"silhouette_mismatch_percent", share_silhouette},
                        {"largest_missing_region_pixels", largest},
                        {"depth_error_median_voxels", depth_median},
                        {"depth_error_p99_voxels", depth_p99},
                        {"isovalue_change_seconds", change_seconds},
                        {"query_seconds", session.query_seconds()},
                        {"layer_seconds", session.layer_seconds()}});
      table.add({format_number(q), std::to_string(k), std::to_string(dims[0]) + "x" + std::to_string(dims[1]) + "x" + std::to_string(dims[2]),
                 k == auto_level ? "*" : "", format_number(ms), format_number(ms > 0 ? level0_ms / ms : 0.0) + "x",
                 std::to_string(active), k == 0 ? "-" : std::isfinite(psnr) ? format_number(psnr) : "inf",
                 format_number(share_over), format_number(share_silhouette), std::to_string(largest),
                 format_number(depth_median), format_number(depth_p99), format_number(change_seconds)});
    }
    report["isovalues"].push_back(
        {{"isovalue", q}, {"auto_level", auto_level}, {"levels", levels}, {"warnings", warnings}});
  }
  std::printf("%s", table.str().c_str());
  std::printf("auto = the level --lod auto picks for these views (--lod-pixels %g); errors are against level 0; "
              "depth in level-0 voxel widths\n", o.lod_pixels);
  if (!o.plot.empty()) write_lod_plot(report, o.plot);
  return report;
}

namespace {

// Error (share of pixels off by more than 2/255, and silhouette mismatch) against time per frame.
void write_lod_plot(const nlohmann::json& report, const std::string& path) {
  double tmin = 1e300, tmax = 0, emax = 0;
  for (const auto& iso : report["isovalues"])
    for (const auto& l : iso["levels"]) {
      tmin = std::min(tmin, l["ms_per_frame"].get<double>());
      tmax = std::max(tmax, l["ms_per_frame"].get<double>());
      emax = std::max(emax, l["pixels_over_2_percent"].get<double>());
    }
  tmin = std::max(tmin, 1e-3);
  const double t0 = std::floor(std::log10(tmin)), t1 = std::max(t0 + 1, std::ceil(std::log10(std::max(tmax, tmin))));
  // The error axis ends at the first 1, 2 or 5 times a power of ten above the largest error.
  double e1 = 1;
  if (emax > 0) {
    const double decade = std::pow(10, std::floor(std::log10(emax * 1.05)));
    e1 = 10 * decade;
    for (double m : {1.0, 2.0, 5.0})
      if (m * decade >= emax * 1.05) {
        e1 = m * decade;
        break;
      }
  }
  const double w = 800, h = 540, left = 100, right = 40, top = 56, bottom = 80;
  auto X = [&](double ms) { return left + (std::log10(std::max(ms, 1e-3)) - t0) / (t1 - t0) * (w - left - right); };
  auto Y = [&](double e) { return h - bottom - e / e1 * (h - top - bottom); };
  const Rgb ink{0.1f, 0.1f, 0.1f}, grid{0.85f, 0.85f, 0.85f};
  const bool svg = std::filesystem::path(path).extension() == ".svg";
  std::string s;
  char buf[512];
  PlotCanvas c{uint32_t(w), uint32_t(h)};
  auto line = [&](double x0, double y0, double x1, double y1, Rgb col, int thick) {
    if (!svg) return c.line(x0, y0, x1, y1, col, thick);
    std::snprintf(buf, sizeof buf, "<line x1='%.1f' y1='%.1f' x2='%.1f' y2='%.1f' stroke='rgb(%d,%d,%d)' stroke-width='%d'/>\n",
                  x0, y0, x1, y1, int(col[0] * 255), int(col[1] * 255), int(col[2] * 255), thick);
    s += buf;
  };
  auto text = [&](double x, double y, const std::string& t, Rgb col, int align) {
    if (!svg) return c.text(x, y, t, col, 2, align);
    std::snprintf(buf, sizeof buf, "<text x='%.1f' y='%.1f' font-family='sans-serif' font-size='13' fill='rgb(%d,%d,%d)' text-anchor='%s'>",
                  x, y + 12, int(col[0] * 255), int(col[1] * 255), int(col[2] * 255),
                  align < 0 ? "start" : align == 0 ? "middle" : "end");
    s += buf + t + "</text>\n";
  };
  auto dot = [&](double x, double y, double r, Rgb col) {
    if (!svg) return c.dot(x, y, r, col);
    std::snprintf(buf, sizeof buf, "<circle cx='%.1f' cy='%.1f' r='%.1f' fill='rgb(%d,%d,%d)'/>\n", x, y, r, int(col[0] * 255),
                  int(col[1] * 255), int(col[2] * 255));
    s += buf;
  };
  // Boxes of the text drawn so far, which level labels avoid.
  struct Box {
    double x0, y0, x1, y1;
  };
  std::vector<Box> placed;
  // Fixed text, its box kept (align as text(): -1 left, 0 centre, 1 right of x).
  auto fixed_text = [&](double x, double y, const std::string& t, Rgb col, int align) {
    text(x, y, t, col, align);
    const double tw = PlotCanvas::text_width(t), x0 = align < 0 ? x : align == 0 ? x - tw / 2 : x - tw;
    placed.push_back({x0, y, x0 + tw, y + 14});
  };
  fixed_text(w / 2, 8, "levels of detail: error against time per frame", ink, 0);
  for (double k = t0; k <= t1; ++k) {
    line(X(std::pow(10, k)), top, X(std::pow(10, k)), h - bottom, grid, 1);
    fixed_text(X(std::pow(10, k)), h - bottom + 10, "1e" + std::to_string(int(k)) + " ms", ink, 0);
  }
  for (int k = 0; k <= 4; ++k) {
    const double e = e1 * k / 4;
    line(left, Y(e), w - right, Y(e), grid, 1);
    fixed_text(left - 8, Y(e) - 7, format_number(e, 2), ink, 1);
  }
  line(left, top, left, h - bottom, ink, 1);
  line(left, h - bottom, w - right, h - bottom, ink, 1);
  fixed_text(w / 2, h - 34, "ms per frame (log)", ink, 0);
  fixed_text(w / 2, top - 22, "% of pixels off by > 2/255 (filled), silhouette mismatch (open)", ink, 0);
  const Rgb colours[] = {{0.8f, 0.2f, 0.2f}, {0.2f, 0.45f, 0.8f}, {0.2f, 0.6f, 0.3f}, {0.8f, 0.5f, 0.1f}, {0.5f, 0.3f, 0.7f}};
  // Level labels go above and right of their point, else below it, else left of it, the first
  // place that overlaps no label or legend before it and stays on the canvas (coarse levels are
  // often a few pixels apart).
  auto place_label = [&](double x, double y, const std::string& t, Rgb col) {
    const double tw = PlotCanvas::text_width(t), th = 14;
    const Box candidates[] = {{x + 9, y - 20, x + 9 + tw, y - 20 + th},
                              {x + 9, y + 8, x + 9 + tw, y + 8 + th},
                              {x - 9 - tw, y - 20, x - 9, y - 20 + th},
                              {x - 9 - tw, y + 8, x - 9, y + 8 + th}};
    const Box* pick = &candidates[0];
    for (const Box& b : candidates) {
      if (b.x0 < 0 || b.x1 > w || b.y0 < 0 || b.y1 > h) continue;
      bool free = true;
      for (const Box& o : placed) free = free && (b.x1 <= o.x0 || o.x1 <= b.x0 || b.y1 <= o.y0 || o.y1 <= b.y0);
      if (free) {
        pick = &b;
        break;
      }
    }
    placed.push_back(*pick);
    text(pick->x0, pick->y0, t, col, -1);
  };
  int n = 0;
  for (const auto& iso : report["isovalues"]) {
    const Rgb col = colours[n % 5];
    fixed_text(w - right, top + 8 + 18.0 * n, "isovalue " + format_number(iso["isovalue"].get<double>()), col, 1);
    double px = -1, py = 0;
    for (const auto& l : iso["levels"]) {
      const double x = X(l["ms_per_frame"]), y = Y(l["pixels_over_2_percent"]), ys = Y(l["silhouette_mismatch_percent"]);
      if (px >= 0) line(px, py, x, y, col, 2);
      dot(x, y, 6, col);
      dot(x, ys, 5, col);
      dot(x, ys, 3, Rgb{1, 1, 1});
      place_label(x, y, "level " + std::to_string(l["level"].get<int>()) + (l["auto"].get<bool>() ? " (auto)" : ""), col);
      px = x;
      py = y;
    }
    ++n;
  }
  if (!svg) return c.write(path);
  const std::string doc = "<svg xmlns='http://www.w3.org/2000/svg' width='800' height='540'>\n<rect width='800' height='540' fill='white'/>\n" + s + "</svg>\n";
  OutputFile out(path);
  out.append(doc.data(), doc.size());
  out.commit();
}

}  // namespace

}  // namespace matryoshka
