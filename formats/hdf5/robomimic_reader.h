// robomimic / LIBERO HDF5 reader ("robomimic"): one episode per `data/demo_N` group of a
// robomimic-layout HDF5 file (robomimic, robosuite, LIBERO's create_dataset.py, Isaac Lab's
// recorder):
//
//   /data                 @env_args (JSON), LIBERO: @problem_info (JSON, language_instruction),
//                         @macros_image_convention, @total ...
//   /data/demo_N          @num_samples (optional), @success (optional)
//   /data/demo_N/actions  (T, 7) ...   /data/demo_N/obs/<key> (T, ...)   /data/demo_N/states ...
//
// Input: one .hdf5/.h5 file, or a folder whose *.hdf5/*.h5 files (not recursive, sorted by name)
// are each such a file (a LIBERO suite folder). Demos are read in numeric order of N (demo_2
// before demo_10), one RawItem per demo; Decode() reads the demo under the global HDF5 mutex
// (Debian's serial HDF5 is not thread-safe), then rotates and PNG-encodes images outside it.
//
// Options (the recipe's `input` mapping; unknown keys are an error naming them). Dataset keys are
// paths relative to the demo group ("obs/agentview_rgb", "actions", "states"):
//   dataset:         Episode::dataset. Default null = the stem of the demo's file.
//   cameras:         {canonical name: uint8 image dataset (T, H, W, C) with C in 1, 3, 4 (RGB(A)
//                    as robosuite stores it) or (T, H, W)}, e.g. {agentview: obs/agentview_rgb}.
//                    Default {} = no cameras. Images are stored as lossless PNG (cv::imencode).
//   image_rotation:  "rot180" (default; OpenVLA's LIBERO convention: pixel (x, y) of the output is
//                    (W-1-x, H-1-y) of the stored, OpenGL-upside-down image) | "flip_vertical"
//                    (DreamVLA: output (x, y) = stored (x, H-1-y)) | "none" | "auto" (rot180
//                    unless data@macros_image_convention is "opencv", then none). Recorded in the
//                    effective options (and so in the manifest). A file whose
//                    @macros_image_convention says "opencv" (stored upright) with rot180 or
//                    flip_vertical is an error for each demo, never a silently flipped image.
//   state:           list of entries, each a dataset key or {key, names, pose}: numeric (T, ...)
//                    datasets whose per-step values (trailing dims flattened row-major: (T, 4, 4)
//                    gives 16) are concatenated in order. names default to "<last key part>_<i>"
//                    ("ee_pos_0"). A (T, 0) dataset adds no column. Default [] = no state.
//                    pose: none (default) | matrix | pos_quat_xyzw | pos_quat_wxyz: the entry is
//                    an end-effector pose, a 4x4 rigid transform (16 values per step, e.g. Isaac
//                    Lab Mimic's obs/datagen_info/eef_pose/<name> (T, 4, 4)) or x, y, z and a
//                    quaternion scalar-last (xyzw: scipy, robosuite) or scalar-first (wxyz:
//                    Isaac Lab, MuJoCo), converted to LaST0's state, 6 columns: x, y, z as stored,
//                    then the extrinsic x-y-z Euler angles of the rotation (scipy's
//                    as_euler("xyz"), the RLBench reader's conversion) each wrapped to [0, 2 pi).
//                    names then default to "<last key part>_x", _y, _z, _euler_x, _euler_y,
//                    _euler_z; a matrix that is not rigid (within 1e-3) fails the demo.
//                    quaternion: with pos_quat_*, the quaternion's dataset (T, 4) when `key` is
//                    the position alone (T, 3): {key: obs/eef_pos, quaternion: obs/eef_quat,
//                    pose: pos_quat_wxyz} (Isaac Lab's recorder).
//   action:          a dataset key or {key, names}, default "actions"; "" = none. Names default to
//                    "<last key part>_<i>". Sources without actions: "" plus ingest.derive_actions
//                    (stages/ingest/ingest_stage.h) for LaST0's delta actions from a pose state.
//   joint_velocities: a dataset key or {key, names}; default "" = none.
//   instruction:     null (default): data@problem_info's language_instruction (LIBERO; a JSON
//                    string attribute), else empty. A string: used for every demo instead.
//   gripper_open:    {key, index, threshold: 0.0, open_above: false}: Episode::gripper_open is 1
//                    when value > threshold (open_above) or value < threshold (!open_above), value
//                    = element `index` of the (flattened) dataset `key` at that step. Default null
//                    = not derived. LIBERO / robosuite: {key: actions, index: 6} (-1 = open).
//   control_rate_hz: 0 (default, unknown): timestamps_s = step index; else step / rate. The files
//                    store no times, so timestamps are marked synthetic.
//   noop_filter:     false (default) | true | {threshold: 1e-4}: OpenVLA's LIBERO no-op filter
//                    (regenerate_libero_dataset.py): drop step t when ||action[t][:-1]||_2 <
//                    threshold and (t is the first kept step or action[t][-1] equals the previous
//                    *kept* step's action[-1]). Applied to every per-step array before keyframes;
//                    timestamps of kept steps keep their original step index / rate, so the gaps
//                    show where steps were dropped. Needs an action. The ingest manifest's
//                    counts.reader gives noop_steps_dropped and demos_with_noops_dropped.
//   format, path:    accepted and ignored: they belong to ingest's part of the `input` mapping.
//
// Per demo: id "<file stem>/demo_N"; provenance record_index = N; success from demo@success
// (bool or int attribute) when present. Datasets of any integer or float type (float16 included),
// bool/enum datasets, fixed or variable-length string attributes are read. Every per-step
// dataset must have T rows, T = demo@num_samples when present, else the first read dataset's.
//
// Errors name file, demo and dataset:
//   "libero_10.hdf5: demo_3: obs/ee_pos: missing"  (the demo fails, the others are read);
// a file that is not HDF5 or is truncated is a fatal error of Open() naming the file.
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(auto reader, CreateReader("robomimic",
//       {{"cameras", {{"agentview", "obs/agentview_rgb"}}}, {"state", {"obs/ee_pos"}}}));
//   LASTCOT_ASSIGN_OR_RETURN(auto cursor, reader->Open("/data/libero_10/x_demo.hdf5"));
#pragma once

#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "formats/hdf5/hdf5_access.h"
#include "pipeline/reader.h"
#include "pipeline/status.h"

namespace lastcot {

// A dataset path relative to the demo group ("" = not read) and optional column names.
using RobomimicKey = hdf5::Key;

using RobomimicGripperOptions = hdf5::GripperOpen;


struct RobomimicOptions {
  std::optional<std::string> dataset;         // nullopt = file stem
  std::map<std::string, std::string> cameras;  // canonical name -> image dataset key
  std::string image_rotation = "rot180";      // rot180 | flip_vertical | none
  std::vector<RobomimicKey> state;
  RobomimicKey action{"actions", {}};
  RobomimicKey joint_velocities;
  std::optional<std::string> instruction;  // nullopt = data@problem_info
  std::optional<RobomimicGripperOptions> gripper_open;
  double control_rate_hz = 0.0;
  bool noop_filter = false;
  double noop_threshold = 1e-4;

  static Result<RobomimicOptions> FromJson(const nlohmann::json& j);
  nlohmann::json ToJson() const;
};

ReaderRegistration RobomimicReaderRegistration();

}  // namespace lastcot
