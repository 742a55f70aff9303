// Open3D RGB-D folder reader ("open3d_rgbd"): one folder = one episode, in the layout of Open3D's
// test data and reconstruction system (e.g. Open3D's TestData/RGBD):
//
//   <dir>/color/*.jpg|*.png       colour, kept as the JPEG/PNG bytes
//   <dir>/depth/*.png             16-bit, metres = value / depth_scale (Open3D default 1000), 0 = none
//   <dir>/<name>.json             PinholeCameraIntrinsic JSON: {"width", "height",
//                                 "intrinsic_matrix": 9 numbers COLUMN-major} (Open3D writes
//                                 Eigen's storage order: fx, 0, 0, 0, fy, 0, cx, cy, 1)
//   <dir>/trajectory.log          optional Redwood/Open3D .log: per frame a metadata line
//                                 "id id frame" then the 4 rows of the 4x4 pose. The pose maps the
//                                 camera frame to the world (Open3D's read_pinhole_camera_trajectory
//                                 stores its inverse as `extrinsic`), so it is world_from_camera as
//                                 written. Entries belong to frames in file order, and the third
//                                 metadata number must be the frame number counted from 1 (Redwood's
//                                 definition; Open3D writes "i i i+1").
//   <dir>/rgbd.match              optional "depth_file colour_file" pairs, one frame per line
//                                 (relative to <dir>). Without it, the sorted color/ and depth/
//                                 listings are paired: by file name (stem: color/00001.jpg with
//                                 depth/00001.png) when the two share names, else by position
//                                 (Open3D's reconstruction system pairs by position; for a complete
//                                 folder with shared names the two agree), which then needs
//                                 listings of the same length.
// A frame whose file is missing (rgbd.match names it, or the other listing has its name, and the
// folder lacks it) fails the episode naming the match file's line (missing_frames: error), or is
// left out with its pose (drop); a frame's pose and time are its place in the listed sequence.
//
// Input: such a folder (color/ and depth/ inside) or a folder of them. Episode id
// "open3d_rgbd/<folder name>". The layout carries no timestamps: timestamps_s = step /
// control_rate_hz (or the step index when 0), marked synthetic. Colour is registered to depth (Open3D
// pairs pixel (u, v) of both), so their sizes must agree unless color_from_depth is given; the
// JSON's width/height must equal the depth size.
//
// Options (unknown keys are an error naming them), besides the shared ones of
// formats/rgbd/rgbd_common.h (dataset, camera, instruction, state, intrinsics, world_from_camera,
// color_from_depth, color_intrinsics, missing_frames):
//   depth_scale:     1000. Depth PNG units per metre (Open3D's create_from_color_and_depth default).
//   intrinsics_file: null (default) = the folder's only *.json file (camera_primesense.json in
//                    Open3D's test data); a string names it. Not read when `intrinsics` is given.
//                    No JSON and no `intrinsics` is an error (no silent PrimeSense default).
//   trajectory:      null (default) = trajectory.log when present; false = ignore; a string = that
//                    file (must exist).
//   match:           null (default) = rgbd.match when present; false = pair the listings; a string =
//                    that file (must exist).
//   control_rate_hz: 0 (default, unknown).
// Without a trajectory (and without world_from_camera) `state: timestamp` is required.
//
// Errors name the episode, step and file:
//   "episode open3d_rgbd/rgbd: step 3: rgbd.match: line 4: depth/00003.png is not in the folder
//    (...); 1 of the 5 listed steps lack a file (a partial copy?): ..."
//   "episode open3d_rgbd/rgbd: trajectory.log: line 11: expected 4 numbers, got 3"
#pragma once

#include <nlohmann/json.hpp>
#include <optional>
#include <string>

#include "formats/rgbd/rgbd_common.h"
#include "pipeline/reader.h"
#include "pipeline/status.h"

namespace lastcot {

struct Open3dOptions {
  rgbd::CommonOptions common;
  double depth_scale = 1000.0;
  std::optional<std::string> intrinsics_file;  // nullopt = the only *.json
  std::optional<std::string> trajectory;       // nullopt = auto, "" = ignore (recipe false)
  std::optional<std::string> match;            // nullopt = auto, "" = ignore (recipe false)
  double control_rate_hz = 0.0;

  static Result<Open3dOptions> FromJson(const nlohmann::json& j);
  nlohmann::json ToJson() const;
};

// Parses an Open3D PinholeCameraIntrinsic JSON document: K (row-major) and the declared size.
// Errors: missing keys, not 9 numbers, last row of K (as column-major storage) not 0 0 1.
Status ParseOpen3dIntrinsicJson(const std::string& text, Mat3* k, int32_t* width, int32_t* height);

ReaderRegistration Open3dReaderRegistration();

}  // namespace lastcot
