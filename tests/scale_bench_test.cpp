// `matryoshka bench scale` at a small size: every step completes under a 64 MiB cap, reports its
// numbers, and the capped renders equal the uncapped ones byte for byte.
#include <filesystem>
#include <fstream>
#include <sstream>

#include <nlohmann/json.hpp>

#include "core/memory_cap.h"
#include "test_support.h"

namespace matryoshka {
namespace {

TEST(ScaleBench, SmallRunFitsAndMatches) {
  testing::ScratchDirectory scratch;
  const std::string json_path = scratch.path("scale.json"), keep = scratch.path("files");
  const auto r = testing::run_cli("bench scale --dims 96 96 96 --budget 67108864 --size 128 --views 2 --keep " + keep +
                                  " --json " + json_path);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.out.find("images_identical: true"), std::string::npos) << r.out;
  std::ifstream in(json_path);
  const nlohmann::json j = nlohmann::json::parse(in);
  std::string why;
  const bool capped = memory_cap_available(&why);
  EXPECT_EQ(j["capped"].get<bool>(), capped);
  EXPECT_TRUE(j["images_identical"].get<bool>()) << j["images"].dump(2);
  if (capped) {
    EXPECT_TRUE(j["all_steps_fit"].get<bool>()) << j["steps"].dump(2);
  } else {
    std::fprintf(stderr, "note: ran uncapped: %s\n", why.c_str());
  }
  const auto& steps = j["steps"];
  ASSERT_EQ(steps.size(), 5u);  // generate, preprocess, query, render x2
  const char* names[] = {"generate", "preprocess", "query", "render", "render"};
  for (size_t i = 0; i < steps.size(); ++i) {
    const auto& s = steps[i];
    EXPECT_EQ(s["step"].get<std::string>().rfind(names[i], 0), 0u) << s.dump(2);
    const auto& cap = s["cap"];
    EXPECT_TRUE(cap["exited"].get<bool>()) << s.dump(2);
    EXPECT_EQ(cap["exit_code"].get<int>(), 0) << s.dump(2);
    EXPECT_GT(cap["seconds"].get<double>(), 0) << s.dump(2);
    EXPECT_GT(s["throughput"].get<double>(), 0) << s.dump(2);
    if (capped) {
      EXPECT_GT(cap["peak_bytes"].get<uint64_t>(), 0u) << s.dump(2);
      EXPECT_LE(cap["peak_bytes"].get<uint64_t>(), 67108864u) << s.dump(2);
      EXPECT_FALSE(cap["oom_killed"].get<bool>());
    }
    EXPECT_TRUE(cap.contains("rchar") && cap.contains("wchar") && cap.contains("read_bytes")) << s.dump(2);
  }
  EXPECT_GT(steps[0]["cap"]["wchar"].get<uint64_t>(), 96u * 96 * 96);      // generate wrote the volume
  EXPECT_GT(steps[0]["disk_bytes"].get<uint64_t>(), 96u * 96 * 96);
  EXPECT_GT(steps[1]["disk_bytes"].get<uint64_t>(), 0u);                   // the tree
  EXPECT_GT(steps[1]["report"]["bytes_read"].get<uint64_t>(), 96u * 96 * 96);
  ASSERT_EQ(j["images"].size(), 2u);
  for (const auto& img : j["images"]) {
    EXPECT_GT(img["active_cells"].get<uint64_t>(), 0u) << img.dump(2);
    EXPECT_EQ(img["differing_pixels"].get<int64_t>(), 0);
  }
}

// The CI target: a 1024^3 u8 volume (1 GiB, 1.2 GB with brick aprons) generated,
// preprocessed (compact tree), queried and rendered with every step under a 256 MiB cap on heap
// and page cache together, and the capped images equal to the uncapped ones byte for byte.
TEST(ScaleBench, GigavoxelVolumeUnderA256MiBCap) {
  std::string why;
  if (!memory_cap_available(&why)) GTEST_SKIP() << "no memory cgroup can be made here: " << why;
  const auto space = std::filesystem::space(std::filesystem::temp_directory_path());
  if (space.available < (3ull << 30)) GTEST_SKIP() << "needs 3 GiB free in " << std::filesystem::temp_directory_path();
  testing::ScratchDirectory scratch;
  const std::string json_path = scratch.path("scale.json");
  const auto r = testing::run_cli("bench scale --dims 1024 1024 1024 --field sphere --budget 268435456 --size 256 --views 2 --json " +
                                  json_path);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::ifstream in(json_path);
  const nlohmann::json j = nlohmann::json::parse(in);
  EXPECT_TRUE(j["capped"].get<bool>());
  EXPECT_TRUE(j["all_steps_fit"].get<bool>()) << j["steps"].dump(2);
  EXPECT_TRUE(j["images_identical"].get<bool>()) << j["images"].dump(2);
  EXPECT_EQ(j["tree"].get<std::string>(), "compact");
  for (const auto& s : j["steps"]) {
    EXPECT_LE(s["cap"]["peak_bytes"].get<uint64_t>(), 268435456u) << s.dump(2);
    EXPECT_FALSE(s["cap"]["oom_killed"].get<bool>()) << s.dump(2);
  }
  EXPECT_LT(j["steps"][1]["disk_bytes"].get<uint64_t>(), 1073741824u / 10) << "compact index: far below 0.1 byte a cell";
  for (const auto& img : j["images"]) EXPECT_GT(img["active_cells"].get<uint64_t>(), 100000u) << img.dump(2);
}

TEST(ScaleBench, RefusesBadArguments) {
  EXPECT_EQ(testing::run_cli("bench scale --dims 1 96 96 --budget 67108864").exit_code, 2);
  EXPECT_EQ(testing::run_cli("bench scale --dims 96 96 96 --budget 1000").exit_code, 2);
  EXPECT_EQ(testing::run_cli("bench scale --dims 96 96 96 --budget 67108864 --isovalues 300").exit_code, 2);
}

}  // namespace
}  // namespace matryoshka
