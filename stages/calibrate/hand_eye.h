// Robot-world / hand-eye calibration (the AX = YB problem): from poses of the flange in the robot
// base (forward kinematics) and of a tool in the world (a tracked marker, a simulator's gripper
// pose, a camera's registration), the two fixed unknowns
//
//   world_from_tool[i] = world_from_base * base_from_flange[i] * flange_from_tool
//
// world_from_base (where the robot stands) and flange_from_tool (what sits on the flange).
//
// Method: a closed-form linear start (Shah 2013, "Solving the robot-world/hand-eye calibration
// problem using the Kronecker product": the rotations from the null vector of a stacked Kronecker
// system, each projected onto SO(3), then the translations by linear least squares), refined by
// Ceres over both transforms (each a quaternion on ceres::EigenQuaternionManifold plus a
// translation in R^3), residuals per pose: the translation error (metres) and the rotation error
// (its rotation vector, radians, times HandEyeOptions::rotation_weight_m). OpenCV's
// cv::calibrateRobotWorldHandEye is the independent check in the tests, not a dependency.
//
// Covariance: ceres::Covariance of the refined world_from_base, in its tangent space
// (omega, delta_t): R = Exp(omega) * R_hat (omega in radians, in the WORLD frame, i.e. a left
// perturbation), t = t_hat + delta_t (metres). Ceres' own quaternion tangent is half the rotation
// vector; the result is converted to omega. Ceres assumes unit-variance residuals, so the matrix is
// scaled by the residual variance estimated from the fit, sigma^2 = sum(r^2) / (6 n - 12) over the
// weighted residuals (n poses, 12 unknowns). The estimate therefore assumes translation noise (m)
// and rotation noise (rad) times rotation_weight_m have about the same spread; a fit with zero
// residual gets a zero covariance. Read its diagonal as variances (rad^2, m^2); a large value flags
// poses that leave the base pose weakly determined.
//
// Observability: the flange must rotate about at least two different axes over the poses
// (HandEyeOptions::min_rotation_spread_deg). Demonstrations often do not: a top-down gripper that
// keeps its yaw only pitches (RLBench reach_target's 70 steps: 13.6 deg about one axis, 0.3 deg
// about any other), which leaves the translation along that axis and the split of the rotation
// about it between the two transforms undetermined; such input is rejected rather than solved.
//
// Usage:
//   std::vector<Mat4> flange = ...;  // KinematicChain::Forward(q[i]) for panda_link0 -> panda_link8
//   std::vector<Mat4> tool = ...;    // world poses of the gripper at the same steps
//   LASTCOT_ASSIGN_OR_RETURN(calibrate::HandEyeResult r,
//                            calibrate::SolveRobotWorldHandEye(flange, tool, {}));
//   // r.world_from_base, r.flange_from_tool, r.rms_translation_m, r.covariance
#pragma once

#include <array>
#include <span>

#include "pipeline/episode.h"  // Mat4
#include "pipeline/status.h"

namespace lastcot::calibrate {

struct HandEyeResult {
  Mat4 world_from_base{};   // row-major rigid transform
  Mat4 flange_from_tool{};  // row-major rigid transform
  // Residuals of world_from_base * base_from_flange[i] * flange_from_tool against
  // world_from_tool[i], root mean square over the poses: translation (metres) and rotation angle
  // (degrees).
  double rms_translation_m = 0, rms_rotation_deg = 0;
  int poses_used = 0;
  // 6x6 tangent-space covariance of world_from_base, row-major: rotation first (omega, radians,
  // world frame, see the file comment), then translation (metres); from ceres::Covariance, scaled
  // by the residual variance. Zero when the result comes from LinearRobotWorldHandEye.
  std::array<double, 36> covariance{};
};

struct HandEyeOptions {
  // Fewest pose pairs accepted. Range >= 3 (fewer cannot determine both transforms even with
  // ideal motions), default 3. Raise it for noisy tool poses: the error falls roughly as
  // 1/sqrt(poses).
  int min_poses = 3;
  // Degrees, range [0, 180), default 5. The flange must rotate at least this much away from the
  // first pose, and at least this much about an axis other than the one of the largest rotation
  // (rotations about a single axis leave the translations along it undetermined). Poses that do
  // not are rejected as too similar. Lower it only for exact (simulated) poses.
  double min_rotation_spread_deg = 5;
  // Metres per radian, range > 0, default 0.1: the rotation residual's weight against the
  // translation residual (1 rad of rotation error costs as much as 0.1 m of translation error).
  // The best value is translation noise / rotation noise of the tool poses (1 mm / 0.01 rad for a
  // typical marker tracker = 0.1). Exact poses do not depend on it.
  double rotation_weight_m = 0.1;

  // InvalidArgument naming the field ("hand-eye options: min_poses: ...").
  Status Validate() const;
};

// InvalidArgument: the spans differ in length, fewer than options.min_poses poses, a pose that is
// not a rigid transform (pipeline/geometry.h CheckRigid, the message names the span and the index),
// or invalid options. InvalidData: the poses are too similar (options.min_rotation_spread_deg, the
// message gives the spreads found), or the refined problem is still rank deficient (the covariance
// cannot be computed).
Result<HandEyeResult> SolveRobotWorldHandEye(std::span<const Mat4> base_from_flange,
                                             std::span<const Mat4> world_from_tool,
                                             const HandEyeOptions& options);

// The closed-form linear start alone (Shah's Kronecker method), with its residuals and a zero
// covariance; the same input checks and errors. Exposed for tests and diagnostics.
Result<HandEyeResult> LinearRobotWorldHandEye(std::span<const Mat4> base_from_flange,
                                              std::span<const Mat4> world_from_tool,
                                              const HandEyeOptions& options);

}  // namespace lastcot::calibrate
