// Tree benchmark: for each volume, build each variant, run all isovalues `repeats` times with every
// active cell delivered to a counting sink, and do the same with the two brute-force scans.
#include "bench/tree_bench.h"

#include <cstdio>
#include <filesystem>

#include "bench/bench_util.h"
#include "core/parallel.h"
#include "core/resource_usage.h"
#include "tree/brute_force.h"
#include "tree/interval_tree.h"
#include "tree/query_plan.h"
#include "tree/tree_build.h"
#include "volume/volume.h"

namespace matryoshka {

nlohmann::json run_tree_bench(const TreeBenchOptions& options) {
  nlohmann::json report = {{"benchmark", "trees"}, {"machine", machine_facts()}, {"repeats", options.repeats},
                           {"volumes", nlohmann::json::array()}};
  Table table({"volume", "cells", "structure", "bytes", "bytes/cell", "build s", "M cells/s", "queries", "total s",
               "tested/active", "vs table scan"});
  for (const std::string& input : options.volumes) {
    const std::string path = ensure_volume_file(input, options.scratch_directory);
    Volume volume(path);
    const std::vector<double> isovalues = all_isovalues(volume, 256);
    nlohmann::json vj = {{"volume", input}, {"dims", volume.dims()}, {"type", voxel_type_name(volume.type())},
                         {"cells", volume.cell_count()}, {"structures", nlohmann::json::array()}};
    uint64_t checksum_sink = 0;
    const ActiveCellSink sink = [&](std::span<const ActiveCell> cells) {
      for (const ActiveCell& c : cells) checksum_sink += c.x + c.y + c.z;
    };
    // Baseline 1: precomputed per-cell min/max table, scanned per isovalue.
    double table_total = 0, table_build = 0;
    uint64_t table_bytes = 0, table_active = 0;
    {
      const double t0 = now_seconds();
      CellRangeTable cell_table(volume);
      table_build = now_seconds() - t0;
      table_bytes = cell_table.bytes();
      std::vector<double> runs;
      ThreadLimit limit(options.threads);
      for (int r = 0; r < options.repeats; ++r) {
        const double s = now_seconds();
        uint64_t active = 0;
        for (double q : isovalues) active += cell_table.scan(q, sink);
        runs.push_back(now_seconds() - s);
        table_active = active;
      }
      table_total = median_of(runs);
    }
    vj["structures"].push_back({{"structure", "brute force: per-cell min/max table"}, {"bytes", table_bytes},
                                {"bytes_per_cell", double(table_bytes) / double(volume.cell_count())},
                                {"build_seconds", table_build}, {"queries", isovalues.size()},
                                {"total_seconds", table_total}, {"active_cells", table_active}});
    table.add({std::filesystem::path(input).filename().string(), std::to_string(volume.cell_count()),
               "table scan (baseline)", std::to_string(table_bytes),
               format_number(double(table_bytes) / double(volume.cell_count())), format_number(table_build), "-",
               std::to_string(isovalues.size()), format_number(table_total, 4), "1.000", "1.00x"});
    // Baseline 2: reading the volume itself, every cell's 8 corners, on a subset of isovalues.
    {
      ThreadLimit limit(options.threads);
      std::vector<double> subset;
      const uint32_t step = std::max<uint32_t>(1, uint32_t(isovalues.size()) / options.volume_scan_queries);
      for (size_t i = 0; i < isovalues.size(); i += step) subset.push_back(isovalues[i]);
      const double s = now_seconds();
      for (double q : subset) scan_volume_for_active_cells(volume, q, sink);
      const double measured = now_seconds() - s;
      const double projected = measured / double(subset.size()) * double(isovalues.size());
      vj["structures"].push_back({{"structure", "brute force: volume scan"}, {"bytes", 0}, {"queries_measured", subset.size()},
                                  {"measured_seconds", measured}, {"total_seconds_projected", projected}});
      table.add({"", "", "volume scan (baseline)", "0", "0", "-", "-", std::to_string(subset.size()) + " of " + std::to_string(isovalues.size()),
                 format_number(projected, 4) + " (projected)", "8 reads/cell", format_number(table_total / projected, 3) + "x"});
    }
    // The paper's three trees, then the compact index (metacells of 8^3 cells) beyond it.
    for (TreeVariant variant : {TreeVariant::normal, TreeVariant::grouped, TreeVariant::ordered, TreeVariant::compact}) {
      const std::string tree_path =
          (std::filesystem::path(options.scratch_directory) / (std::filesystem::path(path).stem().string() + "." +
                                                                tree_variant_name(variant) + ".tree")).string();
      std::filesystem::create_directories(options.scratch_directory);
      TreeBuildOptions b;
      b.variant = variant;
      b.threads = options.build_threads;
      b.show_progress = false;
      std::vector<double> build_times;
      TreeBuildReport build;
      for (int r = 0; r < std::max(1, std::min(options.repeats, 3)); ++r) {
        build = build_tree(volume, tree_path, b);
        build_times.push_back(build.seconds);
      }
      IntervalTree tree(tree_path);
      tree.verify_all();  // checksums once, outside the timed runs
      std::vector<double> runs;
      uint64_t active = 0, tested = 0;
      ThreadLimit limit(options.threads);
      run_queries(tree, volume, isovalues);  // warm the page cache
      for (int r = 0; r < options.repeats; ++r) {
        const QueryRun run = run_queries(tree, volume, isovalues);
        runs.push_back(run.total_seconds);
        active = tested = 0;
        for (const QueryStats& q : run.queries) {
          active += q.active_cells;
          tested += q.cells_tested;
        }
      }
      const double total = median_of(runs), build_s = median_of(build_times);
      const double tested_ratio = active ? double(std::max(tested, active)) / double(active) : 0.0;
      vj["structures"].push_back({{"structure", tree_variant_name(variant)}, {"tree", tree_variant_name(variant)},
                                  {"bytes", build.tree_bytes},
                                  {"bytes_per_cell", double(build.tree_bytes) / double(volume.cell_count())},
                                  {"build_seconds", build_s}, {"build_cells_per_second", double(volume.cell_count()) / build_s},
                                  {"build_peak_resident_bytes", build.peak_resident_bytes},
                                  {"queries", isovalues.size()}, {"total_seconds", total}, {"active_cells", active},
                                  {"cells_tested", tested}, {"tested_per_active", tested_ratio},
                                  {"speedup_vs_table_scan", table_total / total}, {"runs", runs}});
      if (active != table_active)
        std::fprintf(stderr, "bench: %s %s delivered %llu cells, the table scan %llu\n", input.c_str(),
                     tree_variant_name(variant), (unsigned long long)active, (unsigned long long)table_active);
      table.add({"", "", tree_variant_name(variant), std::to_string(build.tree_bytes),
                 format_number(double(build.tree_bytes) / double(volume.cell_count())), format_number(build_s),
                 format_number(double(volume.cell_count()) / build_s / 1e6, 1), std::to_string(isovalues.size()),
                 format_number(total, 4), format_number(tested_ratio), format_number(table_total / total, 2) + "x"});
    }
    vj["checksum"] = checksum_sink;
    report["volumes"].push_back(vj);
  }
  std::printf("%s", table.str().c_str());
  std::printf("(queries single-threaded, every active cell delivered to the caller; medians of %d runs; "
              "\"tested/active\" counts cells whose corners were read per active cell delivered)\n",
              options.repeats);
  return report;
}

}  // namespace matryoshka
