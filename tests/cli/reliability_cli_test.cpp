// Hostile sizes through the real binary (issue 14): every one is refused before anything is
// written or allocated, with both numbers in the message; and `render --json` names the tree it
// used.
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "../test_support.h"

namespace matryoshka {
namespace {

using testing::CommandResult;
using testing::run_cli;
using testing::ScratchDirectory;
namespace fs = std::filesystem;

size_t entry_count(const fs::path& dir) { return size_t(std::distance(fs::directory_iterator(dir), fs::directory_iterator())); }

void expect_refused(const CommandResult& r, int code, const std::vector<std::string>& mentions, const std::string& what) {
  EXPECT_EQ(r.exit_code, code) << what << ": " << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << what << ": " << r.err;
  for (const std::string& m : mentions) EXPECT_NE(r.err.find(m), std::string::npos) << what << ": no '" << m << "' in " << r.err;
}

TEST(ReliabilityCli, HostileSizesAreRefusedBeforeWriting) {
  ScratchDirectory dir;
  // 10^15 voxels: 1 PB on a disk of tens of GB.
  expect_refused(run_cli("generate noise --dims 100000 100000 100000 -o " + dir.path("g.vol")), 1,
                 {"g.vol", "needs 1126464843750000 bytes (1.1 PB)", "bytes (", "free", "--bbox"}, "generate 10^15 voxels");
  // Raw --dims far beyond the disk (a .gz input has no length to check against first).
  {
    const std::string gz = dir.path("in.raw.gz");
    std::ofstream(gz, std::ios::binary) << std::string("\x1f\x8b\x08\x00\x00\x00\x00\x00\x00\x03\x03\x00\x00\x00\x00\x00\x00\x00\x00\x00", 20);
    expect_refused(run_cli("import " + gz + " --format raw --dims 2147483647 2147483647 2 --type u8 -o " + dir.path("r.vol")), 1,
                   {"in.raw.gz", "9223372028264841218 bytes"}, "raw --dims 2^31 x 2^31 x 2");
    expect_refused(run_cli("import " + gz + " --format raw --dims 2147483647 2147483647 2 --type f64 -o " + dir.path("r.vol")), 1,
                   {"in.raw.gz", "more than 2^64 bytes"}, "raw --dims 2^31 x 2^31 x 2 f64");
  }
  EXPECT_EQ(entry_count(dir.root()), 1u);  // only the input
  const CommandResult g = run_cli("generate sphere --dims 16 16 16 -o " + dir.path("s.vol"));
  ASSERT_EQ(g.exit_code, 0) << g.err;
  ASSERT_EQ(run_cli("preprocess " + dir.path("s.vol") + " -o " + dir.path("s.tree")).exit_code, 0);
  // Render outputs against a small disk (MATRYOSHKA_FREE_DISK_BYTES simulates it): the 4096^2 PNG
  // can take up to 64 MiB, the PFM exactly 64 MiB.
  ::setenv("MATRYOSHKA_FREE_DISK_BYTES", "1000000", 1);
  expect_refused(run_cli("render " + dir.path("s.vol") + " --iso 100 --size 4096 -o " + dir.path("big.png")), 1,
                 {"big.png", "the PNG image needs", "1000000 bytes (1.0 MB) free", "--size"}, "render PNG");
  expect_refused(run_cli("render " + dir.path("s.vol") + " --iso 100 -o " + dir.path("ok.png") +
                         " --depth " + dir.path("d.pfm") + " --size 4096"),
                 1, {"d.pfm", "PFM depth image needs 67108928 bytes"}, "render PFM");
  ::unsetenv("MATRYOSHKA_FREE_DISK_BYTES");
  expect_refused(run_cli("render " + dir.path("s.vol") + " --iso 100 --size 16 --orbit 4000000000 -o " + dir.path("o.png")), 2,
                 {"--orbit 4000000000", "at most 100000"}, "render --orbit 4e9");
  expect_refused(run_cli("render " + dir.path("s.vol") + " --iso 100 --size 100000 -o " + dir.path("o.png")), 2,
                 {"100000"}, "render --size 100000");
  EXPECT_FALSE(fs::exists(dir.path("big.png")) || fs::exists(dir.path("d.pfm")) || fs::exists(dir.path("o.png")));
}

TEST(ReliabilityCli, RenderJsonNamesTheTreeItUsed) {
  ScratchDirectory dir;
  ASSERT_EQ(run_cli("generate sphere --dims 16 16 16 -o " + dir.path("s.vol")).exit_code, 0);
  ASSERT_EQ(run_cli("preprocess " + dir.path("s.vol") + " -o " + dir.path("s.tree")).exit_code, 0);
  const CommandResult r = run_cli("render " + dir.path("s.vol") + " --iso 100 --size 32 --json -o " + dir.path("s.png"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(nlohmann::json::parse(r.out)["tree"], dir.path("s.tree"));  // found beside the volume
}

}  // namespace
}  // namespace matryoshka
