// TUM RGB-D benchmark reader ("tum"): one sequence folder = one episode, laid out as the TUM
// RGB-D benchmark ships it (https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats):
//
//   <seq>/rgb.txt, depth.txt    "timestamp filename" per line ('#' comments; ',' and tabs count
//                               as spaces, as in TUM's associate.py), files relative to <seq>
//   <seq>/rgb/*.png             8-bit colour, kept as the PNG bytes
//   <seq>/depth/*.png           16-bit, metres = value / depth_scale (TUM: 5000), 0 = no reading
//   <seq>/groundtruth.txt       optional, "timestamp tx ty tz qx qy qz qw": the pose of the colour
//                               camera's optical centre in the world (motion capture) frame, i.e.
//                               world_from_camera, quaternion scalar last
//   <seq>/associations.txt      optional, "rgb_ts rgb_file depth_ts depth_file" (the output of
//                               `associate.py rgb.txt depth.txt`)
//
// Input: a sequence folder (rgb.txt and depth.txt inside) or a folder of sequence folders (one
// episode each, in name order). Episode id "tum/<folder name>".
//
// Steps: one per associated (colour, depth) pair, in colour-timestamp order; timestamps_s = the
// colour timestamps (TUM's depth is registered to colour, and groundtruth is the colour camera's).
// Associations come from the associations file, or else are computed exactly as associate.py
// does: every (rgb, depth) pair with |t_rgb - (t_depth + time_offset_s)| < max_difference_s,
// taken greedily from the smallest difference, each frame used at most once; colour frames
// without a depth partner (and vice versa) are left out. Association uses the lists as written;
// a resulting pair whose colour or depth file is not in the folder (a sequence copied in part) is
// an error naming the list, its line and the file (missing_frames: error, the default), or is left
// out whole (missing_frames: drop; its partner is not matched anew).
// Poses (when groundtruth is used), per step at the colour timestamp t:
//   "linear" (default): translation interpolated linearly and rotation by slerp between the
//       groundtruth samples t0 <= t <= t1, each within pose_tolerance_s of t (an exact sample is
//       used as is; outside the groundtruth span the nearest end sample within the tolerance);
//   "nearest": the sample nearest to t, within pose_tolerance_s (TUM's evaluate tools' rule).
//   A step with no pose is an error (missing_pose: "error") or is dropped ("drop").
// Intrinsics: TUM recommends the ROS default set for its pre-registered depth (fx = fy = 525,
// cx = 319.5, cy = 239.5, no distortion); `intrinsics` overrides (e.g. the freiburg1 calibration).
//
// Options (the recipe's `input` mapping; unknown keys are an error naming them), besides the shared
// ones of formats/rgbd/rgbd_common.h (dataset, camera, instruction, state, intrinsics,
// world_from_camera, color_from_depth, color_intrinsics, missing_frames):
//   depth_scale:         5000. Depth PNG units per metre.
//   associations:        null (default) = associations.txt when the folder has it, else matched by
//                        timestamp; "timestamps" = always match rgb.txt and depth.txt by timestamp;
//                        any other string = that file (relative to the folder), which must exist.
//   associations_order:  "rgb_depth" (default, associate.py rgb.txt depth.txt) | "depth_rgb".
//   max_difference_s:    0.02 (associate.py's default). Strictly less than is a match.
//   time_offset_s:       0.0, added to depth timestamps before matching (associate.py --offset).
//   groundtruth:         null (default) = groundtruth.txt when the folder has it; false = ignore
//                        poses; a string = that file (must exist).
//   pose_interpolation:  "linear" (default) | "nearest".
//   pose_tolerance_s:    0.02.
//   missing_pose:        "error" (default) | "drop".
// Without groundtruth (and without world_from_camera) there are no poses, so `state: timestamp`
// must be given (state camera_pose is an error then).
//
// Errors name the episode, step and file:
//   "episode tum/fr1_xyz: step 12: depth.txt: line 15: depth/1305031102.160407.png is not in the
//    folder (/data/fr1_xyz/depth/1305031102.160407.png); 3 of the 790 listed steps lack a file
//    (a partial copy?): set input.missing_frames: drop to leave such steps out"
//   "episode tum/fr1_xyz: rgb.txt: line 7: expected 'timestamp filename', got 3 fields"
#pragma once

#include <nlohmann/json.hpp>
#include <optional>
#include <string>

#include "formats/rgbd/rgbd_common.h"
#include "pipeline/reader.h"
#include "pipeline/status.h"

namespace lastcot {

struct TumOptions {
  rgbd::CommonOptions common;
  double depth_scale = 5000.0;
  std::optional<std::string> associations;  // nullopt = auto
  std::string associations_order = "rgb_depth";
  double max_difference_s = 0.02;
  double time_offset_s = 0.0;
  // nullopt = auto (groundtruth.txt if present); "" = ignore (recipe `false`); else a file.
  std::optional<std::string> groundtruth;
  std::string pose_interpolation = "linear";
  double pose_tolerance_s = 0.02;
  std::string missing_pose = "error";

  static Result<TumOptions> FromJson(const nlohmann::json& j);
  nlohmann::json ToJson() const;
};

// The ROS default intrinsics TUM recommends: fx = fy = 525, cx = 319.5, cy = 239.5.
Mat3 TumDefaultIntrinsics();

// associate.py's matching: indices (into first, second) of the matched pairs, sorted by first.
// `first` and `second` are timestamps; a pair matches when |a - (b + offset)| < max_difference.
std::vector<std::pair<size_t, size_t>> AssociateTimestamps(const std::vector<double>& first,
                                                           const std::vector<double>& second,
                                                           double offset, double max_difference);

ReaderRegistration TumReaderRegistration();

}  // namespace lastcot
