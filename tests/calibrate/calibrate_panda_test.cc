// CalibrateEpisode on synthetic episodes of the shared Panda (../shared/data/robots/panda): depth
// ray cast from franka_description's visual meshes posed by forward kinematics at known joint
// angles and a known camera pose, the extrinsic prior perturbed by up to 5 cm and 10 degrees.
// Noise model (docs/calibrate.md#accuracy): Intel's depth RMS error of a D435,
//   sigma(z) = z^2 * subpixel / (focal_px * baseline_m),  subpixel 0.08, baseline 0.050 m,
// at the depth focal length of the camera (here 385 px at 640 x 480, the D435's), plus 2 % of
// the pixels replaced by uniform outliers in [0.3, 3] m.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <filesystem>
#include <random>

#include "pipeline/geometry.h"
#include "stages/calibrate/calibrate.h"
#include "stages/pointcloud/synthetic/scene.h"

namespace lastcot::calibrate {
namespace {

namespace syn = pointcloud::synthetic;
namespace fs = std::filesystem;

std::string PandaUrdf() { return std::string(LASTCOT_SHARED_DATA) + "/robots/panda/panda.urdf"; }

#define SKIP_WITHOUT_PANDA()                                                                 \
  if (!fs::exists(PandaUrdf())) {                                                            \
    GTEST_SKIP() << PandaUrdf() << " is absent (../shared/data is not on this machine): the " \
                 << "Panda calibration tests need the shared robot models";                  \
  }

const std::vector<std::string> kJoints = {"panda_joint1", "panda_joint2", "panda_joint3",
                                          "panda_joint4", "panda_joint5", "panda_joint6",
                                          "panda_joint7", "panda_finger_joint1"};

Options PandaOptions() {
  Options o;
  o.urdf = PandaUrdf();
  o.base_link = "panda_link0";
  return o;
}

const RobotSurfaceModel& Robot() {
  static const RobotSurfaceModel* robot = [] {
    Result<RobotSurfaceModel> r = RobotSurfaceModel::Load(PandaOptions());
    EXPECT_TRUE(r.ok()) << r.status().message();
    return r.ok() ? new RobotSurfaceModel(std::move(r).value()) : nullptr;
  }();
  return *robot;
}

// Joint configurations around the ready pose (radians; finger opening metres).
std::vector<std::vector<double>> Configurations(int n, double spread) {
  std::vector<std::vector<double>> q;
  for (int i = 0; i < n; ++i) {
    const double a = spread * std::sin(1.3 * i + 0.2), b = spread * std::cos(0.7 * i);
    q.push_back({0.6 * a, -0.785 + 0.5 * b, 0.4 * b, -2.356 + 0.5 * a, 0.6 * b, 1.571 + 0.4 * a,
                 0.785 + a, 0.02 + 0.015 * std::sin(i)});
  }
  return q;
}

syn::Mesh PosedMesh(const std::vector<double>& q) {
  const RobotModel& robot = Robot().robot();
  Result<std::vector<Mat4>> poses = robot.LinkPoses(q);
  EXPECT_TRUE(poses.ok()) << poses.status().message();
  syn::Mesh m;
  for (size_t l = 0; l < robot.links().size(); ++l) {
    const TriangleMesh& t = robot.links()[l].mesh;
    syn::Mesh part;
    for (const auto& v : t.vertices) part.vertices.push_back(TransformPoint((*poses)[l], v));
    part.triangles = t.triangles;
    syn::Append(&m, part);
  }
  // The table the robot stands on (background that must not pull the fit).
  syn::Append(&m, syn::MakeBox({0.3, 0, -0.02}, {0.9, 0.9, 0.02}));
  return m;
}

struct Rig {
  int width = 320, height = 240;
  double f = 192.5;  // the D435 depth focal length at 320 x 240
  Mat4 world_from_camera{};
  double noise_subpixel = 0;  // 0: exact depth
  double outlier_fraction = 0;
  uint64_t seed = 1;
};

Episode MakeEpisode(const Rig& rig, const std::vector<std::vector<double>>& q) {
  Episode ep;
  ep.id = "synthetic_panda";
  ep.state = NamedMatrix(kJoints, static_cast<int64_t>(q.size()));
  for (size_t t = 0; t < q.size(); ++t) std::copy(q[t].begin(), q[t].end(), ep.state.row(t));
  for (size_t t = 0; t < q.size(); ++t) ep.timestamps_s.push_back(0.1 * t);
  CameraStream cam;
  cam.name = "front";
  cam.depth_width = rig.width;
  cam.depth_height = rig.height;
  const syn::PinholeCamera pc{rig.width, rig.height,
                              syn::MakeK(rig.f, rig.f, (rig.width - 1) / 2.0, (rig.height - 1) / 2.0),
                              rig.world_from_camera};
  std::mt19937_64 rng(rig.seed);
  std::normal_distribution<double> g(0, 1);
  std::uniform_real_distribution<double> u(0, 1);
  for (const auto& qt : q) {
    syn::MeshIndex index(PosedMesh(qt));
    Result<syn::RenderedDepth> r = syn::RenderDepth(index, pc, {.depth_quantum_m = 0.001});
    EXPECT_TRUE(r.ok()) << r.status().message();
    std::vector<float> d = r->depth_m;
    for (float& z : d) {
      if (z <= 0) continue;
      if (rig.noise_subpixel > 0) {
        const double sigma = double(z) * z * rig.noise_subpixel / (rig.f * 0.050);
        z = static_cast<float>(z + sigma * g(rng));
      }
      if (rig.outlier_fraction > 0 && u(rng) < rig.outlier_fraction) {
        z = static_cast<float>(0.3 + 2.7 * u(rng));
      }
    }
    cam.depth_m.push_back(std::move(d));
    cam.intrinsics.push_back(pc.K);
  }
  ep.cameras.push_back(std::move(cam));
  return ep;
}

// The camera turned by `rot_deg` (axis-angle, degrees) about its own centre and moved by `dt`
// (metres): an extrinsic off by |dt| and |rot_deg|, as the "up to 5 cm and 10 degrees".
Mat4 Perturbed(const Mat4& pose, std::array<double, 3> rot_deg, std::array<double, 3> dt) {
  for (double& r : rot_deg) r *= M_PI / 180;
  const Mat4 turned = Compose(pose, PoseFromRotationTranslation(RotationFromAxisAngle(rot_deg),
                                                                {0, 0, 0}));
  Mat4 moved = turned;
  for (int i = 0; i < 3; ++i) moved[4 * i + 3] += dt[i];
  return moved;
}

Mat4 FrontCamera() { return syn::LookAt({1.5, 0.35, 0.75}, {0.25, 0, 0.45}); }

TEST(CalibratePanda, RecoversPerturbedPriorExactlyWithoutNoise) {
  SKIP_WITHOUT_PANDA();
  Rig rig;
  rig.world_from_camera = FrontCamera();
  Episode ep = MakeEpisode(rig, Configurations(6, 0.5));
  // 5.2 cm and 10 degrees off.
  const Mat4 prior = Perturbed(rig.world_from_camera, {6, -6, 5}, {0.03, -0.03, 0.03});
  ASSERT_NEAR(PoseDifference(prior, rig.world_from_camera).second, 9.85, 0.01);
  ep.cameras[0].world_from_camera.assign(ep.num_steps(), prior);
  Result<EpisodeCalibration> c = CalibrateEpisode(ep, Robot(), PandaOptions());
  ASSERT_TRUE(c.ok()) << c.status().message();
  ASSERT_EQ(c->cameras.size(), 1u);
  const CameraCalibration& cc = c->cameras[0];
  const auto [t0, r0] = PoseDifference(prior, rig.world_from_camera);
  const auto [dt, dr] = PoseDifference(cc.world_from_camera, rig.world_from_camera);
  std::printf("no noise: start %.1f mm %.2f deg -> %.3f mm %.4f deg, rms %.3f mm, %lld points\n",
              t0 * 1e3, r0, dt * 1e3, dr, cc.registration.rms_m * 1e3,
              static_cast<long long>(cc.registration.robot_points));
  EXPECT_EQ(VerdictName(cc.verdict), std::string("ok")) << ::testing::PrintToString(cc.reasons);
  EXPECT_LT(dt, 1e-3);
  EXPECT_LT(dr, 0.1);
  EXPECT_GE(cc.configurations, 3);
  // The line carries what the report shows.
  const Json& j = c->line["cameras"][0];
  EXPECT_NEAR(j["change_mm"].get<double>(), t0 * 1e3, 1.5);
  EXPECT_EQ(j["covariance"].size(), 36u);
}

TEST(CalibratePanda, D435NoiseAndOutliersWithinStatedBound) {
  SKIP_WITHOUT_PANDA();
  Rig rig;  // a D435 at 640 x 480 (depth focal length 385 px)
  rig.width = 640;
  rig.height = 480;
  rig.f = 385;
  rig.world_from_camera = FrontCamera();
  rig.noise_subpixel = 0.08;
  rig.outlier_fraction = 0.02;
  rig.seed = 11;
  Episode ep = MakeEpisode(rig, Configurations(6, 0.5));
  const Mat4 prior = Perturbed(rig.world_from_camera, {-5, 7, 5}, {-0.03, 0.03, 0.03});
  ep.cameras[0].world_from_camera.assign(ep.num_steps(), prior);
  Result<EpisodeCalibration> c = CalibrateEpisode(ep, Robot(), PandaOptions());
  ASSERT_TRUE(c.ok()) << c.status().message();
  const CameraCalibration& cc = c->cameras[0];
  const auto [dt, dr] = PoseDifference(cc.world_from_camera, rig.world_from_camera);
  std::printf("D435 noise: %.3f mm %.4f deg, rms %.3f mm, rot std %s deg\n", dt * 1e3, dr,
              cc.registration.rms_m * 1e3,
              DumpLine(c->line["cameras"][0]["rotation_std_deg"]).c_str());
  EXPECT_EQ(VerdictName(cc.verdict), std::string("ok")) << ::testing::PrintToString(cc.reasons);
  // The bound docs/calibrate.md states for this noise (the arm 1.0-1.5 m away: sigma 4-9 mm per
  // pixel).
  EXPECT_LT(dt, 5e-3);
  EXPECT_LT(dr, 0.3);
}

TEST(CalibratePanda, NoPriorCoarseSearch) {
  SKIP_WITHOUT_PANDA();
  Rig rig;
  rig.world_from_camera = FrontCamera();
  Episode ep = MakeEpisode(rig, Configurations(6, 0.5));
  Options o = PandaOptions();
  o.use_prior = false;
  Result<EpisodeCalibration> c = CalibrateEpisode(ep, Robot(), o);
  ASSERT_TRUE(c.ok()) << c.status().message();
  const CameraCalibration& cc = c->cameras[0];
  const auto [dt, dr] = PoseDifference(cc.world_from_camera, rig.world_from_camera);
  std::printf("no prior: %.3f mm %.4f deg\n", dt * 1e3, dr);
  EXPECT_EQ(VerdictName(cc.verdict), std::string("ok")) << ::testing::PrintToString(cc.reasons);
  EXPECT_LT(dt, 1e-3);
  EXPECT_LT(dr, 0.1);
  EXPECT_TRUE(c->line["cameras"][0]["change_mm"].is_null());  // no prior to compare with
}

TEST(CalibratePanda, ArmThatBarelyMovesIsDegenerate) {
  SKIP_WITHOUT_PANDA();
  Rig rig;
  rig.world_from_camera = FrontCamera();
  Episode ep = MakeEpisode(rig, Configurations(6, 0.01));
  ep.cameras[0].world_from_camera.assign(ep.num_steps(),
                                         Perturbed(rig.world_from_camera, {2, 0, 0}, {0.01, 0, 0}));
  Result<EpisodeCalibration> c = CalibrateEpisode(ep, Robot(), PandaOptions());
  ASSERT_TRUE(c.ok()) << c.status().message();
  const CameraCalibration& cc = c->cameras[0];
  std::printf("barely moves: rotation 1-sigma %s deg, translation %s mm, reasons %s\n",
              DumpLine(c->line["cameras"][0]["rotation_std_deg"]).c_str(),
              DumpLine(c->line["cameras"][0]["translation_std_mm"]).c_str(),
              DumpLine(c->line["cameras"][0]["reasons"]).c_str());
  EXPECT_EQ(VerdictName(cc.verdict), std::string("degenerate"));
  ASSERT_FALSE(cc.reasons.empty());
  EXPECT_NE(cc.reasons[0].find("barely moves"), std::string::npos) << cc.reasons[0];
  EXPECT_NE(cc.reasons[0].find("camera front"), std::string::npos);
}

TEST(CalibratePanda, BadInputIsAFindingNotAChange) {
  SKIP_WITHOUT_PANDA();
  Rig rig;
  // Looking away from the robot: nothing of it in view.
  rig.world_from_camera = syn::LookAt({1.5, 0.35, 0.75}, {3, 2, 0.75});
  Episode ep = MakeEpisode(rig, Configurations(4, 0.5));
  const Mat4 prior = rig.world_from_camera;
  ep.cameras[0].world_from_camera.assign(ep.num_steps(), prior);
  Result<EpisodeCalibration> c = CalibrateEpisode(ep, Robot(), PandaOptions());
  ASSERT_TRUE(c.ok()) << c.status().message();
  EXPECT_EQ(VerdictName(c->cameras[0].verdict), std::string("failed"));
  EXPECT_NE(c->line["cameras"][0]["reasons"][0].get<std::string>().find("camera front"),
            std::string::npos);

  // Depth holes everywhere.
  Episode holes = ep;
  for (auto& d : holes.cameras[0].depth_m) std::fill(d.begin(), d.end(), 0.0f);
  c = CalibrateEpisode(holes, Robot(), PandaOptions());
  ASSERT_TRUE(c.ok());
  EXPECT_EQ(VerdictName(c->cameras[0].verdict), std::string("failed"));
  EXPECT_NE(c->cameras[0].reasons[0].find("depth holes"), std::string::npos);

  // State columns that are not the URDF's joints: the episode fails, naming the joint.
  Episode renamed = ep;
  renamed.state.names[2] = "j3";
  Result<EpisodeCalibration> bad = CalibrateEpisode(renamed, Robot(), PandaOptions());
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("panda_joint3"), std::string::npos);
  EXPECT_NE(bad.status().message().find("calibrate.robot.joints"), std::string::npos);

  // A joint mapping naming a joint the URDF does not have.
  Options o = PandaOptions();
  o.joints.push_back({"panda_joint9", "x"});
  Result<RobotSurfaceModel> r = RobotSurfaceModel::Load(o);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("panda_joint9"), std::string::npos);

  // Wrist cameras: a link the URDF lacks, a camera the episode lacks, no start, a moving camera
  // not listed, and recipes that do not parse.
  o = PandaOptions();
  o.wrist_cameras = {{"front", "panda_wrist_mount", std::nullopt}};
  r = RobotSurfaceModel::Load(o);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("calibrate.wrist_cameras.front.link"), std::string::npos)
      << r.status().message();
  EXPECT_NE(r.status().message().find("panda_wrist_mount"), std::string::npos);
  o.wrist_cameras = {{"wrist", "panda_hand", std::nullopt}};
  bad = CalibrateEpisode(ep, Robot(), o);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("calibrate.wrist_cameras names 'wrist'"),
            std::string::npos)
      << bad.status().message();
  o.wrist_cameras = {{"front", "panda_hand", std::nullopt}};
  Episode no_prior = ep;
  no_prior.cameras[0].world_from_camera.clear();
  c = CalibrateEpisode(no_prior, Robot(), o);
  ASSERT_TRUE(c.ok()) << c.status().message();
  EXPECT_EQ(VerdictName(c->cameras[0].verdict), std::string("failed"));
  EXPECT_NE(c->cameras[0].reasons[0].find("a wrist camera needs a start"), std::string::npos)
      << c->cameras[0].reasons[0];
  EXPECT_FALSE(c->cameras[0].registered);
  Episode moving = ep;
  moving.cameras[0].world_from_camera.back()[3] += 0.1;
  c = CalibrateEpisode(moving, Robot(), PandaOptions());
  ASSERT_TRUE(c.ok());
  EXPECT_NE(c->cameras[0].reasons[0].find("name the link it is mounted on in "
                                          "calibrate.wrist_cameras"),
            std::string::npos)
      << c->cameras[0].reasons[0];
  Json recipe = PandaOptions().ToJson();
  recipe["wrist_cameras"] = {{"wrist", {{"link_from_camera", {1, 0, 0}}}}};
  Result<Options> parsed = Options::FromJson(recipe);
  ASSERT_FALSE(parsed.ok());
  EXPECT_NE(parsed.status().message().find("calibrate.wrist_cameras.wrist.link_from_camera: "
                                           "expected 16 numbers"),
            std::string::npos)
      << parsed.status().message();
  recipe["wrist_cameras"] = {{"wrist", {{"lnk", "panda_hand"}}}};
  EXPECT_FALSE(Options::FromJson(recipe).ok());
  recipe["wrist_cameras"] = {{"wrist", Json::object()}};
  parsed = Options::FromJson(recipe);
  ASSERT_FALSE(parsed.ok());
  EXPECT_NE(parsed.status().message().find("the link the camera is mounted on is required"),
            std::string::npos)
      << parsed.status().message();
  recipe["wrist_cameras"] = {{"wrist", {{"link", "panda_hand"}}}};
  parsed = Options::FromJson(recipe);
  ASSERT_TRUE(parsed.ok()) << parsed.status().message();
  EXPECT_EQ(parsed->ToJson()["wrist_cameras"]["wrist"]["link"], "panda_hand");
}

// A wrist camera on panda_hand (6 cm to the side of the hand and 5 cm behind it, looking past the
// fingers at the table), ray cast at every step from where the arm puts it, with the front camera
// fixed. Started from a mount off by 2.4 cm and 5 degrees (the recipe's link_from_camera), the
// registration to the robot and to the front camera's view of the same step brings
// link_from_camera back exactly (no noise), and with it every step's world_from_camera.
TEST(CalibratePanda, WristCameraExactWithoutNoise) {
  SKIP_WITHOUT_PANDA();
  Rig rig;
  rig.world_from_camera = FrontCamera();
  const std::vector<std::vector<double>> q = Configurations(6, 0.5);
  Episode ep = MakeEpisode(rig, q);
  const Mat4 mount = syn::LookAt({0.06, 0, -0.05}, {0, 0, 0.25}, {1, 0, 0});
  CameraStream wrist;
  wrist.name = "wrist";
  wrist.depth_width = 160;
  wrist.depth_height = 120;
  const Mat3 K = syn::MakeK(110, 110, 79.5, 59.5);
  for (const std::vector<double>& qt : q) {
    Result<Mat4> hand = Robot().robot().LinkPose(qt, "panda_hand");
    ASSERT_TRUE(hand.ok()) << hand.status().message();
    const Mat4 pose = Compose(*hand, mount);
    syn::MeshIndex index(PosedMesh(qt));
    Result<syn::RenderedDepth> r =
        syn::RenderDepth(index, {wrist.depth_width, wrist.depth_height, K, pose},
                         {.depth_quantum_m = 0});
    ASSERT_TRUE(r.ok()) << r.status().message();
    wrist.depth_m.push_back(r->depth_m);
    wrist.intrinsics.push_back(K);
    wrist.world_from_camera.push_back(pose);
  }
  ep.cameras.push_back(wrist);
  ep.cameras[0].world_from_camera.assign(ep.num_steps(), rig.world_from_camera);
  Options o = PandaOptions();
  o.frames = 4;
  o.wrist_cameras = {{"wrist", "panda_hand",
                      Perturbed(mount, {3, -3, 2}, {0.015, -0.015, 0.01})}};
  Result<EpisodeCalibration> c = CalibrateEpisode(ep, Robot(), o);
  ASSERT_TRUE(c.ok()) << c.status().message();
  ASSERT_EQ(c->cameras.size(), 2u);
  EXPECT_EQ(VerdictName(c->cameras[0].verdict), std::string("ok"));
  const CameraCalibration& w = c->cameras[1];
  EXPECT_EQ(w.camera, "wrist");
  EXPECT_EQ(w.start, "recipe");
  EXPECT_EQ(w.scene_cameras, std::vector<std::string>{"front"});
  ASSERT_TRUE(w.prior_spread.has_value());  // the source's poses are one rigid mount
  EXPECT_LT(w.prior_spread->first, 1e-9);
  EXPECT_EQ(VerdictName(w.verdict), std::string("ok")) << ::testing::PrintToString(w.reasons);
  const auto [t0, r0] = PoseDifference(*w.link_from_camera_prior, mount);
  const auto [dt, dr] = PoseDifference(w.link_from_camera, mount);
  std::printf("wrist, no noise: start %.1f mm %.2f deg -> %.3f mm %.4f deg, rms %.3f mm, %lld "
              "points\n", t0 * 1e3, r0, dt * 1e3, dr, w.registration.rms_m * 1e3,
              static_cast<long long>(w.registration.robot_points));
  EXPECT_GT(t0, 0.02);
  EXPECT_LT(dt, 1e-3);
  EXPECT_LT(dr, 0.1);
  ASSERT_EQ(w.world_from_camera_per_step.size(), q.size());
  for (size_t t = 0; t < q.size(); ++t) {
    EXPECT_LT(PoseDifference(w.world_from_camera_per_step[t], wrist.world_from_camera[t]).first,
              1e-3);
  }
  const Json& j = c->line["cameras"][1];
  EXPECT_EQ(j["link"], "panda_hand");
  EXPECT_EQ(j["world_from_camera_per_step"].size(), q.size());
  EXPECT_NEAR(j["change_mm"].get<double>(), t0 * 1e3, 2.0);
}

// Camera and joint-state clocks that disagree: the frame stamped t shows the arm of t + lag. The
// states are sampled at 15 Hz from a smooth trajectory; each depth frame is rendered from the
// trajectory itself at t + lag. time_offset.estimate recovers the lag.
TEST(CalibratePanda, RecoversTimeOffset) {
  SKIP_WITHOUT_PANDA();
  auto trajectory = [](double t) {
    std::vector<double> q = {0, -0.785, 0, -2.356, 0, 1.571, 0.785, 0.03};
    for (int j = 0; j < 7; ++j) q[j] += 0.45 * std::sin(2 * M_PI * 0.35 * t + 0.9 * j);
    return q;
  };
  const double rate = 15;
  const int steps = 24;
  for (double lag : {0.0, 0.05, 0.12}) {
    Rig rig;
    rig.world_from_camera = FrontCamera();
    std::vector<std::vector<double>> shown, states;
    for (int i = 0; i < steps; ++i) {
      shown.push_back(trajectory(i / rate + lag));
      states.push_back(trajectory(i / rate));
    }
    Episode ep = MakeEpisode(rig, shown);  // depth of the arm at t + lag
    for (int i = 0; i < steps; ++i) {
      std::copy(states[i].begin(), states[i].end(), ep.state.row(i));
      ep.timestamps_s[i] = i / rate;
    }
    ep.cameras[0].world_from_camera.assign(ep.num_steps(),
                                           Perturbed(rig.world_from_camera, {3, -2, 2}, {0.02, 0, 0}));
    Options o = PandaOptions();
    o.estimate_time_offset = true;
    o.max_time_offset_s = 0.2;
    Result<EpisodeCalibration> c = CalibrateEpisode(ep, Robot(), o);
    ASSERT_TRUE(c.ok()) << c.status().message();
    const CameraCalibration& cc = c->cameras[0];
    ASSERT_TRUE(cc.registration.time_offset_s.has_value());
    const auto [dt, dr] = PoseDifference(cc.world_from_camera, rig.world_from_camera);
    std::printf("lag %.3f s: cross-correlation %s s, solved %.4f s (1-sigma %.4f s); pose %.3f mm "
                "%.4f deg\n",
                lag, DumpLine(c->line["cameras"][0]["time_offset_xcorr_s"]).c_str(),
                *cc.registration.time_offset_s, cc.registration.time_offset_std_s, dt * 1e3, dr);
    std::printf("  notes: %s\n", DumpLine(c->line["cameras"][0]["notes"]).c_str());
    // Within 5 % of the 15 Hz frame period (3.3 ms).
    EXPECT_NEAR(*cc.registration.time_offset_s, lag, 0.05 / rate) << "lag " << lag;
    EXPECT_LT(dt, 1e-3);
    EXPECT_LT(dr, 0.1);
    EXPECT_EQ(VerdictName(cc.verdict), std::string("ok")) << ::testing::PrintToString(cc.reasons);
  }
}

// A robot standing on a table: world != base. The state carries the joints and the TCP's world
// pose (as RLBench's gripper_pose); world_from_base: hand_eye finds the base from those before the
// camera, whose result must land at world_from_base * base_from_camera.
TEST(CalibratePanda, BaseInWorldByHandEye) {
  SKIP_WITHOUT_PANDA();
  Rig rig;
  rig.world_from_camera = FrontCamera();  // base_from_camera (rendering is in the base frame)
  const std::vector<std::vector<double>> q = Configurations(8, 0.5);
  Episode ep = MakeEpisode(rig, q);
  const Mat4 world_from_base =
      PoseFromRotationTranslation(RotationFromAxisAngle({0, 0, 0.3}), {-0.3, 0.1, 0.75});
  // The tool: franka's TCP (0.1034 m along the flange z, yawed -45 degrees).
  const Mat4 flange_from_tool =
      PoseFromRotationTranslation(RotationFromAxisAngle({0, 0, -M_PI / 4}), {0, 0, 0.1034});
  NamedMatrix st(kJoints, ep.state.rows);
  st.names.insert(st.names.end(), {"x", "y", "z", "qx", "qy", "qz", "qw"});
  st.values.assign(st.rows * st.names.size(), 0);
  for (int64_t t = 0; t < st.rows; ++t) {
    std::copy(q[t].begin(), q[t].end(), st.row(t));
    Result<Mat4> flange = Robot().robot().LinkPose(q[t], "panda_link8");
    ASSERT_TRUE(flange.ok());
    const Mat4 tool = Compose(Compose(world_from_base, *flange), flange_from_tool);
    Eigen::Matrix3d R;
    for (int i = 0; i < 9; ++i) R(i / 3, i % 3) = tool[4 * (i / 3) + i % 3];
    const Eigen::Quaterniond qt(R);
    const double v[7] = {tool[3], tool[7], tool[11], qt.x(), qt.y(), qt.z(), qt.w()};
    std::copy(v, v + 7, st.row(t) + kJoints.size());
  }
  ep.state = st;
  const Mat4 truth = Compose(world_from_base, rig.world_from_camera);
  ep.cameras[0].world_from_camera.assign(ep.num_steps(),
                                         Perturbed(truth, {4, 4, -4}, {0.03, 0.02, 0.0}));
  Options o = PandaOptions();
  o.hand_eye_flange_link = "panda_link8";
  o.hand_eye_tool_columns = {"x", "y", "z", "qx", "qy", "qz", "qw"};
  Result<EpisodeCalibration> c = CalibrateEpisode(ep, Robot(), o);
  ASSERT_TRUE(c.ok()) << c.status().message();
  const auto [bt, br] = PoseDifference(c->world_from_base, world_from_base);
  EXPECT_LT(bt, 1e-6);
  EXPECT_LT(br, 1e-4);
  const auto [dt, dr] = PoseDifference(c->cameras[0].world_from_camera, truth);
  EXPECT_EQ(VerdictName(c->cameras[0].verdict), std::string("ok"));
  EXPECT_LT(dt, 1e-3);
  EXPECT_LT(dr, 0.1);
  ASSERT_TRUE(c->line.contains("hand_eye"));

  // A flange that rotates about one axis only (the arm barely moves): the hand-eye cannot place
  // the base, and every camera fails with its reason instead of a guess.
  Episode still = ep;
  for (int64_t t = 1; t < still.state.rows; ++t) {
    std::copy(still.state.row(0), still.state.row(0) + still.state.cols(), still.state.row(t));
  }
  c = CalibrateEpisode(still, Robot(), o);
  ASSERT_TRUE(c.ok());
  EXPECT_EQ(VerdictName(c->cameras[0].verdict), std::string("failed"));
  EXPECT_NE(c->cameras[0].reasons[0].find("hand-eye"), std::string::npos) << c->cameras[0].reasons[0];
}

// Commanded vs measured: actions are joint targets the state reaches 200 ms later. Reported per
// episode (action_to_state_lag_s), apart from the cameras.
TEST(CalibratePanda, ActionToStateLag) {
  SKIP_WITHOUT_PANDA();
  auto joint = [](double t) {  // stop-and-go: bursts of motion a cross-correlation can lock on
    return 0.4 * std::sin(2 * M_PI * 0.3 * t) * std::sin(2 * M_PI * 0.3 * t) *
           (std::fmod(t, 2.0) < 1.2 ? 1.0 : 0.2);
  };
  const double rate = 15, lag = 0.2;
  Episode ep;
  ep.id = "lag";
  const int n = 90;
  ep.state = NamedMatrix(kJoints, n);
  ep.action = NamedMatrix(kJoints, n);
  for (int i = 0; i < n; ++i) {
    const double t = i / rate;
    ep.timestamps_s.push_back(t);
    for (int j = 0; j < 7; ++j) {
      ep.state.at(i, j) = joint(t) * (j + 1) * 0.2;
      ep.action.at(i, j) = joint(t + lag) * (j + 1) * 0.2;
    }
  }
  Result<EpisodeCalibration> c = CalibrateEpisode(ep, Robot(), PandaOptions());
  ASSERT_TRUE(c.ok()) << c.status().message();
  ASSERT_TRUE(c->line["action_to_state_lag_s"].is_number()) << DumpLine(c->line);
  EXPECT_NEAR(c->line["action_to_state_lag_s"].get<double>(), lag, 0.25 / rate);
  EXPECT_TRUE(c->line["cameras"].empty());
}

TEST(CalibratePanda, ChooseStepsSpreadsConfigurations) {
  std::vector<std::vector<double>> q = {{0, 0}, {0.01, 0}, {1, 0}, {1, 1}, {0, 1}, {0.5, 0.5}};
  int distinct = 0;
  EXPECT_EQ(ChooseSteps(q, {0, 1, 2, 3, 4, 5}, 4, 0.1, &distinct),
            (std::vector<int64_t>{0, 2, 3, 4}));
  EXPECT_EQ(distinct, 4);
  EXPECT_EQ(ChooseSteps({{0, 0}, {0, 0}, {0.05, 0}}, {0, 1, 2}, 3, 0.1, &distinct).size(), 2u);
  EXPECT_EQ(distinct, 1);
}

}  // namespace
}  // namespace lastcot::calibrate
