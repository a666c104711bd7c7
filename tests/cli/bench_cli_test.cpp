// The benchmarks end to end through the real binary, on volumes small enough to run in a second:
// their JSON contracts, the agreement every timed structure must show with its baseline, and the
// plot files. Speed itself is not asserted here (that is what the benchmarks are for).
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "test_support.h"

namespace matryoshka {
namespace {

using testing::run_cli;
using testing::ScratchDirectory;

nlohmann::json read_json(const std::string& path) {
  std::ifstream in(path);
  return nlohmann::json::parse(in);
}

std::vector<unsigned char> read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<unsigned char>(std::istreambuf_iterator<char>(in), {});
}

uint32_t big_endian32(const std::vector<unsigned char>& b, size_t at) {
  return uint32_t(b[at]) << 24 | uint32_t(b[at + 1]) << 16 | uint32_t(b[at + 2]) << 8 | b[at + 3];
}

TEST(BenchCli, TreesReportsEveryStructureAndEachDeliversTheTableScansCells) {
  ScratchDirectory dir;
  ASSERT_EQ(run_cli("generate noise --dims 40 36 30 -o " + dir.path("n.vol")).exit_code, 0);
  const auto r = run_cli("bench trees " + dir.path("n.vol") + " --repeats 1 --scratch " + dir.path("scratch") + " --json " +
                         dir.path("t.json"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(r.err.find("delivered"), std::string::npos) << "a tree disagreed with the table scan: " << r.err;
  const auto j = read_json(dir.path("t.json"));
  ASSERT_EQ(j["volumes"].size(), 1u);
  const auto& structures = j["volumes"][0]["structures"];
  uint64_t table_active = 0;
  std::vector<std::string> trees;
  std::vector<bool> walked;
  for (const auto& s : structures) {
    if (s["structure"] == "brute force: per-cell min/max table") table_active = s["active_cells"].get<uint64_t>();
    if (!s.contains("tree")) continue;
    trees.push_back(s["tree"]);
    for (const char* key : {"bytes", "bytes_per_cell", "build_seconds", "queries", "total_seconds", "tested_per_active",
                            "time_vs_normal_tree", "walk_u8_orders", "single_isovalue_threads"})
      EXPECT_TRUE(s.contains(key)) << key << " in " << s.dump();
    EXPECT_EQ(s["queries"].get<uint64_t>(), 256u);
    EXPECT_GE(s["tested_per_active"].get<double>(), 1.0);
    walked.push_back(s["walk_u8_orders"].get<bool>());
    if (s["tree"] == "normal") {
      EXPECT_EQ(s["time_vs_normal_tree"].get<double>(), 1.0);
    }
  }
  // The ordered tree twice: whole u8 groups in SSE registers, then its cell orders walked.
  EXPECT_EQ(trees, (std::vector<std::string>{"normal", "grouped", "ordered", "ordered", "compact"}));
  EXPECT_EQ(walked, (std::vector<bool>{false, false, false, true, false}));
  EXPECT_GT(table_active, 0u);
  for (const auto& s : structures) {
    if (s.contains("tree")) {
      EXPECT_EQ(s["active_cells"].get<uint64_t>(), table_active) << s["tree"];
    }
  }
}

// bench render against the mesh peer: a stand-in compare.sh checks what it is given (the raw copy's
// size and type, dims, isovalue, size, views) and answers in the peer's JSON, a frame time that
// changes from call to call (0.25, 1, 0.5 s, again and again), so the rounds' ratios and their
// median can be checked; a missing peer is a note in the report, not a failure.
TEST(BenchCli, RenderRunsTheMeshPeerOnItsViewsOrSaysWhyNot) {
  ScratchDirectory dir;
  ASSERT_EQ(run_cli("generate sphere --dims 24 20 16 -o " + dir.path("s.vol")).exit_code, 0);
  std::filesystem::create_directories(dir.path("peer"));
  const std::string calls = dir.path("peer/calls");
  {
    std::ofstream f(dir.path("peer/compare.sh"));
    f << "#!/bin/bash\nset -eu\n"
         "[[ $# -eq 8 && $2 == 24 && $3 == 20 && $4 == 16 && $5 == uint8 && $7 == 64 && $8 == 3 ]] || { echo bad args $@; exit 3; }\n"
         "[[ $(stat -c %s \"$1\") == 7680 ]] || { echo bad raw; exit 4; }\n"
         "n=$(cat " << calls << " 2>/dev/null || echo 0); echo $((n + 1)) > " << calls << "\n"
         "times=(0.25 1.0 0.5)\n"
         "echo building >&2\n"
         "echo \"{\\\"fe\\\": {\\\"fe_median_s\\\": 0.5}, \\\"peer\\\": {\\\"seconds_per_frame\\\": ${times[$((n % 3))]}, "
         "\\\"first_frame_s\\\": 0.3, \\\"bvh_build_median_s\\\": 0.2, \\\"triangles\\\": 1234, \\\"iso\\\": $6}}\"\n";
  }
  auto calls_made = [&] {
    std::ifstream f(calls);
    int n = 0;
    f >> n;
    return n;
  };
  // Each round's ratio is ours (the mean of our runs just before and after its peer run) over the
  // peer's; the report keeps the median of the rounds' ratios.
  auto expect_rounds = [](const nlohmann::json& rounds, const std::vector<double>& peer_times, double median_ratio) {
    ASSERT_EQ(rounds.size(), peer_times.size()) << rounds.dump();
    std::vector<double> ratios;
    for (size_t r = 0; r < rounds.size(); ++r) {
      EXPECT_EQ(rounds[r]["peer_seconds_per_frame"].get<double>(), peer_times[r]);
      EXPECT_GT(rounds[r]["seconds_per_frame"].get<double>(), 0.0);
      EXPECT_DOUBLE_EQ(rounds[r]["ratio"].get<double>(), rounds[r]["seconds_per_frame"].get<double>() / peer_times[r]);
      ratios.push_back(rounds[r]["ratio"].get<double>());
    }
    std::sort(ratios.begin(), ratios.end());
    const size_t n = ratios.size();
    EXPECT_DOUBLE_EQ(median_ratio, n % 2 ? ratios[n / 2] : 0.5 * (ratios[n / 2 - 1] + ratios[n / 2]));
  };
  const std::string common = "bench render " + dir.path("s.vol") + " --iso 100 --multi 100:1,1,1,0.5 --size 64 --views 2 --repeats 1 "
                             "--no-baseline --peer-views 3 --scratch " + dir.path("scratch") + " --json " + dir.path("r.json");
  auto r = run_cli(common + " --peer " + dir.path("peer"));  // 3 rounds by default
  ASSERT_EQ(r.exit_code, 0) << r.err << r.out;
  EXPECT_NE(r.out.find("Against the mesh peer"), std::string::npos) << r.out;
  EXPECT_EQ(calls_made(), 6);  // 3 rounds for the isovalue, 3 for the Table 3 scene
  auto j = read_json(dir.path("r.json"));
  ASSERT_EQ(j["mesh_peer"]["rows"].size(), 1u) << j["mesh_peer"].dump();
  EXPECT_EQ(j["mesh_peer"]["rounds"].get<int>(), 3);
  const auto& row = j["table2"][0]["mesh_peer"];
  EXPECT_EQ(row["peer_seconds_per_frame"].get<double>(), 0.5);  // the median of 0.25, 1, 0.5
  expect_rounds(row["rounds"], {0.25, 1.0, 0.5}, row["ratio_to_peer"].get<double>());
  EXPECT_EQ(row["peer_triangles"].get<uint64_t>(), 1234u);
  EXPECT_DOUBLE_EQ(row["peer_isovalue_change_seconds"].get<double>(), 0.5 + 0.2 + 0.3);
  EXPECT_EQ(row["peer"]["peer"]["iso"].get<double>(), 100.0);
  ASSERT_TRUE(j["table3"].contains("ratio_to_peer_opaque_first_surface")) << j["table3"].dump();
  EXPECT_EQ(j["table3"]["peer_seconds_per_frame"].get<double>(), 0.5);
  expect_rounds(j["table3"]["peer_rounds"], {0.25, 1.0, 0.5}, j["table3"]["ratio_to_peer_opaque_first_surface"].get<double>());
  // One round: one peer run per comparison, and the ratio is that round's.
  std::filesystem::remove(calls);
  r = run_cli(common + " --peer " + dir.path("peer") + " --peer-rounds 1");
  ASSERT_EQ(r.exit_code, 0) << r.err << r.out;
  EXPECT_EQ(calls_made(), 2);
  j = read_json(dir.path("r.json"));
  expect_rounds(j["table2"][0]["mesh_peer"]["rounds"], {0.25}, j["table2"][0]["mesh_peer"]["ratio_to_peer"].get<double>());
  expect_rounds(j["table3"]["peer_rounds"], {1.0}, j["table3"]["ratio_to_peer_opaque_first_surface"].get<double>());
  EXPECT_NE(run_cli(common + " --peer " + dir.path("peer") + " --peer-rounds 0").exit_code, 0);
  // A peer that is not there, and one that fails: notes, exit 0, no peer rows.
  for (const std::string& peer : {dir.path("nowhere"), dir.path("peer-fails")}) {
    std::filesystem::create_directories(dir.path("peer-fails"));
    std::ofstream(dir.path("peer-fails/compare.sh")) << "echo vtk is missing; exit 1\n";
    r = run_cli(common + " --peer " + peer);
    ASSERT_EQ(r.exit_code, 0) << r.err;
    j = read_json(dir.path("r.json"));
    EXPECT_TRUE(j["mesh_peer"]["rows"].empty());
    EXPECT_NE(j["mesh_peer"]["note"].get<std::string>(), "") << peer;
    EXPECT_NE(r.out.find("mesh peer:"), std::string::npos) << r.out;
  }
}

TEST(BenchCli, AccuracyJsonContractExactHasNoMissesAndPlotsArePngAndSvg) {
  ScratchDirectory dir;
  ASSERT_EQ(run_cli("generate marschner-lobb --dims 24 24 24 -o " + dir.path("m.vol")).exit_code, 0);
  const auto r = run_cli("bench accuracy " + dir.path("m.vol") + " --iso 128 --size 48 --views 1 --repeats 1 --json " +
                         dir.path("a.json") + " --plot " + dir.path("a.png"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = read_json(dir.path("a.json"));
  std::vector<std::string> methods;
  for (const auto& m : j["methods"]) {
    methods.push_back(m["method"]);
    for (const char* key : {"method", "seconds_per_frame", "mean_error", "max_error", "missed_hits", "false_hits", "psnr"})
      EXPECT_TRUE(m.contains(key)) << key << " in " << m.dump();
    if (m["method"] == "exact") {
      EXPECT_EQ(m["missed_hits"].get<uint64_t>(), 0u);
      EXPECT_EQ(m["false_hits"].get<uint64_t>(), 0u);
      EXPECT_LE(m["max_error"].get<double>(), 1e-6);
    }
  }
  EXPECT_EQ(methods, (std::vector<std::string>{"exact", "marmitt", "neubauer", "linear", "march"}));
  // The PNG: signature, then an IHDR of the plot's size.
  const auto png = read_bytes(dir.path("a.png"));
  ASSERT_GT(png.size(), 33u);
  const unsigned char signature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  EXPECT_TRUE(std::equal(signature, signature + 8, png.begin()));
  EXPECT_EQ(std::string(png.begin() + 12, png.begin() + 16), "IHDR");
  EXPECT_EQ(big_endian32(png, 16), 800u);
  EXPECT_EQ(big_endian32(png, 20), 540u);
  // The same report as SVG names every method.
  ASSERT_EQ(run_cli("bench accuracy " + dir.path("m.vol") + " --iso 128 --size 32 --views 1 --repeats 1 --plot " + dir.path("a.svg"))
                .exit_code,
            0);
  std::ifstream svg(dir.path("a.svg"));
  const std::string text((std::istreambuf_iterator<char>(svg)), {});
  EXPECT_EQ(text.rfind("<svg", 0), 0u);
  for (const std::string& m : methods) EXPECT_NE(text.find(m), std::string::npos) << m;
}

}  // namespace
}  // namespace matryoshka
