// The viewer's server run as a user runs it (the CLI), inside a memory cgroup smaller than the
// volume: a full-resolution frame equals `matryoshka render`'s PNG byte for byte, and the server
// stops by itself once idle (--exit-when-idle).
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <chrono>
#include <fstream>
#include <iterator>
#include <regex>
#include <thread>

#include "core/memory_cap.h"
#include "generate/procedural.h"
#include "test_support.h"
#include "tree/tree_build.h"
#include "volume/volume.h"

namespace matryoshka {
namespace {

constexpr uint64_t kMiB = 1ull << 20;

// A plain HTTP/1.1 GET on 127.0.0.1 (Connection: close); returns status and body.
std::pair<int, std::string> http_get(int port, const std::string& path) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(uint16_t(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    ::close(fd);
    return {-1, ""};
  }
  const std::string request = "GET " + path + " HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n";
  ::send(fd, request.data(), request.size(), 0);
  std::string response;
  char buffer[65536];
  for (ssize_t n; (n = ::recv(fd, buffer, sizeof buffer, 0)) > 0;) response.append(buffer, size_t(n));
  ::close(fd);
  const size_t end = response.find("\r\n\r\n");
  if (response.size() < 12 || end == std::string::npos) return {-1, response};
  return {std::stoi(response.substr(9, 3)), response.substr(end + 4)};
}

std::string read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

TEST(ViewServer, ServesExactFramesUnderAMemoryCapSmallerThanTheVolume) {
  std::string why;
  if (!memory_cap_available(&why)) GTEST_SKIP() << "no memory cgroup: " << why;
  testing::ScratchDirectory dir;
  GenerateOptions g;
  g.field = Field::sphere;
  g.dims = {512, 512, 512};  // 128 MiB of voxels, the cap is 64 MiB
  generate_volume(dir.path("s.vol"), g);
  {
    Volume volume(dir.path("s.vol"));
    TreeBuildOptions o;
    o.variant = TreeVariant::compact;
    o.show_progress = false;
    build_tree(volume, dir.path("s.tree"), o);
  }
  const auto cli = testing::run_cli("render " + dir.path("s.vol") + " --iso 128 --size 384 -o " + dir.path("cli.png"));
  ASSERT_EQ(cli.exit_code, 0) << cli.err;
  drop_page_cache(dir.path("s.vol"));

  MemoryCapOptions cap;
  cap.limit_bytes = 64 * kMiB;
  cap.stdout_path = dir.path("view.out");
  cap.stderr_path = dir.path("view.err");
  MemoryCapResult result;
  std::thread server([&] {
    result = run_with_memory_cap({MATRYOSHKA_CLI, "view", dir.path("s.vol"), "--port", "0", "--iso", "128",
                                  "--exit-when-idle", "2"},
                                 cap);
  });
  std::smatch m;
  std::string out;
  const std::regex line(R"(matryoshka view: http://127\.0\.0\.1:(\d+)/\?token=([0-9a-f]+)\n)");
  for (int i = 0; i < 300 && !std::regex_search(out, m, line); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    out = read_file(dir.path("view.out"));
  }
  ASSERT_TRUE(std::regex_search(out, m, line)) << "no URL line; stderr: " << read_file(dir.path("view.err"));
  const int port = std::stoi(m[1]);
  const std::string token = m[2];
  EXPECT_EQ(http_get(port, "/frame.png").first, 403);
  const auto [status, body] = http_get(port, "/frame.png?token=" + token + "&state=%7B%22width%22:384,%22height%22:384%7D");
  EXPECT_EQ(status, 200) << body;
  EXPECT_TRUE(body == read_file(dir.path("cli.png"))) << "frame differs from matryoshka render's PNG";
  server.join();  // --exit-when-idle: the server stops 2 s after the last request
  EXPECT_TRUE(result.succeeded()) << read_file(dir.path("view.err"));
  EXPECT_FALSE(result.oom_killed);
  EXPECT_LE(result.peak_bytes, cap.limit_bytes);
}

}  // namespace
}  // namespace matryoshka
