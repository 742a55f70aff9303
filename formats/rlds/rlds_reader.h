// RLDS / TFDS reader (Open-X-Embodiment and anything else written by tfds): one tf.train.Example
// per episode in TFRecord shards, described by the version folder's features.json.
//
// Input: a TFDS version folder (features.json, optional dataset_info.json, shards named
// `<name>-<split>.tfrecord-NNNNN-of-MMMMM`), or one shard file with features.json beside it (then
// `split` is not used: that file is read).
//
// Options (the recipe's `input` mapping; unknown keys are an error naming them):
//   split:           "train"  split whose shards are read, sorted by file name; "*" = all splits.
//   dataset:         name used in episode ids and Episode::dataset. Default: dataset_info.json
//                    "name", else the folder name (the parent's when the folder is a version
//                    like "1.0.0").
//   cameras:         {canonical name: feature key}, e.g. {"primary": "steps/observation/image_0"}.
//                    Default: every Image feature under steps/observation, named by its last key
//                    component ("image_0"). {} = no cameras.
//   state:           required. {key, names, indices} or just the key as a string.
//                      key:     numeric per-step feature, e.g. "steps/observation/state".
//                      names:   one per selected dimension. Default "<last key part>_<i>"
//                               ("state_0"), i being the index in the feature.
//                      indices: subset (and order) of the flattened feature's values. Default all.
//                      pose:    none (default) | matrix | pos_quat_xyzw | pos_quat_wxyz: the
//                               selected values are an end-effector pose (16 values of a row-major
//                               4x4 matrix, or x, y, z + a quaternion scalar-last / scalar-first)
//                               and become LaST0's state, 6 columns: x, y, z as stored, then the
//                               extrinsic x-y-z Euler angles (scipy as_euler("xyz")) each wrapped
//                               to [0, 2 pi), the RLBench reader's conversion. Names default to
//                               "<last key part>_x", ..._y, _z, _euler_x, _euler_y, _euler_z.
//   action:          like state. Default: "steps/action" when features.json has it; "" = none.
//   language:        Text feature with the instruction; the first non-empty step's string is used.
//                    Default "steps/language_instruction" when present; "" = none.
//   gripper_open:    {source: "state"|"action", index, threshold: 0.5, open_above: true}. Derives
//                    Episode::gripper_open (1 open, 0 closed): open when value > threshold
//                    (open_above) or value < threshold (!open_above). `index` is into the raw
//                    feature of that source's key, before `indices`. Default: not derived.
//   control_rate_hz: 0 (unknown): timestamps_s = step index. Otherwise step / rate. RLDS stores
//                    no times, so timestamps are always marked synthetic.
//   success_key:     bool/int scalar feature; per-episode, or per-step (the last step counts).
//                    Default: none (Episode::success stays unset).
//   format, path:    accepted and ignored: they belong to ingest's part of the `input` mapping.
//
// Episode ids are "<dataset>/<split>/<shard NNNNN>/<record index>", e.g.
// "bridge_dataset/train/00000/3" (for a file not named like a shard: "<dataset>/<file>/<index>").
//
// Usage:
//   nlohmann::json options = {{"state", "steps/observation/state"}, {"control_rate_hz", 5}};
//   LASTCOT_ASSIGN_OR_RETURN(auto reader, CreateReader("rlds", options));
//   LASTCOT_ASSIGN_OR_RETURN(auto cursor, reader->Open("/data/bridge_dataset/1.0.0"));
#pragma once

#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "pipeline/reader.h"
#include "pipeline/geometry.h"
#include "pipeline/status.h"

namespace lastcot {

struct RldsVectorOptions {
  std::string key;                 // feature key; "" = not read
  std::vector<std::string> names;  // empty = derived from the key
  std::vector<int64_t> indices;    // empty = all values of the feature
  // The selected values are a pose to convert to LaST0's x, y, z, euler_x, euler_y, euler_z
  // (pipeline/geometry.h PoseToLast0State): a row-major 4x4 matrix (16 values) or position +
  // quaternion (7) in the order named. kNone (default) = the values as stored.
  PoseLayout pose = PoseLayout::kNone;
};

struct RldsGripperOptions {
  std::string source = "state";  // "state" or "action"
  int64_t index = 0;             // into the raw feature vector of the source key
  double threshold = 0.5;
  bool open_above = true;
};

struct RldsOptions {
  std::string split = "train";
  std::string dataset;                                        // "" = from the input
  std::optional<std::map<std::string, std::string>> cameras;  // nullopt = default
  RldsVectorOptions state;
  std::optional<RldsVectorOptions> action;  // nullopt = default ("steps/action" when present)
  std::optional<std::string> language;      // nullopt = default
  std::optional<RldsGripperOptions> gripper_open;
  double control_rate_hz = 0.0;
  std::string success_key;  // "" = none

  // Parses and validates; errors name the option ("rlds options: state.indices: ...").
  static Result<RldsOptions> FromJson(const nlohmann::json& j);
  Status Validate() const;
  nlohmann::json ToJson() const;
};

ReaderRegistration RldsReaderRegistration();

}  // namespace lastcot
