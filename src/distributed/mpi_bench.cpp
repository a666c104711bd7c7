// The distributed benchmark: child processes under mpirun, their --json reports, one table.
#include "distributed/mpi_bench.h"

#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>

#include "core/error.h"

namespace matryoshka {

namespace {
namespace fs = std::filesystem;

std::string quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) {
    if (c == '\'') q += "'\\''";
    else q += c;
  }
  return q + "'";
}

// Runs a shell command; returns its stdout, throws with its stderr tail when it fails.
std::string run(const std::string& command) {
  const std::string err_path = fs::temp_directory_path() / ("matryoshka-mpi-bench." + std::to_string(getpid()) + ".err");
  FILE* p = popen((command + " 2>" + quote(err_path)).c_str(), "r");
  if (!p) throw Error("cannot run: " + command, 1);
  std::string out;
  char buffer[65536];
  size_t n;
  while ((n = fread(buffer, 1, sizeof buffer, p)) > 0) out.append(buffer, n);
  const int status = pclose(p);
  std::ifstream e(err_path);
  const std::string err((std::istreambuf_iterator<char>(e)), {});
  fs::remove(err_path);
  if (status != 0) throw Error("failed (" + std::to_string(status) + "): " + command + "\n" + err, 1);
  return out;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
}

std::string file_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), {});
}
}  // namespace

nlohmann::json run_mpi_bench(const BenchOptions& o) {
  if (o.ranks.empty()) throw Error("--ranks needs at least one rank count", 2);
  for (uint32_t n : o.ranks)
    if (n == 0 || n > 4096) throw Error("--ranks: counts must be 1..4096", 2);
  const fs::path work = o.work_directory.empty() ? fs::path(o.volume).replace_extension(".mpi-bench") : fs::path(o.work_directory);
  fs::create_directories(work);
  const std::string cli = (fs::path(o.self).parent_path() / "matryoshka").string();
  if (!fs::exists(cli)) throw Error(cli + ": the single-process matryoshka, the baseline, is not there", 1);
  std::string scene = " --size " + std::to_string(o.size) + " --orbit " + std::to_string(o.frames) + " --view 30,25 --json";
  for (const auto& iso : o.isos) scene += " --iso " + quote(iso);
  const std::string mpirun = quote(o.mpirun) + " --oversubscribe" + (geteuid() == 0 ? " --allow-run-as-root" : "");

  // Baseline: the single-process renderer on the whole volume's tree, same scene, same run.
  const std::string full_tree = (work / "full.tree").string();
  run(quote(cli) + " preprocess " + quote(o.volume) + " -o " + quote(full_tree) + " --tree " + quote(o.tree) + " --json");
  const std::string base_png = (work / "single.png").string();
  const nlohmann::json base =
      nlohmann::json::parse(run(quote(cli) + " render " + quote(o.volume) + " --tree " + quote(full_tree) + scene + " -o " + quote(base_png)));
  const double base_seconds = base["seconds_per_frame"].get<double>();
  const std::string base_image = file_bytes(base_png);

  std::printf("matryoshka-mpi bench: %s, %ux%u, %u frames; single process %.2f ms/frame, %llu active cells\n",
              o.volume.c_str(), o.size, o.size, o.frames, 1000 * base_seconds,
              (unsigned long long)base["active_cells"].get<uint64_t>());
  std::printf("%5s %10s %10s %10s %10s %11s %12s %9s %9s %6s\n", "ranks", "frame ms", "render max", "render mean", "composite",
              "MB sent", "imbalance", "prep s", "vs single", "image");
  nlohmann::json runs = nlohmann::json::array();
  for (uint32_t n : o.ranks) {
    const std::string dir = (work / ("p" + std::to_string(n))).string();
    const nlohmann::json pre = nlohmann::json::parse(run(mpirun + " -np " + std::to_string(n) + " " + quote(o.self) + " preprocess " +
                                                         quote(o.volume) + " -o " + quote(dir) + " --tree " + quote(o.tree) + " --json"));
    const std::string png = (work / ("p" + std::to_string(n) + ".png")).string();
    const nlohmann::json r = nlohmann::json::parse(run(mpirun + " -np " + std::to_string(n) + " " + quote(o.self) + " render " +
                                                       quote(o.volume) + " --trees " + quote(dir) + scene + " -o " + quote(png)));
    std::vector<double> per_rank, compositing, frame, sent;
    for (const auto& rank : r["ranks"]) per_rank.push_back(rank["render_seconds"].get<double>());
    for (const auto& f : r["frames"]) {
      compositing.push_back(f["compositing_seconds"].get<double>());
      frame.push_back(f["seconds"].get<double>());
      sent.push_back(double(f["bytes_sent"].get<uint64_t>()));
    }
    double mean = 0, max = 0;
    for (double t : per_rank) mean += t / per_rank.size(), max = std::max(max, t);
    const bool equal = file_bytes(png) == base_image;
    nlohmann::json entry = {{"ranks", n},
                            {"frame_seconds", median(frame)},
                            {"render_seconds_per_rank", per_rank},
                            {"render_seconds_max", max},
                            {"render_seconds_mean", mean},
                            {"compositing_seconds", median(compositing)},
                            {"bytes_sent_per_frame", median(sent)},
                            {"load_imbalance", mean > 0 ? max / mean : 1.0},
                            {"preprocess_seconds", pre["seconds"]},
                            {"active_cells_per_rank", nlohmann::json::array()},
                            {"image_equals_single_process", equal},
                            {"ratio_to_single_process", base_seconds > 0 ? median(frame) / base_seconds : 0.0}};
    for (const auto& rank : r["ranks"]) entry["active_cells_per_rank"].push_back(rank["active_cells"]);
    std::printf("%5u %10.2f %10.2f %11.2f %10.2f %11.2f %12.2f %9.2f %9.2f %6s\n", n, 1000 * median(frame), 1000 * max, 1000 * mean,
                1000 * median(compositing), median(sent) / 1e6, mean > 0 ? max / mean : 1.0, pre["seconds"].get<double>(),
                base_seconds > 0 ? median(frame) / base_seconds : 0.0, equal ? "same" : "DIFF");
    std::fflush(stdout);
    runs.push_back(entry);
  }
  return {{"volume", o.volume}, {"size", o.size}, {"frames", o.frames}, {"tree", o.tree}, {"isos", o.isos},
          {"single_process", {{"seconds_per_frame", base_seconds}, {"active_cells", base["active_cells"]}}}, {"runs", runs}};
}

}  // namespace matryoshka
