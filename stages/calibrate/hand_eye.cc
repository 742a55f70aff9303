#include "stages/calibrate/hand_eye.h"

#include <ceres/ceres.h>
#include <ceres/rotation.h>

#include <Eigen/Dense>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "pipeline/geometry.h"

namespace lastcot::calibrate {
namespace {

constexpr double kRadToDeg = 180.0 / M_PI;

struct Rigid {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
};

Rigid FromMat4(const Mat4& m) {
  Rigid r;
  for (int i = 0; i < 3; ++i) {
    for (int k = 0; k < 3; ++k) r.R(i, k) = m[4 * i + k];
    r.t[i] = m[4 * i + 3];
  }
  return r;
}

Mat4 ToMat4(const Rigid& r) {
  Mat4 m{};
  for (int i = 0; i < 3; ++i) {
    for (int k = 0; k < 3; ++k) m[4 * i + k] = r.R(i, k);
    m[4 * i + 3] = r.t[i];
  }
  m[15] = 1;
  return m;
}

// The nearest rotation (Frobenius) to a 3x3 matrix with positive determinant.
Eigen::Matrix3d ProjectToRotation(const Eigen::Matrix3d& m) {
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(m, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d d = Eigen::Matrix3d::Identity();
  if ((svd.matrixU() * svd.matrixV().transpose()).determinant() < 0) d(2, 2) = -1;
  return svd.matrixU() * d * svd.matrixV().transpose();
}

Eigen::Vector3d RotationVector(const Eigen::Matrix3d& R) {
  const Eigen::AngleAxisd aa(R);
  return aa.angle() * aa.axis();
}

struct Inputs {
  std::vector<Rigid> flange, tool;  // base_from_flange, world_from_tool
};

Result<Inputs> CheckInputs(std::span<const Mat4> base_from_flange,
                           std::span<const Mat4> world_from_tool, const HandEyeOptions& options) {
  LASTCOT_RETURN_IF_ERROR(options.Validate());
  if (base_from_flange.size() != world_from_tool.size()) {
    return InvalidArgument("hand-eye: " + std::to_string(base_from_flange.size()) +
                           " base_from_flange poses but " + std::to_string(world_from_tool.size()) +
                           " world_from_tool poses: one of each per step");
  }
  const size_t n = base_from_flange.size();
  if (n < static_cast<size_t>(options.min_poses)) {
    return InvalidArgument("hand-eye: " + std::to_string(n) + " pose pairs, at least " +
                           std::to_string(options.min_poses) +
                           " needed (options.min_poses; 3 is the least that determines both "
                           "transforms)");
  }
  Inputs in;
  for (size_t i = 0; i < n; ++i) {
    Status st = CheckRigid(base_from_flange[i]);
    if (!st.ok()) return InvalidArgument("hand-eye: base_from_flange[" + std::to_string(i) +
                                         "] " + st.message());
    st = CheckRigid(world_from_tool[i]);
    if (!st.ok()) return InvalidArgument("hand-eye: world_from_tool[" + std::to_string(i) +
                                         "] " + st.message());
    in.flange.push_back(FromMat4(base_from_flange[i]));
    in.tool.push_back(FromMat4(world_from_tool[i]));
  }
  // Rotation spread of the flange relative to the first pose (in the first flange frame). If all
  // relative rotations share one axis, every pairwise relative motion does, the classic
  // degenerate case of hand-eye calibration.
  std::vector<Eigen::Vector3d> w(n);
  size_t largest = 0;
  for (size_t i = 0; i < n; ++i) {
    w[i] = RotationVector(in.flange[0].R.transpose() * in.flange[i].R);
    if (w[i].norm() > w[largest].norm()) largest = i;
  }
  const double spread_deg = w[largest].norm() * kRadToDeg;
  double second_deg = 0;
  if (w[largest].norm() > 0) {
    const Eigen::Vector3d u = w[largest].normalized();
    for (const Eigen::Vector3d& v : w) {
      second_deg = std::max(second_deg, (v - v.dot(u) * u).norm() * kRadToDeg);
    }
  }
  if (spread_deg < options.min_rotation_spread_deg ||
      second_deg < options.min_rotation_spread_deg) {
    char buf[400];
    std::snprintf(buf, sizeof(buf),
                  "hand-eye: the %zu poses are too similar: the flange rotates at most %.3g deg "
                  "from the first pose and %.3g deg about a second axis; both must reach "
                  "options.min_rotation_spread_deg = %g (rotations about one axis leave the "
                  "translation along it undetermined): use steps with more varied orientations",
                  n, spread_deg, second_deg, options.min_rotation_spread_deg);
    return InvalidData(buf);
  }
  return in;
}

// Shah's closed form. Rotations: R_X R_B = R_T R_Y^T is linear in (R_X, Z = R_Y^T):
// (R_B^T (x) I) vec(R_X) - (I (x) R_T) vec(Z) = 0 (column-major vec), solved by the null vector.
void LinearSolve(const Inputs& in, Rigid* X, Rigid* Y) {
  const size_t n = in.flange.size();
  Eigen::MatrixXd K(9 * n, 18);
  const Eigen::Matrix3d I = Eigen::Matrix3d::Identity();
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Matrix3d& RB = in.flange[i].R;
    const Eigen::Matrix3d& RT = in.tool[i].R;
    for (int a = 0; a < 3; ++a) {
      for (int b = 0; b < 3; ++b) {
        // Kronecker products block by block: (A (x) B)(3a + r, 3b + c) = A(a, b) B(r, c).
        K.block<3, 3>(9 * i + 3 * a, 3 * b) = RB(b, a) * I;
        K.block<3, 3>(9 * i + 3 * a, 9 + 3 * b) = -I(a, b) * RT;
      }
    }
  }
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(K, Eigen::ComputeFullV);
  const Eigen::VectorXd v = svd.matrixV().col(17);
  Eigen::Matrix3d mx = Eigen::Map<const Eigen::Matrix3d>(v.data());      // column-major
  Eigen::Matrix3d mz = Eigen::Map<const Eigen::Matrix3d>(v.data() + 9);  // column-major
  const double det = mx.determinant();
  const double alpha = (det < 0 ? -1.0 : 1.0) / std::cbrt(std::abs(det));
  X->R = ProjectToRotation(alpha * mx);
  Y->R = ProjectToRotation(alpha * mz).transpose();
  // Translations: t_T = R_X (R_B t_Y + t_B) + t_X  ->  [I, R_X R_B] [t_X; t_Y] = t_T - R_X t_B.
  Eigen::MatrixXd A(3 * n, 6);
  Eigen::VectorXd b(3 * n);
  for (size_t i = 0; i < n; ++i) {
    A.block<3, 3>(3 * i, 0) = I;
    A.block<3, 3>(3 * i, 3) = X->R * in.flange[i].R;
    b.segment<3>(3 * i) = in.tool[i].t - X->R * in.flange[i].t;
  }
  const Eigen::VectorXd t = A.colPivHouseholderQr().solve(b);
  X->t = t.head<3>();
  Y->t = t.tail<3>();
}

void FillResiduals(const Inputs& in, const Rigid& X, const Rigid& Y, HandEyeResult* r) {
  double st = 0, sr = 0;
  const size_t n = in.flange.size();
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Matrix3d R = X.R * in.flange[i].R * Y.R;
    const Eigen::Vector3d t = X.R * (in.flange[i].R * Y.t + in.flange[i].t) + X.t;
    st += (t - in.tool[i].t).squaredNorm();
    const double angle = Eigen::AngleAxisd(in.tool[i].R.transpose() * R).angle();
    sr += angle * angle;
  }
  r->world_from_base = ToMat4(X);
  r->flange_from_tool = ToMat4(Y);
  r->rms_translation_m = std::sqrt(st / n);
  r->rms_rotation_deg = std::sqrt(sr / n) * kRadToDeg;
  r->poses_used = static_cast<int>(n);
}

// Per pose: world_from_base * base_from_flange * flange_from_tool against world_from_tool:
// translation error (metres), then the rotation vector of R_T^T R_hat (radians) * weight.
// Quaternions in Eigen's (x, y, z, w) storage, as EigenQuaternionManifold expects.
struct PoseResidual {
  PoseResidual(const Rigid& flange, const Rigid& tool, double weight)
      : qb(flange.R), tb(flange.t), qt_inv(Eigen::Quaterniond(tool.R).conjugate()), tt(tool.t),
        w(weight) {}
  template <typename T>
  bool operator()(const T* qx, const T* tx, const T* qy, const T* ty, T* r) const {
    const Eigen::Map<const Eigen::Quaternion<T>> QX(qx), QY(qy);
    const Eigen::Map<const Eigen::Matrix<T, 3, 1>> TX(tx), TY(ty);
    const Eigen::Quaternion<T> QB = qb.cast<T>();
    const Eigen::Matrix<T, 3, 1> p = QX * (QB * TY + tb.cast<T>()) + TX;
    for (int k = 0; k < 3; ++k) r[k] = p[k] - T(tt[k]);
    const Eigen::Quaternion<T> e = qt_inv.cast<T>() * (QX * QB * QY);
    const T wxyz[4] = {e.w(), e.x(), e.y(), e.z()};
    T aa[3];
    ceres::QuaternionToAngleAxis(wxyz, aa);
    for (int k = 0; k < 3; ++k) r[3 + k] = T(w) * aa[k];
    return true;
  }
  Eigen::Quaterniond qb;
  Eigen::Vector3d tb;
  Eigen::Quaterniond qt_inv;
  Eigen::Vector3d tt;
  double w;
};

}  // namespace

Status HandEyeOptions::Validate() const {
  const std::string where = "hand-eye options: ";
  if (min_poses < 3) {
    return InvalidArgument(where + "min_poses: " + std::to_string(min_poses) +
                           " is below 3, the fewest that determine both transforms");
  }
  if (!(min_rotation_spread_deg >= 0 && min_rotation_spread_deg < 180)) {
    return InvalidArgument(where + "min_rotation_spread_deg: must be in [0, 180) degrees");
  }
  if (!(rotation_weight_m > 0) || !std::isfinite(rotation_weight_m)) {
    return InvalidArgument(where + "rotation_weight_m: must be a finite number > 0 (metres per "
                           "radian)");
  }
  return Status::Ok();
}

Result<HandEyeResult> LinearRobotWorldHandEye(std::span<const Mat4> base_from_flange,
                                              std::span<const Mat4> world_from_tool,
                                              const HandEyeOptions& options) {
  LASTCOT_ASSIGN_OR_RETURN(Inputs in, CheckInputs(base_from_flange, world_from_tool, options));
  Rigid X, Y;
  LinearSolve(in, &X, &Y);
  HandEyeResult r;
  FillResiduals(in, X, Y, &r);
  return r;
}

Result<HandEyeResult> SolveRobotWorldHandEye(std::span<const Mat4> base_from_flange,
                                             std::span<const Mat4> world_from_tool,
                                             const HandEyeOptions& options) {
  LASTCOT_ASSIGN_OR_RETURN(Inputs in, CheckInputs(base_from_flange, world_from_tool, options));
  Rigid X, Y;
  LinearSolve(in, &X, &Y);
  const Eigen::Quaterniond qx0(X.R), qy0(Y.R);
  double qx[4] = {qx0.x(), qx0.y(), qx0.z(), qx0.w()};
  double qy[4] = {qy0.x(), qy0.y(), qy0.z(), qy0.w()};
  double tx[3] = {X.t[0], X.t[1], X.t[2]};
  double ty[3] = {Y.t[0], Y.t[1], Y.t[2]};

  ceres::Problem problem;
  for (size_t i = 0; i < in.flange.size(); ++i) {
    problem.AddResidualBlock(
        new ceres::AutoDiffCostFunction<PoseResidual, 6, 4, 3, 4, 3>(
            new PoseResidual(in.flange[i], in.tool[i], options.rotation_weight_m)),
        nullptr, qx, tx, qy, ty);
  }
  problem.SetManifold(qx, new ceres::EigenQuaternionManifold);
  problem.SetManifold(qy, new ceres::EigenQuaternionManifold);
  ceres::Solver::Options so;
  so.linear_solver_type = ceres::DENSE_QR;
  so.num_threads = 1;  // deterministic whatever the machine
  so.max_num_iterations = 100;
  so.function_tolerance = 1e-15;
  so.gradient_tolerance = 1e-16;
  so.parameter_tolerance = 1e-15;
  so.logging_type = ceres::SILENT;
  ceres::Solver::Summary summary;
  ceres::Solve(so, &problem, &summary);
  if (!summary.IsSolutionUsable()) {
    return InvalidData("hand-eye: the refinement failed: " + summary.message);
  }

  // Tangent-space covariance of (qx, tx), scaled by the residual variance.
  ceres::Covariance::Options co;
  co.algorithm_type = ceres::DENSE_SVD;
  co.num_threads = 1;
  ceres::Covariance covariance(co);
  const std::vector<std::pair<const double*, const double*>> blocks = {
      {qx, qx}, {qx, tx}, {tx, tx}};
  if (!covariance.Compute(blocks, &problem)) {
    return InvalidData("hand-eye: the poses leave world_from_base undetermined (rank-deficient "
                       "Jacobian; covariance not computable): use steps with more varied "
                       "orientations and positions");
  }
  std::array<double, 36> c{};
  covariance.GetCovarianceMatrixInTangentSpace({qx, tx}, c.data());
  const size_t n = in.flange.size();
  const double sigma2 = 2 * summary.final_cost / static_cast<double>(6 * n - 12);
  // Ceres' quaternion tangent delta rotates by 2 |delta|: omega = 2 delta.
  for (int i = 0; i < 6; ++i) {
    for (int k = 0; k < 6; ++k) {
      c[6 * i + k] *= sigma2 * (i < 3 ? 2.0 : 1.0) * (k < 3 ? 2.0 : 1.0);
    }
  }

  X.R = Eigen::Quaterniond(qx[3], qx[0], qx[1], qx[2]).normalized().toRotationMatrix();
  Y.R = Eigen::Quaterniond(qy[3], qy[0], qy[1], qy[2]).normalized().toRotationMatrix();
  X.t = Eigen::Vector3d(tx[0], tx[1], tx[2]);
  Y.t = Eigen::Vector3d(ty[0], ty[1], ty[2]);
  HandEyeResult r;
  FillResiduals(in, X, Y, &r);
  r.covariance = c;
  return r;
}

}  // namespace lastcot::calibrate
