// RLBench reader (stepjam/RLBench demos as saved by its dataset generator):
//
//   <task>/variation<V>/episodes/episode<E>/{front,left_shoulder,right_shoulder,overhead,wrist}_
//       {rgb,depth,mask}/<step>.png  +  low_dim_obs.pkl  (+ variation_descriptions.pkl)
//
// Input: a task folder (variation*/ inside), a variation folder (episodes/ inside) or a single
// episode folder (low_dim_obs.pkl inside). Episodes are read in numeric (variation, episode) order,
// one RawItem per episode folder; Decode() reads the folder (ingest runs it in parallel across
// episodes). low_dim_obs.pkl is decoded with the safe unpickler (formats/pickle): nothing in it is
// executed, and any global other than numpy's and rlbench's Demo/Observation is an error.
//
// Options (the recipe's `input` mapping; unknown keys are an error naming them):
//   dataset:         Episode::dataset. Default null = the task folder name ("reach_target").
//   cameras:         list out of front, left_shoulder, right_shoulder, overhead, wrist.
//                    Default null = each of those, in that order, whose <cam>_rgb folder exists.
//   depth:           true. Decode <cam>_depth PNGs to metres (false: colour and camera only).
//   state:           "last0" (default): x, y, z, euler_x, euler_y, euler_z, gripper_open, as
//                        LaST0 trains on: gripper_pose xyz, then the gripper quaternion (RLBench /
//                        PyRep order x, y, z, w) as scipy's Rotation.from_quat(q).as_euler('xyz')
//                        (extrinsic x-y-z; at gimbal lock the z angle is 0, as in scipy), each
//                        angle wrapped to [0, 2 pi).
//                    "gripper_pose": x, y, z, qx, qy, qz, qw, gripper_open.
//                    "joint_positions": joint_0..joint_<n-1> (7 on Panda), gripper_open.
//   extra_state:     [] (default). Columns appended after those of `state` (after gripper_open),
//                    in list order: "gripper_pose" -> x, y, z, qx, qy, qz, qw (world pose of the
//                    gripper, quaternion as stored: PyRep order x, y, z, w, not normalised);
//                    "joint_positions" -> joint_0..joint_<n-1>. So one episode carries both joint
//                    positions and the world gripper pose (hand-eye calibration, stages/calibrate):
//                    state: joint_positions, extra_state: [gripper_pose] gives joint_0..joint_6,
//                    gripper_open, x, y, z, qx, qy, qz, qw. An entry that repeats the state's
//                    columns (gripper_pose with state last0 or gripper_pose; joint_positions with
//                    state joint_positions) or is listed twice is an error.
//   control_rate_hz: 0 (default, unknown): timestamps_s = step index. Otherwise step / rate.
//                    RLBench stores no times, so timestamps are always marked synthetic.
//   instruction:     used when variation_descriptions.pkl (episode folder first, then variation
//                    folder) is missing or is not a list of strings; else its first string is.
//                    Default null = the task name with '_' -> ' ' ("reach target"). A
//                    variation_descriptions.pkl that does not decode (corrupt, forbidden global)
//                    is an error, never silently replaced.
//   missing_frames:  "error" (default) | "drop". An observation of low_dim_obs.pkl whose colour
//                    (or, with depth, depth) PNG of a read camera is not in the episode folder, as
//                    in a partial copy: "error" fails the episode, naming low_dim_obs.pkl, the step
//                    and the file, and how many steps lack a file (the other episodes convert);
//                    "drop" leaves those observations out (timestamps keep their numbers; each
//                    action then points to the next kept step) and counts them in the ingest
//                    manifest (counts.reader.missing_frames_dropped, episodes_with_missing_frames).
//   format, path:    accepted and ignored: they belong to ingest's part of the `input` mapping.
// EffectiveOptions() reports null for the input-derived defaults; feeding it back gives the
// same result.
//
// Per episode: id "<task>/variation<V>/episode<E>" (from folder names; a lone episode folder
// outside that layout gets task = its parent folder's name and V = 0). Per step: state (above);
// action, LaST0's step action toward the next step, [dx, dy, dz, euler_x, euler_y, euler_z,
// gripper_open] = [next xyz - xyz, next Euler (wrapped), next gripper_open], and for the last step
// [0, 0, 0, own Euler, own gripper_open]; gripper_open; joint_velocities (joint_0..). Per camera:
// rgb = the PNG bytes as stored (size from the PNG header), depth_m = near + d (far - near) with
// d = (R*65536 + G*256 + B) / (2^24 - 1) from the packed 24-bit PNG and misc <cam>_camera_near /
// _far of that step, intrinsics = misc <cam>_camera_intrinsics (as stored: negative focal
// length), world_from_camera = misc <cam>_camera_extrinsics, near_m / far_m. success = true
// (RLBench saves successful demos only).
//
// Errors name the episode, step and file:
//   "episode reach_target/variation0/episode0: step 12: low_dim_obs.pkl: front_depth/12.png is not
//    in the folder (...); 1 of the 40 listed steps lack a file ..."
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(auto reader, CreateReader("rlbench", {{"cameras", {"front"}}}));
//   LASTCOT_ASSIGN_OR_RETURN(auto cursor, reader->Open("/data/rlbench/reach_target"));
#pragma once

#include <array>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "pipeline/geometry.h"
#include "pipeline/reader.h"
#include "pipeline/status.h"

namespace lastcot {

struct RlbenchOptions {
  std::optional<std::string> dataset;               // nullopt = task folder name
  std::optional<std::vector<std::string>> cameras;  // nullopt = every standard camera present
  bool depth = true;
  std::string state = "last0";             // "last0" | "gripper_pose" | "joint_positions"
  // Columns appended after the state's own (after gripper_open), in list order: "gripper_pose"
  // (x, y, z, qx, qy, qz, qw, the world pose) and/or "joint_positions" (joint_0..). Empty
  // (default) = none. Set it when one episode must carry both, e.g. state: joint_positions +
  // [gripper_pose] for the hand-eye calibration. An entry repeating the state's columns is an
  // error.
  std::vector<std::string> extra_state;
  double control_rate_hz = 0.0;            // >= 0; 0 = unknown
  std::optional<std::string> instruction;  // nullopt = task name with '_' -> ' '
  std::string missing_frames = "error";    // "error" | "drop"

  // Parses and validates; errors name the option ("rlbench options: state: ...").
  static Result<RlbenchOptions> FromJson(const nlohmann::json& j);
  nlohmann::json ToJson() const;
};

// The standard RLBench camera names, in the order the default `cameras` uses.
const std::vector<std::string>& RlbenchCameraNames();

// EulerXyzFromQuaternion and WrapToTwoPi (LaST0's Euler state) are in pipeline/geometry.h, shared
// with the pose entries of other readers' state.

ReaderRegistration RlbenchReaderRegistration();

}  // namespace lastcot
