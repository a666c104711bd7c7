#include "bench/accuracy_bench.h"

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <map>
#include <sstream>

#include "bench/bench_util.h"
#include "bench/plot_canvas.h"
#include "bench/render_bench.h"
#include "core/error.h"
#include "core/output_file.h"
#include "core/parallel.h"
#include "generate/procedural.h"
#include "render/render_session.h"
#include "tree/tree_build.h"

namespace matryoshka {

namespace {

constexpr double kMissTolerance = 0.5;  // cell widths: a first hit further off than this is another surface

struct MethodTotals {
  double seconds = 0;
  int frames = 0;
  double error_sum = 0, error_max = 0;
  uint64_t compared = 0, missed = 0, false_hits = 0, pixels = 0;
  double psnr_sum = 0;
  int psnr_count = 0;
};

double psnr(const std::vector<uint8_t>& a, const std::vector<uint8_t>& b) {
  double mse = 0;
  uint64_t n = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    if (i % 4 == 3) continue;
    const double d = double(a[i]) - double(b[i]);
    mse += d * d;
    ++n;
  }
  mse /= double(std::max<uint64_t>(1, n));
  return mse == 0 ? 99.0 : 10 * std::log10(255.0 * 255.0 / mse);
}

std::string prepare(const std::string& path, const std::string& scratch) {
  const std::string volume_path = ensure_volume_file(path, scratch);
  const std::string tree_path = (std::filesystem::path(scratch) / (std::filesystem::path(volume_path).stem().string() + ".accuracy.tree")).string();
  Volume volume(volume_path);
  build_tree(volume, tree_path, TreeBuildOptions{});
  return tree_path;
}

}  // namespace

nlohmann::json run_accuracy_bench(const AccuracyBenchOptions& o) {
  ThreadLimit limit(o.threads);
  std::filesystem::create_directories(o.scratch_directory);
  struct Case {
    std::string label, volume, tree;
    double isovalue;
  };
  std::vector<Case> cases;
  for (size_t i = 0; i < o.volumes.size(); ++i) {
    const std::string v = ensure_volume_file(o.volumes[i], o.scratch_directory);
    Volume volume(v);
    const double q = i < o.isovalues.size() ? o.isovalues[i] : 0.5 * (volume.header().value_min + volume.header().value_max);
    cases.push_back({std::filesystem::path(o.volumes[i]).filename().string(), v, prepare(v, o.scratch_directory), q});
  }
  if (o.analytic) {
    for (Field f : {Field::marschner_lobb, Field::sphere}) {
      GenerateOptions g;
      g.field = f;
      g.dims = {41, 41, 41};
      g.type = VoxelType::f32;
      const std::string v = (std::filesystem::path(o.scratch_directory) / (std::string(field_name(f)) + "-41.vol")).string();
      generate_volume(v, g);
      cases.push_back({std::string(field_name(f)) + " 41^3 f32", v, prepare(v, o.scratch_directory), 0.5});
    }
  }
  const std::vector<IntersectionMethod> methods = {IntersectionMethod::exact, IntersectionMethod::marmitt,
                                                   IntersectionMethod::neubauer, IntersectionMethod::linear,
                                                   IntersectionMethod::march};
  std::map<IntersectionMethod, MethodTotals> totals;
  const std::vector<CameraSpec> views = generic_views(o.views, o.size);
  nlohmann::json case_list = nlohmann::json::array();
  for (const Case& c : cases) {
    Scene scene;
    scene.volume_path = c.volume;
    scene.tree_path = c.tree;
    scene.surfaces = {Surface{c.isovalue, {0.9f, 0.8f, 0.6f}, 1.0f}};
    scene.method = IntersectionMethod::reference;
    RenderSession reference(scene);
    std::vector<FrameResult> truth(views.size());
    for (size_t v = 0; v < views.size(); ++v) reference.render(views[v], truth[v]);
    for (IntersectionMethod m : methods) {
      Scene s = scene;
      s.method = m;
      RenderSession session(s);
      MethodTotals& t = totals[m];
      FrameResult frame;
      session.render(views[0], frame);  // warm
      for (size_t v = 0; v < views.size(); ++v) {
        std::vector<double> runs;
        for (int r = 0; r < o.repeats; ++r) {
          session.render(views[v], frame);
          runs.push_back(frame.seconds);
        }
        t.seconds += median_of(runs);
        ++t.frames;
        const double scale = length(frame.camera.dir);  // ray parameter -> index units (cell widths)
        const auto& ref = truth[v].image.depth;
        for (size_t p = 0; p < ref.size(); ++p) {
          const float a = frame.image.depth[p], b = ref[p];
          ++t.pixels;
          const bool hit = std::isfinite(a), truth_hit = std::isfinite(b);
          if (!hit && !truth_hit) continue;
          if (truth_hit && (!hit || (double(a) - double(b)) * scale > kMissTolerance)) {
            ++t.missed;
            continue;
          }
          if (hit && (!truth_hit || (double(b) - double(a)) * scale > kMissTolerance)) {
            ++t.false_hits;
            continue;
          }
          const double e = std::fabs(double(a) - double(b)) * scale;
          t.error_sum += e;
          t.error_max = std::max(t.error_max, e);
          ++t.compared;
        }
        const float bg[4] = {0, 0, 0, 1};
        t.psnr_sum += psnr(to_rgba8(frame.image, bg), to_rgba8(truth[v].image, bg));
        ++t.psnr_count;
      }
    }
    case_list.push_back({{"case", c.label}, {"isovalue", c.isovalue}});
  }
  nlohmann::json method_list = nlohmann::json::array();
  Table table({"method", "ms/frame", "mean error", "max error", "missed", "false", "pixels", "PSNR dB"});
  for (IntersectionMethod m : methods) {
    const MethodTotals& t = totals[m];
    const double spf = t.seconds / std::max(1, t.frames);
    const double mean = t.compared ? t.error_sum / double(t.compared) : 0;
    const double p = t.psnr_count ? t.psnr_sum / t.psnr_count : 0;
    method_list.push_back({{"method", intersection_method_name(m)}, {"seconds_per_frame", spf}, {"mean_error", mean},
                           {"max_error", t.error_max}, {"missed_hits", t.missed}, {"false_hits", t.false_hits},
                           {"pixels", t.pixels}, {"compared_hits", t.compared}, {"psnr", p}});
    char e1[32], e2[32];
    std::snprintf(e1, sizeof e1, "%.3g", mean);
    std::snprintf(e2, sizeof e2, "%.3g", t.error_max);
    table.add({intersection_method_name(m), format_number(1000 * spf, 2), e1, e2, std::to_string(t.missed),
               std::to_string(t.false_hits), std::to_string(t.pixels), format_number(p, 1)});
  }
  std::printf("Intersection accuracy against the long-double reference (errors in cell widths; a first hit more\n"
              "than %.1f cell off counts as missed or false); %zu cases x %u views at %ux%u\n%s",
              kMissTolerance, cases.size(), o.views, o.size, o.size, table.str().c_str());
  nlohmann::json report = {{"benchmark", "accuracy"}, {"machine", machine_facts()}, {"cases", case_list},
                           {"views", o.views}, {"size", o.size}, {"methods", method_list}};
  if (!o.plot.empty()) {
    const std::string extension = std::filesystem::path(o.plot).extension().string();
    if (extension == ".png") {
      write_accuracy_plot_png(report, o.plot);
    } else {
      const std::string svg = accuracy_plot_svg(report);
      OutputFile out(o.plot);
      out.append(svg.data(), svg.size());
      out.commit();
    }
  }
  return report;
}

namespace {
// Decades spanned by the methods' times and errors: the axes of both plots.
struct PlotRange {
  double t0, t1, e0, e1;  // log10 bounds
};
PlotRange plot_range(const nlohmann::json& report) {
  double tmin = 1e300, tmax = 0, emin = 1e300, emax = 0;
  for (const auto& m : report["methods"]) {
    const double t = m["seconds_per_frame"], e = std::max(1e-16, m["mean_error"].get<double>());
    tmin = std::min(tmin, t), tmax = std::max(tmax, t), emin = std::min(emin, e), emax = std::max(emax, e);
  }
  return {std::floor(std::log10(tmin)), std::ceil(std::log10(tmax)) + (tmin == tmax ? 1 : 0), std::floor(std::log10(emin)),
          std::ceil(std::log10(emax)) + (emin == emax ? 1 : 0)};
}
}  // namespace

void write_accuracy_plot_png(const nlohmann::json& report, const std::string& path) {
  const double w = 800, h = 540, left = 100, right = 40, top = 56, bottom = 80;
  const PlotRange r = plot_range(report);
  auto X = [&](double t) { return left + (std::log10(t) - r.t0) / (r.t1 - r.t0) * (w - left - right); };
  auto Y = [&](double e) { return h - bottom - (std::log10(std::max(1e-16, e)) - r.e0) / (r.e1 - r.e0) * (h - top - bottom); };
  PlotCanvas c{uint32_t(w), uint32_t(h)};
  const Rgb ink{0.1f, 0.1f, 0.1f}, grid{0.85f, 0.85f, 0.85f};
  c.text(w / 2, 14, "hit position error against time per frame", ink, 2, 0);
  for (double k = r.t0; k <= r.t1; ++k) {
    c.line(X(std::pow(10, k)), top, X(std::pow(10, k)), h - bottom, grid);
    c.text(X(std::pow(10, k)), h - bottom + 10, "1e" + std::to_string(int(k)) + " s", ink, 2, 0);
  }
  for (double k = r.e0; k <= r.e1; ++k) {
    c.line(left, Y(std::pow(10, k)), w - right, Y(std::pow(10, k)), grid);
    c.text(left - 8, Y(std::pow(10, k)) - 7, "1e" + std::to_string(int(k)), ink, 2, 1);
  }
  c.line(left, top, left, h - bottom, ink);
  c.line(left, h - bottom, w - right, h - bottom, ink);
  c.text(w / 2, h - 34, "seconds per frame (log)", ink, 2, 0);
  c.text(left, top - 22, "mean error, cell widths (log)", ink, 2, -1);
  // Minor ticks at 2 and 5 along the time axis, where a frame's time usually lies.
  for (double k = r.t0; k < r.t1; ++k)
    for (double f : {2.0, 5.0}) {
      const double t = f * std::pow(10, k);
      c.line(X(t), top, X(t), h - bottom, grid);
      c.text(X(t), h - bottom + 10, format_number(f, 0) + "e" + std::to_string(int(k)), ink, 2, 0);
    }
  c.text(w - right, h - bottom - 20, "error 0 is drawn at 1e-16", Rgb{0.45f, 0.45f, 0.45f}, 1, 1);
  const Rgb colours[] = {{0.8f, 0.2f, 0.2f}, {0.2f, 0.45f, 0.8f}, {0.2f, 0.6f, 0.3f}, {0.8f, 0.5f, 0.1f}, {0.5f, 0.3f, 0.7f}};
  struct Label {
    double x, y, label_y;
    std::string text;
    Rgb colour;
  };
  std::vector<Label> labels;
  int k = 0;
  for (const auto& m : report["methods"]) {
    const double x = X(m["seconds_per_frame"]), y = Y(m["mean_error"]);
    labels.push_back({x, y, y - 7, m["method"].get<std::string>() + " (missed " + std::to_string(m["missed_hits"].get<uint64_t>()) + ")",
                      colours[k++ % 5]});
  }
  // Labels of points at similar errors would overprint: push each below the one above it.
  std::sort(labels.begin(), labels.end(), [](const Label& a, const Label& b) { return a.y < b.y; });
  for (size_t i = 1; i < labels.size(); ++i) labels[i].label_y = std::max(labels[i].label_y, labels[i - 1].label_y + 18);
  for (const Label& l : labels) {
    c.dot(l.x, l.y, 6, l.colour);
    if (std::fabs(l.label_y - (l.y - 7)) > 1) c.line(l.x + 6, l.y, l.x + 14, l.label_y + 7, l.colour);
    c.text(l.x + 16, l.label_y, l.text, l.colour, 2, -1);
  }
  c.write(path);
}

std::string accuracy_plot_svg(const nlohmann::json& report) {
  const double w = 640, h = 420, left = 80, right = 30, top = 40, bottom = 60;
  const PlotRange r = plot_range(report);
  const double lt0 = r.t0, lt1 = r.t1, le0 = r.e0, le1 = r.e1;
  auto X = [&](double t) { return left + (std::log10(t) - lt0) / (lt1 - lt0) * (w - left - right); };
  auto Y = [&](double e) { return h - bottom - (std::log10(std::max(1e-16, e)) - le0) / (le1 - le0) * (h - top - bottom); };
  std::ostringstream s;
  s << "<svg xmlns='http://www.w3.org/2000/svg' width='" << w << "' height='" << h << "' font-family='sans-serif' font-size='12'>\n";
  s << "<rect width='100%' height='100%' fill='white'/>\n";
  s << "<text x='" << w / 2 << "' y='22' text-anchor='middle' font-size='15'>Hit position error against time per frame</text>\n";
  for (double k = lt0; k <= lt1; ++k) {
    s << "<line x1='" << X(std::pow(10, k)) << "' y1='" << top << "' x2='" << X(std::pow(10, k)) << "' y2='" << h - bottom
      << "' stroke='#ddd'/>\n<text x='" << X(std::pow(10, k)) << "' y='" << h - bottom + 18 << "' text-anchor='middle'>1e"
      << int(k) << " s</text>\n";
  }
  for (double k = le0; k <= le1; ++k) {
    s << "<line x1='" << left << "' y1='" << Y(std::pow(10, k)) << "' x2='" << w - right << "' y2='" << Y(std::pow(10, k))
      << "' stroke='#ddd'/>\n<text x='" << left - 6 << "' y='" << Y(std::pow(10, k)) + 4 << "' text-anchor='end'>1e" << int(k)
      << "</text>\n";
  }
  s << "<text x='" << w / 2 << "' y='" << h - 15 << "' text-anchor='middle'>seconds per frame (log)</text>\n";
  s << "<text x='18' y='" << h / 2 << "' transform='rotate(-90 18 " << h / 2
    << ")' text-anchor='middle'>mean error, cell widths (log)</text>\n";
  for (const auto& m : report["methods"]) {
    const double x = X(m["seconds_per_frame"]), y = Y(m["mean_error"]);
    s << "<circle cx='" << x << "' cy='" << y << "' r='5' fill='#c33'/>\n<text x='" << x + 8 << "' y='" << y - 6 << "'>"
      << m["method"].get<std::string>() << " (missed " << m["missed_hits"].get<uint64_t>() << ")</text>\n";
  }
  s << "</svg>\n";
  return s.str();
}

}  // namespace matryoshka
