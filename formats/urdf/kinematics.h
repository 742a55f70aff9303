// Forward kinematics of a serial chain read from a URDF. The rotation conventions the pipeline uses
// for end-effector poses and actions, and their helpers (EulerXyzFromRotation, ComputeEePoseDelta,
// ...), are in pipeline/geometry.h, so that readers without a URDF share them.
//
// The URDF is parsed by urdfdom, turned into a KDL::Tree by kdl_parser and cut into the KDL::Chain
// from `base_link` to `tip_link`; Forward() runs KDL's ChainFkSolverPos_recursive. Nothing here
// parses URDF or composes joint transforms by hand.
//
// Conventions:
// - Poses are `base_from_tip`: a row-major 4x4 rigid transform (Mat4 from pipeline/episode.h) that
//   maps a point in the tip link's frame to the base link's frame (pipeline/geometry.h).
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
#include "pipeline/geometry.h"  // the rotation, Euler and delta-EE helpers (moved there)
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

}  // namespace lastcot
