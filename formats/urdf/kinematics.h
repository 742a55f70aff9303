// Forward kinematics of a serial chain read from a URDF, plus the rotation conventions the pipeline
// uses for end-effector poses and actions.
//
// The URDF is parsed by urdfdom, turned into a KDL::Tree by kdl_parser and cut into the KDL::Chain
// from `base_link` to `tip_link`; Forward() runs KDL's ChainFkSolverPos_recursive. Nothing here
// parses URDF or composes joint transforms by hand.
//
// Conventions (fixed here; every caller relies on them):
// - Poses are `base_from_tip`: a row-major 4x4 rigid transform (Mat4 from pipeline/episode.h) that
//   maps a point in the tip link's frame to the base link's frame. Translation is in metres
//   (elements 3, 7, 11), the rotation is the upper-left 3x3.
// - Rotations are row-major 3x3 (Mat3), R[3 * row + col].
// - Euler "xyz" is (roll, pitch, yaw) with R = Rz(yaw) * Ry(pitch) * Rx(roll): rotations about the
//   fixed base axes x, then y, then z (extrinsic x-y-z). This is scipy's
//   Rotation.as_euler("xyz") (lowercase), the URDF <origin rpy>, and the quaternion-to-euler used
//   by RLBench/PerAct. Ranges: roll, yaw in [-pi, pi], pitch in [-pi/2, pi/2].
// - Joint values are radians (revolute, continuous) or metres (prismatic), in joint_names() order.
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(KinematicChain panda,
//                            KinematicChain::FromUrdfFile("panda.urdf", "panda_link0",
//                                                         "panda_link8"));
//   std::vector<double> q = {0, -0.785, 0, -2.356, 0, 1.571, 0.785};  // panda.joint_names() order
//   LASTCOT_ASSIGN_OR_RETURN(Mat4 base_from_flange, panda.Forward(q));
//   Mat3 r = RotationOfPose(base_from_flange);
//   std::array<double, 3> rpy = EulerXyzFromRotation(r);  // (roll, pitch, yaw), radians
//   EePoseDelta d = ComputeEePoseDelta(pose_t, pose_t_plus_1, DeltaFrame::kBase);
#pragma once

#include <array>
#include <memory>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "pipeline/episode.h"  // Mat3, Mat4
#include "pipeline/status.h"

namespace lastcot {

// An immutable serial chain base_link -> tip_link. Cheap to copy (copies share one KDL chain); all
// const methods, Forward() included, are safe to call concurrently from several threads on the same
// object (Forward() evaluates a private copy of the KDL chain, whose joints cache state).
class KinematicChain {
 public:
  // Reads the URDF at `path`. Errors (all name the file): NotFound if it cannot be opened;
  // InvalidData if it is not XML, not a <robot>, rejected by urdfdom, lacks base_link or tip_link
  // (the message lists some link names), tip_link is not downstream of base_link, a joint on the
  // way is floating or planar (KDL cannot represent them), or the chain has no movable joint.
  static Result<KinematicChain> FromUrdfFile(const std::string& path, const std::string& base_link,
                                             const std::string& tip_link);

  // As FromUrdfFile, from the XML text; `source_name` (e.g. the path it came from, or
  // "<robot_description>") prefixes every error message.
  static Result<KinematicChain> FromUrdfString(const std::string& xml, const std::string& base_link,
                                               const std::string& tip_link,
                                               const std::string& source_name);

  // Movable joints (revolute, continuous, prismatic) from base to tip, in chain order; fixed joints
  // are skipped. Mimic tags are ignored: a mimic joint on the chain is an independent joint here.
  const std::vector<std::string>& joint_names() const;
  int num_joints() const;

  // (lower, upper) per joint_names() entry, from the URDF <limit>; continuous joints (and joints
  // whose URDF gives no limit) get (-inf, +inf). Forward() never clamps; callers that care check.
  const std::vector<std::pair<double, double>>& limits() const;

  const std::string& base_link() const;
  const std::string& tip_link() const;

  // base_from_tip for joint values `q` (joint_names() order). InvalidArgument if q.size() !=
  // num_joints() or any value is NaN/inf (the message names the joint).
  Result<Mat4> Forward(std::span<const double> q) const;

 private:
  struct Impl;
  explicit KinematicChain(std::shared_ptr<const Impl> impl);
  std::shared_ptr<const Impl> impl_;
};

// --- Rotation helpers. Inputs are assumed to be proper rotations (orthonormal, det +1); they are
// --- not checked, so pass matrices from Forward() or re-orthonormalise sensor data first.

// The upper-left 3x3 / translation of a row-major 4x4 pose.
Mat3 RotationOfPose(const Mat4& pose);
std::array<double, 3> TranslationOfPose(const Mat4& pose);
// A row-major 4x4 pose from a rotation and translation (bottom row 0 0 0 1).
Mat4 PoseFromRotationTranslation(const Mat3& rotation, const std::array<double, 3>& translation);

// (roll, pitch, yaw) with R = Rz(yaw) * Ry(pitch) * Rx(roll), see the conventions above.
// pitch = atan2(-R20, hypot(R00, R10)) in [-pi/2, pi/2]; roll = atan2(R21, R22),
// yaw = atan2(R10, R00), both in [-pi, pi].
// Gimbal lock (hypot(R00, R10) < 1e-9, i.e. pitch = +-pi/2): only roll - yaw (pitch = +pi/2) or
// roll + yaw (pitch = -pi/2) is defined; we return yaw = 0 and put the whole rotation into roll,
// as scipy does (it sets the third angle of the sequence to zero). The result then still satisfies
// R = Rz(yaw) * Ry(pitch) * Rx(roll).
std::array<double, 3> EulerXyzFromRotation(const Mat3& rotation);

// R = Rz(yaw) * Ry(pitch) * Rx(roll) for roll_pitch_yaw = (roll, pitch, yaw), radians.
Mat3 RotationFromEulerXyz(const std::array<double, 3>& roll_pitch_yaw);

// The rotation vector (unit axis * angle) with angle in [0, pi], as scipy's as_rotvec and
// robosuite's quat2axisangle (for quaternions with w >= 0). Identity -> (0, 0, 0). For a half turn
// (angle within 2e-12 rad of pi) +axis and -axis describe the same rotation; the one returned has
// its first non-negligible component (x, then y, then z) positive, e.g. Rz(pi) -> (0, 0, pi).
std::array<double, 3> AxisAngleFromRotation(const Mat3& rotation);

// Inverse of AxisAngleFromRotation: rotation by |v| radians about v / |v| (identity for v = 0).
Mat3 RotationFromAxisAngle(const std::array<double, 3>& rotation_vector);

// --- End-effector pose deltas (the 6-d "delta EE" actions of RLBench/robosuite-style datasets).

enum class DeltaFrame {
  // Both parts expressed in the base frame: translation = p1 - p0, rotation R1 * R0^T. Composing:
  // p1 = p0 + translation, R1 = R(delta) * R0. The common choice for delta-EE actions.
  kBase,
  // Both parts expressed in the tool (tip) frame at t: translation = R0^T (p1 - p0), rotation
  // R0^T * R1. Composing: p1 = p0 + R0 * translation, R1 = R0 * R(delta).
  kTool,
};

struct EePoseDelta {
  std::array<double, 3> translation = {0, 0, 0};         // metres, in the frame chosen
  std::array<double, 3> rotation_euler_xyz = {0, 0, 0};  // (roll, pitch, yaw) of the delta rotation
  // (dx, dy, dz, droll, dpitch, dyaw): the order datasets store.
  std::array<double, 6> AsArray() const;
};

// The delta from base_from_tip at t (`pose0`) to t+1 (`pose1`), see DeltaFrame.
EePoseDelta ComputeEePoseDelta(const Mat4& pose0, const Mat4& pose1,
                               DeltaFrame frame = DeltaFrame::kBase);

// Applies a delta to `pose0`: the inverse of ComputeEePoseDelta for the same frame.
Mat4 ApplyEePoseDelta(const Mat4& pose0, const EePoseDelta& delta,
                      DeltaFrame frame = DeltaFrame::kBase);

}  // namespace lastcot
