// The volume commands end to end: `generate`, `import` and `info` through the real binary. Bad
// input must exit 1 or 2 with exactly one line on stderr naming the file, and leave no output
// file or temporary behind; an interrupted write must clean up after itself.
#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "../test_support.h"

extern char** environ;

namespace matryoshka {
namespace {

using testing::CommandResult;
using testing::run_cli;
using testing::ScratchDirectory;
namespace fs = std::filesystem;

std::vector<std::string> entries(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  return names;
}
std::vector<uint8_t> read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<uint8_t>(std::istreambuf_iterator<char>(in), {});
}
void write_bytes(const std::string& path, const std::vector<uint8_t>& b, size_t n = size_t(-1)) {
  std::ofstream(path, std::ios::binary | std::ios::trunc)
      .write(reinterpret_cast<const char*>(b.data()), std::streamsize(std::min(n, b.size())));
}

// Exit 1 or 2, nothing on stdout, one line "matryoshka: ..." on stderr that mentions `mention`.
void expect_clean_failure(const CommandResult& r, const std::string& mention, const std::string& what) {
  EXPECT_TRUE(r.exit_code == 1 || r.exit_code == 2) << what << ": exit " << r.exit_code << " " << r.err;
  EXPECT_EQ(r.out, "") << what;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << what << ": " << r.err;
  EXPECT_EQ(r.err.rfind("matryoshka: ", 0), 0u) << what << ": " << r.err;
  EXPECT_NE(r.err.find(mention), std::string::npos) << what << ": stderr does not name " << mention << ": " << r.err;
}

std::string generate_small(const ScratchDirectory& dir, const std::string& name, const std::string& extra = "") {
  const std::string path = dir.path(name);
  const CommandResult r = run_cli("generate sphere --dims 9 7 5 --brick 4 --type u16 " + extra + " -o " + path);
  EXPECT_EQ(r.exit_code, 0) << r.err;
  return path;
}

uint64_t le(const std::vector<uint8_t>& b, size_t at, int bytes) {
  uint64_t v = 0;
  for (int i = bytes - 1; i >= 0; --i) v = (v << 8) | b[at + i];
  return v;
}

}  // namespace

TEST(VolumeCli, GenerateThenInfoJson) {
  ScratchDirectory dir;
  const std::string path = generate_small(dir, "s.vol");
  const CommandResult r = run_cli("info " + path + " --json");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["kind"], "volume");
  EXPECT_EQ(j["dims"], nlohmann::json::array({9, 7, 5}));
  EXPECT_EQ(j["type"], "u16");
  EXPECT_EQ(j["brick_edge"], 4);
  EXPECT_EQ(j["bricks"], 2 * 2 * 1);
  EXPECT_EQ(j["format_version"], "1.0");
  EXPECT_EQ(j["min"], 0.0);
  EXPECT_EQ(j["bytes"], fs::file_size(path));
  EXPECT_EQ(entries(dir.root()), std::vector<std::string>{"s.vol"});
}

TEST(VolumeCli, AneurismImportInfo) {
  MATRYOSHKA_REQUIRE_SHARED(input, "aneurism/aneurism.nhdr");
  ScratchDirectory dir;
  const std::string out = dir.path("aneurism.vol");
  const CommandResult imported = run_cli("import " + input + " -o " + out + " --json");
  ASSERT_EQ(imported.exit_code, 0) << imported.err;
  const auto report = nlohmann::json::parse(imported.out);
  EXPECT_EQ(report["format"], "nrrd");
  const CommandResult r = run_cli("info " + out + " --json");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["dims"], nlohmann::json::array({256, 256, 256}));
  EXPECT_EQ(j["min"], 0.0);
  EXPECT_EQ(j["max"], 255.0);
  EXPECT_EQ(j["type"], "u8");
  EXPECT_EQ(j["voxels"], 16777216);
  EXPECT_EQ(run_cli("info " + out + " --verify --json").exit_code, 0);
}

TEST(VolumeCli, InfoOnBadVolumesFailsWithOneLineNamingTheFile) {
  ScratchDirectory dir;
  const std::string good_path = generate_small(dir, "good.vol");
  const auto good = read_bytes(good_path);
  const uint64_t table = le(good, 128, 8);
  struct Case {
    std::string what;
    std::vector<uint8_t> bytes;
    std::string field;
  };
  std::vector<Case> cases;
  for (size_t at : {0, 7, 8, 12, 16, 20, 24, 48, 96, 120, 128, 136, 144, 148, 152, 168, 176, 251, 252, 255}) {
    auto b = good;
    b[at] ^= 0x40;
    cases.push_back({"header byte " + std::to_string(at), b, ""});
  }
  {
    auto b = good;
    b[table + 3] ^= 1;
    cases.push_back({"brick table byte", b, "brick_table_crc"});
  }
  for (size_t n : {size_t(0), size_t(3), size_t(8), size_t(100), size_t(255), size_t(256), size_t(4096), size_t(table),
                   good.size() - 1})
    cases.push_back({"truncated at " + std::to_string(n), std::vector<uint8_t>(good.begin(), good.begin() + n), ""});
  cases.push_back({"text file", std::vector<uint8_t>(300, 'z'), "not a Matryoshka volume"});
  for (const Case& c : cases) {
    const std::string path = dir.path("bad.vol");
    write_bytes(path, c.bytes);
    const CommandResult r = run_cli("info " + path + " --json");
    expect_clean_failure(r, path, c.what);
    if (!c.field.empty()) {
      EXPECT_NE(r.err.find(c.field), std::string::npos) << r.err;
    }
  }
  expect_clean_failure(run_cli("info " + dir.path("missing.vol") + " --json"), dir.path("missing.vol"), "missing");
}

TEST(VolumeCli, BrickCorruptionIsFoundByVerify) {
  ScratchDirectory dir;
  const std::string path = generate_small(dir, "v.vol");
  auto b = read_bytes(path);
  const uint64_t table = le(b, 128, 8);
  b[le(b, table + 48, 8)] ^= 0xFF;  // first byte of brick 1
  write_bytes(path, b);
  EXPECT_EQ(run_cli("info " + path + " --json").exit_code, 0);  // header and table are fine; bricks are checked lazily
  const CommandResult r = run_cli("info " + path + " --verify --json");
  expect_clean_failure(r, path, "verify");
  EXPECT_NE(r.err.find("brick[1].crc"), std::string::npos) << r.err;
}

TEST(VolumeCli, BadImportsFailCleanlyAndLeaveNoFiles) {
  ScratchDirectory in, out;
  {
    std::ofstream(in.path("k.raw"), std::ios::binary) << std::string(1000, 'k');
  }
  const std::string target = out.path("o.vol");
  struct Case {
    std::string what, arguments, mention;
  };
  const std::vector<Case> cases = {
      {"missing input", "import " + in.path("nope.raw") + " -o " + target + " --dims 2 2 2 --type u8", in.path("nope.raw")},
      {"dims too big", "import " + in.path("k.raw") + " -o " + target + " --dims 10 10 11 --type u8", in.path("k.raw")},
      {"dims too small", "import " + in.path("k.raw") + " -o " + target + " --dims 10 10 9 --type u8", in.path("k.raw")},
      {"type too wide", "import " + in.path("k.raw") + " -o " + target + " --dims 10 10 10 --type f32", in.path("k.raw")},
      {"unknown type", "import " + in.path("k.raw") + " -o " + target + " --dims 10 10 10 --type u24", "u24"},
      {"unknown encoding", "import " + in.path("k.raw") + " -o " + target + " --dims 10 10 10 --type u8 --encoding lz4", "lz4"},
      {"bad brick edge", "import " + in.path("k.raw") + " -o " + target + " --dims 10 10 10 --type u8 --brick 48", target},
      {"output dir missing", "import " + in.path("k.raw") + " -o " + out.path("no/o.vol") + " --dims 10 10 10 --type u8",
       out.path("no/o.vol")},
      {"unknown field", "generate cube -o " + target, "cube"},
  };
  for (const Case& c : cases) {
    expect_clean_failure(run_cli(c.arguments), c.mention, c.what);
    EXPECT_TRUE(entries(out.root()).empty()) << c.what;
  }
  EXPECT_EQ(run_cli("import " + in.path("k.raw") + " -o " + target + " --dims 10 10 10 --type u8").exit_code, 0);
  EXPECT_EQ(entries(out.root()), std::vector<std::string>{"o.vol"});
}

TEST(VolumeCli, TruncatedGzipNrrdFailsCleanlyAndLeavesNoFiles) {
  ScratchDirectory in, out;
  std::vector<uint8_t> v(64 * 64 * 16);
  uint32_t s = 7;
  for (auto& x : v) x = uint8_t((s = s * 1664525u + 1013904223u) >> 24);
  {
    gzFile f = gzopen(in.path("v.raw.gz").c_str(), "wb");
    ASSERT_NE(f, nullptr);
    gzwrite(f, v.data(), unsigned(v.size()));
    gzclose(f);
  }
  std::ofstream(in.path("v.nhdr")) << "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 64 64 16\nencoding: gzip\ndata file: v.raw.gz\n";
  const auto gz = read_bytes(in.path("v.raw.gz"));
  ASSERT_EQ(run_cli("import " + in.path("v.nhdr") + " -o " + out.path("ok.vol")).exit_code, 0);
  fs::remove(out.path("ok.vol"));
  for (size_t n : {gz.size() / 2, gz.size() - 4}) {
    write_bytes(in.path("v.raw.gz"), gz, n);
    expect_clean_failure(run_cli("import " + in.path("v.nhdr") + " -o " + out.path("v.vol")), in.path("v.raw.gz"),
                         "gzip cut at " + std::to_string(n));
    EXPECT_TRUE(entries(out.root()).empty());
  }
}

TEST(VolumeCli, TruncatedAneurismGzipFailsCleanly) {
  MATRYOSHKA_REQUIRE_SHARED(input, "aneurism/aneurism.raw.gz");
  ScratchDirectory in, out;
  const auto gz = read_bytes(input);
  write_bytes(in.path("aneurism.raw.gz"), gz, gz.size() * 2 / 3);
  fs::copy_file(fs::path(input).parent_path() / "aneurism.nhdr", in.path("aneurism.nhdr"));
  expect_clean_failure(run_cli("import " + in.path("aneurism.nhdr") + " -o " + out.path("a.vol")),
                       in.path("aneurism.raw.gz"), "truncated aneurism");
  EXPECT_TRUE(entries(out.root()).empty());
}

TEST(VolumeCli, InterruptedGenerateRemovesItsTemporary) {
  ScratchDirectory out;
  const std::string target = out.path("big.vol");
  const std::string cli = MATRYOSHKA_CLI;
  std::vector<std::string> args = {cli, "generate", "noise", "--dims", "512", "512", "512", "--threads", "1", "-o", target};
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, 2, "/dev/null", O_WRONLY, 0);
  pid_t pid = -1;
  ASSERT_EQ(posix_spawn(&pid, cli.c_str(), &actions, nullptr, argv.data(), environ), 0);
  posix_spawn_file_actions_destroy(&actions);
  // Wait for the temporary to be open (the writer creates it before any voxel is computed): an
  // unnamed O_TMPFILE file shows only as an open descriptor into the directory, a named one also
  // as a directory entry.
  auto temporary_open = [&] {
    std::error_code ec;
    for (const auto& fd : fs::directory_iterator("/proc/" + std::to_string(pid) + "/fd", ec)) {
      const std::string link = fs::read_symlink(fd.path(), ec).string();
      if (!ec && link.rfind(out.root().string() + "/", 0) == 0) return true;
    }
    return !entries(out.root()).empty();
  };
  bool seen = false;
  for (int i = 0; i < 4000 && !seen; ++i) {
    seen = temporary_open();
    if (!seen) std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  EXPECT_TRUE(seen);
  EXPECT_FALSE(fs::exists(target));
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  ASSERT_EQ(::kill(pid, SIGINT), 0);
  int status = 0;
  ASSERT_EQ(::waitpid(pid, &status, 0), pid);
  ASSERT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 130);
  EXPECT_TRUE(entries(out.root()).empty());
}

}  // namespace matryoshka
