// Options of the calibrate stage (the recipe's `calibrate:` section; docs/calibrate.md).
//
//   calibrate:
//     robot:
//       urdf: ../shared/data/robots/panda/panda.urdf   # plain URDF, meshes relative to it
//       base_link: panda_link0
//       joints:                      # URDF joint -> state column (a name, or {column, scale, offset})
//         panda_joint1: joint_0
//         panda_finger_joint1: {column: gripper_open, scale: 0.04}
//       world_from_base: identity    # identity | [16 numbers] | {anchor: CAMERA} | {hand_eye: ...}
//     cameras: [front, overhead]     # default: every camera with depth
//     wrist_cameras:                 # cameras mounted on a link: camera-to-link, not -to-base
//       wrist: {link: panda_hand}    # + link_from_camera: [16 numbers] (a start, e.g. the CAD's)
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "pipeline/episode.h"
#include "pipeline/json_util.h"
#include "pipeline/status.h"
#include "stages/calibrate/register.h"

namespace lastcot::calibrate {

// A URDF joint's value from a state column: value = scale * state[column] + offset
// (radians or metres).
struct JointSource {
  std::string joint;
  std::string column;
  double scale = 1.0;
  double offset = 0.0;
};

// A camera rigidly mounted on a link of the robot (a wrist camera): what is calibrated is its pose
// in that link's frame, link_from_camera; world_from_camera follows the arm, per step:
// world_from_base * base_from_link(q_t) * link_from_camera.
struct WristCamera {
  std::string camera;
  std::string link;
  // The start of the registration, when given (a mount's CAD pose); else the source's per-step
  // extrinsics give it (link_from_camera at the first step).
  std::optional<Mat4> link_from_camera;
};

struct Options {
  // The robot. urdf: path of a plain URDF (mesh paths relative to it, or package:// found beside
  // it), as given (relative paths from the working directory). base_link: the link whose frame is
  // the robot base; the registration finds base_from_camera.
  std::string urdf;
  std::string base_link;
  // The links whose surfaces are registered (names of links with visual geometry); empty = all.
  // Leave out what the model gets wrong: a gripper other than the URDF's (DROID's Robotiq on a
  // Panda), cables, or links beyond a joint whose reading is offset (RLBench's Panda: use
  // panda_link0..panda_link3, docs/calibrate.md#rlbench).
  std::vector<std::string> links;
  // Every independent movable joint of the URDF below base_link needs a source: listed here, or a
  // state column with the joint's own name. Unknown joints are an error.
  std::vector<JointSource> joints;
  // The base's pose in the episode's world frame (what world_from_camera refers to): identity
  // when the dataset's world is the robot base (most real rigs), else the 16 numbers.
  Mat4 world_from_base = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
  // world_from_base: {anchor: CAMERA} instead: the base's pose from a camera whose extrinsic is
  // trusted (it defines the world, as RLBench's do): that camera is registered to the robot in
  // the base frame (without its prior), world_from_base = its world_from_camera * camera_from_base,
  // and every other camera is then registered as usual. The anchor keeps its own extrinsic.
  std::string anchor_camera;
  // world_from_base: {hand_eye: {flange_link: L, tool_columns: [x, y, z, qx, qy, qz, qw]}}: from
  // the episode's own proprioception, when the state carries both the joints and the tool's world
  // pose (RLBench with reader option extra_state: [gripper_pose]): the robot-world-hand-eye
  // problem world_from_tool = world_from_base * base_from_flange(q) * flange_from_tool solved
  // over the episode's steps (hand_eye.h), before the cameras. Needs the flange to rotate about
  // two axes; otherwise every camera of the episode fails with the hand-eye's reason.
  std::string hand_eye_flange_link;
  std::vector<std::string> hand_eye_tool_columns;

  // Cameras to calibrate; empty = every camera of the episode with depth.
  std::vector<std::string> cameras;
  // Wrist cameras (wrist_cameras: {CAMERA: {link, link_from_camera}}). Each is registered after the
  // fixed cameras, in its link's frame, to the robot's whole surface (the hand and fingers it
  // sees) and, with `scene`, to what the fixed cameras with verdict ok see at the same step
  // (table, objects, the arm: camera-to-camera terms on the shared view, which fix the pose where
  // the fingers alone would not). A camera whose extrinsic changes within the episode and is not
  // listed here fails with a reason. The time offset is not estimated for wrist cameras.
  std::vector<WristCamera> wrist_cameras;
  // Camera-to-camera terms for wrist cameras (scene: true | false, default true).
  bool scene = true;
  // Use the episode's world_from_camera as the starting pose (prior: auto, when it has one) or
  // ignore it and search (prior: none).
  bool use_prior = true;

  // Frames: up to `frames` steps (2..64, default 6) chosen for different arm configurations
  // (farthest point in joint space, starting from the first step with depth).
  int frames = 6;
  // Two configurations are distinct when their joint vectors differ by more than this (radians,
  // Euclidean over the arm joints; (0, 10], default 0.15). Fewer than min_configurations distinct
  // ones (1..64, default 3) make the verdict degenerate: one pose of the arm constrains the camera
  // along the arm's symmetries only weakly.
  double configuration_distance_rad = 0.15;
  int min_configurations = 3;
  // Depth pixels used per frame, at most (a regular stride over the image; 100..10^7, default
  // 20000), and the depth range kept (metres; default 0.05 .. 5).
  int max_points_per_frame = 20000;
  double min_depth_m = 0.05;
  double max_depth_m = 5.0;
  // Robot surface sample spacing, metres ((0.0005, 0.05], default 0.003): finer costs memory
  // (~1.5 m^2 of Panda surface -> ~170k samples at 3 mm) and build time, coarser biases edges.
  double surface_spacing_m = 0.003;

  RegisterOptions registration;

  // The camera-to-state time offset (time_offset: {estimate, max_s}): when estimate (default
  // false), each camera's offset (the frame stamped t shows the robot of t + offset) is started
  // by cross-correlating joint speed with depth motion energy and solved with the pose, bounded by
  // max_s (seconds, (0, 1], default 0.2). Needs timestamps and an arm that moves in the chosen
  // frames; each round re-poses the robot, so the solve takes ~3x longer.
  bool estimate_time_offset = false;
  double max_time_offset_s = 0.2;

  // Verdict thresholds. failed: the inlier RMS above max_rms_mm (default 10), fewer robot points
  // than min_robot_points (default 500), an inlier fraction below min_inlier_fraction (default
  // 0.3). degenerate: fewer distinct configurations than min_configurations, a rank-deficient
  // problem, or a 1-sigma rotation above max_rotation_std_deg (default 0.2) or translation above
  // max_translation_std_mm (default 5). Otherwise ok, and pointcloud uses the refined extrinsic.
  // The 1-sigma is the depth noise's alone (a well-seen Panda under D435 noise: ~0.03 deg); it
  // grows where the visible surface does not fix the pose (a symmetric part, a plane).
  double max_rms_mm = 10;
  int64_t min_robot_points = 500;
  double min_inlier_fraction = 0.3;
  double max_rotation_std_deg = 0.2;
  double max_translation_std_mm = 5;

  // Overlay previews (posed robot over the image, before and after) for the first `previews`
  // episodes (0..1000, default 4) in DIR/calibrate/previews/.
  int previews = 4;

  static Result<Options> FromJson(const Json& j);
  Json ToJson() const;
  Status Validate() const;
};

}  // namespace lastcot::calibrate
