// matryoshka-mpi: distributed preprocess, render and bench over MPI. Argument parsing only: the
// render flags are the CLI's (tools/render_commands.cpp), the work is in src/distributed/.
#include <CLI/CLI.hpp>
#include <mpi.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <sstream>

#include "commands.h"
#include "core/disk_space.h"
#include "core/error.h"
#include "core/memory_cap.h"
#include "core/output_file.h"
#include "core/parallel.h"
#include "distributed/mpi_bench.h"
#include "distributed/mpi_render.h"
#include "tree/tree_format.h"

namespace {

using namespace matryoshka;

// --memory-cap: the rank re-runs itself inside its own memory cgroup (core/memory_cap, as
// `bench scale` does) and that child joins the MPI job, so each rank's heap and page cache are
// capped on their own. Returns the child's exit code, or -1 when this process is to go on.
int run_capped(int argc, char** argv, uint64_t cap) {
  if (cap == 0 || std::getenv("MATRYOSHKA_MPI_CAPPED")) return -1;
  setenv("MATRYOSHKA_MPI_CAPPED", "1", 1);
  std::vector<std::string> child{std::filesystem::read_symlink("/proc/self/exe").string()};
  for (int i = 1; i < argc; ++i) child.push_back(argv[i]);
  MemoryCapOptions options;
  options.limit_bytes = cap;
  const MemoryCapResult r = run_with_memory_cap(child, options);
  std::fprintf(stderr, "matryoshka-mpi: a rank ran under a %s cap (cgroup %s): peak %s (%llu bytes)%s\n",
               human_bytes(cap).c_str(), r.cgroup.c_str(), human_bytes(r.peak_bytes).c_str(), (unsigned long long)r.peak_bytes,
               r.oom_killed ? ", OOM-killed" : "");
  return r.exited ? r.exit_code : 128 + r.signal;
}

uint64_t find_memory_cap(int argc, char** argv) {
  for (int i = 1; i + 1 < argc; ++i)
    if (std::string(argv[i]) == "--memory-cap") return std::strtoull(argv[i + 1], nullptr, 10);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  using namespace matryoshka;
  install_interrupt_cleanup();
  CLI::App app{"matryoshka-mpi: distributed (sort-last) isosurface raytracing over MPI; run under mpirun"};
  app.require_subcommand(1);

  struct PreprocessArgs {
    std::string volume, output, tree = "ordered", balance;
    std::vector<double> balance_iso;
    uint64_t memory = 0, memory_cap = 0;
    uint32_t metacell = 0;
    int threads = 0;
    bool json = false;
  } pre;
  auto* preprocess = app.add_subcommand(
      "preprocess", "Split the brick grid into one k-d block per rank and build each block's tree (mpirun -np N ...)");
  preprocess->add_option("volume", pre.volume, "Volume file")->required();
  preprocess->add_option("-o,--output", pre.output, "Partition directory to write (TREEDIR; formats/partition.md)")->required();
  preprocess->add_option("--tree", pre.tree, "normal | grouped | ordered | compact")->capture_default_str();
  preprocess->add_option("--metacell", pre.metacell, "compact: cells per metacell edge");
  preprocess->add_option("--memory", pre.memory, "Memory budget per rank in bytes (default: a quarter of RAM over the ranks on a node)");
  preprocess->add_option("--memory-cap", pre.memory_cap, "Run each rank inside its own memory cgroup of BYTES");
  preprocess->add_option("--threads", pre.threads, "Worker threads per rank (0 = all cores)");
  preprocess->add_option("--balance", pre.balance,
                         "What the k-d split balances: cells | active (active cells of --balance-iso, counted) | ranges "
                         "(cells of bricks whose min/max holds one); default: active when --balance-iso is given, else cells");
  preprocess->add_option("--balance-iso", pre.balance_iso, "Isovalues to balance on, comma separated (e.g. those you render)")
      ->delimiter(',');
  preprocess->add_flag("--json", pre.json, "Print the JSON report (rank 0)");

  RenderFlags flags;
  std::string trees;
  uint64_t render_cap = 0;
  bool brick_lists = false;
  auto* render = app.add_subcommand("render", "Render with every rank drawing its block, composited by binary swap (mpirun -np N ...)");
  add_render_flags(render, flags);
  render->add_option("--trees", trees, "Partition directory written by matryoshka-mpi preprocess")->required();
  render->add_option("--memory-cap", render_cap, "Run each rank inside its own memory cgroup of BYTES");
  render->add_flag("--brick-lists", brick_lists, "Report each rank's touched bricks in the JSON");

  BenchOptions bench_options;
  std::string bench_ranks = "1,2,3,4";
  std::string bench_json;
  auto* bench = app.add_subcommand("bench", "Per rank count: render and compositing time, bytes exchanged, load imbalance (runs mpirun itself)");
  bench->add_option("volume", bench_options.volume, "Volume file")->required();
  bench->add_option("--ranks", bench_ranks, "Rank counts, comma separated")->capture_default_str();
  bench->add_option("--iso", bench_options.isos, "Isosurface ISOVALUE[:r,g,b,a] (repeatable)")->required();
  bench->add_option("--size", bench_options.size, "Image side")->capture_default_str();
  bench->add_option("--orbit", bench_options.frames, "Frames per run (an orbit)")->capture_default_str();
  bench->add_option("--tree", bench_options.tree, "Tree variant of the blocks")->capture_default_str();
  bench->add_option("--work", bench_options.work_directory, "Directory for the partitions (default: beside the volume)");
  bench->add_option("--mpirun", bench_options.mpirun, "mpirun to use")->capture_default_str();
  bench->add_option("--json", bench_json, "Write the JSON report here");
  bench->add_option("--balance", bench_options.balances, "Splits to compare per rank count (preprocess --balance), comma separated")
      ->delimiter(',')
      ->capture_default_str();
  bench->add_option("--balance-iso", bench_options.balance_isos, "Isovalues the weighted splits balance on (default: the --iso values)")
      ->delimiter(',');
  bench->add_option("--threads", bench_options.threads, "Worker threads of every render (0 = all cores)");
  bool memory_check = false;
  bench->add_flag("--memory-check", memory_check,
                  "Instead: M = the single-process render's peak in a cgroup, then each rank count N > 1 with every rank capped at "
                  "M/N; images compared to the uncapped runs");

  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    app.exit(e);
    return 2;
  }

  if (bench->parsed()) {
    try {
      std::stringstream in(bench_ranks);
      std::string part;
      while (std::getline(in, part, ',')) bench_options.ranks.push_back(uint32_t(std::stoul(part)));
      bench_options.self = std::filesystem::read_symlink("/proc/self/exe").string();
      const nlohmann::json report = memory_check ? run_mpi_memory_check(bench_options) : run_mpi_bench(bench_options);
      if (!bench_json.empty()) write_json_file(bench_json, report);
      if (memory_check && !report.value("all_images_equal", false)) {
        std::fprintf(stderr, "matryoshka-mpi: bench --memory-check: a capped run failed or drew another image\n");
        return 1;
      }
      return 0;
    } catch (const Error& e) {
      std::fprintf(stderr, "matryoshka-mpi: %s\n", e.what());
      return e.exit_code();
    } catch (const std::exception& e) {
      std::fprintf(stderr, "matryoshka-mpi: %s\n", e.what());
      return 2;
    }
  }

  const int capped = run_capped(argc, argv, find_memory_cap(argc, argv));
  if (capped >= 0) return capped;

  MPI_Init(&argc, &argv);
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  int code = 0;
  try {
    if (preprocess->parsed()) {
      ThreadLimit limit(pre.threads);
      TreeBuildOptions o;
      if (!parse_tree_variant(pre.tree, o.variant))
        throw Error("unknown tree '" + pre.tree + "': expected normal, grouped, ordered or compact", 2);
      o.metacell_edge = pre.metacell;
      o.memory_budget = pre.memory;
      o.threads = pre.threads;
      PartitionOptions partitioning;
      const std::string balance = pre.balance.empty() ? (pre.balance_iso.empty() ? "cells" : "active") : pre.balance;
      if (!parse_balance_mode(balance, partitioning.balance))
        throw Error("unknown --balance '" + balance + "': expected cells, active or ranges", 2);
      partitioning.isovalues = pre.balance_iso;
      const nlohmann::json report = preprocess_distributed(MPI_COMM_WORLD, pre.volume, pre.output, o, partitioning);
      if (rank == 0) {
        if (pre.json) print_json(report);
        else std::fprintf(stderr, "wrote %s: %u blocks\n", pre.output.c_str(), report["ranks"].get<uint32_t>());
      }
    } else if (render->parsed()) {
      ThreadLimit limit(flags.threads);
      DistributedRenderOptions options;
      options.directory = trees;
      options.brick_lists = brick_lists;
      const nlohmann::json report = render_distributed(MPI_COMM_WORLD, render_job_from_flags(flags), options);
      if (rank == 0) {
        if (flags.json) print_json(report);
        else
          std::fprintf(stderr, "wrote %s: %llu active cells on %d ranks, %.2f ms per frame\n", flags.output.c_str(),
                       (unsigned long long)report["active_cells"].get<uint64_t>(), report["distributed"]["ranks"].get<int>(),
                       1000 * report["seconds_per_frame"].get<double>());
      }
    }
  } catch (const DistributedError& e) {
    if (e.report()) std::fprintf(stderr, "matryoshka-mpi: %s\n", e.what());
    code = e.exit_code();
  } catch (const Error& e) {
    // Outside the collective sections (flag parsing: every rank sees the same): rank 0 reports.
    if (rank == 0) std::fprintf(stderr, "matryoshka-mpi: %s\n", e.what());
    code = e.exit_code();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "matryoshka-mpi: rank %d: %s\n", rank, e.what());
    MPI_Abort(MPI_COMM_WORLD, 1);
  }
  MPI_Finalize();
  return code;
}
