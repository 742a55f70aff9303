#include "pipeline/post_read.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>

namespace lastcot {
namespace {

constexpr double kPi = M_PI;
const double kNaN = std::nan("");

#define EXPECT_CONTAINS(haystack, needle) \
  EXPECT_NE(std::string(haystack).find(needle), std::string::npos) << (haystack)

// n steps, state (x, y), action (a), one camera with rgb and depth per step.
Episode Make(int64_t n) {
  Episode ep;
  ep.id = "trace/trial0";
  for (int64_t t = 0; t < n; ++t) ep.timestamps_s.push_back(0.1 * t);
  ep.state = NamedMatrix({"x", "y"}, n);
  ep.action = NamedMatrix({"a"}, n);
  for (int64_t t = 0; t < n; ++t) {
    ep.state.at(t, 0) = t;
    ep.state.at(t, 1) = -t;
    ep.action.at(t, 0) = 10 * t;
  }
  ep.gripper_open.assign(n, 1.0);
  CameraStream c;
  c.name = "front";
  c.rgb_encoding = "png";
  c.depth_width = c.depth_height = 1;
  for (int64_t t = 0; t < n; ++t) {
    c.rgb.push_back("png" + std::to_string(t));
    c.depth_m.push_back({static_cast<float>(t)});
  }
  ep.cameras.push_back(c);
  return ep;
}

TEST(DropTrailingNonFinite, DropsOnlyTheTrailingStepsFromEveryArray) {
  Episode ep = Make(6);
  ep.action.at(5, 0) = kNaN;                                  // RoboHive: NaN last action
  ep.state.at(4, 1) = std::numeric_limits<double>::infinity();  // and the state before it
  PostReadOptions o;
  o.drop_trailing_nonfinite = true;
  Result<int64_t> dropped = ApplyPostRead(o, &ep);
  ASSERT_TRUE(dropped.ok()) << dropped.status().ToString();
  EXPECT_EQ(*dropped, 2);
  EXPECT_EQ(ep.num_steps(), 4);
  EXPECT_EQ(ep.state.rows, 4);
  EXPECT_EQ(ep.state.values.size(), 8u);
  EXPECT_EQ(ep.action.rows, 4);
  EXPECT_EQ(ep.gripper_open.size(), 4u);
  EXPECT_EQ(ep.cameras[0].rgb.size(), 4u);
  EXPECT_EQ(ep.cameras[0].rgb.back(), "png3");
  EXPECT_EQ(ep.cameras[0].depth_m.size(), 4u);
  EXPECT_EQ(ep.state.at(3, 1), -3);
  EXPECT_TRUE(ep.Validate().ok());
}

TEST(DropTrailingNonFinite, OffFailsNamingTheOption) {
  Episode ep = Make(5);
  ep.action.at(4, 0) = kNaN;
  Result<int64_t> r = ApplyPostRead(PostReadOptions(), &ep);
  ASSERT_FALSE(r.ok());
  EXPECT_CONTAINS(r.status().message(), "step 4: action[a] is not finite");
  EXPECT_CONTAINS(r.status().message(), "the last 1 of 5 steps are non-finite");
  EXPECT_CONTAINS(r.status().message(),
                  "set ingest.drop_trailing_nonfinite: true to drop non-finite trailing steps");
  EXPECT_EQ(ep.num_steps(), 5);  // untouched
}

TEST(DropTrailingNonFinite, NanInTheMiddleStaysAnErrorWithoutTheRemedy) {
  for (bool option : {false, true}) {
    Episode ep = Make(5);
    ep.state.at(2, 0) = kNaN;  // middle
    ep.action.at(4, 0) = kNaN;  // and trailing
    PostReadOptions o;
    o.drop_trailing_nonfinite = option;
    Result<int64_t> r = ApplyPostRead(o, &ep);
    ASSERT_FALSE(r.ok()) << option;
    EXPECT_CONTAINS(r.status().message(), "step 2: state[x] is not finite");
    EXPECT_EQ(r.status().message().find("drop_trailing_nonfinite"), std::string::npos);
  }
}

TEST(DropTrailingNonFinite, EveryStepNonFiniteIsAnError) {
  Episode ep = Make(3);
  for (int t = 0; t < 3; ++t) ep.action.at(t, 0) = kNaN;
  PostReadOptions o;
  o.drop_trailing_nonfinite = true;
  Result<int64_t> r = ApplyPostRead(o, &ep);
  ASSERT_FALSE(r.ok());
  EXPECT_CONTAINS(r.status().message(), "episode trace/trial0: every step has a non-finite value");
}

TEST(DropTrailingNonFinite, FiniteEpisodeIsUntouched) {
  Episode ep = Make(4);
  PostReadOptions o;
  o.drop_trailing_nonfinite = true;
  Result<int64_t> r = ApplyPostRead(o, &ep);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(*r, 0);
  EXPECT_EQ(ep.num_steps(), 4);
}

// State x, y, z, euler_x, euler_y, euler_z (wrapped to [0, 2 pi) as LaST0 stores it), gripper.
Episode PoseEpisode(const std::vector<std::array<double, 7>>& rows) {
  Episode ep;
  ep.id = "vr/0";
  const int64_t n = static_cast<int64_t>(rows.size());
  for (int64_t t = 0; t < n; ++t) ep.timestamps_s.push_back(t);
  ep.state = NamedMatrix({"ee_x", "ee_y", "ee_z", "ee_euler_x", "ee_euler_y", "ee_euler_z",
                          "grip"}, n);
  for (int64_t t = 0; t < n; ++t) std::copy(rows[t].begin(), rows[t].end(), ep.state.row(t));
  return ep;
}

DeriveActionsOptions Opts(const Json& j) {
  Result<DeriveActionsOptions> o = DeriveActionsOptions::FromJson(j, "ingest.derive_actions");
  EXPECT_TRUE(o.ok()) << o.status().ToString();
  return o.ok() ? *o : DeriveActionsOptions();
}

TEST(DeriveActions, HandComputedBaseFrameDeltas) {
  // t0: at the origin, yaw -0.1 (stored wrapped: 2 pi - 0.1), gripper open.
  // t1: moved (0.1, 0.2, -0.3), yaw 0.2: relative rotation Rz(0.2) Rz(-0.1)^T = Rz(0.3).
  // t2: z + 0.05, same rotation, gripper closed.
  Episode ep = PoseEpisode({{0, 0, 0, 0, 0, 2 * kPi - 0.1, 1},
                            {0.1, 0.2, -0.3, 0, 0, 0.2, 1},
                            {0.1, 0.2, -0.25, 0, 0, 0.2, 0}});
  ASSERT_TRUE(DeriveActions(Opts({{"prefix", "ee"}, {"gripper", "grip"}}), &ep).ok());
  EXPECT_EQ(ep.action.names,
            (std::vector<std::string>{"dx", "dy", "dz", "droll", "dpitch", "dyaw", "grip"}));
  const std::vector<std::array<double, 7>> want = {
      {0.1, 0.2, -0.3, 0, 0, 0.3, 1},  // gripper: the next step's
      {0, 0, 0.05, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 0, 0}};  // last step: no motion, its own gripper
  for (int t = 0; t < 3; ++t) {
    for (int c = 0; c < 7; ++c) EXPECT_NEAR(ep.action.at(t, c), want[t][c], 1e-12) << t << "," << c;
  }
  EXPECT_TRUE(ep.Validate().ok());
}

TEST(DeriveActions, NegativeRelativeRotationIsSignedNotWrapped) {
  // Roll 0.5 -> 0.2 (stored as is), and yaw 0.05 -> 2 pi - 0.05 (a turn of -0.1 across the wrap).
  Episode ep = PoseEpisode({{0, 0, 0, 0.5, 0, 0, 1}, {0, 0, 0, 0.2, 0, 0, 1},
                            {0, 0, 0, 0, 0, 0.05, 1}, {0, 0, 0, 0, 0, 2 * kPi - 0.05, 1}});
  ASSERT_TRUE(DeriveActions(Opts({{"prefix", "ee"}}), &ep).ok());
  EXPECT_EQ(ep.action.cols(), 6);  // no gripper column named
  EXPECT_NEAR(ep.action.at(0, 3), -0.3, 1e-12);
  EXPECT_NEAR(ep.action.at(2, 5), -0.1, 1e-12);
}

TEST(DeriveActions, ToolFrameAndNextAbsolute) {
  // Facing +y (yaw pi/2), moving +x in the base frame is moving -y in the tool frame.
  Episode ep = PoseEpisode({{0, 0, 0, 0, 0, kPi / 2, 1}, {1, 0, 0, 0, 0, kPi / 2 + 0.1, 0}});
  Episode ep2 = ep;
  ASSERT_TRUE(DeriveActions(Opts({{"prefix", "ee"}, {"delta_frame", "tool"}}), &ep).ok());
  EXPECT_NEAR(ep.action.at(0, 0), 0, 1e-12);
  EXPECT_NEAR(ep.action.at(0, 1), -1, 1e-12);
  EXPECT_NEAR(ep.action.at(0, 5), 0.1, 1e-12);
  // next_absolute: RLBench's LaST0 action, the next step's Euler wrapped to [0, 2 pi).
  ASSERT_TRUE(DeriveActions(Opts({{"prefix", "ee"}, {"rotation_action", "next_absolute"},
                                  {"gripper", "grip"}}), &ep2).ok());
  EXPECT_EQ(ep2.action.names[3], "euler_x");
  EXPECT_NEAR(ep2.action.at(0, 0), 1, 1e-12);
  EXPECT_NEAR(ep2.action.at(0, 5), kPi / 2 + 0.1, 1e-12);
  EXPECT_NEAR(ep2.action.at(0, 6), 0, 1e-12);
  EXPECT_NEAR(ep2.action.at(1, 0), 0, 1e-12);
  EXPECT_NEAR(ep2.action.at(1, 5), kPi / 2 + 0.1, 1e-12);  // the last step: its own angles
}

TEST(DeriveActions, QuaternionColumnsInEitherOrder) {
  // Yaw 0 -> yaw 0.3 as quaternions; xyzw and wxyz columns give the same delta.
  const double c = std::cos(0.15), s = std::sin(0.15);
  for (const std::string order : {"quat_xyzw", "quat_wxyz"}) {
    Episode ep;
    ep.id = "q";
    ep.timestamps_s = {0, 1};
    ep.state = NamedMatrix({"px", "py", "pz", "q0", "q1", "q2", "q3"}, 2);
    const bool w_first = order == "quat_wxyz";
    const std::array<double, 7> r0 = {0, 0, 0, w_first ? 1.0 : 0, 0, 0, w_first ? 0 : 1.0};
    const std::array<double, 7> r1 = {0, 0, 1, w_first ? c : 0, 0, w_first ? 0 : s,
                                      w_first ? s : c};
    std::copy(r0.begin(), r0.end(), ep.state.row(0));
    std::copy(r1.begin(), r1.end(), ep.state.row(1));
    ASSERT_TRUE(DeriveActions(Opts({{"position", {"px", "py", "pz"}},
                                    {"rotation", {"q0", "q1", "q2", "q3"}},
                                    {"rotation_format", order}}),
                              &ep)
                    .ok());
    EXPECT_NEAR(ep.action.at(0, 2), 1, 1e-12) << order;
    EXPECT_NEAR(ep.action.at(0, 5), 0.3, 1e-12) << order;
  }
}

TEST(DeriveActions, ErrorsNameTheOptionAndColumn) {
  Episode ep = PoseEpisode({{0, 0, 0, 0, 0, 0, 1}});
  Status st = DeriveActions(Opts({{"prefix", "eef"}}), &ep);
  ASSERT_FALSE(st.ok());
  EXPECT_CONTAINS(st.message(), "ingest.derive_actions.position: the state has no column 'eef_x'");
  ep.action = NamedMatrix({"a"}, 1);
  st = DeriveActions(Opts({{"prefix", "ee"}}), &ep);
  ASSERT_FALSE(st.ok());
  EXPECT_CONTAINS(st.message(), "already has actions");
  Result<DeriveActionsOptions> defaults = DeriveActionsOptions::FromJson(true, "d");
  ASSERT_TRUE(defaults.ok());
  EXPECT_EQ(defaults->position, (std::vector<std::string>{"x", "y", "z"}));
  EXPECT_EQ(defaults->rotation, (std::vector<std::string>{"euler_x", "euler_y", "euler_z"}));
  Result<DeriveActionsOptions> bad =
      DeriveActionsOptions::FromJson({{"rotation_format", "quat_xyzw"}}, "ingest.derive_actions");
  ASSERT_FALSE(bad.ok());
  EXPECT_CONTAINS(bad.status().message(), "ingest.derive_actions.rotation: required");
  bad = DeriveActionsOptions::FromJson({{"frame", "base"}}, "ingest.derive_actions");
  ASSERT_FALSE(bad.ok());
  EXPECT_CONTAINS(bad.status().message(), "frame");
}

}  // namespace
}  // namespace lastcot
