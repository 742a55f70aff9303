#include "stages/calibrate/hand_eye.h"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <Eigen/Geometry>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <string>
#include <vector>

#include "formats/rlbench/rlbench_reader.h"
#include "formats/urdf/kinematics.h"

namespace lastcot::calibrate {
namespace {

namespace fs = std::filesystem;
using Eigen::Isometry3d;
using Eigen::Matrix3d;
using Eigen::Quaterniond;
using Eigen::Vector3d;

// splitmix64 + Box-Muller: a fixed algorithm, so every machine draws the same poses (the
// standard library's distributions are implementation-defined).
class Rng {
 public:
  explicit Rng(uint64_t seed) : s_(seed) {}
  double Uniform(double lo, double hi) {
    uint64_t z = (s_ += 0x9e3779b97f4a7c15ULL);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
    z ^= z >> 31;
    return lo + (hi - lo) * static_cast<double>(z >> 11) * 0x1.0p-53;
  }
  double Normal() {
    const double u = Uniform(0x1.0p-53, 1), v = Uniform(0, 1);
    return std::sqrt(-2 * std::log(u)) * std::cos(2 * M_PI * v);
  }
  Vector3d Normal3(double sigma) { return sigma * Vector3d(Normal(), Normal(), Normal()); }
  Matrix3d Rotation() {  // uniform on SO(3): a normalised Gaussian 4-vector
    Quaterniond q(Normal(), Normal(), Normal(), Normal());
    return q.normalized().toRotationMatrix();
  }
  Isometry3d Pose(double half_extent_m) {
    Isometry3d T = Isometry3d::Identity();
    T.linear() = Rotation();
    T.translation() = Vector3d(Uniform(-half_extent_m, half_extent_m),
                               Uniform(-half_extent_m, half_extent_m),
                               Uniform(-half_extent_m, half_extent_m));
    return T;
  }

 private:
  uint64_t s_;
};

Matrix3d Exp(const Vector3d& w) {
  const double a = w.norm();
  return a == 0 ? Matrix3d::Identity() : Eigen::AngleAxisd(a, w / a).toRotationMatrix();
}
Vector3d Log(const Matrix3d& R) {
  const Eigen::AngleAxisd aa(R);
  return aa.angle() * aa.axis();
}

Mat4 ToMat4(const Isometry3d& T) {
  Mat4 m{};
  for (int r = 0; r < 4; ++r) {
    for (int c = 0; c < 4; ++c) m[4 * r + c] = T.matrix()(r, c);
  }
  m[12] = m[13] = m[14] = 0;
  m[15] = 1;
  return m;
}
Isometry3d FromMat4(const Mat4& m) {
  Isometry3d T = Isometry3d::Identity();
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 4; ++c) T.matrix()(r, c) = m[4 * r + c];
  }
  return T;
}

double RotationErrorDeg(const Isometry3d& a, const Isometry3d& b) {
  return Eigen::AngleAxisd(a.linear().transpose() * b.linear()).angle() * 180 / M_PI;
}
double TranslationError(const Isometry3d& a, const Isometry3d& b) {
  return (a.translation() - b.translation()).norm();
}

// A synthetic calibration: the truth, and n pose pairs with optional noise on the tool poses
// (translation sigma per axis, rotation sigma per axis applied in the tool frame).
struct Scene {
  Isometry3d world_from_base, flange_from_tool;
  std::vector<Isometry3d> flange_truth;  // base_from_flange
  std::vector<Mat4> flange, tool;
};

Scene MakeScene(uint64_t seed, int n) {
  Rng rng(seed);
  Scene s;
  s.world_from_base = rng.Pose(1.0);
  s.flange_from_tool = rng.Pose(0.15);
  for (int i = 0; i < n; ++i) s.flange_truth.push_back(rng.Pose(0.5));
  return s;
}

void AddObservations(Scene* s, uint64_t noise_seed, double sigma_t, double sigma_r) {
  Rng rng(noise_seed);
  s->flange.clear();
  s->tool.clear();
  for (const Isometry3d& f : s->flange_truth) {
    Isometry3d tool = s->world_from_base * f * s->flange_from_tool;
    if (sigma_t > 0 || sigma_r > 0) {
      tool.linear() = Matrix3d(tool.linear() * Exp(rng.Normal3(sigma_r)));
      tool.translation() += rng.Normal3(sigma_t);
    }
    s->flange.push_back(ToMat4(f));
    s->tool.push_back(ToMat4(tool));
  }
}

void ExpectNear(const Mat4& got, const Isometry3d& want, double tol, const char* what) {
  for (int k = 0; k < 12; ++k) {
    EXPECT_NEAR(got[k], want.matrix()(k / 4, k % 4), tol) << what << " element " << k;
  }
  EXPECT_EQ(got[15], 1.0);
}

TEST(HandEye, ExactRecoveryWithoutNoise) {
  for (int n : {3, 4, 10, 50}) {
    SCOPED_TRACE("poses " + std::to_string(n));
    Scene s = MakeScene(100 + n, n);
    AddObservations(&s, 0, 0, 0);
    Result<HandEyeResult> lin = LinearRobotWorldHandEye(s.flange, s.tool, {});
    ASSERT_TRUE(lin.ok()) << lin.status().ToString();
    ExpectNear(lin->world_from_base, s.world_from_base, 1e-9, "linear world_from_base");
    ExpectNear(lin->flange_from_tool, s.flange_from_tool, 1e-9, "linear flange_from_tool");

    Result<HandEyeResult> r = SolveRobotWorldHandEye(s.flange, s.tool, {});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    ExpectNear(r->world_from_base, s.world_from_base, 1e-9, "world_from_base");
    ExpectNear(r->flange_from_tool, s.flange_from_tool, 1e-9, "flange_from_tool");
    EXPECT_LT(r->rms_translation_m, 1e-9);
    EXPECT_LT(r->rms_rotation_deg, 1e-7);
    EXPECT_EQ(r->poses_used, n);
    for (double c : r->covariance) EXPECT_LT(std::abs(c), 1e-18);  // zero residual: zero variance
  }
}

// 1 mm and 0.01 rad (0.57 deg) per axis on the tool poses, 40 poses: the errors stay within a
// few standard errors, and the residuals are the noise.
TEST(HandEye, BoundedErrorWithNoise) {
  Scene s = MakeScene(7, 40);
  AddObservations(&s, 8, 0.001, 0.01);
  Result<HandEyeResult> r = SolveRobotWorldHandEye(s.flange, s.tool, {});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const Isometry3d X = FromMat4(r->world_from_base), Y = FromMat4(r->flange_from_tool);
  EXPECT_LT(TranslationError(X, s.world_from_base), 0.002);
  EXPECT_LT(RotationErrorDeg(X, s.world_from_base), 0.3);
  EXPECT_LT(TranslationError(Y, s.flange_from_tool), 0.002);
  EXPECT_LT(RotationErrorDeg(Y, s.flange_from_tool), 0.3);
  // Residual rms of 3-d Gaussian noise: sqrt(3) sigma, less the fitted degrees of freedom.
  EXPECT_NEAR(r->rms_translation_m, std::sqrt(3.0) * 0.001, 0.0004);
  EXPECT_NEAR(r->rms_rotation_deg, std::sqrt(3.0) * 0.01 * 180 / M_PI, 0.25);
  // The refinement is at least as good as the linear start on the residuals it minimises.
  Result<HandEyeResult> lin = LinearRobotWorldHandEye(s.flange, s.tool, {});
  ASSERT_TRUE(lin.ok());
  EXPECT_LE(r->rms_translation_m, lin->rms_translation_m * (1 + 1e-9));
  for (int i = 0; i < 6; ++i) EXPECT_GT(r->covariance[7 * i], 0) << i;
}

// The covariance is what its name says: over 300 noise draws the spread of the world_from_base
// errors (world-frame rotation vector, translation) matches the mean reported covariance.
TEST(HandEye, CovarianceMatchesMonteCarloSpread) {
  Scene s = MakeScene(21, 12);
  const int trials = 300;
  Eigen::Matrix<double, 6, 6> empirical = Eigen::Matrix<double, 6, 6>::Zero();
  Eigen::Matrix<double, 6, 6> reported = Eigen::Matrix<double, 6, 6>::Zero();
  for (int k = 0; k < trials; ++k) {
    // Rotation noise = translation noise / rotation_weight_m (0.1): the weighted residuals share
    // one variance, as the scaling assumes.
    AddObservations(&s, 1000 + k, 0.002, 0.02);
    Result<HandEyeResult> r = SolveRobotWorldHandEye(s.flange, s.tool, {});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    const Isometry3d X = FromMat4(r->world_from_base);
    Eigen::Matrix<double, 6, 1> e;
    e.head<3>() = Log(X.linear() * s.world_from_base.linear().transpose());  // R = Exp(w) R_true
    e.tail<3>() = X.translation() - s.world_from_base.translation();
    empirical += e * e.transpose() / trials;
    reported += Eigen::Map<const Eigen::Matrix<double, 6, 6, Eigen::RowMajor>>(
                    r->covariance.data()) / trials;
  }
  for (int i = 0; i < 6; ++i) {
    const double ratio = empirical(i, i) / reported(i, i);
    EXPECT_GT(ratio, 0.7) << "component " << i << ": " << empirical(i, i) << " vs "
                          << reported(i, i);
    EXPECT_LT(ratio, 1.4) << "component " << i << ": " << empirical(i, i) << " vs "
                          << reported(i, i);
  }
  // Off-diagonal terms too (as correlations), within sampling error of 300 draws.
  for (int i = 0; i < 6; ++i) {
    for (int j = 0; j < i; ++j) {
      const double ce = empirical(i, j) / std::sqrt(empirical(i, i) * empirical(j, j));
      const double cr = reported(i, j) / std::sqrt(reported(i, i) * reported(j, j));
      EXPECT_NEAR(ce, cr, 0.2) << i << "," << j;
    }
  }
}

// OpenCV's calibrateRobotWorldHandEye (Shah and Li) as the independent implementation of the
// linear start. OpenCV solves A X = Z B with A = cam_from_world, B = gripper_from_base:
// cam = our tool, gripper = our flange, X = world_from_base, Z = tool_from_flange.
struct OpenCvResult {
  Isometry3d world_from_base, flange_from_tool;
};
OpenCvResult OpenCvHandEye(const std::vector<Mat4>& flange, const std::vector<Mat4>& tool,
                           cv::RobotWorldHandEyeCalibrationMethod method) {
  std::vector<cv::Mat> r_w2c, t_w2c, r_b2g, t_b2g;
  for (size_t i = 0; i < flange.size(); ++i) {
    const Isometry3d cam_from_world = FromMat4(tool[i]).inverse();
    const Isometry3d gripper_from_base = FromMat4(flange[i]).inverse();
    // A fresh cv::Mat each time: eigen2cv writes into an allocated Mat's (shared) buffer.
    auto mat = [](const auto& eigen) {
      cv::Mat m;
      cv::eigen2cv(eigen, m);
      return m;
    };
    r_w2c.push_back(mat(Matrix3d(cam_from_world.linear())));
    t_w2c.push_back(mat(Vector3d(cam_from_world.translation())));
    r_b2g.push_back(mat(Matrix3d(gripper_from_base.linear())));
    t_b2g.push_back(mat(Vector3d(gripper_from_base.translation())));
  }
  cv::Mat r_b2w, t_b2w, r_g2c, t_g2c;
  cv::calibrateRobotWorldHandEye(r_w2c, t_w2c, r_b2g, t_b2g, r_b2w, t_b2w, r_g2c, t_g2c, method);
  Matrix3d R;
  Vector3d t;
  OpenCvResult out;
  cv::cv2eigen(r_b2w, R);
  cv::cv2eigen(t_b2w, t);
  out.world_from_base = Isometry3d::Identity();
  out.world_from_base.linear() = R;
  out.world_from_base.translation() = t;
  cv::cv2eigen(r_g2c, R);
  cv::cv2eigen(t_g2c, t);
  Isometry3d tool_from_flange = Isometry3d::Identity();
  tool_from_flange.linear() = R;
  tool_from_flange.translation() = t;
  out.flange_from_tool = tool_from_flange.inverse();
  return out;
}

TEST(HandEye, LinearStartAgreesWithOpenCv) {
  for (auto method : {cv::CALIB_ROBOT_WORLD_HAND_EYE_SHAH, cv::CALIB_ROBOT_WORLD_HAND_EYE_LI}) {
    SCOPED_TRACE(method == cv::CALIB_ROBOT_WORLD_HAND_EYE_SHAH ? "Shah" : "Li");
    // Exact poses: both recover the truth, hence each other.
    Scene s = MakeScene(31, 8);
    AddObservations(&s, 0, 0, 0);
    OpenCvResult cv_exact = OpenCvHandEye(s.flange, s.tool, method);
    Result<HandEyeResult> lin = LinearRobotWorldHandEye(s.flange, s.tool, {});
    ASSERT_TRUE(lin.ok()) << lin.status().ToString();
    const Isometry3d X = FromMat4(lin->world_from_base), Y = FromMat4(lin->flange_from_tool);
    EXPECT_LT(TranslationError(X, cv_exact.world_from_base), 1e-8);
    EXPECT_LT(RotationErrorDeg(X, cv_exact.world_from_base), 1e-7);
    EXPECT_LT(TranslationError(Y, cv_exact.flange_from_tool), 1e-8);
    EXPECT_LT(RotationErrorDeg(Y, cv_exact.flange_from_tool), 1e-7);

    // Noisy poses: the formulations differ (OpenCV works on the inverted poses), so the answers
    // differ by a fraction of the noise, not by more.
    Scene n = MakeScene(32, 30);
    AddObservations(&n, 33, 0.001, 0.005);
    OpenCvResult cv_noisy = OpenCvHandEye(n.flange, n.tool, method);
    Result<HandEyeResult> lin_noisy = LinearRobotWorldHandEye(n.flange, n.tool, {});
    ASSERT_TRUE(lin_noisy.ok());
    const Isometry3d Xn = FromMat4(lin_noisy->world_from_base);
    const Isometry3d Yn = FromMat4(lin_noisy->flange_from_tool);
    EXPECT_LT(TranslationError(Xn, cv_noisy.world_from_base), 0.002);
    EXPECT_LT(RotationErrorDeg(Xn, cv_noisy.world_from_base), 0.2);
    EXPECT_LT(TranslationError(Yn, cv_noisy.flange_from_tool), 0.002);
    EXPECT_LT(RotationErrorDeg(Yn, cv_noisy.flange_from_tool), 0.2);
    EXPECT_LT(TranslationError(cv_noisy.world_from_base, n.world_from_base), 0.004);
  }
}

TEST(HandEye, DeterministicOutput) {
  Scene s = MakeScene(3, 20);
  AddObservations(&s, 4, 0.001, 0.01);
  Result<HandEyeResult> a = SolveRobotWorldHandEye(s.flange, s.tool, {});
  Result<HandEyeResult> b = SolveRobotWorldHandEye(s.flange, s.tool, {});
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->world_from_base, b->world_from_base);
  EXPECT_EQ(a->flange_from_tool, b->flange_from_tool);
  EXPECT_EQ(a->covariance, b->covariance);
}

std::string Error(const Result<HandEyeResult>& r) {
  return r.ok() ? "ok" : r.status().message();
}

TEST(HandEyeErrors, TooFewPosesAndSizeMismatch) {
  Scene s = MakeScene(5, 3);
  AddObservations(&s, 0, 0, 0);
  std::vector<Mat4> two_f(s.flange.begin(), s.flange.begin() + 2);
  std::vector<Mat4> two_t(s.tool.begin(), s.tool.begin() + 2);
  Result<HandEyeResult> r = SolveRobotWorldHandEye(two_f, two_t, {});
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(Error(r), "hand-eye: 2 pose pairs, at least 3 needed (options.min_poses; 3 is the "
                      "least that determines both transforms)");
  EXPECT_EQ(Error(SolveRobotWorldHandEye(s.flange, s.tool, {.min_poses = 4})),
            "hand-eye: 3 pose pairs, at least 4 needed (options.min_poses; 3 is the least that "
            "determines both transforms)");
  EXPECT_EQ(Error(SolveRobotWorldHandEye(s.flange, two_t, {})),
            "hand-eye: 3 base_from_flange poses but 2 world_from_tool poses: one of each per step");
}

TEST(HandEyeErrors, TooSimilarPoses) {
  // Pure translations: the flange never rotates.
  Scene s = MakeScene(6, 10);
  for (Isometry3d& f : s.flange_truth) f.linear() = s.flange_truth[0].linear();
  AddObservations(&s, 0, 0, 0);
  Result<HandEyeResult> r = SolveRobotWorldHandEye(s.flange, s.tool, {});
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidData);
  EXPECT_NE(Error(r).find("hand-eye: the 10 poses are too similar: the flange rotates at most 0 "
                          "deg from the first pose and 0 deg about a second axis"),
            std::string::npos)
      << Error(r);
  EXPECT_EQ(LinearRobotWorldHandEye(s.flange, s.tool, {}).status().code(),
            StatusCode::kInvalidData);

  // Rotations about one axis only (the flange's z, as a wrist spinning in place): large rotations,
  // but the translation along that axis is undetermined.
  Scene z = MakeScene(6, 10);
  for (size_t i = 0; i < z.flange_truth.size(); ++i) {
    z.flange_truth[i].linear() =
        z.flange_truth[0].linear() * Exp(Vector3d(0, 0, 0.3 * static_cast<double>(i)));
  }
  AddObservations(&z, 0, 0, 0);
  r = SolveRobotWorldHandEye(z.flange, z.tool, {});
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidData);
  EXPECT_NE(Error(r).find("about a second axis"), std::string::npos) << Error(r);
  EXPECT_NE(Error(r).find("rotates at most 155 deg"), std::string::npos) << Error(r);

  // Small rotations (2 deg): rejected at the default threshold, accepted when it is lowered.
  Scene small = MakeScene(8, 10);
  Rng rng(9);
  for (size_t i = 1; i < small.flange_truth.size(); ++i) {
    small.flange_truth[i].linear() =
        small.flange_truth[0].linear() * Exp(rng.Normal3(1.0).normalized() * (2 * M_PI / 180));
  }
  AddObservations(&small, 0, 0, 0);
  EXPECT_EQ(SolveRobotWorldHandEye(small.flange, small.tool, {}).status().code(),
            StatusCode::kInvalidData);
  Result<HandEyeResult> low =
      SolveRobotWorldHandEye(small.flange, small.tool, {.min_rotation_spread_deg = 1});
  ASSERT_TRUE(low.ok()) << low.status().ToString();
  ExpectNear(low->world_from_base, small.world_from_base, 1e-7, "world_from_base");
}

TEST(HandEyeErrors, NotRigidAndBadOptions) {
  Scene s = MakeScene(10, 5);
  AddObservations(&s, 0, 0, 0);
  std::vector<Mat4> tool = s.tool;
  for (int k : {0, 1, 2}) tool[3][k] *= 1.01;  // a scaled first row
  Result<HandEyeResult> r = SolveRobotWorldHandEye(s.flange, tool, {});
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(Error(r).find("hand-eye: world_from_tool[3] is not a rigid transform: rotation is not "
                          "orthonormal"),
            std::string::npos)
      << Error(r);
  std::vector<Mat4> flange = s.flange;
  flange[1][7] = std::nan("");
  EXPECT_EQ(Error(SolveRobotWorldHandEye(flange, s.tool, {})),
            "hand-eye: base_from_flange[1] is not a rigid transform: it has a non-finite entry");

  EXPECT_EQ(Error(SolveRobotWorldHandEye(s.flange, s.tool, {.min_poses = 2})),
            "hand-eye options: min_poses: 2 is below 3, the fewest that determine both transforms");
  EXPECT_EQ(Error(SolveRobotWorldHandEye(s.flange, s.tool, {.min_rotation_spread_deg = -1})),
            "hand-eye options: min_rotation_spread_deg: must be in [0, 180) degrees");
  EXPECT_EQ(Error(SolveRobotWorldHandEye(s.flange, s.tool, {.rotation_weight_m = 0})),
            "hand-eye options: rotation_weight_m: must be a finite number > 0 (metres per radian)");
}

// ---- The shared RLBench episode: CoppeliaSim's Panda against franka_description's URDF ----

const fs::path kShared = LASTCOT_SHARED_DATA;
const fs::path kEpisode = kShared / "rlbench/reach_target/variation0/episodes/episode0";
const fs::path kUrdf = kShared / "robots/panda/panda.urdf";

TEST(HandEyeRlbench, BaseAndGripperFrameOfReachTarget) {
  if (!fs::exists(kEpisode / "low_dim_obs.pkl") || !fs::exists(kUrdf)) {
    GTEST_SKIP() << "shared data not present (" << kEpisode << ", " << kUrdf
                 << "): the RLBench hand-eye check needs the shared RLBench sample and Panda URDF";
  }
  Result<std::unique_ptr<EpisodeReader>> reader = RlbenchReaderRegistration().create(
      nlohmann::json{{"state", "joint_positions"},
                     {"extra_state", {"gripper_pose"}},
                     {"cameras", nlohmann::json::array()},
                     {"depth", false}});
  ASSERT_TRUE(reader.ok()) << reader.status().ToString();
  Result<std::unique_ptr<ItemCursor>> cursor = (*reader)->Open(kEpisode.string());
  ASSERT_TRUE(cursor.ok()) << cursor.status().ToString();
  Result<std::optional<RawItem>> item = (*cursor)->Next();
  ASSERT_TRUE(item.ok() && item->has_value());
  Result<Episode> ep = (*reader)->Decode(**item);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  const NamedMatrix& st = ep->state;
  ASSERT_EQ(st.cols(), 15);  // joint_0..6, gripper_open, x, y, z, qx, qy, qz, qw
  ASSERT_EQ(st.names[8], "x");

  Result<KinematicChain> panda = KinematicChain::FromUrdfFile(kUrdf.string(), "panda_link0",
                                                              "panda_link8");
  ASSERT_TRUE(panda.ok()) << panda.status().ToString();
  ASSERT_EQ(panda->num_joints(), 7);
  std::vector<Mat4> flange, tool;
  for (int64_t t = 0; t < st.rows; ++t) {
    const double* row = st.row(t);
    Result<Mat4> f = panda->Forward(std::span<const double>(row, 7));
    ASSERT_TRUE(f.ok()) << f.status().ToString();
    flange.push_back(*f);
    Isometry3d T = Isometry3d::Identity();
    T.linear() = Quaterniond(row[14], row[11], row[12], row[13]).normalized().toRotationMatrix();
    T.translation() = Vector3d(row[8], row[9], row[10]);
    tool.push_back(ToMat4(T));
  }
  Result<HandEyeResult> r = SolveRobotWorldHandEye(flange, tool, {.min_rotation_spread_deg = 0.1});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const Isometry3d X = FromMat4(r->world_from_base), Y = FromMat4(r->flange_from_tool);
  const Vector3d x_rpy = X.linear().eulerAngles(2, 1, 0).reverse();  // for the report only
  const Vector3d y_axis_angle = Log(Y.linear());
  std::printf("RLBench reach_target episode0, %d steps, panda_link0 -> panda_link8:\n",
              r->poses_used);
  std::printf("  residual rms: %.4f mm, %.4f deg\n", r->rms_translation_m * 1000,
              r->rms_rotation_deg);
  std::printf("  world_from_base: t = (%.5f, %.5f, %.5f) m, R = [%.5f %.5f %.5f; %.5f %.5f %.5f; "
              "%.5f %.5f %.5f]\n",
              X.translation()[0], X.translation()[1], X.translation()[2], X.linear()(0, 0),
              X.linear()(0, 1), X.linear()(0, 2), X.linear()(1, 0), X.linear()(1, 1),
              X.linear()(1, 2), X.linear()(2, 0), X.linear()(2, 1), X.linear()(2, 2));
  std::printf("  flange_from_tool: t = (%.5f, %.5f, %.5f) m, rotation vector = (%.5f, %.5f, "
              "%.5f) rad = %.3f deg about (%.4f, %.4f, %.4f)\n",
              Y.translation()[0], Y.translation()[1], Y.translation()[2], y_axis_angle[0],
              y_axis_angle[1], y_axis_angle[2], y_axis_angle.norm() * 180 / M_PI,
              y_axis_angle.normalized()[0], y_axis_angle.normalized()[1],
              y_axis_angle.normalized()[2]);
  std::printf("  sd world_from_base: rot (%.2e, %.2e, %.2e) rad, t (%.2e, %.2e, %.2e) m\n",
              std::sqrt(r->covariance[0]), std::sqrt(r->covariance[7]),
              std::sqrt(r->covariance[14]), std::sqrt(r->covariance[21]),
              std::sqrt(r->covariance[28]), std::sqrt(r->covariance[35]));
  (void)x_rpy;
  for (int shift = -3; shift <= 3; ++shift) {
    std::vector<Mat4> f2, t2;
    for (int i = 0; i < static_cast<int>(flange.size()); ++i) {
      const int j = i + shift;
      if (j < 0 || j >= static_cast<int>(flange.size())) continue;
      f2.push_back(flange[i]);
      t2.push_back(tool[j]);
    }
    Result<HandEyeResult> rs = SolveRobotWorldHandEye(f2, t2, {.min_rotation_spread_deg = 0.1});
    if (rs.ok()) std::printf("  shift %d: %.4f mm %.4f deg\n", shift, rs->rms_translation_m * 1000, rs->rms_rotation_deg);
  }
  // Calibration-free check of the kinematics: the rotation angle and the screw translation of a
  // relative motion are invariant under AX = YB.
  for (size_t i = 0; i < flange.size(); i += 5) {
    const Isometry3d b = FromMat4(flange[0]).inverse() * FromMat4(flange[i]);
    const Isometry3d t = FromMat4(tool[0]).inverse() * FromMat4(tool[i]);
    const Vector3d wb = Log(b.linear()), wt = Log(t.linear());
    const double db = wb.norm() > 0 ? wb.normalized().dot(b.translation()) : 0;
    const double dt = wt.norm() > 0 ? wt.normalized().dot(t.translation()) : 0;
    std::printf("  step %zu: angle flange %.4f tool %.4f deg; screw d flange %.5f tool %.5f m; |dt| flange %.5f tool %.5f\n", i,
                wb.norm() * 180 / M_PI, wt.norm() * 180 / M_PI, db, dt, b.translation().norm(), t.translation().norm());
  }
  RecordProperty("rms_translation_mm", std::to_string(r->rms_translation_m * 1000));
  RecordProperty("rms_rotation_deg", std::to_string(r->rms_rotation_deg));
}

}  // namespace
}  // namespace lastcot::calibrate
