#include "stages/calibrate/hand_eye.h"

#include <gtest/gtest.h>

#include <ceres/ceres.h>
#include <ceres/rotation.h>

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

// Per step: RLBench's joint positions and world_from_tool from its gripper_pose, read in one
// episode (extra_state), and base_from_flange from forward kinematics of the shared URDF
// (panda_link0 -> panda_link8).
struct RlbenchPoses {
  std::vector<std::vector<double>> q;
  std::vector<Mat4> flange, tool;
};
Result<RlbenchPoses> ReadRlbenchPoses(const KinematicChain& panda) {
  LASTCOT_ASSIGN_OR_RETURN(std::unique_ptr<EpisodeReader> reader,
                           RlbenchReaderRegistration().create(
                               nlohmann::json{{"state", "joint_positions"},
                                              {"extra_state", {"gripper_pose"}},
                                              {"cameras", nlohmann::json::array()},
                                              {"depth", false}}));
  LASTCOT_ASSIGN_OR_RETURN(std::unique_ptr<ItemCursor> cursor, reader->Open(kEpisode.string()));
  LASTCOT_ASSIGN_OR_RETURN(std::optional<RawItem> item, cursor->Next());
  if (!item) return NotFound("no episode");
  LASTCOT_ASSIGN_OR_RETURN(Episode ep, reader->Decode(*item));
  const NamedMatrix& st = ep.state;
  const std::vector<std::string> want = {"joint_0", "joint_1", "joint_2", "joint_3", "joint_4",
                                         "joint_5", "joint_6", "gripper_open", "x", "y", "z",
                                         "qx", "qy", "qz", "qw"};
  if (st.names != want) return InvalidData("unexpected state columns");
  RlbenchPoses p;
  for (int64_t t = 0; t < st.rows; ++t) {
    const double* row = st.row(t);
    p.q.emplace_back(row, row + 7);
    LASTCOT_ASSIGN_OR_RETURN(Mat4 f, panda.Forward(p.q.back()));
    p.flange.push_back(f);
    Isometry3d T = Isometry3d::Identity();
    T.linear() = Quaterniond(row[14], row[11], row[12], row[13]).normalized().toRotationMatrix();
    T.translation() = Vector3d(row[8], row[9], row[10]);
    p.tool.push_back(ToMat4(T));
  }
  return p;
}

// A diagnosis beyond the library: flange_from_tool with the structure of franka_description's TCP
// (a yaw psi about the flange z and an offset z along it, nothing else), world_from_base free,
// and optionally constant offsets added to RLBench's joints 2-6 (joints 1 and 7 trade with the
// base's and the tool's yaw). Residuals as in hand_eye.cc (translation; rotation vector * 0.1 m);
// forward kinematics by KDL, so numeric derivatives.
struct StructuredResidual {
  const KinematicChain* panda;
  std::vector<double> q;
  Isometry3d tool;
  bool operator()(const double* offset, const double* psi, const double* z, const double* qx,
                  const double* tx, double* r) const {
    std::vector<double> qq = q;
    for (int k = 0; k < 7; ++k) qq[k] += offset[k];
    Result<Mat4> f = panda->Forward(qq);
    if (!f.ok()) return false;
    Isometry3d Y = Isometry3d::Identity();
    Y.linear() = Eigen::AngleAxisd(psi[0], Vector3d::UnitZ()).toRotationMatrix();
    Y.translation() = Vector3d(0, 0, z[0]);
    Isometry3d X = Isometry3d::Identity();
    X.linear() = Quaterniond(qx[3], qx[0], qx[1], qx[2]).normalized().toRotationMatrix();
    X.translation() = Vector3d(tx[0], tx[1], tx[2]);
    const Isometry3d pred = X * FromMat4(*f) * Y;
    const Vector3d dt = pred.translation() - tool.translation();
    const Vector3d dr = Log(tool.linear().transpose() * pred.linear());
    for (int k = 0; k < 3; ++k) {
      r[k] = dt[k];
      r[3 + k] = 0.1 * dr[k];
    }
    return true;
  }
};

struct StructuredFit {
  std::array<double, 7> offset{};  // radians, joints 1..7 (1 and 7 stay 0)
  double psi = 0, z = 0;
  Isometry3d world_from_base = Isometry3d::Identity();
  double rms_translation_m = 0, rms_rotation_deg = 0;
};
StructuredFit FitStructured(const KinematicChain& panda, const RlbenchPoses& p,
                            bool joint_offsets) {
  StructuredFit best;
  double best_cost = INFINITY;
  for (int start = -180; start < 180; start += 45) {  // psi is periodic: several starts
    std::array<double, 7> offset{};
    double psi = start * M_PI / 180, z = 0.1;
    Isometry3d Y = Isometry3d::Identity();
    Y.linear() = Eigen::AngleAxisd(psi, Vector3d::UnitZ()).toRotationMatrix();
    Y.translation() = Vector3d(0, 0, z);
    const Isometry3d X0 = FromMat4(p.tool[0]) * (FromMat4(p.flange[0]) * Y).inverse();
    const Quaterniond q0(X0.linear());
    double qx[4] = {q0.x(), q0.y(), q0.z(), q0.w()};
    double tx[3] = {X0.translation()[0], X0.translation()[1], X0.translation()[2]};
    ceres::Problem problem;
    for (size_t i = 0; i < p.q.size(); ++i) {
      problem.AddResidualBlock(
          new ceres::NumericDiffCostFunction<StructuredResidual, ceres::CENTRAL, 6, 7, 1, 1, 4, 3>(
              new StructuredResidual{&panda, p.q[i], FromMat4(p.tool[i])}),
          nullptr, offset.data(), &psi, &z, qx, tx);
    }
    problem.SetManifold(qx, new ceres::EigenQuaternionManifold);
    if (joint_offsets) {
      problem.SetManifold(offset.data(), new ceres::SubsetManifold(7, {0, 6}));
    } else {
      problem.SetParameterBlockConstant(offset.data());
    }
    ceres::Solver::Options so;
    so.linear_solver_type = ceres::DENSE_QR;
    so.num_threads = 1;
    so.max_num_iterations = 200;
    ceres::Solver::Summary summary;
    ceres::Solve(so, &problem, &summary);
    if (summary.final_cost >= best_cost) continue;
    best_cost = summary.final_cost;
    best.offset = offset;
    best.psi = std::remainder(psi, 2 * M_PI);
    best.z = z;
    best.world_from_base.linear() =
        Quaterniond(qx[3], qx[0], qx[1], qx[2]).normalized().toRotationMatrix();
    best.world_from_base.translation() = Vector3d(tx[0], tx[1], tx[2]);
  }
  Isometry3d Y = Isometry3d::Identity();
  Y.linear() = Eigen::AngleAxisd(best.psi, Vector3d::UnitZ()).toRotationMatrix();
  Y.translation() = Vector3d(0, 0, best.z);
  double st = 0, sr = 0;
  for (size_t i = 0; i < p.q.size(); ++i) {
    std::vector<double> qq = p.q[i];
    for (int k = 0; k < 7; ++k) qq[k] += best.offset[k];
    const Isometry3d pred = best.world_from_base * FromMat4(*panda.Forward(qq)) * Y;
    st += (pred.translation() - FromMat4(p.tool[i]).translation()).squaredNorm();
    const double a = RotationErrorDeg(pred, FromMat4(p.tool[i]));
    sr += a * a;
  }
  best.rms_translation_m = std::sqrt(st / p.q.size());
  best.rms_rotation_deg = std::sqrt(sr / p.q.size());
  return best;
}

void PrintPose(const char* name, const Isometry3d& T) {
  const Vector3d w = Log(T.linear());
  std::printf("  %s: t = (%.4f, %.4f, %.4f) m, rotation %.3f deg about (%.4f, %.4f, %.4f)\n", name,
              T.translation()[0], T.translation()[1], T.translation()[2],
              w.norm() * 180 / M_PI, w.norm() > 0 ? w.normalized()[0] : 0.0,
              w.norm() > 0 ? w.normalized()[1] : 0.0, w.norm() > 0 ? w.normalized()[2] : 0.0);
}

TEST(HandEyeRlbench, ReachTargetBaseAndGripperFrame) {
  if (!fs::exists(kEpisode / "low_dim_obs.pkl") || !fs::exists(kUrdf)) {
    GTEST_SKIP() << "shared data not present (" << kEpisode << ", " << kUrdf
                 << "): the RLBench hand-eye check needs the shared RLBench sample and Panda URDF";
  }
  Result<KinematicChain> panda =
      KinematicChain::FromUrdfFile(kUrdf.string(), "panda_link0", "panda_link8");
  ASSERT_TRUE(panda.ok()) << panda.status().ToString();
  Result<RlbenchPoses> p = ReadRlbenchPoses(*panda);
  ASSERT_TRUE(p.ok()) << p.status().ToString();
  ASSERT_EQ(p->flange.size(), 70u);
  std::printf("RLBench reach_target episode0, 70 steps, FK panda_link0 -> panda_link8:\n");

  // 1. The full problem: reach_target keeps the gripper pointing down at one yaw, so the flange
  // only pitches (about one axis): the default options reject the episode as degenerate...
  Result<HandEyeResult> r = SolveRobotWorldHandEye(p->flange, p->tool, {});
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidData);
  EXPECT_NE(r.status().message().find("too similar"), std::string::npos);
  std::printf("  default options: %s\n", r.status().message().c_str());
  // ... and forced through, its covariance says the base position is undetermined (centimetres).
  Result<HandEyeResult> forced =
      SolveRobotWorldHandEye(p->flange, p->tool, {.min_rotation_spread_deg = 0.1});
  ASSERT_TRUE(forced.ok()) << forced.status().ToString();
  std::printf("  threshold lowered to 0.1 deg: residual rms %.3f mm, %.3f deg\n",
              forced->rms_translation_m * 1000, forced->rms_rotation_deg);
  PrintPose("world_from_base", FromMat4(forced->world_from_base));
  PrintPose("flange_from_tool", FromMat4(forced->flange_from_tool));
  const double sd_t = std::sqrt(
      std::max({forced->covariance[21], forced->covariance[28], forced->covariance[35]}));
  std::printf("  its sd: rotation (%.3g, %.3g, %.3g) deg, translation (%.3g, %.3g, %.3g) mm\n",
              std::sqrt(forced->covariance[0]) * 180 / M_PI,
              std::sqrt(forced->covariance[7]) * 180 / M_PI,
              std::sqrt(forced->covariance[14]) * 180 / M_PI,
              std::sqrt(forced->covariance[21]) * 1000, std::sqrt(forced->covariance[28]) * 1000,
              std::sqrt(forced->covariance[35]) * 1000);
  EXPECT_GT(sd_t, 0.01);

  // 2. Calibration-free kinematics check: the rotation angle of a relative motion is the same for
  // the flange (FK) and the gripper (RLBench) whatever the two unknown transforms. Measured:
  // CoppeliaSim's gripper turns 0.27 deg more over the episode than franka_description's flange.
  double worst_angle = 0;
  for (size_t i = 1; i < p->flange.size(); ++i) {
    const double af = RotationErrorDeg(FromMat4(p->flange[0]), FromMat4(p->flange[i]));
    const double at = RotationErrorDeg(FromMat4(p->tool[0]), FromMat4(p->tool[i]));
    worst_angle = std::max(worst_angle, std::abs(af - at));
  }
  std::printf("  relative rotation angle step 0 -> 69: FK %.4f deg, RLBench %.4f deg; worst "
              "difference over the steps %.4f deg\n",
              RotationErrorDeg(FromMat4(p->flange[0]), FromMat4(p->flange[69])),
              RotationErrorDeg(FromMat4(p->tool[0]), FromMat4(p->tool[69])), worst_angle);
  EXPECT_GT(worst_angle, 0.1);
  EXPECT_LT(worst_angle, 0.5);

  // 3. flange_from_tool restricted to the structure of franka's TCP (a yaw and a z offset; the
  // flange's single rotation axis is horizontal, so both are determined): millimetres of residual
  // and a base tilted by degrees, i.e. franka_description's kinematics do not reproduce RLBench's
  // from the same joint values.
  const StructuredFit s = FitStructured(*panda, *p, /*joint_offsets=*/false);
  std::printf("  TCP structure: flange_from_tool = Rz(%.3f deg) + z %.5f m; residual rms %.3f mm, "
              "%.3f deg\n",
              s.psi * 180 / M_PI, s.z, s.rms_translation_m * 1000, s.rms_rotation_deg);
  PrintPose("world_from_base", s.world_from_base);
  EXPECT_GT(s.rms_translation_m, 0.002);

  // 4. ... plus constant offsets on RLBench's joints 2-6: sub-millimetre, the base upright, and
  // the offsets say why: joint 4 reads ~4 deg off franka's convention (PyRep issue 187 reports
  // the same: at franka's home pose CoppeliaSim's tip is tilted 4.1 deg). The tool frame is then
  // franka's hand frame turned by 180 deg about z (yaw 135 instead of -45 deg) with the tip a few
  // mm nearer the flange than franka's TCP (0.1034 m).
  const StructuredFit o = FitStructured(*panda, *p, /*joint_offsets=*/true);
  std::printf("  TCP structure + joint offsets (deg) %.3f %.3f %.3f %.3f %.3f: flange_from_tool = "
              "Rz(%.3f deg) + z %.5f m; residual rms %.4f mm, %.4f deg\n",
              o.offset[1] * 180 / M_PI, o.offset[2] * 180 / M_PI, o.offset[3] * 180 / M_PI,
              o.offset[4] * 180 / M_PI, o.offset[5] * 180 / M_PI, o.psi * 180 / M_PI, o.z,
              o.rms_translation_m * 1000, o.rms_rotation_deg);
  PrintPose("world_from_base", o.world_from_base);
  EXPECT_LT(o.rms_translation_m, 0.0005);
  EXPECT_LT(o.rms_rotation_deg, 0.05);
  EXPECT_NEAR(o.offset[3] * 180 / M_PI, 4.0, 0.5);
  EXPECT_NEAR(o.psi * 180 / M_PI, 135.0, 1.0);
  EXPECT_NEAR(o.z, 0.1, 0.01);
  EXPECT_LT(Eigen::AngleAxisd(o.world_from_base.linear()).angle() * 180 / M_PI, 0.5);
  RecordProperty("rms_translation_mm_franka_kinematics", std::to_string(s.rms_translation_m * 1000));
  RecordProperty("rms_translation_mm_with_joint_offsets", std::to_string(o.rms_translation_m * 1000));
}

}  // namespace
}  // namespace lastcot::calibrate
