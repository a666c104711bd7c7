// bench trees, bench accuracy, bench render, bench scale.
#include <cstdio>

#include "bench/accuracy_bench.h"
#include "bench/lod_bench.h"
#include "bench/render_bench.h"
#include "bench/scale_bench.h"
#include "bench/tree_bench.h"
#include "commands.h"
#include "core/error.h"
#include "render/scene.h"

namespace matryoshka {

void register_bench_commands(CLI::App& app, CommandSet& commands) {
  auto* bench = app.add_subcommand("bench", "Benchmarks: print a table, write JSON; baselines measured in the same run");
  bench->require_subcommand(1);
  {
    auto* sub = bench->add_subcommand("trees", "The paper's Table 1: tree sizes, build and all-isovalue query times");
    auto o = std::make_shared<TreeBenchOptions>();
    auto json = std::make_shared<std::string>();
    sub->add_option("volumes", o->volumes, "Volume files (or importable files: .nhdr, .dat, ...)")->required();
    sub->add_option("--json", *json, "Write the JSON report here");
    sub->add_option("--repeats", o->repeats, "Runs per measurement (median kept)")->capture_default_str();
    sub->add_option("--build-threads", o->build_threads, "Threads for tree builds (0 = all)");
    sub->add_option("--scratch", o->scratch_directory, "Directory for trees and imports")->capture_default_str();
    commands.add(sub, [o, json] {
      const nlohmann::json report = run_tree_bench(*o);
      if (!json->empty()) write_json_file(*json, report);
      return 0;
    });
  }
  {
    auto* sub = bench->add_subcommand("accuracy", "Image error against run time for every intersection method");
    auto o = std::make_shared<AccuracyBenchOptions>();
    auto json = std::make_shared<std::string>();
    sub->add_option("volumes", o->volumes, "Volume (or importable) files; analytic fields are always added");
    sub->add_option("--iso", o->isovalues, "Isovalue per volume, in order (default: middle of the range)");
    sub->add_option("--size", o->size, "Image side")->capture_default_str();
    sub->add_option("--views", o->views, "Generic view directions")->capture_default_str();
    sub->add_option("--repeats", o->repeats, "Frames per view (median kept)")->capture_default_str();
    sub->add_option("--threads", o->threads, "Worker threads (0 = all cores)");
    sub->add_option("--plot", o->plot, "Write a log-log plot of error against time (.png or .svg)");
    sub->add_option("--json", *json, "Write the JSON report here");
    commands.add(sub, [o, json] {
      const nlohmann::json report = run_accuracy_bench(*o);
      if (!json->empty()) write_json_file(*json, report);
      return 0;
    });
  }
  {
    auto* sub = bench->add_subcommand("render", "The paper's Tables 2 and 3, with the ray-casting baseline on the same frames");
    auto o = std::make_shared<RenderBenchOptions>();
    auto json = std::make_shared<std::string>();
    auto multi = std::make_shared<std::vector<std::string>>();
    sub->add_option("volume", o->volume, "Volume file (or importable file)")->required();
    sub->add_option("--tree", o->tree, "Tree file (default VOLUME.tree, built when missing)");
    sub->add_option("--iso", o->isovalues, "Opaque isovalue for Table 2 (repeatable)")->required();
    sub->add_option("--multi", *multi, "Surface ISO:r,g,b,a for Table 3 (repeatable)");
    sub->add_option("--size", o->size, "Image side")->capture_default_str();
    sub->add_option("--views", o->views, "Generic view directions")->capture_default_str();
    sub->add_option("--repeats", o->repeats, "Frames per view (median kept)")->capture_default_str();
    sub->add_option("--threads", o->threads, "Worker threads (0 = all cores)");
    sub->add_flag("!--no-baseline", o->baseline, "Skip the ray-casting baseline");
    sub->add_option("--peer", o->peer, "The mesh peer's compare.sh or its directory (default ../shared/peers/embree)");
    sub->add_flag("!--no-peer", o->use_peer, "Skip the mesh peer (flying edges + Embree)");
    sub->add_option("--peer-views", o->peer_views, "Views of the peer comparison (elevation 25, azimuths 30 + 360k/N)")->check(CLI::Range(1u, 360u));
    sub->add_option("--peer-rounds", o->peer_rounds, "Rounds of ours and the peer back to back (the median ratio is reported)")
        ->capture_default_str()->check(CLI::Range(1, 50));
    sub->add_option("--scratch", o->scratch_directory, "Directory for trees, imports and the peer's raw copy")->capture_default_str();
    sub->add_option("--json", *json, "Write the JSON report here");
    commands.add(sub, [o, json, multi] {
      for (const auto& m : *multi) o->multi.push_back(parse_surface(m));
      const nlohmann::json report = run_render_bench(*o);
      if (!json->empty()) write_json_file(*json, report);
      return 0;
    });
  }
  {
    auto* sub = bench->add_subcommand("lod", "Levels of detail: time per frame against error relative to level 0, per level");
    auto o = std::make_shared<LodBenchOptions>();
    auto json = std::make_shared<std::string>();
    sub->add_option("volume", o->volume, "Volume file (its levels: preprocess --levels, or --build-levels here)")->required();
    sub->add_option("--tree", o->tree, "Level-0 tree (default VOLUME.tree, built compact when missing)");
    sub->add_option("--iso", o->isovalues, "Opaque isovalue (repeatable)")->required();
    sub->add_option("--size", o->size, "Image side")->capture_default_str();
    sub->add_option("--views", o->views, "Generic view directions")->capture_default_str();
    sub->add_option("--repeats", o->repeats, "Frames per view (median kept)")->capture_default_str();
    sub->add_option("--zoom", o->zoom, "Camera zoom of every view")->capture_default_str();
    sub->add_option("--lod-pixels", o->lod_pixels, "render --lod-pixels for the auto level")->capture_default_str();
    sub->add_option("--build-levels", o->build_levels, "Build N levels first when the volume has none");
    sub->add_option("--threads", o->threads, "Worker threads (0 = all cores)");
    sub->add_option("--plot", o->plot, "Write a plot of error against time per frame (.png or .svg)");
    sub->add_option("--json", *json, "Write the JSON report here");
    commands.add(sub, [o, json] {
      const nlohmann::json report = run_lod_bench(*o);
      if (!json->empty()) write_json_file(*json, report);
      return 0;
    });
  }
  {
    auto* sub = bench->add_subcommand("scale", "The pipeline at a given size, every step a child process under a memory cap (cgroup)");
    auto o = std::make_shared<ScaleBenchOptions>();
    auto json = std::make_shared<std::string>();
    auto dims = std::make_shared<std::vector<uint64_t>>();
    sub->add_option("--dims", *dims, "Voxels along x y z (u8)")->expected(3)->required();
    sub->add_option("--budget", o->budget, "Memory cap of every step in bytes (heap and page cache)")->required();
    sub->add_option("--field", o->field, "sphere | torus | marschner-lobb | noise")->capture_default_str();
    sub->add_option("--tree", o->tree, "preprocess --tree: normal | grouped | ordered | compact")->capture_default_str();
    sub->add_option("--encoding", o->encoding, "Brick encoding of the generated volume: raw | zstd (to compare size and time)")
        ->capture_default_str();
    sub->add_option("--seed", o->seed, "Seed of the field")->capture_default_str();
    sub->add_option("--isovalues", o->isovalues, "Isovalues a,b (default: two of the field)")->delimiter(',');
    sub->add_option("--size", o->size, "Image side")->capture_default_str();
    sub->add_option("--views", o->views, "Orbit frames per isovalue")->capture_default_str();
    sub->add_option("--tree-fraction", o->tree_budget_fraction, "preprocess --memory as a fraction of the cap")->capture_default_str();
    sub->add_option("--threads", o->threads, "Worker threads of each step (0 = all cores)");
    sub->add_option("--levels", o->levels, "Then build N levels of detail (matryoshka pyramid) under the cap and render --lod auto");
    sub->add_option("--keep", o->keep_directory, "Keep the files in this directory (default: a temporary one, removed)");
    sub->add_option("--json", *json, "Write the JSON report here");
    commands.add(sub, [o, json, dims] {
      o->dims = {(*dims)[0], (*dims)[1], (*dims)[2]};
      const nlohmann::json report = run_scale_bench(*o);
      if (!json->empty()) write_json_file(*json, report);
      return 0;
    });
  }
}

}  // namespace matryoshka
