// The distributed benchmark: child processes under mpirun, their --json reports, one table; and
// the memory check, the same children each in its own memory cgroup (core/memory_cap).
#include "distributed/mpi_bench.h"

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>

#include "core/error.h"
#include "core/memory_cap.h"
#include "core/resource_usage.h"
#include "volume/volume.h"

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

struct Output {
  std::string out, err;
  int status = 0;
};

// Runs a shell command; its stdout, stderr and status. Throws when it fails unless `may_fail`.
Output run_full(const std::string& command, bool may_fail = false) {
  const std::string err_path = fs::temp_directory_path() / ("matryoshka-mpi-bench." + std::to_string(getpid()) + ".err");
  FILE* p = popen((command + " 2>" + quote(err_path)).c_str(), "r");
  if (!p) throw Error("cannot run: " + command, 1);
  Output o;
  char buffer[65536];
  size_t n;
  while ((n = fread(buffer, 1, sizeof buffer, p)) > 0) o.out.append(buffer, n);
  o.status = pclose(p);
  std::ifstream e(err_path);
  o.err.assign((std::istreambuf_iterator<char>(e)), {});
  fs::remove(err_path);
  if (o.status != 0 && !may_fail) throw Error("failed (" + std::to_string(o.status) + "): " + command + "\n" + o.err, 1);
  return o;
}

std::string run(const std::string& command) { return run_full(command).out; }

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
}

double max_over_mean(const std::vector<double>& v) {
  double mean = 0, max = 0;
  for (double t : v) mean += t / double(v.size()), max = std::max(max, t);
  return mean > 0 ? max / mean : 1.0;
}

std::string file_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), {});
}

std::string number_text(double v) {
  char text[64];
  std::snprintf(text, sizeof text, "%.17g", v);
  return text;
}

// The isovalues the weighted splits balance on: the option's, else those of the --iso surfaces.
std::string balance_iso_list(const BenchOptions& o) {
  std::vector<double> qs = o.balance_isos;
  if (qs.empty())
    for (const auto& iso : o.isos) {
      try {
        qs.push_back(std::stod(iso.substr(0, iso.find(':'))));
      } catch (const std::exception&) {
        throw Error("--iso '" + iso + "': expected ISOVALUE[:r,g,b,a]", 2);
      }
    }
  std::string list;
  for (double q : qs) list += (list.empty() ? "" : ",") + number_text(q);
  return list;
}

struct Setup {
  fs::path work;
  std::string cli, mpirun, scene, full_tree;
};

Setup prepare(const BenchOptions& o) {
  if (o.ranks.empty()) throw Error("--ranks needs at least one rank count", 2);
  for (uint32_t n : o.ranks)
    if (n == 0 || n > 4096) throw Error("--ranks: counts must be 1..4096", 2);
  for (const auto& b : o.balances)
    if (b != "cells" && b != "active" && b != "ranges") throw Error("--balance: unknown split '" + b + "': expected cells, active or ranges", 2);
  Setup s;
  s.work = o.work_directory.empty() ? fs::path(o.volume).replace_extension(".mpi-bench") : fs::path(o.work_directory);
  fs::create_directories(s.work);
  s.cli = (fs::path(o.self).parent_path() / "matryoshka").string();
  if (!fs::exists(s.cli)) throw Error(s.cli + ": the single-process matryoshka, the baseline, is not there", 1);
  s.scene = " --size " + std::to_string(o.size) + " --orbit " + std::to_string(o.frames) + " --view 30,25 --json";
  if (o.threads > 0) s.scene += " --threads " + std::to_string(o.threads);
  for (const auto& iso : o.isos) s.scene += " --iso " + quote(iso);
  s.mpirun = quote(o.mpirun) + " --oversubscribe" + (geteuid() == 0 ? " --allow-run-as-root" : "");
  // Baseline: the single-process renderer on the whole volume's tree, same scene, same run.
  s.full_tree = (s.work / "full.tree").string();
  run(quote(s.cli) + " preprocess " + quote(o.volume) + " -o " + quote(s.full_tree) + " --tree " + quote(o.tree) + " --json");
  return s;
}

nlohmann::json preprocess_partition(const BenchOptions& o, const Setup& s, uint32_t n, const std::string& balance,
                                    const std::string& dir) {
  std::string split = balance.empty() ? "" : " --balance " + balance;
  if (balance != "cells") split += " --balance-iso " + quote(balance_iso_list(o));
  return nlohmann::json::parse(run(s.mpirun + " -np " + std::to_string(n) + " " + quote(o.self) + " preprocess " + quote(o.volume) +
                                   " -o " + quote(dir) + " --tree " + quote(o.tree) + split + " --json"));
}

}  // namespace

uint64_t largest_rank_peak(const std::string& err) {
  uint64_t most = 0;
  for (size_t at = err.find(" bytes)"); at != std::string::npos; at = err.find(" bytes)", at + 1)) {
    const size_t open = err.rfind('(', at);
    if (open == std::string::npos) continue;
    try {
      most = std::max<uint64_t>(most, std::stoull(err.substr(open + 1, at - open - 1)));
    } catch (const std::exception&) {
    }
  }
  return most;
}

nlohmann::json run_mpi_bench(const BenchOptions& o) {
  const Setup s = prepare(o);
  const std::string base_png = (s.work / "single.png").string();
  const nlohmann::json base = nlohmann::json::parse(
      run(quote(s.cli) + " render " + quote(o.volume) + " --tree " + quote(s.full_tree) + s.scene + " -o " + quote(base_png)));
  const double base_seconds = base["seconds_per_frame"].get<double>();
  const std::string base_image = file_bytes(base_png);

  std::printf("matryoshka-mpi bench: %s, %ux%u, %u frames; single process %.2f ms/frame, %llu active cells\n",
              o.volume.c_str(), o.size, o.size, o.frames, 1000 * base_seconds,
              (unsigned long long)base["active_cells"].get<uint64_t>());
  std::printf("%5s %7s %10s %10s %11s %10s %9s %10s %10s %8s %8s %9s %6s\n", "ranks", "split", "frame ms", "render max",
              "render mean", "composite", "MB sent", "active imb", "render imb", "cpu imb", "prep s", "vs single", "image");
  nlohmann::json runs = nlohmann::json::array();
  for (uint32_t n : o.ranks) {
    // One rank has one block whatever the split balances.
    const std::vector<std::string> splits = n == 1 ? std::vector<std::string>{o.balances.front()} : o.balances;
    for (const std::string& balance : splits) {
      const std::string tag = "p" + std::to_string(n) + "-" + balance;
      const std::string dir = (s.work / tag).string();
      const nlohmann::json pre = preprocess_partition(o, s, n, balance, dir);
      const std::string png = (s.work / (tag + ".png")).string();
      const nlohmann::json r = nlohmann::json::parse(run(s.mpirun + " -np " + std::to_string(n) + " " + quote(o.self) + " render " +
                                                         quote(o.volume) + " --trees " + quote(dir) + s.scene + " -o " + quote(png)));
      std::vector<double> per_rank, active, compositing, frame, sent, frame_imbalance, cpu_imbalance;
      for (const auto& rank : r["ranks"]) {
        per_rank.push_back(rank["render_seconds"].get<double>());
        active.push_back(double(rank["active_cells"].get<uint64_t>()));
      }
      for (size_t k = 0; k < r["frames"].size(); ++k) {
        const auto& f = r["frames"][k];
        compositing.push_back(f["compositing_seconds"].get<double>());
        frame.push_back(f["seconds"].get<double>());
        sent.push_back(double(f["bytes_sent"].get<uint64_t>()));
        std::vector<double> t, cpu;
        for (const auto& rank : r["ranks"]) {
          t.push_back(rank["render_seconds_per_frame"][k].get<double>());
          cpu.push_back(rank["render_cpu_seconds_per_frame"][k].get<double>());
        }
        frame_imbalance.push_back(max_over_mean(t));
        cpu_imbalance.push_back(max_over_mean(cpu));
      }
      double mean = 0, max = 0;
      for (double t : per_rank) mean += t / per_rank.size(), max = std::max(max, t);
      const bool equal = file_bytes(png) == base_image;
      nlohmann::json entry = {{"ranks", n},
                              {"balance", pre["partition"].value("balance", "cells")},
                              {"frame_seconds", median(frame)},
                              {"render_seconds_per_rank", per_rank},
                              {"render_seconds_max", max},
                              {"render_seconds_mean", mean},
                              {"compositing_seconds", median(compositing)},
                              {"bytes_sent_per_frame", median(sent)},
                              {"load_imbalance", mean > 0 ? max / mean : 1.0},
                              {"render_imbalance_per_frame", frame_imbalance},
                              {"render_imbalance_median", median(frame_imbalance)},
                              {"render_cpu_imbalance_per_frame", cpu_imbalance},
                              {"render_cpu_imbalance_median", median(cpu_imbalance)},
                              {"active_cells_imbalance", max_over_mean(active)},
                              {"preprocess_seconds", pre["seconds"]},
                              {"active_cells_per_rank", nlohmann::json::array()},
                              {"block_cells_per_rank", nlohmann::json::array()},
                              {"image_equals_single_process", equal},
                              {"ratio_to_single_process", base_seconds > 0 ? median(frame) / base_seconds : 0.0}};
      double balance_seconds = 0;
      for (const auto& rank : pre["per_rank"]) balance_seconds = std::max(balance_seconds, rank.value("balance_seconds", 0.0));
      entry["balance_seconds"] = balance_seconds;
      for (const auto& rank : r["ranks"]) {
        entry["active_cells_per_rank"].push_back(rank["active_cells"]);
        entry["block_cells_per_rank"].push_back(rank["block_cells"]);
      }
      std::printf("%5u %7s %10.2f %10.2f %11.2f %10.2f %9.2f %10.2f %10.2f %8.2f %8.2f %9.2f %6s\n", n,
                  entry["balance"].get<std::string>().c_str(), 1000 * median(frame), 1000 * max, 1000 * mean, 1000 * median(compositing),
                  median(sent) / 1e6, max_over_mean(active), median(frame_imbalance), median(cpu_imbalance), pre["seconds"].get<double>(),
                  base_seconds > 0 ? median(frame) / base_seconds : 0.0, equal ? "same" : "DIFF");
      std::fflush(stdout);
      runs.push_back(entry);
    }
  }
  // The splits side by side: the first split's imbalance over each other's, per rank count.
  nlohmann::json comparison = nlohmann::json::array();
  if (o.balances.size() > 1) {
    std::printf("\nimbalance (max/mean over ranks; render wall and cpu: median over the %u views) by split, %s over the others\n", o.frames,
                o.balances.front().c_str());
    for (uint32_t n : o.ranks) {
      if (n == 1) continue;
      nlohmann::json row = {{"ranks", n}};
      const nlohmann::json* first = nullptr;
      for (const auto& e : runs)
        if (e["ranks"] == n) {
          if (!first) first = &e;
          row[e["balance"].get<std::string>()] = {{"active_cells_imbalance", e["active_cells_imbalance"]},
                                                  {"render_imbalance_median", e["render_imbalance_median"]},
                                                  {"render_cpu_imbalance_median", e["render_cpu_imbalance_median"]},
                                                  {"render_seconds_max", e["render_seconds_max"]}};
          if (first != &e) {
            const double a = (*first)["active_cells_imbalance"].get<double>() / e["active_cells_imbalance"].get<double>();
            const double t = (*first)["render_imbalance_median"].get<double>() / e["render_imbalance_median"].get<double>();
            const double c = (*first)["render_cpu_imbalance_median"].get<double>() / e["render_cpu_imbalance_median"].get<double>();
            row[e["balance"].get<std::string>()]["first_over_this_active"] = a;
            row[e["balance"].get<std::string>()]["first_over_this_render"] = t;
            row[e["balance"].get<std::string>()]["first_over_this_cpu"] = c;
            const char* f = (*first)["balance"].get_ref<const std::string&>().c_str();
            const char* g = e["balance"].get_ref<const std::string&>().c_str();
            std::printf("%5u ranks: active %s %.3f vs %s %.3f (x%.2f); render %s %.3f vs %s %.3f (x%.2f); cpu %s %.3f vs %s %.3f (x%.2f)\n",
                        n, f, (*first)["active_cells_imbalance"].get<double>(), g, e["active_cells_imbalance"].get<double>(), a, f,
                        (*first)["render_imbalance_median"].get<double>(), g, e["render_imbalance_median"].get<double>(), t, f,
                        (*first)["render_cpu_imbalance_median"].get<double>(), g, e["render_cpu_imbalance_median"].get<double>(), c);
          }
        }
      comparison.push_back(row);
    }
  }
  return {{"volume", o.volume}, {"size", o.size}, {"frames", o.frames}, {"tree", o.tree}, {"isos", o.isos},
          {"balances", o.balances}, {"balance_isovalues", balance_iso_list(o)},
          {"single_process", {{"seconds_per_frame", base_seconds}, {"active_cells", base["active_cells"]}}}, {"runs", runs},
          {"comparison", comparison}};
}

nlohmann::json run_mpi_memory_check(const BenchOptions& o) {
  std::string why;
  if (!memory_cap_available(&why)) throw Error("--memory-check: no memory cgroup can be made here (" + why + ")", 1);
  const Setup s = prepare(o);
  const double volume_max = Volume(o.volume).header().value_max;
  // M: the single process in a cgroup without a limit, its inputs out of the page cache first.
  const std::string single_png = (s.work / "memory-single.png").string(), single_pfm = (s.work / "memory-single.pfm").string();
  drop_page_cache(o.volume);
  drop_page_cache(s.full_tree);
  MemoryCapOptions free_options;
  free_options.stdout_path = (s.work / "memory-single.out").string();
  free_options.stderr_path = (s.work / "memory-single.err").string();
  auto single_argv = [&](const std::string& png, const std::string& pfm) {
    std::vector<std::string> a{s.cli, "render", o.volume, "--tree", s.full_tree, "--size", std::to_string(o.size),
                               "--orbit", std::to_string(o.frames), "--view", "30,25", "-o", png, "--depth", pfm};
    if (o.threads > 0) a.insert(a.end(), {"--threads", std::to_string(o.threads)});
    for (const auto& iso : o.isos) a.insert(a.end(), {"--iso", iso});
    return a;
  };
  const MemoryCapResult single = run_with_memory_cap(single_argv(single_png, single_pfm), free_options);
  if (!single.succeeded()) throw Error("--memory-check: the single-process render failed: " + file_bytes(free_options.stderr_path), 1);
  const uint64_t m = single.peak_bytes;
  const std::string reference_png = file_bytes(single_png), reference_pfm = file_bytes(single_pfm);
  std::printf("matryoshka-mpi bench --memory-check: %s, %ux%u, %u frames; single process peak M = %.1f MiB (cgroup %s)\n",
              o.volume.c_str(), o.size, o.size, o.frames, m / 1048576.0, single.cgroup.c_str());
  std::printf("%5s %10s %12s %12s %10s %6s %12s %14s %16s %20s\n", "ranks", "cap MiB", "peak MiB", "F MiB", "F / cap", "exit", "vs single",
              "vs uncapped N", "job s (uncapped)", "1 process under cap");
  std::fflush(stdout);
  nlohmann::json runs = nlohmann::json::array();
  bool all_equal = true;
  for (uint32_t n : o.ranks) {
    if (n < 2) continue;
    const std::string dir = (s.work / ("memory-p" + std::to_string(n))).string();
    const nlohmann::json pre = preprocess_partition(o, s, n, "", dir);
    std::string scene = " --size " + std::to_string(o.size) + " --orbit " + std::to_string(o.frames) + " --view 30,25";
    if (o.threads > 0) scene += " --threads " + std::to_string(o.threads);
    const std::string job = s.mpirun + " -np " + std::to_string(n) + " " + quote(o.self) + " render " + quote(o.volume) + " --trees " +
                            quote(dir) + scene;
    std::string isos;
    for (const auto& iso : o.isos) isos += " --iso " + quote(iso);
    const uint64_t cap = m / n;
    // F: what a rank of this job peaks at on a scene with no active cell (MPI, libraries, frame buffers).
    const Output empty = run_full(job + " --iso " + number_text(volume_max + 1) + " --memory-cap " + std::to_string(m) + " -o " +
                                  quote((s.work / "memory-empty.png").string()));
    const uint64_t fixed = largest_rank_peak(empty.err);
    auto drop_inputs = [&] {
      drop_page_cache(o.volume);
      for (const auto& e : fs::directory_iterator(dir)) drop_page_cache(e.path().string());
    };
    drop_inputs();
    const std::string png = (s.work / ("memory-p" + std::to_string(n) + ".png")).string();
    const std::string pfm = (s.work / ("memory-p" + std::to_string(n) + ".pfm")).string();
    fs::remove(png);
    fs::remove(pfm);
    double t = now_seconds();
    const Output capped = run_full(job + isos + " --memory-cap " + std::to_string(cap) + " -o " + quote(png) + " --depth " + quote(pfm), true);
    const double capped_seconds = now_seconds() - t;
    const uint64_t peak = largest_rank_peak(capped.err);
    const std::string free_png = (s.work / ("memory-p" + std::to_string(n) + "-uncapped.png")).string();
    const std::string free_pfm = (s.work / ("memory-p" + std::to_string(n) + "-uncapped.pfm")).string();
    t = now_seconds();
    run_full(job + isos + " -o " + quote(free_png) + " --depth " + quote(free_pfm));
    const double free_seconds = now_seconds() - t;
    // The single process under the same cap: does the scene need the N ranks' memory at all?
    MemoryCapOptions alone_options = free_options;
    alone_options.limit_bytes = cap;
    // Page cache is reclaimable, so it may fit by rereading its bricks over and over: it gets 10x
    // the uncapped run's time (at least a minute), then it is stopped (timeout's exit code 124).
    drop_page_cache(o.volume);
    drop_page_cache(s.full_tree);
    const double patience = std::max(60.0, 10 * single.seconds);
    std::vector<std::string> alone_argv{"/usr/bin/timeout", "-k", "5", std::to_string(int(patience))};
    for (const auto& a : single_argv((s.work / "memory-single-capped.png").string(), (s.work / "memory-single-capped.pfm").string()))
      alone_argv.push_back(a);
    const MemoryCapResult alone = run_with_memory_cap(alone_argv, alone_options);
    const std::string got_png = file_bytes(png), got_pfm = file_bytes(pfm);
    const bool ok = capped.status == 0 && capped.err.find("OOM-killed") == std::string::npos;
    const bool same_single = ok && got_png == reference_png && got_pfm == reference_pfm;
    const bool same_free = ok && got_png == file_bytes(free_png) && got_pfm == file_bytes(free_pfm);
    all_equal = all_equal && same_single && same_free;
    runs.push_back({{"ranks", n},
                    {"balance", pre["partition"].value("balance", "cells")},
                    {"cap_bytes", cap},
                    {"largest_rank_peak_bytes", peak},
                    {"fixed_rank_peak_bytes", fixed},
                    {"exit_status", capped.status},
                    {"capped_job_seconds", capped_seconds},
                    {"uncapped_job_seconds", free_seconds},
                    {"single_process_under_cap", alone.to_json()},
                    {"png_and_depth_equal_single_process", same_single},
                    {"png_and_depth_equal_uncapped_ranks", same_free}});
    char alone_text[64];
    if (alone.succeeded()) std::snprintf(alone_text, sizeof alone_text, "ok in %.1f s", alone.seconds);
    else if (alone.oom_killed) std::snprintf(alone_text, sizeof alone_text, "OOM-killed");
    else if (alone.exited && alone.exit_code == 124) std::snprintf(alone_text, sizeof alone_text, "stopped after %.0f s", alone.seconds);
    else std::snprintf(alone_text, sizeof alone_text, "failed");
    char job_text[64];
    std::snprintf(job_text, sizeof job_text, "%.1f (%.1f)", capped_seconds, free_seconds);
    std::printf("%5u %10.1f %12.1f %12.1f %10.3f %6d %12s %14s %16s %20s\n", n, cap / 1048576.0, peak / 1048576.0, fixed / 1048576.0,
                cap > 0 ? double(fixed) / double(cap) : 0.0, capped.status, same_single ? "same" : "DIFF", same_free ? "same" : "DIFF",
                job_text, alone_text);
    if (!ok) std::printf("%s", capped.err.c_str());
    std::fflush(stdout);
  }
  return {{"volume", o.volume}, {"size", o.size}, {"frames", o.frames}, {"tree", o.tree}, {"isos", o.isos},
          {"single_process", single.to_json()},
          {"runs", runs}, {"all_images_equal", all_equal}};
}

}  // namespace matryoshka
