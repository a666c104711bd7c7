// The tree commands end to end through the real binary: `preprocess`, `query`, `info` on trees.
// Reports are checked against their JSON contracts and active-cell counts against a count computed
// here from the volume's voxels; bad input must fail with one line on stderr and leave no file.
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "test_support.h"
#include "volume/volume.h"

namespace matryoshka {
namespace {

using testing::CommandResult;
using testing::run_cli;
using testing::ScratchDirectory;
namespace fs = std::filesystem;

std::vector<std::string> entries(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}
std::vector<char> read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<char>(std::istreambuf_iterator<char>(in), {});
}
void write_bytes(const std::string& path, const std::vector<char>& b, size_t n) {
  std::ofstream(path, std::ios::binary | std::ios::trunc).write(b.data(), std::streamsize(std::min(n, b.size())));
}

// Non-zero exit (1 or 2 as asked), nothing on stdout, one line "matryoshka: ..." naming `mention`.
void expect_clean_failure(const CommandResult& r, int exit_code, const std::string& mention, const std::string& what) {
  EXPECT_EQ(r.exit_code, exit_code) << what << ": " << r.err;
  EXPECT_EQ(r.out, "") << what;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << what << ": " << r.err;
  EXPECT_EQ(r.err.rfind("matryoshka: ", 0), 0u) << what << ": " << r.err;
  EXPECT_NE(r.err.find(mention), std::string::npos) << what << ": stderr does not mention " << mention << ": " << r.err;
}

std::string generate(const ScratchDirectory& dir, const std::string& name, const std::string& args) {
  const std::string path = dir.path(name);
  const CommandResult r = run_cli("generate " + args + " -o " + path);
  EXPECT_EQ(r.exit_code, 0) << r.err;
  return path;
}

// Independent answer: cells whose 8 corners (read one by one via Volume::voxel) span q.
uint64_t count_active(const Volume& volume, double q) {
  const Dims d = volume.dims();
  std::vector<double> v(d[0] * d[1] * d[2]);
  for (uint64_t z = 0; z < d[2]; ++z)
    for (uint64_t y = 0; y < d[1]; ++y)
      for (uint64_t x = 0; x < d[0]; ++x) v[(z * d[1] + y) * d[0] + x] = volume.voxel(x, y, z);
  uint64_t n = 0;
  for (uint64_t z = 0; z + 1 < d[2]; ++z)
    for (uint64_t y = 0; y + 1 < d[1]; ++y)
      for (uint64_t x = 0; x + 1 < d[0]; ++x) {
        double mn = 1e300, mx = -1e300;
        for (int k = 0; k < 8; ++k) {
          const double s = v[((z + (k >> 2)) * d[1] + y + ((k >> 1) & 1)) * d[0] + x + (k & 1)];
          mn = std::min(mn, s);
          mx = std::max(mx, s);
        }
        if (mn <= q && q <= mx) ++n;
      }
  return n;
}

void expect_query_contract(const nlohmann::json& j, const std::string& variant, size_t queries) {
  ASSERT_TRUE(j.is_object()) << j.dump();
  ASSERT_TRUE(j.contains("tree") && j.contains("queries") && j.contains("total_seconds")) << j.dump();
  EXPECT_EQ(j["tree"], variant);
  EXPECT_TRUE(j["total_seconds"].is_number());
  EXPECT_GE(j["total_seconds"].get<double>(), 0.0);
  ASSERT_TRUE(j["queries"].is_array());
  ASSERT_EQ(j["queries"].size(), queries);
  for (const auto& q : j["queries"]) {
    for (const char* key : {"isovalue", "active_cells", "cells_tested", "seconds"})
      ASSERT_TRUE(q.contains(key)) << key << " missing in " << q.dump();
    EXPECT_TRUE(q["isovalue"].is_number());
    EXPECT_TRUE(q["active_cells"].is_number_unsigned());
    EXPECT_TRUE(q["cells_tested"].is_number_unsigned());
    EXPECT_TRUE(q["seconds"].is_number());
  }
}

TEST(TreeCli, PreprocessQueryInfoForEveryVariant) {
  ScratchDirectory dir;
  const std::string vol = generate(dir, "s.vol", "sphere --dims 21 18 15 --brick 8 --type u8");
  Volume volume(vol);
  const uint64_t cells = 20 * 17 * 14;
  const std::vector<double> isovalues = {0, 60.5, 127, 200, 255};
  std::vector<uint64_t> expected;
  for (double q : isovalues) expected.push_back(count_active(volume, q));
  ASSERT_GT(expected[2], 0u);
  for (const std::string variant : {"normal", "grouped", "ordered", "compact"}) {
    SCOPED_TRACE(variant);
    const std::string tree = dir.path(variant + ".tree");
    // Compact: metacells of 4^3 cells here (the bricks are 8), 5 x 5 x 4 of them.
    const std::string extra = variant == "compact" ? " --metacell 4" : "";
    const CommandResult built = run_cli("preprocess " + vol + " -o " + tree + " --tree " + variant + extra + " --json");
    ASSERT_EQ(built.exit_code, 0) << built.err;
    const auto report = nlohmann::json::parse(built.out);
    for (const char* key : {"cells", "records", "bytes", "seconds", "peak_resident_bytes", "bytes_read", "bytes_written"})
      ASSERT_TRUE(report.contains(key)) << key << " missing in " << report.dump();
    EXPECT_EQ(report["cells"], cells);
    EXPECT_EQ(report["records"], variant == "normal" ? cells : variant == "compact" ? uint64_t(5 * 5 * 4) : uint64_t(10 * 9 * 7));
    if (variant == "compact") {
      EXPECT_EQ(report["metacell_edge"], 4);
    }
    EXPECT_EQ(report["bytes"], fs::file_size(tree));
    EXPECT_GE(report["seconds"].get<double>(), 0.0);
    EXPECT_GT(report["peak_resident_bytes"].get<uint64_t>(), 0u);
    EXPECT_GE(report["bytes_read"].get<uint64_t>(), volume.voxel_count());  // every voxel at least once
    EXPECT_LE(report["bytes_written"].get<uint64_t>(), fs::file_size(tree));  // zero padding is not written
    EXPECT_GE(report["bytes_written"].get<uint64_t>(), fs::file_size(tree) * 8 / 10);

    std::string args = "query " + tree + " --volume " + vol + " --json";
    for (double q : isovalues) args += " --isovalue " + std::to_string(q);
    const CommandResult queried = run_cli(args);
    ASSERT_EQ(queried.exit_code, 0) << queried.err;
    const auto j = nlohmann::json::parse(queried.out);
    expect_query_contract(j, variant, isovalues.size());
    for (size_t i = 0; i < isovalues.size(); ++i) {
      EXPECT_EQ(j["queries"][i]["isovalue"].get<double>(), isovalues[i]);
      EXPECT_EQ(j["queries"][i]["active_cells"].get<uint64_t>(), expected[i]) << "q=" << isovalues[i];
    }

    const CommandResult info = run_cli("info " + tree + " --json");
    ASSERT_EQ(info.exit_code, 0) << info.err;
    const auto ij = nlohmann::json::parse(info.out);
    EXPECT_EQ(ij["tree"], variant);
    EXPECT_EQ(ij["cells"], cells);
    EXPECT_EQ(ij["bytes"], fs::file_size(tree));
    EXPECT_DOUBLE_EQ(ij["bytes_per_cell"].get<double>(), double(fs::file_size(tree)) / double(cells));
    EXPECT_EQ(run_cli("info " + tree + " --verify --json").exit_code, 0);
  }
  // --metacell: only for compact trees, and only powers of two in 4..64.
  const std::string bad = dir.path("bad.tree");
  for (const std::string args : {" --tree ordered --metacell 8", " --tree compact --metacell 6", " --tree compact --metacell 128"}) {
    const CommandResult r = run_cli("preprocess " + vol + " -o " + bad + args);
    EXPECT_EQ(r.exit_code, 2) << args << ": " << r.err;
    EXPECT_NE(r.err.find("--metacell"), std::string::npos) << r.err;
    EXPECT_FALSE(fs::exists(bad));
  }
}

TEST(TreeCli, QueryAllGives256ForU8AndCountForOtherTypes) {
  ScratchDirectory dir;
  const std::string u8 = generate(dir, "a.vol", "torus --dims 12 11 10 --brick 4 --type u8");
  ASSERT_EQ(run_cli("preprocess " + u8 + " -o " + dir.path("a.tree") + " --tree ordered").exit_code, 0);
  // Without --volume: the tree's name with .vol.
  const CommandResult all = run_cli("query " + dir.path("a.tree") + " --all --json");
  ASSERT_EQ(all.exit_code, 0) << all.err;
  const auto j = nlohmann::json::parse(all.out);
  expect_query_contract(j, "ordered", 256);
  Volume volume(u8);
  for (int q : {0, 17, 128, 255}) {
    EXPECT_EQ(j["queries"][q]["isovalue"].get<double>(), double(q));
    EXPECT_EQ(j["queries"][q]["active_cells"].get<uint64_t>(), count_active(volume, q)) << q;
  }

  const std::string f32 = generate(dir, "f.vol", "marschner-lobb --dims 10 9 8 --brick 4 --type f32");
  ASSERT_EQ(run_cli("preprocess " + f32 + " -o " + dir.path("f.tree") + " --tree normal").exit_code, 0);
  const CommandResult some = run_cli("query " + dir.path("f.tree") + " --volume " + f32 + " --all --count 7 --json");
  ASSERT_EQ(some.exit_code, 0) << some.err;
  const auto k = nlohmann::json::parse(some.out);
  expect_query_contract(k, "normal", 7);
  Volume fv(f32);
  for (const auto& q : k["queries"])
    EXPECT_EQ(q["active_cells"].get<uint64_t>(), count_active(fv, q["isovalue"].get<double>())) << q.dump();
  EXPECT_EQ(k["queries"][0]["isovalue"].get<double>(), fv.header().value_min);
  EXPECT_EQ(k["queries"][6]["isovalue"].get<double>(), fv.header().value_max);

  const std::string u16 = generate(dir, "w.vol", "sphere --dims 8 8 8 --brick 4 --type u16");
  ASSERT_EQ(run_cli("preprocess " + u16 + " -o " + dir.path("w.tree") + " --tree grouped").exit_code, 0);
  const CommandResult w = run_cli("query " + dir.path("w.tree") + " --volume " + u16 + " --all --json");
  ASSERT_EQ(w.exit_code, 0) << w.err;
  expect_query_contract(nlohmann::json::parse(w.out), "grouped", 256);  // --count defaults to 256
}

TEST(TreeCli, BadInputFailsWithOneLineAndLeavesNothing) {
  ScratchDirectory dir;
  const std::string vol = generate(dir, "a.vol", "sphere --dims 9 8 7 --brick 4 --type u8");
  const std::string other = generate(dir, "b.vol", "sphere --dims 9 8 8 --brick 4 --type u8");
  const std::string tree = dir.path("a.tree");
  ASSERT_EQ(run_cli("preprocess " + vol + " -o " + tree + " --tree normal").exit_code, 0);
  const auto before = entries(dir.root());

  expect_clean_failure(run_cli("query " + dir.path("missing.tree") + " --volume " + vol + " --isovalue 3"), 1,
                       dir.path("missing.tree"), "missing tree");
  expect_clean_failure(run_cli("query " + tree + " --volume " + other + " --isovalue 3"), 1, "different volume",
                       "tree of another volume");
  expect_clean_failure(run_cli("query " + tree + " --volume " + vol), 2, "--isovalue", "no isovalue");
  // A truncated tree.
  const std::vector<char> good = read_bytes(tree);
  write_bytes(dir.path("cut.tree"), good, good.size() - 100);
  expect_clean_failure(run_cli("query " + dir.path("cut.tree") + " --volume " + vol + " --isovalue 3"), 1,
                       dir.path("cut.tree"), "truncated tree");
  expect_clean_failure(run_cli("info " + dir.path("cut.tree")), 1, "file_size", "info on a truncated tree");
  fs::remove(dir.path("cut.tree"));
  // Unknown variant: a usage error, and no output.
  expect_clean_failure(run_cli("preprocess " + vol + " -o " + dir.path("x.tree") + " --tree bushy"), 2, "bushy",
                       "unknown variant");
  // Preprocess of something that is not a volume (the tree itself): no output left behind.
  expect_clean_failure(run_cli("preprocess " + tree + " -o " + dir.path("y.tree")), 1, tree, "not a volume");
  // Preprocess of a missing volume.
  expect_clean_failure(run_cli("preprocess " + dir.path("none.vol") + " -o " + dir.path("z.tree")), 1,
                       dir.path("none.vol"), "missing volume");
  EXPECT_EQ(entries(dir.root()), before) << "a failed command left a file behind";
  EXPECT_EQ(read_bytes(tree), good);
}

TEST(TreeCli, RangeLimitedTreeRefusesIsovaluesOutsideItsRange) {
  ScratchDirectory dir;
  const std::string vol = generate(dir, "a.vol", "sphere --dims 12 11 10 --brick 4 --type u8");
  const std::string tree = dir.path("r.tree");
  const CommandResult built = run_cli("preprocess " + vol + " -o " + tree + " --tree ordered --range 100 150 --json");
  ASSERT_EQ(built.exit_code, 0) << built.err;
  const CommandResult inside = run_cli("query " + tree + " --volume " + vol + " --isovalue 120 --json");
  ASSERT_EQ(inside.exit_code, 0) << inside.err;
  Volume volume(vol);
  EXPECT_EQ(nlohmann::json::parse(inside.out)["queries"][0]["active_cells"].get<uint64_t>(), count_active(volume, 120));
  expect_clean_failure(run_cli("query " + tree + " --volume " + vol + " --isovalue 20"), 2, "outside", "below the range");
  const CommandResult info = run_cli("info " + tree + " --json");
  ASSERT_EQ(info.exit_code, 0) << info.err;
  EXPECT_EQ(nlohmann::json::parse(info.out)["range_limited"], true);
}

}  // namespace
}  // namespace matryoshka
