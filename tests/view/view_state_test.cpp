// View states come from the network: every field is range-checked, partial updates keep the rest,
// and a refused update leaves the state as it was.
#include <gtest/gtest.h>

#include <cmath>

#include "core/error.h"
#include "view/view_state.h"

namespace matryoshka {
namespace {

TEST(ViewState, PartialUpdateKeepsOtherFields) {
  ViewState s;
  s.surfaces.push_back(Surface{});
  apply_view_state(nlohmann::json{{"azimuth", 120.5}, {"zoom", 2}}, s);
  EXPECT_EQ(s.azimuth, 120.5);
  EXPECT_EQ(s.zoom, 2);
  EXPECT_EQ(s.elevation, 25);
  EXPECT_EQ(s.width, 512u);
  ASSERT_EQ(s.surfaces.size(), 1u);
}

TEST(ViewState, RoundTripsThroughJson) {
  ViewState s;
  s.surfaces = {Surface{56, {0.25f, 0.5f, 0.75f}, 0.5f}, Surface{120, {1, 0, 0}, 1}};
  s.method = IntersectionMethod::neubauer;
  s.width = 300;
  s.height = 17;
  ViewState back;
  apply_view_state(view_state_to_json(s), back);
  EXPECT_EQ(view_state_to_json(back), view_state_to_json(s));
}

TEST(ViewState, RefusesHostileValuesAndLeavesStateUnchanged) {
  ViewState s;
  s.surfaces.push_back(Surface{});
  const nlohmann::json before = view_state_to_json(s);
  const char* hostile[] = {
      R"({"azimuth": 1e308})", R"({"zoom": 0})", R"({"zoom": -1})", R"({"width": -5})", R"({"width": 100000})",
      R"({"height": 0})", R"({"width": 1.5})", R"({"width": "512"})", R"({"method": "reference"})", R"({"method": 3})",
      R"({"surfaces": []})", R"({"surfaces": [{"color": [1, 0, 0]}]})", R"({"surfaces": [{"isovalue": "x"}]})",
      R"({"surfaces": [{"isovalue": 1, "color": [2, 0, 0]}]})", R"({"surfaces": [{"isovalue": 1, "opacity": -0.1}]})",
      R"({"surfaces": [{"isovalue": 1, "color": [1, 0]}]})", R"([])", R"("state")", R"({"azimuth": 30, "width": 1e20})",
      R"({"elevation": 91})"};
  for (const char* text : hostile) {
    EXPECT_THROW(apply_view_state_text(text, s), Error) << text;
    EXPECT_EQ(view_state_to_json(s), before) << text;
  }
  nlohmann::json many = nlohmann::json::array();
  for (int i = 0; i < 10000; ++i) many.push_back({{"isovalue", i}});
  EXPECT_THROW(apply_view_state(nlohmann::json{{"surfaces", many}}, s), Error);
  EXPECT_THROW(apply_view_state_text("not json", s), Error);
  EXPECT_THROW(apply_view_state_text(std::string(70000, ' '), s), Error);
  // NaN is not JSON; nlohmann refuses it at parse time, and a NaN double is refused as not finite.
  EXPECT_THROW(apply_view_state_text(R"({"azimuth": NaN})", s), Error);
  EXPECT_THROW(apply_view_state(nlohmann::json{{"azimuth", std::nan("")}}, s), Error);
}

TEST(ViewState, NamesTheFieldInItsError) {
  ViewState s;
  try {
    apply_view_state_text(R"({"surfaces": [{"isovalue": 1}, {"isovalue": 2, "opacity": 7}]})", s);
    FAIL() << "accepted opacity 7";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("surfaces[1].opacity"), std::string::npos) << e.what();
  }
}

// The WebSocket message around a state: its seq and interactive flag, a partial update of the
// connection's state, and refusals (exit code 2) that still carry the seq when it was readable.
TEST(ViewState, MessagesCarrySeqAndRefusalsKeepIt) {
  ViewState current;
  current.surfaces.push_back(Surface{});
  uint64_t seq = 99;
  const ViewMessage m = parse_view_message(
      R"({"type":"state","seq":12,"interactive":true,"state":{"azimuth":-20,"width":300}})", current, {}, seq);
  EXPECT_EQ(seq, 12u);
  EXPECT_EQ(m.seq, 12u);
  EXPECT_TRUE(m.interactive);
  EXPECT_EQ(m.state.azimuth, -20);
  EXPECT_EQ(m.state.width, 300u);
  EXPECT_EQ(m.state.height, current.height);
  EXPECT_EQ(m.state.surfaces.size(), 1u);
  auto refusal = [&](const std::string& text, uint64_t expected_seq) {
    uint64_t s = 1234;
    try {
      parse_view_message(text, current, {}, s);
    } catch (const Error& e) {
      EXPECT_EQ(e.exit_code(), 2) << text;
      EXPECT_EQ(s, expected_seq) << text;
      return std::string(e.what());
    }
    ADD_FAILURE() << "accepted: " << text;
    return std::string();
  };
  EXPECT_EQ(refusal("{", 0), "message: not valid JSON");
  EXPECT_NE(refusal("[1]", 0).find("expected {"), std::string::npos);
  EXPECT_NE(refusal(R"({"type":"state","seq":-1,"state":{}})", 0).find("'seq'"), std::string::npos);
  EXPECT_NE(refusal(R"({"type":"frame","seq":3,"state":{}})", 3).find("unknown type"), std::string::npos);
  EXPECT_NE(refusal(R"({"type":"state","seq":4})", 4).find("'state' is missing"), std::string::npos);
  EXPECT_NE(refusal(R"({"type":"state","seq":5,"state":{"zoom":0}})", 5).find("'zoom'"), std::string::npos);
  ViewLimits small;
  small.max_message_bytes = 16;
  uint64_t s = 0;
  EXPECT_THROW(parse_view_message(R"({"type":"state","state":{}})", current, small, s), Error);
}

TEST(ViewState, StraightDownIsNudgedOffTheUpVector) {
  ViewState s;
  apply_view_state(nlohmann::json{{"elevation", 90}}, s);
  EXPECT_LT(s.elevation, 90);
  EXPECT_GT(s.elevation, 89.8);
}

TEST(ViewState, SceneForViewCarriesCameraSizeMethodAndSurfaces) {
  Scene base;
  base.volume_path = "v.vol";
  base.background = {0, 0, 0, 1};
  ViewState s;
  s.azimuth = 10;
  s.elevation = -20;
  s.zoom = 3;
  s.width = 64;
  s.height = 32;
  s.method = IntersectionMethod::linear;
  s.surfaces = {Surface{7, {0, 1, 0}, 0.5f}};
  const Scene scene = scene_for_view(base, s);
  EXPECT_EQ(scene.volume_path, "v.vol");
  EXPECT_EQ(scene.camera.azimuth, 10);
  EXPECT_EQ(scene.camera.elevation, -20);
  EXPECT_EQ(scene.camera.zoom, 3);
  EXPECT_EQ(scene.camera.width, 64u);
  EXPECT_EQ(scene.camera.height, 32u);
  EXPECT_EQ(scene.method, IntersectionMethod::linear);
  ASSERT_EQ(scene.surfaces.size(), 1u);
  EXPECT_EQ(scene.surfaces[0].isovalue, 7);
  EXPECT_EQ(scene.background[3], 1);
}

}  // namespace
}  // namespace matryoshka
