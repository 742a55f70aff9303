// Camera-to-robot registration from self-observation: the camera's depth points, seen at several
// arm configurations, registered to the robot's own surface posed by forward kinematics, with one
// camera pose shared by all frames (Hydra, arXiv 2504.20584; ../shared/docs/geometry-notes.md).
//
// The cost is data-to-model point-to-plane: every observed point p (camera frame) whose image
// base_from_camera * p lies within the round's gate of the posed surface is paired with its nearest
// surface sample s (normal n) and contributes n . (base_from_camera * p - s), the distance to the
// plane of the triangle s lies on. The pose is a unit quaternion on Ceres' EigenQuaternionManifold
// and a translation. Rounds go coarse to fine: each gate (0.10 m -> 0.005 m by default) re-finds the
// correspondences `rounds_per_gate` times; each solve uses a Huber loss whose scale is Hydra's
// 1.345 * 1.4826 * MAD of the round's residuals (floored at min_loss_scale_m), so the outliers of
// the current round (table, occluders, a wrong correspondence) weigh linearly, not quadratically.
//
// What this module does not do (the stage does): choosing frames, back-projecting depth, posing the
// robot, judging the result against thresholds.
//
// Usage:
//   std::vector<RegistrationFrame> frames = ...;  // per chosen step: observed points + posed surface
//   LASTCOT_ASSIGN_OR_RETURN(Registration r, RegisterCamera(frames, base_from_camera0, {}));
//   // r.base_from_camera, r.rms_m, r.covariance (6x6: rotation (rad) then translation (m))
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <optional>
#include <memory>
#include <span>
#include <vector>

#include "pipeline/episode.h"  // Mat4
#include "pipeline/status.h"

namespace lastcot::calibrate {

using Vec3 = std::array<double, 3>;

// The robot's surface at one step, in the base frame, as samples with the unit normal of the
// triangle each lies on (formats/urdf/robot_model.h: SampleSurfaceWithNormals, posed).
struct PosedSurface {
  std::vector<Vec3> points;
  std::vector<Vec3> normals;
};

// A spatial index of a posed surface (exact nearest neighbour; a k-d tree). Built once per frame.
class SurfaceIndex {
 public:
  explicit SurfaceIndex(PosedSurface surface);
  ~SurfaceIndex();
  SurfaceIndex(SurfaceIndex&&) noexcept;
  SurfaceIndex& operator=(SurfaceIndex&&) noexcept;
  // Index of the sample nearest to p and its squared distance; -1 when no sample lies within
  // `max_distance` (metres) of p. Points far from the surface (the background, most of a depth
  // image) are rejected by a coarse occupancy grid before the k-d tree, whose exact search is
  // slowest for them.
  int64_t Nearest(const Vec3& p, double max_distance, double* squared_distance) const;
  const PosedSurface& surface() const { return surface_; }

 private:
  struct Tree;
  bool Occupied(const Vec3& p, double max_distance) const;
  PosedSurface surface_;
  std::unique_ptr<Tree> tree_;
};

struct RegistrationFrame {
  int64_t step = 0;
  std::vector<Vec3> observed;             // camera-frame points of this step's depth
  std::shared_ptr<const SurfaceIndex> surface;  // the robot at this step (base frame)
  // With a time offset (TimeOffsetModel): per surface sample, its velocity (m/s, base frame) and
  // the rate of change of its normal (1/s) at the time the surface was posed for.
  std::vector<Vec3> velocity, normal_rate;
};

// The lag between the camera's and the joint states' clocks, solved with the pose: the frame
// stamped t shows the robot as the joint states have it at t + offset (interpolated). Each round
// re-poses every frame's surface at the current offset (`repose`), and the solve moves the
// offset within [-bound_s, bound_s] using the surface velocities to first order.
struct TimeOffsetModel {
  double initial_s = 0;  // the starting offset (the cross-correlation's estimate, or 0)
  double bound_s = 0.2;  // |offset| <= bound_s (> 0)
  // frames[i] re-posed for offset `offset_s`: surface, velocity and normal_rate filled.
  std::function<Result<RegistrationFrame>(size_t i, double offset_s)> repose;
};

struct RegisterOptions {
  // Correspondence gates, metres, coarse to fine (each > 0, decreasing). A point farther than the
  // gate from the posed surface takes no part in that round. The first gate bounds the initial
  // error the solve can recover from (a prior off by 5 cm needs >= ~0.1 m); the last sets what
  // counts as an inlier in the report.
  std::vector<double> gates_m = {0.10, 0.05, 0.02, 0.01, 0.005};
  // Correspondence updates per gate, 1..20. More converge further inside a gate.
  int rounds_per_gate = 3;
  // Ceres iterations per solve, 1..200.
  int max_iterations = 30;
  // Huber constant, multiplies the robust scale (1.4826 * MAD of the residuals): 1.345 is Hydra's
  // (95 % efficiency on Gaussian noise). Range (0, 10].
  double huber_k = 1.345;
  // Floor of the loss scale, metres (> 0): noise-free data would otherwise shrink it to zero.
  double min_loss_scale_m = 0.0005;
  // A gate never shrinks below this many robust standard deviations (1.4826 * MAD) of the last
  // round's residuals ([0, 10], default 3; 0 = the gates as given): a gate narrower than the depth
  // noise keeps only one side of the noise near edges and thin parts, which biases the pose.
  double noise_gate_factor = 3.0;
  // Fewest correspondences a round may have (>= 6); below it the registration fails (the robot is
  // not where the pose says, or not in view).
  int64_t min_correspondences = 100;
};

struct Registration {
  Mat4 base_from_camera{};
  // At the final pose, points within the final gate ("robot points"), the RMS of their point-to-
  // plane residuals (metres), and their fraction of the points within the first gate. The final
  // gate is the last of gates_m, or noise_gate_factor robust sigmas if that is wider.
  double final_gate_m = 0;
  int64_t robot_points = 0;
  double rms_m = 0;
  double inlier_fraction = 0;
  // Per frame (same order as the input): robot points at the final pose.
  std::vector<int64_t> robot_points_per_frame;
  // 6x6 covariance in the tangent space of the pose, row-major: rotation first (radians, a
  // rotation applied on the base side: base_from_camera <- exp(w) base_from_camera), then the
  // translation (metres, base frame). ceres::Covariance at the final solve, scaled by the residual
  // variance (sum r^2 / (n - 6)). covariance_ok false when Ceres found the problem rank deficient.
  std::array<double, 36> covariance{};
  bool covariance_ok = false;
  int rounds = 0;
  // With a TimeOffsetModel: the offset (s) and its 1-sigma (s; from the same covariance).
  std::optional<double> time_offset_s;
  double time_offset_std_s = 0;
};

// Errors: no frames, a frame without a surface, a non-rigid initial pose, invalid options
// (InvalidArgument); too few correspondences in a round (InvalidData, naming the round's
// gate and the count: typically no robot in view or an initial pose far off).
// `time` (optional) also solves the time offset (TimeOffsetModel).
Result<Registration> RegisterCamera(std::span<const RegistrationFrame> frames,
                                    const Mat4& base_from_camera_init, const RegisterOptions& opts,
                                    const TimeOffsetModel* time = nullptr);

// Validation of RegisterOptions; the message names the field.
Status ValidateRegisterOptions(const RegisterOptions& opts);

// Pose helpers (row-major Mat4).
Mat4 Compose(const Mat4& a, const Mat4& b);  // a * b
Mat4 InverseRigid(const Mat4& a);
Vec3 TransformPoint(const Mat4& a, const Vec3& p);
// Translation (metres) and rotation angle (degrees) of a^-1 * b.
std::pair<double, double> PoseDifference(const Mat4& a, const Mat4& b);

}  // namespace lastcot::calibrate
