// The canonical episode model: every reader converts its source into this, every stage reads it.
//
// Conventions (fixed here, documented in docs/inputs.md):
// - Per-step matrices are row-major, rows = steps, with one name per column ("x", "gripper_open").
// - Camera poses are `world_from_camera`: a 4x4 row-major rigid transform that maps a point in the
//   camera frame to the world (robot base) frame. Intrinsics are the 3x3 row-major K as the source
//   stores it (RLBench's negative focal length is kept as stored).
// - Depth is metres as float32, row-major H x W; 0 marks "no measurement".
// - RGB is the source's encoded bytes (JPEG/PNG), never re-encoded.
// - Episode ids are stable: derived from the source path relative to the dataset root and the
//   record index, so re-ingesting the same data gives the same ids.
//
// Usage:
//   Episode ep;
//   ep.id = "bridge_dataset/train/00000/3";
//   ep.state = NamedMatrix({"x", "y", "z"}, 10);
//   ep.state.at(4, 2) = 0.3;
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "pipeline/status.h"

namespace lastcot {

// A steps x dims matrix of doubles with named columns.
struct NamedMatrix {
  std::vector<std::string> names;  // one per column
  int64_t rows = 0;
  std::vector<double> values;  // rows * names.size(), row-major

  NamedMatrix() = default;
  NamedMatrix(std::vector<std::string> column_names, int64_t num_rows)
      : names(std::move(column_names)), rows(num_rows), values(rows * names.size(), 0.0) {}

  int64_t cols() const { return static_cast<int64_t>(names.size()); }
  bool empty() const { return rows == 0 || names.empty(); }
  double& at(int64_t r, int64_t c) { return values[r * cols() + c]; }
  double at(int64_t r, int64_t c) const { return values[r * cols() + c]; }
  const double* row(int64_t r) const { return values.data() + r * cols(); }
  double* row(int64_t r) { return values.data() + r * cols(); }
};

using Mat3 = std::array<double, 9>;   // row-major 3x3
using Mat4 = std::array<double, 16>;  // row-major 4x4

struct CameraStream {
  std::string name;          // canonical camera name from the recipe ("front", "primary")
  std::string source_key;    // where it came from ("steps/observation/image_0", "front_rgb")
  std::string rgb_encoding;  // "jpeg" or "png"; empty when the camera has no colour stream
  std::vector<std::string> rgb;  // per step encoded bytes; empty vector when no colour stream
  int32_t width = 0;             // colour width/height in pixels as the source declares, 0 unknown
  int32_t height = 0;

  // Depth in metres, row-major depth_height x depth_width, one entry per step; empty when none.
  int32_t depth_width = 0;
  int32_t depth_height = 0;
  std::vector<std::vector<float>> depth_m;

  // Per step; empty when the source has no camera parameters.
  std::vector<Mat3> intrinsics;
  std::vector<Mat4> world_from_camera;
  // Per step near/far clip planes in metres where the source has them (RLBench); else empty.
  std::vector<double> near_m;
  std::vector<double> far_m;

  // When colour comes from another sensor than depth (RealSense, Kinect without registration):
  // per step, K of the colour image (row-major 3x3) and `color_from_depth`, the rigid transform
  // from the depth camera frame to the colour camera frame. Empty: colour is registered to depth
  // (pixel (u, v) of the colour image sees what depth pixel (u, v) sees).
  std::vector<Mat3> color_intrinsics;
  std::vector<Mat4> color_from_depth;
};

struct Provenance {
  std::string reader;       // registered reader name: "rlds", "rlbench"
  std::string source_file;  // path of the file (or folder) the episode came from
  int64_t record_index = 0; // index of the record within that file (0 for one-episode folders)
};

struct Episode {
  std::string id;           // stable id, see header comment
  std::string dataset;      // dataset name from the recipe ("bridge", "rlbench")
  std::string instruction;  // language instruction; empty when the source has none
  double control_rate_hz = 0.0;  // 0 when unknown
  std::vector<double> timestamps_s;  // per step; derived from the rate when the source has none
  bool timestamps_synthetic = false;  // true when timestamps_s = step / control_rate_hz (or step)

  NamedMatrix state;   // proprio state, named dims
  NamedMatrix action;  // action as stored by the source, named dims (may be empty)
  std::vector<double> gripper_open;       // per step, 1 = open, 0 = closed; empty when unknown
  NamedMatrix joint_velocities;           // per step; empty when the source has none
  std::vector<CameraStream> cameras;

  std::optional<bool> success;  // nullopt when the source does not say
  Provenance provenance;

  int64_t num_steps() const { return static_cast<int64_t>(timestamps_s.size()); }

  // Checks internal consistency (all per-step arrays have num_steps() rows, finite numbers in
  // state/action/joint_velocities/gripper_open, depth sizes match). Names the episode and the
  // first offending step.
  Status Validate() const;
  // Validate() without the finiteness of the numbers: what readers check, since ingest may drop
  // trailing non-finite steps (pipeline/post_read.h) before its own Validate().
  Status ValidateStructure() const;

 private:
  Status Check(bool values) const;
};

}  // namespace lastcot
