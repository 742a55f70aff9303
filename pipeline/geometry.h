// Geometry shared by every reader and stage that handles poses: rigid-transform checks, the
// rotation / Euler conventions, end-effector pose deltas and the pose-to-state conversion.
//
// Conventions (fixed here; every caller relies on them):
// - Poses are row-major 4x4 rigid transforms (Mat4 from pipeline/episode.h), e.g. `base_from_tip`
//   maps a point in the tip link's frame to the base frame. Translation is in metres (elements 3,
//   7, 11), the rotation is the upper-left 3x3.
// - Rotations are row-major 3x3 (Mat3), R[3 * row + col].
// - Euler "xyz" is (roll, pitch, yaw) with R = Rz(yaw) * Ry(pitch) * Rx(roll): rotations about the
//   fixed base axes x, then y, then z (extrinsic x-y-z). This is scipy's
//   Rotation.as_euler("xyz") (lowercase), the URDF <origin rpy>, and the quaternion-to-euler used
//   by RLBench/PerAct. Ranges: roll, yaw in [-pi, pi], pitch in [-pi/2, pi/2].
// - LaST0's Euler state (RLBench): the same angles, each wrapped to [0, 2 pi) (WrapToTwoPi).
//
// Usage:
//   Mat3 r = RotationOfPose(base_from_flange);
//   std::array<double, 3> rpy = EulerXyzFromRotation(r);  // (roll, pitch, yaw), radians
//   EePoseDelta d = ComputeEePoseDelta(pose_t, pose_t_plus_1, DeltaFrame::kBase);
//   LASTCOT_ASSIGN_OR_RETURN(PoseLayout layout, ParsePoseLayout("pos_quat_wxyz", "state[0].pose"));
//   LASTCOT_ASSIGN_OR_RETURN(auto xyz_euler, PoseToLast0State(values, layout));
#pragma once

#include <array>
#include <string>
#include <vector>

#include "pipeline/episode.h"
#include "pipeline/status.h"

namespace lastcot {

// True rigid transform: finite, last row exactly 0 0 0 1, R^T R = I within `tol` (no scale or
// shear), det R > 0 (no reflection). The message says which property fails
// ("is not a rigid transform: ..."); callers prefix what the matrix is.
Status CheckRigid(const Mat4& T, double tol = 1e-6);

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


// --- Quaternions and LaST0's Euler state.

// scipy's Rotation.from_quat([x, y, z, w]).as_euler('xyz'): extrinsic x-y-z angles in (-pi, pi],
// the z angle 0 at gimbal lock (|pitch| within 1e-7 of pi/2, scipy's threshold). The quaternion is
// normalised first; it must not be zero. (RLBench's LaST0 state, formats/rlbench.)
std::array<double, 3> EulerXyzFromQuaternion(double x, double y, double z, double w);
// Maps an angle to [0, 2 pi), as LaST0 does with its Euler state.
double WrapToTwoPi(double angle);

// How a recipe's state entry stores an end-effector pose (the `pose` field of a state entry).
enum class PoseLayout {
  kNone,         // not a pose: the values are used as stored
  kMatrix,       // 16 values per step: a row-major 4x4 rigid transform ((T, 4, 4) datasets)
  kPosQuatXyzw,  // 7 values: x, y, z, qx, qy, qz, qw (scalar last: scipy, ROS, PyRep/RLBench,
                 // robosuite)
  kPosQuatWxyz,  // 7 values: x, y, z, qw, qx, qy, qz (scalar first: Isaac Lab, MuJoCo)
};

// "none" | "matrix" | "pos_quat_xyzw" | "pos_quat_wxyz"; errors name `where`.
Result<PoseLayout> ParsePoseLayout(const std::string& name, const std::string& where);
const char* PoseLayoutName(PoseLayout layout);
// Values per step a layout reads (16, 7; 0 for kNone).
int PoseLayoutWidth(PoseLayout layout);
// The column suffixes of a converted pose: x, y, z, euler_x, euler_y, euler_z (RLBench's names).
const std::vector<std::string>& Last0PoseSuffixes();

// LaST0's state for one pose: x, y, z (metres, as stored), then the extrinsic x-y-z Euler angles of
// the rotation (EulerXyzFromQuaternion, the RLBench reader's conversion; a matrix goes through its
// unit quaternion), each wrapped to [0, 2 pi). A pose with a non-finite value gives six NaNs, so
// that ingest.drop_trailing_nonfinite can drop it (or Episode::Validate names the step). Errors: a
// zero quaternion; a matrix that is not rigid within 1e-3 (float32 sources) or whose last row is
// not 0 0 0 1.
Result<std::array<double, 6>> PoseToLast0State(const double* values, PoseLayout layout);

}  // namespace lastcot
