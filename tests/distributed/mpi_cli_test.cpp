// matryoshka-mpi end to end under mpirun, against the single-process `matryoshka render` of the
// same scene: byte-identical PNG and depth for opaque scenes, within 1/255 on >= 99.9% of pixels
// for translucent ones, for 1..8 ranks, axis and diagonal views, anisotropic spacing, zstd bricks
// and aneurism; ranks touch disjoint brick sets; failures end every rank with rank 0's message.
// Every mpirun runs under `timeout`, so a hang fails the test instead of the CI run.
#include <png.h>
#include <unistd.h>

#include <cmath>
#include <fstream>
#include <set>

#include <nlohmann/json.hpp>

#include "core/memory_cap.h"
#include "distributed/mpi_bench.h"
#include "distributed/partition.h"
#include "test_support.h"

namespace matryoshka {
namespace {

using testing::CommandResult;
using testing::run_cli;
using testing::run_command;
using testing::ScratchDirectory;

#define REQUIRE_MPIRUN() \
  if (std::string(MATRYOSHKA_MPIRUN).empty()) GTEST_SKIP() << "no mpirun (or a sanitizer build): the MPI runs are left out"

CommandResult mpirun(uint32_t ranks, const std::string& arguments) {
  const std::string root = geteuid() == 0 ? " --allow-run-as-root" : "";
  return run_command("timeout -k 5 90 " + std::string(MATRYOSHKA_MPIRUN) + root + " --oversubscribe -np " + std::to_string(ranks) +
                     " " + MATRYOSHKA_MPI_CLI + " " + arguments);
}

std::string bytes_of(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), {});
}

std::vector<uint8_t> read_png_rgba(const std::string& path) {
  png_image image{};
  image.version = PNG_IMAGE_VERSION;
  if (!png_image_begin_read_from_file(&image, path.c_str())) return {};
  image.format = PNG_FORMAT_RGBA;
  std::vector<uint8_t> pixels(PNG_IMAGE_SIZE(image));
  if (!png_image_finish_read(&image, nullptr, pixels.data(), 0, nullptr)) return {};
  return pixels;
}

void expect_ok(const CommandResult& r, const std::string& what) { ASSERT_EQ(r.exit_code, 0) << what << "\n" << r.err; }

// Partitions VOLUME for each rank count into DIR/pN.
void preprocess(const ScratchDirectory& dir, const std::string& volume, uint32_t ranks, const std::string& extra = "") {
  expect_ok(mpirun(ranks, "preprocess " + volume + " -o " + dir.path("p" + std::to_string(ranks)) + " " + extra), "preprocess");
}

struct Comparison {
  bool png_equal = false, depth_equal = false;
  double close_fraction = 0;  // pixels with every channel within 1/255
};

Comparison compare(const ScratchDirectory& dir, const std::string& volume, const std::string& tree, uint32_t ranks,
                   const std::string& scene) {
  const std::string s_png = dir.path("single.png"), s_pfm = dir.path("single.pfm");
  const std::string m_png = dir.path("mpi.png"), m_pfm = dir.path("mpi.pfm");
  const CommandResult single = run_cli("render " + volume + " --tree " + tree + " " + scene + " -o " + s_png + " --depth " + s_pfm);
  EXPECT_EQ(single.exit_code, 0) << single.err;
  const CommandResult distributed = mpirun(ranks, "render " + volume + " --trees " + dir.path("p" + std::to_string(ranks)) + " " +
                                                      scene + " -o " + m_png + " --depth " + m_pfm);
  EXPECT_EQ(distributed.exit_code, 0) << distributed.err;
  Comparison c;
  c.png_equal = bytes_of(s_png) == bytes_of(m_png) && !bytes_of(s_png).empty();
  c.depth_equal = bytes_of(s_pfm) == bytes_of(m_pfm) && !bytes_of(s_pfm).empty();
  const std::vector<uint8_t> a = read_png_rgba(s_png), b = read_png_rgba(m_png);
  if (a.size() == b.size() && !a.empty()) {
    uint64_t close = 0;
    for (size_t i = 0; i < a.size(); i += 4) {
      bool ok = true;
      for (int k = 0; k < 4; ++k) ok = ok && std::abs(int(a[i + k]) - int(b[i + k])) <= 1;
      close += ok;
    }
    c.close_fraction = double(close) / double(a.size() / 4);
  }
  return c;
}

std::string generate(const ScratchDirectory& dir, const std::string& field, const std::string& args) {
  const std::string volume = dir.path(field + ".vol");
  const CommandResult r = run_cli("generate " + field + " " + args + " -o " + volume);
  EXPECT_EQ(r.exit_code, 0) << r.err;
  const CommandResult t = run_cli("preprocess " + volume + " -o " + dir.path(field + ".tree"));
  EXPECT_EQ(t.exit_code, 0) << t.err;
  return volume;
}

// Views along the axes, the main diagonal, and two generic ones: one per rank count.
const char* const kViews[] = {"30,25", "0,0", "45,35.26439", "90,0", "200,-40", "0,90"};

TEST(MpiRender, OpaqueImagesAreByteIdenticalToSingleProcessForOneToEightRanks) {
  REQUIRE_MPIRUN();
  ScratchDirectory dir;
  const std::string volume = generate(dir, "torus", "--dims 66 57 49 --brick 16");  // 5x4x3 bricks
  int view = 0;
  for (uint32_t n : {1u, 2u, 3u, 4u, 7u, 8u}) {
    preprocess(dir, volume, n);
    const std::string scene = std::string("--iso 128 --size 96 --view ") + kViews[view++];
    const Comparison c = compare(dir, volume, dir.path("torus.tree"), n, scene);
    EXPECT_TRUE(c.png_equal) << n << " ranks, " << scene;
    EXPECT_TRUE(c.depth_equal) << n << " ranks, " << scene;
  }
}

TEST(MpiRender, TranslucentSurfacesWithinOneLevelOnAlmostEveryPixel) {
  REQUIRE_MPIRUN();
  ScratchDirectory dir;
  const std::string volume = generate(dir, "marschner-lobb", "--dims 49 49 49 --brick 8");
  const std::string surfaces = "--iso 60:0.9,0.5,0.2,0.35 --iso 128:0.2,0.6,0.9,0.5 --iso 190:0.9,0.9,0.8,0.8 --size 96";
  for (const auto& [n, view] : {std::pair{3u, "45,35.26439"}, std::pair{8u, "0,90"}}) {
    preprocess(dir, volume, n);
    const Comparison c = compare(dir, volume, dir.path("marschner-lobb.tree"), n, surfaces + " --view " + view);
    EXPECT_GE(c.close_fraction, 0.999) << n << " ranks, view " << view;
    EXPECT_TRUE(c.depth_equal) << "the first hit does not depend on the order of 'over'; " << n << " ranks, view " << view;
  }
}

// Anisotropic spacing (shading uses it), zstd bricks, and the bricks each rank read.
TEST(MpiRender, AnisotropicZstdVolumeAndDisjointBrickSets) {
  REQUIRE_MPIRUN();
  ScratchDirectory dir;
  const uint32_t X = 70, Y = 52, Z = 40;
  std::vector<uint16_t> voxels(uint64_t(X) * Y * Z);
  for (uint32_t z = 0; z < Z; ++z)
    for (uint32_t y = 0; y < Y; ++y)
      for (uint32_t x = 0; x < X; ++x) {
        const double a = std::hypot(x - 25.0, y - 26.0, (z - 20.0) * 2.5), b = std::hypot(x - 47.0, y - 24.0, (z - 18.0) * 2.5);
        voxels[(uint64_t(z) * Y + y) * X + x] = uint16_t(60000.0 / (1.0 + 0.02 * std::min(a, b) * std::min(a, b)));
      }
  const std::string raw = dir.path("two.raw"), volume = dir.path("two.vol");
  std::ofstream(raw, std::ios::binary).write(reinterpret_cast<const char*>(voxels.data()), std::streamsize(voxels.size() * 2));
  expect_ok(run_cli("import " + raw + " --format raw --dims 70 52 40 --type u16 --spacing 1 1 2.5 --brick 16 --encoding zstd -o " +
                    volume),
            "import");
  expect_ok(run_cli("preprocess " + volume + " -o " + dir.path("two.tree") + " --tree normal"), "preprocess");
  preprocess(dir, volume, 4, "--tree normal");
  for (const char* view : {"0,0", "45,35.26439"}) {
    const Comparison c = compare(dir, volume, dir.path("two.tree"), 4, std::string("--iso 20000 --size 96 --view ") + view);
    EXPECT_TRUE(c.png_equal) << view;
    EXPECT_TRUE(c.depth_equal) << view;
  }
  const CommandResult r = mpirun(4, "render " + volume + " --trees " + dir.path("p4") + " --iso 20000 --size 64 --json --brick-lists -o " +
                                        dir.path("b.png"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const nlohmann::json j = nlohmann::json::parse(r.out);
  const nlohmann::json partition = nlohmann::json::parse(bytes_of(dir.path("p4/partition.json")));
  ASSERT_EQ(j["ranks"].size(), 4u);
  std::set<uint64_t> seen;
  uint64_t bytes = 0;
  const uint64_t cx = (X - 1 + 15) / 16, cy = (Y - 1 + 15) / 16;
  for (const auto& rank : j["ranks"]) {
    const auto& block = partition["blocks"][rank["rank"].get<size_t>()];
    EXPECT_GT(rank["active_cells"].get<uint64_t>(), 0u) << "every block of this volume has surface";
    EXPECT_EQ(rank["touched_bricks"].size(), rank["bricks_touched"].get<uint64_t>());
    for (uint64_t b : rank["touched_bricks"].get<std::vector<uint64_t>>()) {
      EXPECT_TRUE(seen.insert(b).second) << "brick " << b << " touched by two ranks";
      const uint64_t bx = b % cx, by = (b / cx) % cy, bz = b / (cx * cy);
      for (int a = 0; a < 3; ++a) {
        const uint64_t c = a == 0 ? bx : a == 1 ? by : bz;
        EXPECT_GE(c, block["brick_low"][a].get<uint64_t>()) << "brick " << b << " outside rank " << rank["rank"];
        EXPECT_LT(c, block["brick_high"][a].get<uint64_t>()) << "brick " << b << " outside rank " << rank["rank"];
      }
    }
    bytes += rank["bytes_touched"].get<uint64_t>();
  }
  EXPECT_EQ(j["bytes_touched"].get<uint64_t>(), bytes);
  EXPECT_EQ(j["frames"][0]["bytes_sent"].get<uint64_t>() > 0, true);
  EXPECT_TRUE(j["frames"][0].contains("compositing_seconds"));
}

TEST(MpiRender, AneurismEqualsSingleProcess) {
  REQUIRE_MPIRUN();
  MATRYOSHKA_REQUIRE_SHARED(nhdr, "aneurism/aneurism.nhdr");
  ScratchDirectory dir;
  const std::string volume = dir.path("an.vol");
  expect_ok(run_cli("import " + nhdr + " -o " + volume), "import");
  expect_ok(run_cli("preprocess " + volume + " -o " + dir.path("an.tree")), "preprocess");
  preprocess(dir, volume, 7);
  Comparison c = compare(dir, volume, dir.path("an.tree"), 7, "--iso 56 --size 128 --view 30,25");
  EXPECT_TRUE(c.png_equal);
  EXPECT_TRUE(c.depth_equal);
  c = compare(dir, volume, dir.path("an.tree"), 7, "--iso 40:0.3,0.5,0.9,0.3 --iso 120 --size 128 --view 45,35.26439");
  EXPECT_GE(c.close_fraction, 0.999);
  EXPECT_TRUE(c.depth_equal);
}

TEST(MpiPreprocess, PartitionDirectoryAsSpecified) {
  REQUIRE_MPIRUN();
  ScratchDirectory dir;
  const std::string volume = generate(dir, "noise", "--dims 50 40 30 --brick 16");
  const CommandResult full = run_cli("preprocess " + volume + " -o " + dir.path("n.tree") + " --tree normal --json");
  ASSERT_EQ(full.exit_code, 0) << full.err;
  const CommandResult r = mpirun(3, "preprocess " + volume + " -o " + dir.path("p3") + " --tree normal --json");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const nlohmann::json p = nlohmann::json::parse(bytes_of(dir.path("p3/partition.json")));
  EXPECT_EQ(p["format"], "matryoshka-partition");
  EXPECT_EQ(p["version"], 1);
  EXPECT_EQ(p["ranks"], 3);
  EXPECT_EQ(p["volume"]["dims"], nlohmann::json({50, 40, 30}));
  EXPECT_EQ(p["nodes"].size(), 2u);
  uint64_t records = 0, cells = 0;
  for (const auto& b : p["blocks"]) {
    records += b["records"].get<uint64_t>();
    cells += b["cells"].get<uint64_t>();
    EXPECT_EQ(std::filesystem::file_size(dir.path("p3/" + b["tree"].get<std::string>())), b["tree_bytes"].get<uint64_t>());
    // Ghost file: 64-byte header, 48 bytes per part, then the voxels (u8 here).
    const std::string ghost = bytes_of(dir.path("p3/" + b["ghost"].get<std::string>()));
    ASSERT_GE(ghost.size(), 64u);
    EXPECT_EQ(ghost.substr(0, 8), "MATRYGHO");
    uint64_t parts, voxels = 0;
    std::memcpy(&parts, ghost.data() + 24, 8);
    for (uint64_t i = 0; i < parts; ++i) {
      uint32_t e[3];
      std::memcpy(e, ghost.data() + 64 + 48 * i + 32, 12);
      voxels += uint64_t(e[0]) * e[1] * e[2];
    }
    EXPECT_EQ(ghost.size(), 64 + 48 * parts + voxels);
  }
  EXPECT_EQ(cells, 49u * 39 * 29);
  // The normal tree holds a record per cell: the blocks' trees hold each cell exactly once.
  EXPECT_EQ(records, nlohmann::json::parse(full.out)["records"].get<uint64_t>());
}

// Non-zero exit, rank 0's single "matryoshka-mpi: ..." line naming `mention`.
void expect_every_rank_failed(const CommandResult& r, int code, const std::string& mention) {
  EXPECT_EQ(r.exit_code, code) << r.err;
  EXPECT_NE(r.exit_code, 124) << "timed out: a rank hung";
  size_t lines = 0;
  for (size_t at = r.err.find("matryoshka-mpi: "); at != std::string::npos; at = r.err.find("matryoshka-mpi: ", at + 1)) ++lines;
  EXPECT_EQ(lines, 1u) << "one message, from rank 0:\n" << r.err;
  EXPECT_NE(r.err.find(mention), std::string::npos) << r.err;
  EXPECT_EQ(r.out, "");
}

TEST(MpiRender, ARankThatCannotOpenItsBlockEndsEveryRank) {
  REQUIRE_MPIRUN();
  ScratchDirectory dir;
  const std::string volume = generate(dir, "sphere", "--dims 40 40 40 --brick 16");
  preprocess(dir, volume, 3);
  const std::string scene = " --iso 128 --size 32 -o " + dir.path("x.png");
  std::filesystem::rename(dir.path("p3/block-00001.tree"), dir.path("moved.tree"));
  CommandResult r = mpirun(3, "render " + volume + " --trees " + dir.path("p3") + scene);
  expect_every_rank_failed(r, 1, "rank 1: ");
  EXPECT_NE(r.err.find("block-00001.tree"), std::string::npos) << r.err;
  EXPECT_FALSE(std::filesystem::exists(dir.path("x.png")));
  std::filesystem::rename(dir.path("moved.tree"), dir.path("p3/block-00001.tree"));
  // A flipped voxel in rank 2's ghost file: its checksum catches it.
  {
    std::fstream f(dir.path("p3/block-00002.ghost"), std::ios::in | std::ios::out | std::ios::binary);
    f.seekg(-1, std::ios::end);
    char c;
    f.get(c);
    f.seekp(-1, std::ios::end);
    f.put(char(c ^ 0x40));
  }
  r = mpirun(3, "render " + volume + " --trees " + dir.path("p3") + scene);
  expect_every_rank_failed(r, 1, "rank 2: ");
  EXPECT_NE(r.err.find("data_crc"), std::string::npos) << r.err;
  EXPECT_FALSE(std::filesystem::exists(dir.path("x.png")));
}

TEST(MpiRender, APartitionForNRanksRefusesOtherRankCounts) {
  REQUIRE_MPIRUN();
  ScratchDirectory dir;
  const std::string volume = generate(dir, "sphere", "--dims 40 40 40 --brick 16");
  preprocess(dir, volume, 3);
  for (uint32_t m : {2u, 4u}) {
    const CommandResult r = mpirun(m, "render " + volume + " --trees " + dir.path("p3") + " --iso 128 --size 32 -o " + dir.path("x.png"));
    expect_every_rank_failed(r, 2, "built for 3 ranks, but this run has " + std::to_string(m));
  }
  EXPECT_FALSE(std::filesystem::exists(dir.path("x.png")));
}

// Largest "peak ... (N bytes)" the capped ranks reported on stderr.

// Each rank in its own memory cgroup: M/N, M being what the single-process render of the scene
// peaks at (measured here in a cgroup too), plus F, what a rank of the same job peaks at on an
// empty scene (MPI, libraries, frame buffers: memory that does not divide by N). The distributed
// render fits and draws the very same image.
TEST(MpiRender, UnderAMemoryCapOfMOverNPerRank) {
  REQUIRE_MPIRUN();
  std::string why;
  if (!memory_cap_available(&why)) GTEST_SKIP() << "no memory cgroup: " << why;
  ScratchDirectory dir;
  const std::string volume = generate(dir, "marschner-lobb", "--dims 192 192 192 --brick 16");
  preprocess(dir, volume, 4);
  drop_page_cache(volume);
  MemoryCapOptions options;
  options.stdout_path = dir.path("single.out");
  options.stderr_path = dir.path("single.err");
  const MemoryCapResult single = run_with_memory_cap(
      {MATRYOSHKA_CLI, "render", volume, "--tree", dir.path("marschner-lobb.tree"), "--iso", "128", "--size", "128", "--view", "30,25",
       "--threads", "1", "-o", dir.path("single.png")},
      options);
  ASSERT_TRUE(single.succeeded()) << bytes_of(dir.path("single.err"));
  const std::string job = "render " + volume + " --trees " + dir.path("p4") + " --size 128 --view 30,25 --threads 1";
  const CommandResult empty = mpirun(4, job + " --iso 1000 --memory-cap 1073741824 -o " + dir.path("empty.png"));
  ASSERT_EQ(empty.exit_code, 0) << empty.err;
  const uint64_t fixed = largest_rank_peak(empty.err);
  ASSERT_GT(fixed, 0u) << empty.err;
  const uint64_t cap = single.peak_bytes / 4 + fixed;
  drop_page_cache(volume);
  const CommandResult r = mpirun(4, job + " --iso 128 --memory-cap " + std::to_string(cap) + " -o " + dir.path("capped.png"));
  ASSERT_EQ(r.exit_code, 0) << "single process peak " << single.peak_bytes << ", cap per rank " << cap << "\n" << r.err;
  EXPECT_EQ(largest_rank_peak(r.err) > 0, true) << r.err;
  EXPECT_EQ(bytes_of(dir.path("capped.png")), bytes_of(dir.path("single.png")));
  std::printf("single process peak M = %.2f MiB; rank fixed F = %.2f MiB; cap M/4 + F = %.2f MiB; ranks peaked at %.2f MiB\n",
              single.peak_bytes / 1048576.0, fixed / 1048576.0, cap / 1048576.0, largest_rank_peak(r.err) / 1048576.0);
}

// The split balanced on active cells (preprocess --balance active) of an object off the centre:
// its blocks are not the cell split's, each block's weight in partition.json is the active cells
// that rank's render reports, the weights sum to the whole tree's query counts, and the images
// are byte-identical to the single process.
TEST(MpiRender, ActiveBalancedSplitIsByteIdentical) {
  REQUIRE_MPIRUN();
  ScratchDirectory dir;
  const uint32_t X = 66, Y = 57, Z = 49;
  std::vector<uint8_t> voxels(uint64_t(X) * Y * Z);
  for (uint32_t z = 0; z < Z; ++z)
    for (uint32_t y = 0; y < Y; ++y)
      for (uint32_t x = 0; x < X; ++x)
        voxels[(uint64_t(z) * Y + y) * X + x] = uint8_t(std::clamp(255.0 - 9.0 * std::hypot(x - 14.0, y - 15.0, z - 12.0), 0.0, 255.0));
  const std::string raw = dir.path("blob.raw"), volume = dir.path("blob.vol"), tree = dir.path("blob.tree");
  std::ofstream(raw, std::ios::binary).write(reinterpret_cast<const char*>(voxels.data()), std::streamsize(voxels.size()));
  expect_ok(run_cli("import " + raw + " --format raw --dims 66 57 49 --type u8 --brick 8 -o " + volume), "import");
  expect_ok(run_cli("preprocess " + volume + " -o " + tree), "preprocess");
  const CommandResult query = run_cli("query " + tree + " --volume " + volume + " --isovalue 128 --isovalue 40 --json");
  expect_ok(query, "query");
  uint64_t whole = 0;
  const nlohmann::json counts = nlohmann::json::parse(query.out);
  for (const auto& q : counts["queries"]) whole += q["active_cells"].get<uint64_t>();
  ASSERT_GT(whole, 0u);
  for (const auto& [n, view] : {std::pair{3u, "45,35.26439"}, std::pair{7u, "200,-40"}}) {
    preprocess(dir, volume, n, "--balance active --balance-iso 128,40");
    std::ifstream in(dir.path("p" + std::to_string(n)) + "/partition.json");
    const nlohmann::json pj = nlohmann::json::parse(in);
    EXPECT_EQ(pj["balance"], "active");
    EXPECT_EQ(pj["balance_isovalues"], nlohmann::json::array({128, 40}));
    const Partition p = Partition::from_json(pj, "partition.json");
    const Partition cells = split_bricks(BrickGrid(p.dims, p.brick_edge), n);
    bool differs = false;
    for (uint32_t r = 0; r < n; ++r) differs = differs || p.blocks[r].low != cells.blocks[r].low || p.blocks[r].high != cells.blocks[r].high;
    EXPECT_TRUE(differs) << n << " ranks: the active split is the cell split here, so this test shows nothing";
    const std::string scene = std::string("--iso 128 --iso 40:0.5,0.7,0.9,1 --size 96 --view ") + view;
    const CommandResult single = run_cli("render " + volume + " --tree " + tree + " " + scene + " -o " + dir.path("s.png") +
                                         " --depth " + dir.path("s.pfm"));
    expect_ok(single, "single render");
    const CommandResult r = mpirun(n, "render " + volume + " --trees " + dir.path("p" + std::to_string(n)) + " " + scene + " --json -o " +
                                          dir.path("m.png") + " --depth " + dir.path("m.pfm"));
    expect_ok(r, "mpi render");
    EXPECT_EQ(bytes_of(dir.path("m.png")), bytes_of(dir.path("s.png"))) << n << " ranks";
    EXPECT_EQ(bytes_of(dir.path("m.pfm")), bytes_of(dir.path("s.pfm"))) << n << " ranks";
    const nlohmann::json report = nlohmann::json::parse(r.out);
    uint64_t sum = 0;
    for (uint32_t k = 0; k < n; ++k) {
      EXPECT_EQ(report["ranks"][k]["active_cells"].get<uint64_t>(), p.block_weights[k]) << "rank " << k;
      sum += p.block_weights[k];
    }
    EXPECT_EQ(sum, whole);
  }
}

}  // namespace
}  // namespace matryoshka
