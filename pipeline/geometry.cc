#include "pipeline/geometry.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

namespace lastcot {
namespace {

using Matrix3Rm = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;

Eigen::Matrix3d ToEigen(const Mat3& r) { return Eigen::Map<const Matrix3Rm>(r.data()); }

Mat3 FromEigen(const Eigen::Matrix3d& m) {
  Mat3 r;
  Eigen::Map<Matrix3Rm>(r.data()) = m;
  return r;
}

constexpr double kTwoPi = 2.0 * M_PI;

}  // namespace

Status CheckRigid(const Mat4& T, double tol) {
  for (double v : T) {
    if (!std::isfinite(v)) return InvalidData("is not a rigid transform: it has a non-finite entry");
  }
  if (T[12] != 0 || T[13] != 0 || T[14] != 0 || T[15] != 1) {
    return InvalidData("is not a rigid transform: last row is [" + std::to_string(T[12]) + " " +
                       std::to_string(T[13]) + " " + std::to_string(T[14]) + " " +
                       std::to_string(T[15]) + "], expected [0 0 0 1]");
  }
  // R^T R = I: column dot products.
  double worst = 0;
  for (int a = 0; a < 3; ++a) {
    for (int b = 0; b < 3; ++b) {
      double dot = 0;
      for (int r = 0; r < 3; ++r) dot += T[r * 4 + a] * T[r * 4 + b];
      worst = std::max(worst, std::abs(dot - (a == b ? 1.0 : 0.0)));
    }
  }
  if (worst > tol) {
    return InvalidData("is not a rigid transform: rotation is not orthonormal (|R^T R - I| = " +
                       std::to_string(worst) + ")");
  }
  const double det = T[0] * (T[5] * T[10] - T[6] * T[9]) - T[1] * (T[4] * T[10] - T[6] * T[8]) +
                     T[2] * (T[4] * T[9] - T[5] * T[8]);
  // With R^T R = I, |det R| = 1: only the sign is left to check.
  if (det < 0) {
    return InvalidData("is not a rigid transform: det R = " + std::to_string(det) +
                       " (a reflection)");
  }
  return Status::Ok();
}


Mat3 RotationOfPose(const Mat4& pose) {
  Mat3 r;
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) r[3 * i + j] = pose[4 * i + j];
  }
  return r;
}

std::array<double, 3> TranslationOfPose(const Mat4& pose) { return {pose[3], pose[7], pose[11]}; }

Mat4 PoseFromRotationTranslation(const Mat3& rotation, const std::array<double, 3>& translation) {
  Mat4 m{};
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) m[4 * i + j] = rotation[3 * i + j];
    m[4 * i + 3] = translation[i];
  }
  m[15] = 1.0;
  return m;
}

std::array<double, 3> EulerXyzFromRotation(const Mat3& r) {
  // R = Rz(y) Ry(p) Rx(r) = [ cy cp, ., . ; sy cp, ., . ; -sp, cp sr, cp cr ].
  const double cos_pitch = std::hypot(r[0], r[3]);
  const double pitch = std::atan2(-r[6], cos_pitch);
  constexpr double kGimbalEps = 1e-9;
  if (cos_pitch < kGimbalEps) {
    // pitch = +pi/2: R01 = sin(roll - yaw), R11 = cos(roll - yaw).
    // pitch = -pi/2: R01 = -sin(roll + yaw), R11 = cos(roll + yaw). With yaw = 0 both give roll.
    const double roll = r[6] < 0 ? std::atan2(r[1], r[4]) : std::atan2(-r[1], r[4]);
    return {roll, pitch, 0.0};
  }
  return {std::atan2(r[7], r[8]), pitch, std::atan2(r[3], r[0])};
}

Mat3 RotationFromEulerXyz(const std::array<double, 3>& rpy) {
  const Eigen::Matrix3d m = (Eigen::AngleAxisd(rpy[2], Eigen::Vector3d::UnitZ()) *
                             Eigen::AngleAxisd(rpy[1], Eigen::Vector3d::UnitY()) *
                             Eigen::AngleAxisd(rpy[0], Eigen::Vector3d::UnitX()))
                                .toRotationMatrix();
  return FromEigen(m);
}

std::array<double, 3> AxisAngleFromRotation(const Mat3& rotation) {
  // Via the unit quaternion, made w >= 0 as scipy's as_rotvec does: angle = 2 atan2(|v|, w).
  Eigen::Quaterniond q(ToEigen(rotation));
  q.normalize();
  if (q.w() < 0) q.coeffs() = -q.coeffs();
  Eigen::Vector3d v = q.vec();
  const double n = v.norm();
  if (n == 0.0) return {0.0, 0.0, 0.0};
  // Near a half turn w is round-off, so its sign (hence the axis sign) would be arbitrary. Pick the
  // axis whose first non-negligible component (x, then y, then z) is positive.
  constexpr double kHalfTurnW = 1e-12;  // |w| = cos(angle / 2): within 2e-12 rad of pi
  if (q.w() < kHalfTurnW) {
    for (int i = 0; i < 3; ++i) {
      if (std::abs(v[i]) > 1e-9 * n) {
        if (v[i] < 0) v = -v;
        break;
      }
    }
  }
  const Eigen::Vector3d r = v / n * (2.0 * std::atan2(n, q.w()));
  return {r.x(), r.y(), r.z()};
}

Mat3 RotationFromAxisAngle(const std::array<double, 3>& rotation_vector) {
  const Eigen::Vector3d v(rotation_vector[0], rotation_vector[1], rotation_vector[2]);
  const double angle = v.norm();
  if (angle == 0.0) return FromEigen(Eigen::Matrix3d::Identity());
  return FromEigen(Eigen::AngleAxisd(angle, v / angle).toRotationMatrix());
}

std::array<double, 6> EePoseDelta::AsArray() const {
  return {translation[0],        translation[1],        translation[2],
          rotation_euler_xyz[0], rotation_euler_xyz[1], rotation_euler_xyz[2]};
}

EePoseDelta ComputeEePoseDelta(const Mat4& pose0, const Mat4& pose1, DeltaFrame frame) {
  const Eigen::Matrix3d r0 = ToEigen(RotationOfPose(pose0));
  const Eigen::Matrix3d r1 = ToEigen(RotationOfPose(pose1));
  const Eigen::Vector3d dp(pose1[3] - pose0[3], pose1[7] - pose0[7], pose1[11] - pose0[11]);
  Eigen::Vector3d t;
  Eigen::Matrix3d dr;
  if (frame == DeltaFrame::kBase) {
    t = dp;
    dr = r1 * r0.transpose();
  } else {
    t = r0.transpose() * dp;
    dr = r0.transpose() * r1;
  }
  EePoseDelta d;
  d.translation = {t.x(), t.y(), t.z()};
  d.rotation_euler_xyz = EulerXyzFromRotation(FromEigen(dr));
  return d;
}

Mat4 ApplyEePoseDelta(const Mat4& pose0, const EePoseDelta& delta, DeltaFrame frame) {
  const Eigen::Matrix3d r0 = ToEigen(RotationOfPose(pose0));
  const Eigen::Matrix3d dr = ToEigen(RotationFromEulerXyz(delta.rotation_euler_xyz));
  const Eigen::Vector3d p0(pose0[3], pose0[7], pose0[11]);
  const Eigen::Vector3d t(delta.translation[0], delta.translation[1], delta.translation[2]);
  Eigen::Vector3d p1;
  Eigen::Matrix3d r1;
  if (frame == DeltaFrame::kBase) {
    p1 = p0 + t;
    r1 = dr * r0;
  } else {
    p1 = p0 + r0 * t;
    r1 = r0 * dr;
  }
  return PoseFromRotationTranslation(FromEigen(r1), {p1.x(), p1.y(), p1.z()});
}

std::array<double, 3> EulerXyzFromQuaternion(double x, double y, double z, double w) {
  const double norm = std::sqrt(x * x + y * y + z * z + w * w);
  x /= norm;
  y /= norm;
  z /= norm;
  w /= norm;
  // Rotation matrix entries used below (R = Rz(c) Ry(b) Rx(a) for extrinsic x-y-z).
  const double r00 = 1 - 2 * (y * y + z * z);
  const double r10 = 2 * (x * y + z * w);
  const double r20 = 2 * (x * z - y * w);
  const double r21 = 2 * (y * z + x * w);
  const double r22 = 1 - 2 * (x * x + y * y);
  const double r11 = 1 - 2 * (x * x + z * z);
  const double r12 = 2 * (y * z - x * w);
  const double cos_b = std::hypot(r00, r10);
  const double b = std::atan2(-r20, cos_b);
  // scipy calls |b| within 1e-7 of pi/2 gimbal lock and sets the last angle to 0; then
  // R = Ry(b) Rx(a) and a follows from the second row.
  if (cos_b < 1e-7) return {std::atan2(-r12, r11), b, 0.0};
  return {std::atan2(r21, r22), b, std::atan2(r10, r00)};
}

double WrapToTwoPi(double angle) {
  double a = std::fmod(angle, kTwoPi);
  if (a < 0) a += kTwoPi;
  if (a >= kTwoPi) a = 0.0;  // -1e-17 + 2 pi rounds to 2 pi
  return a + 0.0;            // no -0.0
}

Result<PoseLayout> ParsePoseLayout(const std::string& name, const std::string& where) {
  for (PoseLayout l : {PoseLayout::kNone, PoseLayout::kMatrix, PoseLayout::kPosQuatXyzw,
                       PoseLayout::kPosQuatWxyz}) {
    if (name == PoseLayoutName(l)) return l;
  }
  return InvalidArgument(where + ": '" + name +
                         "' is not one of none, matrix, pos_quat_xyzw, pos_quat_wxyz");
}

const char* PoseLayoutName(PoseLayout layout) {
  switch (layout) {
    case PoseLayout::kNone: return "none";
    case PoseLayout::kMatrix: return "matrix";
    case PoseLayout::kPosQuatXyzw: return "pos_quat_xyzw";
    case PoseLayout::kPosQuatWxyz: return "pos_quat_wxyz";
  }
  return "none";
}

int PoseLayoutWidth(PoseLayout layout) {
  switch (layout) {
    case PoseLayout::kNone: return 0;
    case PoseLayout::kMatrix: return 16;
    case PoseLayout::kPosQuatXyzw:
    case PoseLayout::kPosQuatWxyz: return 7;
  }
  return 0;
}

const std::vector<std::string>& Last0PoseSuffixes() {
  static const std::vector<std::string> kSuffixes = {"x", "y", "z", "euler_x", "euler_y",
                                                     "euler_z"};
  return kSuffixes;
}

Result<std::array<double, 6>> PoseToLast0State(const double* v, PoseLayout layout) {
  const int n = PoseLayoutWidth(layout);
  if (n == 0) return Internal("PoseToLast0State: no pose layout");
  for (int i = 0; i < n; ++i) {
    if (!std::isfinite(v[i])) {
      const double nan = std::numeric_limits<double>::quiet_NaN();
      return std::array<double, 6>{nan, nan, nan, nan, nan, nan};
    }
  }
  std::array<double, 3> xyz;
  double qx, qy, qz, qw;
  if (layout == PoseLayout::kMatrix) {
    Mat4 m;
    std::copy(v, v + 16, m.begin());
    // Float32 sources (Isaac Lab) are orthonormal to ~1e-7; 1e-3 still rejects scale and shear.
    if (Status st = CheckRigid(m, 1e-3); !st.ok()) return InvalidData("the pose " + st.message());
    // Through the unit quaternion, as scipy's from_matrix(m).as_euler does, so that a matrix and
    // the quaternion of the same rotation give the same angles (gimbal threshold included).
    const Eigen::Quaterniond q(ToEigen(RotationOfPose(m)));
    qx = q.x();
    qy = q.y();
    qz = q.z();
    qw = q.w();
    xyz = TranslationOfPose(m);
  } else {
    xyz = {v[0], v[1], v[2]};
    const bool w_first = layout == PoseLayout::kPosQuatWxyz;
    qw = w_first ? v[3] : v[6];
    qx = w_first ? v[4] : v[3];
    qy = w_first ? v[5] : v[4];
    qz = w_first ? v[6] : v[5];
    if (qx == 0 && qy == 0 && qz == 0 && qw == 0) {
      return InvalidData("the pose's quaternion is zero");
    }
  }
  const std::array<double, 3> e = EulerXyzFromQuaternion(qx, qy, qz, qw);
  return std::array<double, 6>{xyz[0], xyz[1], xyz[2], WrapToTwoPi(e[0]), WrapToTwoPi(e[1]),
                               WrapToTwoPi(e[2])};
}

}  // namespace lastcot
