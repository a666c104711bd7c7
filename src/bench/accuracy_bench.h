// `matryoshka bench accuracy`: image error against run time for every intersection method, each
// frame compared with the long-double reference intersection on the same cells and views.
#pragma once
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace matryoshka {

struct AccuracyBenchOptions {
  std::vector<std::string> volumes;  // volume or importable files; empty: analytic fields only
  std::vector<double> isovalues;     // per volume, in order; missing ones: middle of the range
  bool analytic = true;              // also Marschner-Lobb and a sphere, generated in scratch
  uint32_t size = 256;
  uint32_t views = 4;
  int repeats = 3;
  int threads = 0;
  std::string plot;                  // .png or .svg path (by extension; anything else gets SVG)
  std::string scratch_directory = "/tmp/matryoshka-bench";
};

nlohmann::json run_accuracy_bench(const AccuracyBenchOptions& options);

// A log-log scatter of mean error against seconds per frame, one labelled point per method.
std::string accuracy_plot_svg(const nlohmann::json& report);
// The same plot as a PNG (built-in raster font, no plotting library).
void write_accuracy_plot_png(const nlohmann::json& report, const std::string& path);

}  // namespace matryoshka
