// The projected-cube hull on hostile cameras, and the crafted volume of issue 14 (a subnormal
// spacing that used to overflow the hull's arrays in the renderer): refused by the reader and by
// the CLI, with the field named.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <random>
#include <vector>

#include "core/error.h"
#include "generate/procedural.h"
#include "render/camera.h"
#include "render/cube_hull.h"
#include "render/render_session.h"
#include "test_support.h"
#include "tree/tree_build.h"
#include "volume/volume.h"

namespace matryoshka {
namespace {

using testing::ScratchDirectory;
using testing::reference_crc32;

// Every hull vertex lies on the bounding rectangle or inside it, the count is within 0..8, and
// all of it is finite.
void expect_sane(const CubeHull& h, const std::string& label) {
  ASSERT_GE(h.n, 0) << label;
  ASSERT_LE(h.n, 8) << label;
  for (int i = 0; i < h.n; ++i) {
    EXPECT_TRUE(std::isfinite(h.a[i]) && std::isfinite(h.b[i])) << label;
    EXPECT_TRUE(h.a[i] >= h.min_a && h.a[i] <= h.max_a && h.b[i] >= h.min_b && h.b[i] <= h.max_b) << label;
  }
}

TEST(CubeHull, HexagonOfTheDiagonalViewAndSquareOfTheAxisView) {
  CameraSpec spec;
  spec.direction = Vec3{1, 1, 1};
  spec.width = spec.height = 64;
  const CubeHull diagonal = project_unit_cube(make_camera(spec, {10, 10, 10}, {1, 1, 1}));
  expect_sane(diagonal, "diagonal");
  EXPECT_EQ(diagonal.n, 6);  // the cube seen along its diagonal is a regular hexagon
  spec.direction = Vec3{0, 0, 1};
  const CubeHull axis = project_unit_cube(make_camera(spec, {10, 10, 10}, {1, 1, 1}));
  expect_sane(axis, "axis");
  EXPECT_EQ(axis.n, 4);  // the four corners of each face coincide pairwise
}

TEST(CubeHull, HostileScreenVectorsNeverOverflowTheHull) {
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  const double values[] = {0, 1, -1, 1e-313, -1e-313, 1e-160, 1e160, 1e300, -1e300, 1.7e308, inf, -inf, nan, 3.5, -0.25};
  std::mt19937_64 random(14);
  std::uniform_int_distribution<size_t> pick(0, std::size(values) - 1);
  std::uniform_real_distribution<double> real(-2, 2);
  for (int round = 0; round < 200000; ++round) {
    Camera c;
    double* fields[6] = {&c.screen_x.x, &c.screen_x.y, &c.screen_x.z, &c.screen_y.x, &c.screen_y.y, &c.screen_y.z};
    for (double* f : fields) *f = (round & 1) ? values[pick(random)] : real(random);
    if (round % 3 == 0) c.screen_y = c.screen_x * values[pick(random)];  // collinear projections
    const CubeHull h = project_unit_cube(c);
    expect_sane(h, "round " + std::to_string(round));
    bool finite = true;
    for (int k = 0; k < 8; ++k) {
      const Vec3 o{double(k & 1), double((k >> 1) & 1), double(k >> 2)};
      finite = finite && std::isfinite(dot(c.screen_x, o)) && std::isfinite(dot(c.screen_y, o));
    }
    if (!finite) {
      EXPECT_EQ(h.n, 0) << "round " << round << ": a corner projects to NaN or infinity";
    } else {
      EXPECT_GE(h.n, 1) << "round " << round;
    }
    if (::testing::Test::HasFailure()) break;
  }
}

TEST(CubeHull, CameraForADegenerateSpacingIsAnErrorNotANonFiniteBasis) {
  CameraSpec spec;
  spec.width = spec.height = 32;
  // make_camera is also reached with spacings no reader accepts (library callers): it must refuse
  // or give a finite camera, never NaN/inf vectors.
  for (const std::array<double, 3>& s : std::vector<std::array<double, 3>>{
           {1, 1, 1.49e-313}, {1e-320, 1, 1}, {1e300, 1e-300, 1}, {1, 1, 1e308}}) {
    try {
      const Camera c = make_camera(spec, {16, 16, 16}, s);
      expect_sane(project_unit_cube(c), "spacing");
      EXPECT_TRUE(std::isfinite(c.screen_x.x) && std::isfinite(c.screen_y.z));
    } catch (const Error&) {
    }
  }
}

TEST(CubeHull, CraftedSubnormalSpacingIsRefusedByReaderAndRender) {
  ScratchDirectory dir;
  const std::string path = dir.path("crafted.vol");
  GenerateOptions g;
  g.field = Field::sphere;
  g.dims = {12, 12, 12};
  generate_volume(path, g);
  std::vector<uint8_t> bytes;
  {
    std::ifstream in(path, std::ios::binary);
    bytes.assign(std::istreambuf_iterator<char>(in), {});
  }
  const double subnormal = 1.49e-313;
  std::memcpy(bytes.data() + 48 + 16, &subnormal, 8);  // spacing[2], little-endian host
  const uint32_t crc = reference_crc32(bytes.data(), 252);
  for (int i = 0; i < 4; ++i) bytes[252 + i] = uint8_t(crc >> (8 * i));
  {
    std::ofstream out(path, std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
  }
  try {
    Volume v(path);
    FAIL() << "a subnormal spacing was accepted";
  } catch (const FormatError& e) {
    EXPECT_NE(std::string(e.what()).find("spacing[2]"), std::string::npos) << e.what();
  }
  const auto r = testing::run_cli("render " + path + " --iso 100 --size 64 -o " + dir.path("out.png"));
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_NE(r.err.find("spacing[2]"), std::string::npos) << r.err;
  EXPECT_FALSE(std::filesystem::exists(dir.path("out.png")));
}

TEST(CubeHull, VolumeAtTheSpacingRatioLimitRendersLikeTheReference) {
  ScratchDirectory dir;
  const std::string path = dir.path("limit.vol");
  GenerateOptions g;
  g.field = Field::noise;
  g.dims = {20, 20, 6};
  g.spacing = {1, 1, 1e6};  // the largest ratio formats/volume.md allows
  generate_volume(path, g);
  {
    Volume volume(path);
    build_tree(volume, dir.path("limit.tree"), TreeBuildOptions{});
  }
  Scene scene;
  scene.volume_path = path;
  scene.surfaces = {Surface{100, {0.8f, 0.8f, 0.8f}, 1}};
  for (double elevation : {89.9999, 30.0, 0.0}) {
    CameraSpec c;
    c.azimuth = 20;
    c.elevation = elevation;
    c.width = c.height = 48;
    scene.renderer = RendererKind::matryoshka;
    RenderSession m(scene);
    scene.renderer = RendererKind::reference;
    RenderSession r(scene);
    const Image a = m.render(c).image, b = r.render(c).image;
    uint64_t differ = 0;
    for (size_t i = 0; i < a.rgba.size(); ++i) differ += std::fabs(a.rgba[i] - b.rgba[i]) > 1.0f / 255.0f;
    EXPECT_LE(differ, a.rgba.size() / 100) << "elevation " << elevation;
  }
}

}  // namespace
}  // namespace matryoshka
