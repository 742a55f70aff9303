// Teleop HDF5 reader ("teleop"): one episode per HDF5 file, as teleoperation rigs record them,
// with a recipe-declared key map. Two layouts have presets (`layout:`), anything else is spelled
// out key by key (`layout: custom`):
//
//   aloha     (tonyzhaozh/aloha, act-plus-plus record_episodes.py; episode_<N>.hdf5)
//             /observations/qpos (T, 14)   /observations/qvel (T, 14)   /action (T, 14)
//             /observations/images/<cam>: (T, H, W, 3) uint8, or with compress=True JPEG bytes in
//             zero-padded rows (T, N) uint8 plus /compress_len (num_cams, T)
//   robomind  (RoboMIND: <task>/success_episodes/<id>/data/trajectory.hdf5)
//             /puppet/joint_position (T, J)   /master/joint_position (T, J)   /puppet/end_effector
//             /observations/rgb_images/<cam>, /observations/depth_images/<cam>: (T,) variable-
//             length uint8 (encoded JPEG / PNG)
//
// Input: one .hdf5/.h5 file or a folder searched recursively for them; episodes are ordered by
// path relative to the folder, and the id is that path without the extension ("episode_3",
// "pour/success_episodes/1017_163121/data/trajectory"), so ids are stable across runs.
//
// Options (the recipe's `input` mapping; unknown keys are an error naming them). Keys are HDF5
// paths from the file's root ("observations/qpos"):
//   layout:          aloha | robomind | custom (default). A preset fills in every key below that
//                    the recipe leaves out (see kAlohaDefaults / kRobomindDefaults in the .cc and
//                    the effective options in the manifest).
//   dataset:         Episode::dataset; default null = the input folder's name.
//   cameras:         {name: key} or {name: {rgb, depth, depth_scale_m, intrinsics,
//                    world_from_camera, channel_order, lengths: {key, row}}}:
//     rgb            a uint8 array (T, H, W, C) -> stored as lossless PNG; or encoded bytes (T,)
//                    / zero-padded rows (T, N) -> kept as the recorded bytes (JPEG/PNG, sniffed)
//     channel_order  rgb (default) | bgr: bgr swaps R and B (arrays from cv2, or JPEGs written by
//                    cv2.imencode from an RGB array, which standard decoders show swapped; such
//                    frames are decoded and stored as PNG, the only case where lastcot re-encodes)
//     lengths        {key, row}: per-step byte counts of zero-padded rows (ALOHA's compress_len,
//                    row = the camera's index in the recorder's camera_names); default: trailing
//                    zero bytes are cut, which is exact for JPEG and PNG
//     depth          (T, H, W) uint16/float array, or encoded 16-bit PNGs (T,); metres = value *
//                    depth_scale_m (default 0.001: millimetres, RealSense and RoboMIND)
//     intrinsics     [fx, fy, cx, cy] or 9 numbers (row-major K), or "@name" (an attribute of the
//                    depth dataset, else of the rgb dataset), or a dataset key with 4 / 9 numbers
//                    or one K per step (T, 3, 3); required when depth is given
//     world_from_camera  16 numbers, row-major, fixed for the episode (default: none)
//   state:           list of keys or {key, names, pose}, concatenated column-wise (robomimic's rule:
//                    trailing dims flattened; pose converts an end-effector pose to x, y, z,
//                    euler_x, euler_y, euler_z, see robomimic_reader.h).
//   action:          key or {key, names}; "" = none.
//   joint_velocities: key or {key, names}; "" = none (keyframes then use state differences).
//   gripper_open:    {key, index, threshold, open_above}: 1 = open when value > threshold
//                    (open_above) or < threshold; default null.
//   instruction:     a string for every episode; default null = instruction_key, else empty.
//   instruction_key: "@name" (root attribute) or a string dataset; default "".
//   timestamps:      {key, scale_s: 1.0} per-step times (scale_s 1e-9 for nanoseconds); default
//                    null = step / control_rate_hz (synthetic).
//   control_rate_hz: default 0 (unknown) or the preset's (ALOHA: 50).
//   kinematics:      null (default) or forward kinematics from joint positions, see
//                    TeleopKinematicsOptions: replaces state with the end-effector pose per arm and
//                    action with 7-DoF delta actions per arm (14 for two arms), as LaST0 defines.
//   format, path:    accepted and ignored (ingest's part of the mapping).
//
// Errors name file, episode and dataset ("episode_3.hdf5: episode episode_3: observations/qpos:
// has 399 steps (399x14), expected 400"); the episode fails, the others convert.
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(auto reader, CreateReader("teleop",
//       {{"layout", "aloha"}, {"cameras", {"cam_high", "cam_left_wrist"}}}));
#pragma once

#include <array>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "formats/hdf5/hdf5_access.h"
#include "pipeline/reader.h"
#include "pipeline/status.h"

namespace lastcot {

struct TeleopCameraOptions {
  std::string rgb;    // colour dataset key; "" = no colour
  std::string depth;  // depth dataset key; "" = no depth
  double depth_scale_m = 0.001;
  // [fx, fy, cx, cy] / 9 numbers, or empty with intrinsics_key set ("@attr" or a dataset key).
  std::vector<double> intrinsics;
  std::string intrinsics_key;
  std::vector<double> world_from_camera;  // 16 numbers or empty
  std::string channel_order = "rgb";      // rgb | bgr
  std::string lengths_key;                // "" = cut trailing zeros
  int64_t lengths_row = 0;
};

struct TeleopArmOptions {
  std::string name;       // prefix of the output columns ("right" -> right_x ... right_gripper)
  std::string urdf;       // URDF file; default = TeleopKinematicsOptions::urdf
  std::string base_link;  // the chain's base; poses are in this frame
  std::string tip_link;   // the end-effector link
  // Where the arm's joint angles are: columns of `joints_key` in the chain's joint order
  // (default: the first num_joints columns).
  std::string joints_key;
  std::vector<int64_t> joint_columns;
  // Gripper value: column `gripper_column` of `gripper_key` (default joints_key); -1 = none. The
  // value is kept as recorded unless gripper_threshold is set, then 1 = open when value >
  // threshold (gripper_open_above) or < threshold.
  std::string gripper_key;
  int64_t gripper_column = -1;
  std::optional<double> gripper_threshold;
  bool gripper_open_above = true;
};

struct TeleopKinematicsOptions {
  std::string urdf;  // default URDF for arms that name none (relative paths: to the working dir)
  std::vector<TeleopArmOptions> arms;  // 1 (7-DoF) or 2 (14-DoF, concatenated in this order)
  // observed: action[t] = pose(q[t+1]) relative to pose(q[t]), the last step's delta is 0 and its
  //           gripper its own; commanded: action[t] = pose(command[t]) relative to pose(q[t]),
  //           with command[t] from `commanded_key` (ALOHA: /action, the leader arm's joints).
  std::string action_from = "observed";
  std::string commanded_key;
  // base: translation p1 - p0 and rotation R1 * R0^T, both in the arm's base frame (the paper's
  // "relative positional offsets"); tool: R0^T (p1 - p0) and R0^T * R1.
  std::string delta_frame = "base";
};

struct TeleopOptions {
  std::string layout = "custom";
  std::optional<std::string> dataset;
  std::map<std::string, TeleopCameraOptions> cameras;
  std::vector<hdf5::Key> state;
  hdf5::Key action;
  hdf5::Key joint_velocities;
  std::optional<hdf5::GripperOpen> gripper_open;
  std::optional<std::string> instruction;
  std::string instruction_key;
  std::string timestamps_key;
  double timestamps_scale_s = 1.0;
  double control_rate_hz = 0.0;
  std::optional<TeleopKinematicsOptions> kinematics;

  static Result<TeleopOptions> FromJson(const nlohmann::json& j);
  nlohmann::json ToJson() const;
};

ReaderRegistration TeleopReaderRegistration();

}  // namespace lastcot
