// ROS1 bag reader for RealSense recordings (librealsense's .bag files from the RealSense Viewer /
// rs2::recorder, and `rosbag record` of the realsense2_camera node), read with Debian's
// rosbag_storage (rosbag::Bag, rosbag::View). One bag = one episode.
//
// Input: a .bag file, or a folder whose *.bag files (not recursive) are read in name order.
// Sniffing accepts a file starting with "#ROSBAG V2.0" or a folder holding at least one such
// .bag file.
//
// Messages are decoded from the ROS1 wire format by this reader (bounds-checked; a connection
// whose md5sum differs from the sensor_msgs / geometry_msgs / std_msgs definition is an error):
// Debian's generated message headers do not compile as C++20 (they use
// std::allocator<void>::rebind). The tests write bags with the real Debian message types, which
// cross-checks the decoder against the official serializer.
//
// What one episode holds:
//   steps      one per depth frame that has a colour frame within `sync_tolerance_s` (nearest
//              colour frame in time; a colour frame is used at most once: when two depth frames
//              pick the same colour frame, the closer one keeps it, ties to the earlier depth
//              frame). Then, when state/action map a topic, steps without a message of that topic
//              within its tolerance are dropped. Unmatched frames and dropped steps are counted
//              (RosbagStats) and logged per bag; a bag left with no steps is an error that says
//              how far apart the streams are.
//   timestamps_s  seconds since the first step's depth frame, from the depth image's time (see
//              `timestamps`); never synthetic.
//   camera     one CameraStream named `camera`, source_key = the depth topic:
//     depth_m  16UC1 / mono16: value * depth scale (0 stays 0 = no measurement); big-endian data
//              and padded rows (step > width * 2) are handled. 32FC1: metres as stored; NaN, inf
//              and negative values become 0 (counted, logged). Any other encoding is an error.
//              Depth scale: the recording's when it has one (librealsense's
//              <sensor>/option/Depth_Units/value topic, "Depth Units" accepted too; else, in a
//              librealsense bag, the float32 depth_units librealsense appends to each depth Image
//              message); else `depth_scale` (default 0.001 m per unit, REP 118 millimetres). A
//              recipe depth_scale that contradicts the recording is an error.
//     intrinsics  per step, K (row-major) of the depth CameraInfo most recently received (bag
//              time) at or before that frame, else the first one. CameraInfo width/height, when
//              non-zero, must equal the image size. Distortion coefficients are not part of the
//              canonical model: non-zero ones are dropped with a warning.
//     rgb      the colour image's raw pixels (rgb8, bgr8, rgba8, bgra8, mono8) encoded losslessly
//              as PNG with OpenCV (compression level 3, channel order fixed so that the PNG shows
//              the true colours): rgb_encoding = "png". The canonical model stores encoded bytes;
//              ROS Images carry raw pixels, so this is the one re-encoding and it is lossless.
//     color_intrinsics / color_from_depth  per step, K of the colour CameraInfo and the rigid
//              transform from the depth camera frame to the colour camera frame, from
//              `color_from_depth`, else from librealsense's extrinsics topics
//              <stream>/tf/<group> (geometry_msgs/Transform: the extrinsics from the group's
//              reference stream to that stream, p_stream = R(q) p_ref + t; color_from_depth =
//              colour_from_ref * inverse(depth_from_ref); a quaternion whose norm is off 1 by more
//              than 1e-3 is an error). With `aligned: true` colour is taken as registered to depth
//              (both left empty; sizes must be equal). None of the three: an error, whatever the
//              sizes.
//     world_from_camera  per step, `world_from_camera` (default identity: the world frame is the
//              depth camera's optical frame, x right, y down, z forward, metres).
//   state      required: "timestamp" = one column "time_s" holding timestamps_s (for camera-only
//              recordings), or a topic mapping (below).
//   action     optional topic mapping; default none.
//   control_rate_hz  `control_rate_hz`, else the depth stream's fps from librealsense's
//              <stream>/info (realsense_msgs/StreamInfo), else 0.
//   id         "<dataset>/<bag file name without .bag>", e.g. "rosbag/realsense_d435";
//              provenance = ("rosbag", bag file, 0).
//
// Topics by default (librealsense layout): depth = the one /device_<d>/sensor_<s>/Depth_<i>/
// image/data topic, colour = the one .../Color_<i>/image/data topic, camera info =
// <stream>/info/camera_info. For other layouts set the topics; a camera info topic not given
// defaults to the image topic's sibling "camera_info" (/camera/color/image_raw ->
// /camera/color/camera_info).
//
// Options (the recipe's `input` mapping; unknown keys are an error naming them):
//   dataset:          Episode::dataset and id prefix. Default null = the input folder's name (for
//                     a file input: its folder's name).
//   camera:           "realsense". CameraStream::name.
//   depth_topic:      null = the librealsense Depth image topic (exactly one must exist).
//   color_topic:      null = the librealsense Color image topic (exactly one must exist).
//                     "" = no colour: a depth-only camera, one step per depth frame.
//   depth_info_topic: null = derived as above. sensor_msgs/CameraInfo; missing = error.
//   color_info_topic: null = derived as above.
//   depth_scale:      null = the recording's, else 0.001. Metres per 16-bit depth unit, > 0.
//   sync_tolerance_s: null = half the depth frame period (1 / (2 fps): 0.0167 s at 30 fps; fps
//                     from StreamInfo, else from the median depth frame interval). >= 0.
//   timestamps:       "header" (default): the messages' Header stamps (the camera's acquisition
//                     time); a zero stamp is an error. "bag": the time the recorder received them.
//   aligned:          false. true = colour is already registered to depth (e.g. realsense-ros
//                     aligned_depth_to_color); no transform is read.
//   color_from_depth: null = from the bag. A 4x4 row-major rigid transform (16 numbers or 4 rows).
//   world_from_camera: null = identity. A fixed 4x4 row-major rigid pose of the depth camera.
//   state:            required. "timestamp", or a mapping:
//                       topic:   sensor_msgs/JointState, geometry_msgs/PoseStamped or
//                                std_msgs/Float64MultiArray (no header: needs timestamps: bag).
//                       fields:  JointState only: any of position, velocity, effort. Default
//                                [position].
//                       joints:  JointState only: joint names, in column order. Default the names
//                                of the topic's first message. Each message must name them all.
//                       indices: subset (and order) of the message's values. Default all.
//                       names:   one per selected value. Defaults: JointState "<joint>" (position),
//                                "<joint>_velocity", "<joint>_effort"; PoseStamped x, y, z, qx,
//                                qy, qz, qw; Float64MultiArray "<last topic part>_<i>".
//                       tolerance_s: a step takes the topic's message nearest in time, which must
//                                be within this. Default null = sync_tolerance_s. A message may
//                                serve several steps.
//                       pose:    none (default) | pos_quat_xyzw | pos_quat_wxyz | matrix: the
//                                selected values (7 or 16) are an end-effector pose, converted to
//                                LaST0's x, y, z, euler_x, euler_y, euler_z (pipeline/geometry.h);
//                                a PoseStamped topic is pos_quat_xyzw. State only.
//   action:           null = none, or a mapping like state's.
//   instruction:      "". Episode::instruction (bags carry no language).
//   control_rate_hz:  null = the depth fps from the bag, else 0. >= 0.
//   format, path:     accepted and ignored: they belong to ingest's part of the `input` mapping.
// EffectiveOptions() reports null for the derived defaults; feeding it back gives the same result.
//
// Errors name the file, the episode and the topic or step:
//   "episode rosbag/realsense_d435: /data/realsense_d435.bag: topic
//    /device_0/sensor_0/Depth_0/image/data: message 3: depth encoding 'rgb8' is not 16UC1, mono16
//    or 32FC1"
// A truncated, unindexed or corrupt bag is a DataLoss error naming the file.
//
// Example recipe for the shared D435 sample, whose colour stream starts 0.16 s after its last
// depth frame (no pair is within half a frame, so the defaults find no steps):
//   input: {format: rosbag, state: timestamp, color_topic: ""}        # 6 depth-only steps
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(auto reader, CreateReader("rosbag", {{"state", "timestamp"}}));
//   LASTCOT_ASSIGN_OR_RETURN(auto cursor, reader->Open("/data/teleop/bags"));
#pragma once

#include <array>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "pipeline/episode.h"
#include "pipeline/reader.h"
#include "pipeline/geometry.h"
#include "pipeline/status.h"

namespace lastcot {

// A state or action topic mapping (see the header comment).
struct RosbagTopicMapping {
  std::string topic;
  std::vector<std::string> fields;  // empty = [position] (JointState)
  std::vector<std::string> joints;  // empty = the first message's names (JointState)
  std::vector<int64_t> indices;     // empty = all values
  std::vector<std::string> names;   // empty = derived
  std::optional<double> tolerance_s;
  // State only: the selected values are a pose (pipeline/geometry.h; a PoseStamped's 7 values are
  // pos_quat_xyzw) converted to LaST0's x, y, z, euler_x, euler_y, euler_z (Euler xyz wrapped to
  // [0, 2 pi)); `names`, when given, names those 6 columns. kNone = as stored.
  PoseLayout pose = PoseLayout::kNone;
};

struct RosbagOptions {
  std::optional<std::string> dataset;
  std::string camera = "realsense";
  std::optional<std::string> depth_topic;
  std::optional<std::string> color_topic;  // "" = no colour
  std::optional<std::string> depth_info_topic;
  std::optional<std::string> color_info_topic;
  std::optional<double> depth_scale;
  std::optional<double> sync_tolerance_s;
  std::string timestamps = "header";  // "header" | "bag"
  bool aligned = false;
  std::optional<Mat4> color_from_depth;
  std::optional<Mat4> world_from_camera;
  bool state_timestamp = false;  // state: "timestamp"
  RosbagTopicMapping state;      // used when !state_timestamp
  std::optional<RosbagTopicMapping> action;
  std::string instruction;
  std::optional<double> control_rate_hz;

  // Parses and validates; errors name the option ("rosbag options.state.topic: required").
  static Result<RosbagOptions> FromJson(const nlohmann::json& j);
  nlohmann::json ToJson() const;
};

// What one bag gave, for logs and tests.
struct RosbagStats {
  std::string depth_topic, color_topic;  // color_topic empty: depth only
  int64_t depth_frames = 0;
  int64_t color_frames = 0;
  int64_t depth_without_color = 0;  // depth frames with no colour frame left within tolerance
  int64_t color_unused = 0;         // colour frames no step uses
  int64_t dropped_no_state = 0;     // matched steps dropped: no state message within tolerance
  int64_t dropped_no_action = 0;
  int64_t steps = 0;
  int64_t invalid_depth_values = 0;  // 32FC1 NaN / inf / negative values set to 0
  double sync_tolerance_s = 0.0;
  double depth_scale = 0.0;        // 0 for 32FC1 depth
  std::string depth_scale_source;  // "Depth_Units topic", "image depth_units", "recipe", "default"
  std::string registration;        // "bag extrinsics", "recipe", "aligned", "none" (no colour)
};

// Reads one bag into one episode (what Decode() does for each item). `stats` may be null.
Result<Episode> ReadRosbagEpisode(const std::string& bag_path, const std::string& episode_id,
                                  const std::string& dataset, const RosbagOptions& options,
                                  RosbagStats* stats = nullptr);

// Nearest-in-time matching of sorted times `a` to sorted times `b`: for each a[i] the nearest
// b[j] (ties to the earlier b), kept when |a[i] - b[j]| <= tolerance. With `unique`, a b[j]
// picked by several a[i] stays with the closest one (ties to the earlier a); the others get none.
// Returns, per a[i], the matched j or -1. With `unique` the matched j increase strictly.
std::vector<int64_t> MatchNearest(const std::vector<int64_t>& a, const std::vector<int64_t>& b,
                                  int64_t tolerance, bool unique);

ReaderRegistration RosbagReaderRegistration();

}  // namespace lastcot
