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
               "tested/active", "vs table scan", "time / normal", "2 threads, 1 iso", "2 thr, slot sink"});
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
               std::to_string(isovalues.size()), format_number(table_total, 4), "1.000", "1.00x", "-", "-", "-"});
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
                 format_number(projected, 4) + " (projected)", "8 reads/cell", format_number(table_total / projected, 3) + "x", "-", "-", "-"});
    }
    // The paper's three trees, then the compact index (metacells of 8^3 cells) beyond it. The
    // ordered tree is queried twice: as the reference reader does by default (u8 groups tested
    // whole in SSE registers) and walking its cell orders (the paper's early stop).
    struct Config {
      TreeVariant variant;
      bool walk;
    };
    const Config configs[] = {{TreeVariant::normal, false}, {TreeVariant::grouped, false}, {TreeVariant::ordered, false},
                              {TreeVariant::ordered, true}, {TreeVariant::compact, false}};
    double normal_total = 0;
    std::vector<QueryStats> normal_queries;
    TreeBuildReport last_build;
    std::vector<double> last_build_times;
    for (const Config& config : configs) {
      const TreeVariant variant = config.variant;
      if (config.walk && volume.type() != VoxelType::u8) continue;  // other types always walk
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
      if (!config.walk)  // the walking run reuses the ordered tree just built
        for (int r = 0; r < std::max(1, std::min(options.repeats, 3)); ++r) {
          build = build_tree(volume, tree_path, b);
          build_times.push_back(build.seconds);
        }
      if (config.walk) build = last_build, build_times = last_build_times;
      last_build = build, last_build_times = build_times;
      IntervalTree tree(tree_path);
      tree.verify_all();  // checksums once, outside the timed runs
      QueryOptions query_options;
      query_options.walk_u8_orders = config.walk;
      std::vector<double> runs;
      uint64_t active = 0, tested = 0;
      std::vector<QueryStats> queries;
      {
        ThreadLimit limit(options.threads);
        run_queries(tree, volume, isovalues, query_options);  // warm the page cache
        for (int r = 0; r < options.repeats; ++r) {
          const QueryRun run = run_queries(tree, volume, isovalues, query_options);
          runs.push_back(run.total_seconds);
          active = tested = 0;
          for (const QueryStats& q : run.queries) {
            active += q.active_cells;
            tested += q.cells_tested;
          }
          queries = run.queries;
        }
      }
      const double total = median_of(runs), build_s = median_of(build_times);
      if (variant == TreeVariant::normal) normal_total = total, normal_queries = queries;
      const double tested_ratio = active ? double(std::max(tested, active)) / double(active) : 0.0;
      // One isovalue on one thread and on two: the one with the fewest active cells among those
      // with at least 100 K (the normal tree's counts), every cell delivered; same set checked.
      nlohmann::json threads_json;
      std::string speedup_text = "-", slot_speedup_text = "-";
      {
        size_t pick = SIZE_MAX;
        for (size_t i = 0; i < normal_queries.size(); ++i)
          if (normal_queries[i].active_cells >= 100000 &&
              (pick == SIZE_MAX || normal_queries[i].active_cells < normal_queries[pick].active_cells))
            pick = i;
        if (pick != SIZE_MAX) {
          const double q = isovalues[pick];
          // t = 0: 1 thread; 1: 2 threads, one sink (query: one thread at a time); 2: 2 threads,
          // a sink per thread (query_per_thread), its sums added after.
          double seconds[3] = {0, 0, 0};
          uint64_t sums[3] = {0, 0, 0}, counts[3] = {0, 0, 0};
          for (int t = 0; t < 3; ++t) {
            ThreadLimit limit(t == 0 ? 1 : 2);
            QueryOptions o = query_options;
            o.threads = t == 0 ? 1 : 2;
            std::vector<double> times;
            for (int r = 0; r < 5 * options.repeats; ++r) {
              uint64_t sum = 0;
              QueryStats s;
              if (t < 2) {
                s = tree.query(volume, q, [&](std::span<const ActiveCell> cells) { sum += cell_checksum(cells); }, o);
              } else {
                struct alignas(64) Slot {
                  uint64_t sum = 0;
                };
                std::vector<Slot> slots(query_thread_slots(o));
                s = tree.query_per_thread(volume, q, [&](std::span<const ActiveCell> cells, uint32_t slot) {
                  slots[slot].sum += cell_checksum(cells);
                }, o);
                for (const Slot& slot : slots) sum += slot.sum;
              }
              times.push_back(s.seconds);
              sums[t] = sum, counts[t] = s.active_cells;
            }
            seconds[t] = median_of(times);
          }
          const bool same = sums[0] == sums[1] && counts[0] == counts[1] && sums[0] == sums[2] && counts[0] == counts[2];
          if (!same)
            std::fprintf(stderr, "bench: %s %s: 2 threads delivered other cells than 1 at q=%g\n", input.c_str(),
                         tree_variant_name(variant), q);
          threads_json = {{"isovalue", q}, {"active_cells", counts[0]}, {"seconds_1_thread", seconds[0]},
                          {"seconds_2_threads", seconds[1]}, {"speedup_2_threads", seconds[0] / seconds[1]},
                          {"seconds_2_threads_slot_sink", seconds[2]},
                          {"speedup_2_threads_slot_sink", seconds[0] / seconds[2]}, {"same_cells", same}};
          speedup_text = format_number(seconds[0] / seconds[1], 2) + "x";
          slot_speedup_text = format_number(seconds[0] / seconds[2], 2) + "x";
        }
      }
      const std::string name = std::string(tree_variant_name(variant)) + (config.walk ? " (orders walked)" : "");
      vj["structures"].push_back({{"structure", name}, {"tree", tree_variant_name(variant)},
                                  {"walk_u8_orders", config.walk},
                                  {"bytes", build.tree_bytes},
                                  {"bytes_per_cell", double(build.tree_bytes) / double(volume.cell_count())},
                                  {"build_seconds", build_s}, {"build_cells_per_second", double(volume.cell_count()) / build_s},
                                  {"build_peak_resident_bytes", build.peak_resident_bytes},
                                  {"queries", isovalues.size()}, {"total_seconds", total}, {"active_cells", active},
                                  {"cells_tested", tested}, {"tested_per_active", tested_ratio},
                                  {"time_vs_normal_tree", normal_total > 0 ? total / normal_total : 0.0},
                                  {"speedup_vs_table_scan", table_total / total}, {"runs", runs},
                                  {"single_isovalue_threads", threads_json}});
      if (active != table_active)
        std::fprintf(stderr, "bench: %s %s delivered %llu cells, the table scan %llu\n", input.c_str(),
                     name.c_str(), (unsigned long long)active, (unsigned long long)table_active);
      table.add({"", "", name, std::to_string(build.tree_bytes),
                 format_number(double(build.tree_bytes) / double(volume.cell_count())), format_number(build_s),
                 format_number(double(volume.cell_count()) / build_s / 1e6, 1), std::to_string(isovalues.size()),
                 format_number(total, 4), format_number(tested_ratio), format_number(table_total / total, 2) + "x",
                 normal_total > 0 ? format_number(total / normal_total, 2) + "x" : "-", speedup_text, slot_speedup_text});
    }
    vj["checksum"] = checksum_sink;
    report["volumes"].push_back(vj);
  }
  std::printf("%s", table.str().c_str());
  std::printf("(queries single-threaded, every active cell delivered to the caller; medians of %d runs; "
              "\"tested/active\" counts cells whose corners were read per active cell delivered; \"time / normal\": total s over "
              "the normal tree's; \"2 threads, 1 iso\": one query's speed-up on 2 threads, for the isovalue with the fewest "
              "active cells among those with >= 100 K, one sink (called by one thread at a time); \"2 thr, slot sink\": the same "
              "with a sink per thread, query_per_thread)\n",
              options.repeats);
  return report;
}

}  // namespace matryoshka
