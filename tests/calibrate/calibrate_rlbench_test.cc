// The calibrate stage's per-episode calibration on the shared real RLBench episode
// (../shared/data/rlbench/reach_target, 70 steps, 128 x 128 depth; its stored extrinsics are
// exact): the robot model is franka_description's (../shared/data/robots/panda), not CoppeliaSim's,
// so millimetre-level model mismatch is expected (and RLBench's joint 4 reads ~4 degrees off
// franka_description's kinematics: NOTES in docs/calibrate.md#rlbench). RLBench's Panda stands
// on a table, so the base's place in the world comes from an anchor camera (overhead) whose
// extrinsic is trusted; the front camera's extrinsic is perturbed by 5 cm and 10 degrees, or
// removed, and must come back within 1 cm and 1 degree of the stored one with verdict ok.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>

#include "formats/rlbench/rlbench_reader.h"
#include "pipeline/geometry.h"
#include "stages/calibrate/calibrate.h"

namespace lastcot::calibrate {
namespace {

namespace fs = std::filesystem;
const fs::path kShared = LASTCOT_SHARED_DATA;
const fs::path kEpisode = kShared / "rlbench/reach_target/variation0/episodes/episode0";
const fs::path kUrdf = kShared / "robots/panda/panda.urdf";

#define SKIP_WITHOUT_DATA()                                                                  \
  if (!fs::exists(kEpisode) || !fs::exists(kUrdf)) {                                         \
    GTEST_SKIP() << kEpisode << " or " << kUrdf << " is absent (../shared/data is not on "    \
                 << "this machine): the RLBench calibration test needs them";                \
  }

Episode ReadEpisode(bool wrist = false) {
  Json cameras = {"front", "overhead", "left_shoulder", "right_shoulder"};
  if (wrist) cameras.push_back("wrist");
  Result<std::unique_ptr<EpisodeReader>> reader = RlbenchReaderRegistration().create(
      Json{{"state", "joint_positions"}, {"cameras", cameras}, {"depth", true}});
  EXPECT_TRUE(reader.ok()) << reader.status().message();
  Result<std::unique_ptr<ItemCursor>> cursor = (*reader)->Open(kEpisode.string());
  EXPECT_TRUE(cursor.ok()) << cursor.status().message();
  Result<std::optional<RawItem>> item = (*cursor)->Next();
  EXPECT_TRUE(item.ok() && item->has_value());
  Result<Episode> ep = (*reader)->Decode(**item);
  EXPECT_TRUE(ep.ok()) << ep.status().message();
  return std::move(ep).value();
}

Options RlbenchOptions() {
  Options o;
  o.urdf = kUrdf.string();
  o.base_link = "panda_link0";
  // CoppeliaSim's Panda reads its joints a little off franka_description's convention: constant
  // offsets (degrees) fitted from this episode's own proprioception alone (gripper_pose against
  // forward kinematics, stages/calibrate/hand_eye_test.cc HandEyeRlbench; no camera data):
  // j2 0.426, j3 -0.021, j4 4.034, j5 -0.007, j6 0.278. Without them the base comes out tilted
  // ~3.5 degrees (docs/calibrate.md#rlbench).
  const double offsets_deg[7] = {0, 0.426, -0.021, 4.034, -0.007, 0.278, 0};
  for (int j = 0; j < 7; ++j) {
    o.joints.push_back({"panda_joint" + std::to_string(j + 1), "joint_" + std::to_string(j), 1.0,
                        offsets_deg[j] * M_PI / 180});
  }
  // RLBench stores whether the gripper is open, not the finger positions: open = 0.04 m.
  o.joints.push_back({"panda_finger_joint1", "gripper_open", 0.04, 0.0});
  o.anchor_camera = "overhead";
  o.cameras = {"front", "overhead"};
  return o;
}

Mat4 Perturbed(const Mat4& pose, std::array<double, 3> rot_deg, std::array<double, 3> dt) {
  for (double& r : rot_deg) r *= M_PI / 180;
  Mat4 m = Compose(pose, PoseFromRotationTranslation(RotationFromAxisAngle(rot_deg), {0, 0, 0}));
  for (int i = 0; i < 3; ++i) m[4 * i + 3] += dt[i];
  return m;
}

bool SamePoseForTest(const Mat4& a, const Mat4& b) {
  const auto [dt, dr] = PoseDifference(a, b);
  return dt < 1e-3 && dr < 0.1;
}

CameraStream& Camera(Episode& ep, const std::string& name) {
  for (CameraStream& c : ep.cameras) {
    if (c.name == name) return c;
  }
  ADD_FAILURE() << "no camera " << name;
  return ep.cameras[0];
}

void Check(const EpisodeCalibration& c, const Mat4& truth, const char* what) {
  ASSERT_EQ(c.cameras.size(), 2u);
  const CameraCalibration& front = c.cameras[0];
  const CameraCalibration& overhead = c.cameras[1];
  EXPECT_TRUE(overhead.anchor);
  EXPECT_EQ(VerdictName(overhead.verdict), std::string("ok"))
      << ::testing::PrintToString(overhead.reasons);
  const auto [dt, dr] = PoseDifference(front.world_from_camera, truth);
  std::printf("%s: front %.2f mm %.3f deg from the stored extrinsic (verdict %s, rms %.2f mm, %lld "
              "robot points, start %s); anchor rms %.2f mm\n",
              what, dt * 1e3, dr, VerdictName(front.verdict), front.registration.rms_m * 1e3,
              static_cast<long long>(front.registration.robot_points), front.start.c_str(),
              overhead.registration.rms_m * 1e3);
  EXPECT_EQ(VerdictName(front.verdict), std::string("ok")) << ::testing::PrintToString(front.reasons);
  EXPECT_LT(dt, 0.01);
  EXPECT_LT(dr, 1.0);
}

TEST(CalibrateRlbench, PerturbedFrontCameraComesBack) {
  SKIP_WITHOUT_DATA();
  Episode ep = ReadEpisode();
  CameraStream& front = Camera(ep, "front");
  const Mat4 truth = front.world_from_camera[0];
  const Mat4 prior = Perturbed(truth, {6, -6, 5}, {0.03, -0.03, 0.03});
  front.world_from_camera.assign(front.world_from_camera.size(), prior);
  Result<RobotSurfaceModel> robot = RobotSurfaceModel::Load(RlbenchOptions());
  ASSERT_TRUE(robot.ok()) << robot.status().message();
  Result<EpisodeCalibration> c = CalibrateEpisode(ep, *robot, RlbenchOptions());
  ASSERT_TRUE(c.ok()) << c.status().message();
  Check(*c, truth, "perturbed prior");
}

TEST(CalibrateRlbench, FrontCameraWithoutPrior) {
  SKIP_WITHOUT_DATA();
  Episode ep = ReadEpisode();
  CameraStream& front = Camera(ep, "front");
  const Mat4 truth = front.world_from_camera[0];
  front.world_from_camera.clear();
  Result<RobotSurfaceModel> robot = RobotSurfaceModel::Load(RlbenchOptions());
  ASSERT_TRUE(robot.ok()) << robot.status().message();
  Result<EpisodeCalibration> c = CalibrateEpisode(ep, *robot, RlbenchOptions());
  ASSERT_TRUE(c.ok()) << c.status().message();
  Check(*c, truth, "no prior");
  EXPECT_FALSE(c->cameras[0].prior.has_value());
}

// The wrist camera (on panda_hand, moving with the arm): its source extrinsics are one rigid
// mount on the URDF's hand to within what the joint offsets and the anchor leave (prior_spread);
// with that mount perturbed by 3 cm and 5 degrees (in the camera's frame, so it stays a rigid
// mount), the registration to the hand and fingers it sees and to the front and overhead cameras'
// view of the same step brings every step's world_from_camera back within 1 cm and 1
// degree of the stored one.
TEST(CalibrateRlbench, WristCameraOnTheHand) {
  SKIP_WITHOUT_DATA();
  Episode ep = ReadEpisode(/*wrist=*/true);
  CameraStream& wrist = Camera(ep, "wrist");
  const std::vector<Mat4> truth = wrist.world_from_camera;
  ASSERT_EQ(truth.size(), static_cast<size_t>(ep.num_steps()));
  ASSERT_FALSE(SamePoseForTest(truth.front(), truth.back())) << "the wrist camera should move";
  const Mat4 offset = Perturbed(PoseFromRotationTranslation(RotationFromAxisAngle({0, 0, 0}),
                                                            {0, 0, 0}),
                                {3, -2, 3}, {0.02, -0.015, 0.015});
  for (Mat4& m : wrist.world_from_camera) m = Compose(m, offset);
  Options o = RlbenchOptions();
  o.cameras = {"front", "overhead", "wrist"};
  o.wrist_cameras = {{"wrist", "panda_hand", std::nullopt}};
  Result<RobotSurfaceModel> robot = RobotSurfaceModel::Load(o);
  ASSERT_TRUE(robot.ok()) << robot.status().message();
  Result<EpisodeCalibration> c = CalibrateEpisode(ep, *robot, o);
  ASSERT_TRUE(c.ok()) << c.status().message();
  ASSERT_EQ(c->cameras.size(), 3u);
  const CameraCalibration& w = c->cameras[2];
  for (const CameraCalibration& cc : c->cameras) {
    std::printf("%s: %s, rms %.2f mm, %lld points %s\n", cc.camera.c_str(), VerdictName(cc.verdict),
                cc.registration.rms_m * 1e3,
                static_cast<long long>(cc.registration.robot_points),
                ::testing::PrintToString(cc.reasons).c_str());
  }
  ASSERT_EQ(w.camera, "wrist");
  EXPECT_EQ(w.link, "panda_hand");
  ASSERT_TRUE(w.prior_spread.has_value());
  std::printf("wrist: the source's mount strays %.2f mm / %.3f deg over the episode\n",
              w.prior_spread->first * 1e3, w.prior_spread->second);
  EXPECT_EQ(w.scene_cameras.size(), 2u) << ::testing::PrintToString(w.scene_cameras);
  EXPECT_EQ(VerdictName(w.verdict), std::string("ok")) << ::testing::PrintToString(w.reasons);
  ASSERT_EQ(w.world_from_camera_per_step.size(), truth.size());
  double worst_t = 0, worst_r = 0, start_t = 0, start_r = 0;
  for (size_t t = 0; t < truth.size(); ++t) {
    const auto [dt, dr] = PoseDifference(w.world_from_camera_per_step[t], truth[t]);
    worst_t = std::max(worst_t, dt);
    worst_r = std::max(worst_r, dr);
    const auto [st, sr] = PoseDifference(wrist.world_from_camera[t], truth[t]);
    start_t = std::max(start_t, st);
    start_r = std::max(start_r, sr);
  }
  std::printf("wrist: start %.1f mm / %.2f deg off, refined worst step %.2f mm / %.3f deg off "
              "(rms %.2f mm, %lld points, %d configurations)\n",
              start_t * 1e3, start_r, worst_t * 1e3, worst_r, w.registration.rms_m * 1e3,
              static_cast<long long>(w.registration.robot_points), w.configurations);
  EXPECT_GT(start_t, 0.02);
  EXPECT_LT(worst_t, 0.01);
  EXPECT_LT(worst_r, 1.0);
  const Json j = w.ToJson();
  EXPECT_EQ(j["world_from_camera_per_step"].size(), truth.size());
  EXPECT_EQ(j["link"], "panda_hand");
}

}  // namespace
}  // namespace lastcot::calibrate
