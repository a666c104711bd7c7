// Levels of detail through the real binary: preprocess --levels and pyramid write the files of
// formats/levels.md, render reports frames[i].level and falls back to level 0 with a warning,
// bench lod writes its table, JSON and plot; bad flags fail with exit code 2.
#include <filesystem>
#include <fstream>
#include <string>

#include <nlohmann/json.hpp>

#include "test_support.h"

namespace matryoshka {
namespace {

using testing::CommandResult;
using testing::run_cli;
using testing::ScratchDirectory;
namespace fs = std::filesystem;

nlohmann::json json_of(const CommandResult& r) {
  EXPECT_EQ(r.exit_code, 0) << r.err;
  return r.exit_code == 0 ? nlohmann::json::parse(r.out) : nlohmann::json();
}

TEST(LodCli, PreprocessLevelsRenderAndFallBack) {
  ScratchDirectory dir;
  const std::string vol = dir.path("s.vol");
  ASSERT_EQ(run_cli("generate sphere --dims 65 65 65 -o " + vol).exit_code, 0);
  const nlohmann::json p = json_of(run_cli("preprocess " + vol + " -o " + dir.path("s.tree") + " --levels 2 --json"));
  ASSERT_TRUE(p.contains("pyramid"));
  EXPECT_EQ(p["pyramid"]["levels"].size(), 2u);
  EXPECT_EQ(p["pyramid"]["levels"][1]["dims"], nlohmann::json::array({17, 17, 17}));
  for (const char* f : {"s.levels", "s.L1.vol", "s.L1.tree", "s.L2.vol", "s.L2.tree"}) EXPECT_TRUE(fs::exists(dir.path(f))) << f;
  const std::string render = "render " + vol + " --iso 128 --size 48 --json -o " + dir.path("r.png");
  // 48 pixels for 64 cells: auto takes level 2, the first whose cells span a pixel (cells of 2
  // voxels span ~0.8 pixel, of 4 voxels ~1.6); --lod-pixels 0.5 takes level 1.
  nlohmann::json r = json_of(run_cli(render));
  EXPECT_EQ(r["frames"][0]["level"], 2);
  EXPECT_EQ(json_of(run_cli(render + " --lod-pixels 0.5"))["frames"][0]["level"], 1);
  EXPECT_EQ(r["lod"]["levels"], 3);
  EXPECT_TRUE(r["warnings"].empty());
  EXPECT_EQ(json_of(run_cli(render + " --level 2"))["frames"][0]["level"], 2);
  EXPECT_EQ(json_of(run_cli(render + " --lod off"))["frames"][0]["level"], 0);
  EXPECT_EQ(json_of(run_cli(render + " --zoom 4 --orbit 2"))["frames"][1]["level"], 0);
  r = json_of(run_cli(render + " --level 7"));
  EXPECT_EQ(r["frames"][0]["level"], 0);
  ASSERT_EQ(r["warnings"].size(), 1u);
  EXPECT_NE(r["warnings"][0].get<std::string>().find("level 7 is not available"), std::string::npos);
  // A truncated level volume: corrupt, level 0 with a warning, exit 0.
  fs::resize_file(dir.path("s.L1.vol"), 1000);
  const CommandResult bad = run_cli(render + " --level 1");
  r = json_of(bad);
  EXPECT_EQ(r["frames"][0]["level"], 0);
  ASSERT_FALSE(r["warnings"].empty());
  EXPECT_NE(r["warnings"][0].get<std::string>().find("corrupt: "), std::string::npos) << r["warnings"][0];
  EXPECT_NE(bad.err.find("warning: levels: corrupt"), std::string::npos) << bad.err;
  // The pyramid command rebuilds the levels alone.
  const nlohmann::json py = json_of(run_cli("pyramid " + vol + " --levels 1 --downsample average --json"));
  EXPECT_EQ(py["rule"], "average");
  EXPECT_EQ(json_of(run_cli(render + " --level 1"))["warnings"].size(), 0u);
  EXPECT_EQ(json_of(run_cli(render + " --level 2"))["frames"][0]["level"], 0);  // only one level now
  // Bad flags.
  EXPECT_EQ(run_cli("preprocess " + vol + " -o " + dir.path("t.tree") + " --levels 9").exit_code, 2);  // 64 cells: at most 6
  EXPECT_FALSE(fs::exists(dir.path("t.tree")));
  EXPECT_EQ(run_cli("pyramid " + vol + " --levels 1 --downsample median").exit_code, 2);
  EXPECT_EQ(run_cli(render + " --lod sometimes").exit_code, 2);
  EXPECT_EQ(run_cli(render + " --level 1 --lod off").exit_code, 2);
  EXPECT_EQ(run_cli(render + " --lod-pixels -1").exit_code, 2);
}

TEST(LodCli, BenchLodWritesTableJsonAndPlot) {
  ScratchDirectory dir;
  const std::string vol = dir.path("n.vol");
  ASSERT_EQ(run_cli("generate noise --dims 48 48 48 -o " + vol).exit_code, 0);
  const CommandResult b = run_cli("bench lod " + vol + " --iso 128 --size 24 --views 2 --repeats 1 --build-levels 2 --json " +
                                  dir.path("b.json") + " --plot " + dir.path("b.png"));
  ASSERT_EQ(b.exit_code, 0) << b.err;
  EXPECT_NE(b.out.find("silhouette"), std::string::npos);
  EXPECT_TRUE(fs::exists(dir.path("b.png")));
  std::ifstream in(dir.path("b.json"));
  const nlohmann::json j = nlohmann::json::parse(in);
  const auto& levels = j["isovalues"][0]["levels"];
  ASSERT_EQ(levels.size(), 3u);
  for (const char* key : {"ms_per_frame", "active_cells", "psnr_db", "pixels_over_2_percent", "silhouette_mismatch_percent",
                          "depth_error_median_voxels", "depth_error_p99_voxels", "auto", "largest_missing_region_pixels"})
    EXPECT_TRUE(levels[1].contains(key)) << key;
  EXPECT_EQ(levels[0]["silhouette_mismatch_percent"], 0.0);
  EXPECT_GT(levels[0]["active_cells"].get<uint64_t>(), levels[1]["active_cells"].get<uint64_t>());
  // 24 pixels across a generic view of 47 cells: a level-0 cell spans about a third of a pixel,
  // so auto takes level 2 (four thirds), the first whose cells span a pixel.
  EXPECT_EQ(j["isovalues"][0]["auto_level"].get<int>(), 2);
  EXPECT_TRUE(levels[2]["auto"].get<bool>());
  EXPECT_FALSE(levels[1]["auto"].get<bool>());
}

}  // namespace
}  // namespace matryoshka
