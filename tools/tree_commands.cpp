// preprocess, query.
#include <cstdio>

#include "commands.h"
#include "core/error.h"
#include "core/parallel.h"
#include "lod/pyramid_build.h"
#include "tree/interval_tree.h"
#include "tree/query_plan.h"
#include "tree/tree_build.h"
#include "volume/volume.h"

namespace matryoshka {

void register_tree_commands(CLI::App& app, CommandSet& commands) {
  {
    auto* sub = app.add_subcommand("preprocess", "Build an interval tree file for a volume");
    struct Args {
      std::string volume, output, tree = "ordered";
      uint64_t memory = 0;
      int threads = 0;
      uint32_t metacell = 0, levels = 0;
      std::string downsample = "subsample";
      std::vector<double> range;
      bool json = false;
    };
    auto args = std::make_shared<Args>();
    sub->add_option("volume", args->volume, "Volume file")->required();
    sub->add_option("-o,--output", args->output, "Tree file to write")->required();
    sub->add_option("--tree", args->tree,
                    "normal | grouped | ordered (the paper's three) | compact (metacells: far below a byte per cell, for huge volumes)")
        ->capture_default_str();
    sub->add_option("--metacell", args->metacell,
                    "compact: cells per metacell edge, a power of two 4..64, at most the brick edge (default 8)");
    sub->add_option("--memory", args->memory, "Memory budget in bytes (default: a quarter of RAM)");
    sub->add_option("--threads", args->threads, "Worker threads (0 = all cores)");
    sub->add_option("--range", args->range, "Keep only cells that can be active for isovalues in LO HI")->expected(2);
    sub->add_option("--levels", args->levels,
                    "Also write levels of detail 1..N beside the volume (VOLUME.L<k>.vol/.tree and VOLUME.levels; "
                    "formats/levels.md), each with half the cells per axis of the one before");
    sub->add_option("--downsample", args->downsample,
                    "How a level is made: subsample (default: keeps exact values) | average (1-2-1 tent) | max")
        ->capture_default_str();
    sub->add_flag("--json", args->json, "Print the build report as JSON");
    commands.add(sub, [args] {
      PyramidOptions pyramid;
      if (!parse_downsample_rule(args->downsample, pyramid.rule))
        throw Error("--downsample takes subsample, average or max", 2);
      TreeBuildOptions o;
      if (!parse_tree_variant(args->tree, o.variant))
        throw Error("unknown tree '" + args->tree + "': expected normal, grouped, ordered or compact", 2);
      if (args->metacell && o.variant != TreeVariant::compact) throw Error("--metacell applies to --tree compact only", 2);
      o.metacell_edge = args->metacell;  // validated by build_tree
      o.memory_budget = args->memory;
      o.threads = args->threads;
      if (!args->range.empty()) {
        o.range_low = args->range[0];
        o.range_high = args->range[1];
      }
      // With --levels the tree and the pyramid read one Volume (opened as build_tree_file opens
      // its own), so the pyramid's pass over level 0 does not verify every brick's CRC again.
      VolumeOpenOptions open_options;
      open_options.cache_bytes = brick_cache_bytes_for(o.memory_budget ? o.memory_budget : default_memory_budget());
      std::unique_ptr<Volume> volume;
      if (args->levels) {
        volume = std::make_unique<Volume>(args->volume, open_options);
        pyramid_dims(volume->dims(), args->levels);  // refuse a bad --levels before any work
      }
      const TreeBuildReport r = volume ? build_tree(*volume, args->output, o) : build_tree_file(args->volume, args->output, o);
      nlohmann::json report = r.to_json();
      if (args->levels) {
        pyramid.levels = args->levels;
        pyramid.tree = o;
        pyramid.memory_budget = o.memory_budget;
        ThreadLimit limit(args->threads);
        report["pyramid"] = build_pyramid(*volume, pyramid).to_json();
      }
      if (args->json) print_json(report);
      else
        std::fprintf(stderr, "wrote %s: %s tree, %llu records, %.3f bytes/cell, %.2fs (%.1f M cells/s), peak RSS %.1f MiB\n",
                     r.output.c_str(), tree_variant_name(r.variant), (unsigned long long)r.records,
                     r.cells ? double(r.tree_bytes) / double(r.cells) : 0.0, r.seconds,
                     r.seconds > 0 ? double(r.cells) / r.seconds / 1e6 : 0.0, double(r.peak_resident_bytes) / (1 << 20));
      if (args->levels && !args->json)
        std::fprintf(stderr, "wrote %s: %u levels (%s), %.1f%% of the volume's bytes, %.2fs\n",
                     report["pyramid"]["manifest"].get<std::string>().c_str(), args->levels,
                     report["pyramid"]["rule"].get<std::string>().c_str(),
                     100.0 * report["pyramid"]["pyramid_bytes_ratio"].get<double>(), report["pyramid"]["seconds"].get<double>());
      return 0;
    });
  }
  {
    auto* sub = app.add_subcommand("pyramid", "Write levels of detail of a volume (preprocess --levels without the level-0 tree)");
    struct Args {
      std::string volume, tree = "ordered", downsample = "subsample";
      uint32_t levels = 0;
      uint64_t memory = 0;
      int threads = 0;
      bool json = false;
    };
    auto args = std::make_shared<Args>();
    sub->add_option("volume", args->volume, "Volume file (level 0)")->required();
    sub->add_option("--levels", args->levels, "Levels 1..N to write beside the volume (formats/levels.md)")->required();
    sub->add_option("--downsample", args->downsample, "subsample (default) | average (1-2-1 tent) | max")->capture_default_str();
    sub->add_option("--tree", args->tree, "Tree variant of levels up to 2^24 cells (larger levels: compact)")->capture_default_str();
    sub->add_option("--memory", args->memory, "Memory budget in bytes (default: a quarter of RAM)");
    sub->add_option("--threads", args->threads, "Worker threads (0 = all cores)");
    sub->add_flag("--json", args->json, "Print the build report as JSON");
    commands.add(sub, [args] {
      ThreadLimit limit(args->threads);
      PyramidOptions p;
      if (!parse_downsample_rule(args->downsample, p.rule)) throw Error("--downsample takes subsample, average or max", 2);
      if (!parse_tree_variant(args->tree, p.tree.variant))
        throw Error("unknown tree '" + args->tree + "': expected normal, grouped, ordered or compact", 2);
      p.levels = args->levels;
      p.memory_budget = args->memory;
      p.tree.threads = args->threads;
      VolumeOpenOptions open_options;
      open_options.cache_bytes = brick_cache_bytes_for(p.memory_budget ? p.memory_budget : default_memory_budget());
      Volume volume(args->volume, open_options);
      const PyramidReport r = build_pyramid(volume, p);
      if (args->json) print_json(r.to_json());
      else
        std::fprintf(stderr, "wrote %s: %u levels (%s), %.1f%% of the volume's bytes, %.2fs\n", r.manifest.c_str(), args->levels,
                     downsample_rule_name(r.rule), 100.0 * r.to_json()["pyramid_bytes_ratio"].get<double>(), r.seconds);
      return 0;
    });
  }
  {
    auto* sub = app.add_subcommand("query", "Find the active cells of one or many isovalues");
    struct Args {
      std::string tree, volume;
      std::vector<double> isovalues;
      bool all = false, json = false, walk_orders = false;
      uint32_t count = 256;
      int threads = 0;
    };
    auto args = std::make_shared<Args>();
    sub->add_option("tree", args->tree, "Tree file")->required();
    sub->add_option("--volume", args->volume, "Volume file (default: the volume named in the tree, beside it)");
    sub->add_option("--isovalue,-q", args->isovalues, "Isovalue (repeatable)");
    sub->add_flag("--all", args->all, "Every integer value of a u8 volume, else --count evenly spaced values");
    sub->add_option("--count", args->count, "With --all on non-u8 volumes: how many values")->capture_default_str();
    sub->add_flag("--json", args->json, "Print JSON");
    sub->add_option("--threads", args->threads, "Worker threads per query (0 = all cores)")->capture_default_str();
    sub->add_flag("--walk-orders", args->walk_orders,
                  "u8 ordered trees: walk each group's cell order (fewer cells read) instead of testing whole groups");
    commands.add(sub, [args] {
      IntervalTree tree(args->tree);
      const std::string volume_path = args->volume.empty() ? default_volume_for_tree(tree) : args->volume;
      Volume volume(volume_path);
      tree.check_volume(volume);
      std::vector<double> isovalues = args->isovalues;
      if (args->all) {
        const auto all = all_isovalues(volume, args->count);
        isovalues.insert(isovalues.end(), all.begin(), all.end());
      }
      if (isovalues.empty()) throw Error("query needs --isovalue Q or --all", 2);
      QueryOptions options;
      options.threads = args->threads;
      options.walk_u8_orders = args->walk_orders;
      ThreadLimit limit(args->threads);
      const QueryRun run = run_queries(tree, volume, isovalues, options);
      if (args->json) {
        print_json(run.to_json(tree));
      } else {
        for (const QueryStats& s : run.queries)
          std::printf("isovalue %-10g active cells %-12llu cells tested %-12llu %.6f s\n", s.isovalue,
                      (unsigned long long)s.active_cells, (unsigned long long)s.cells_tested, s.seconds);
        std::printf("total %.6f s\n", run.total_seconds);
      }
      return 0;
    });
  }
}

}  // namespace matryoshka
