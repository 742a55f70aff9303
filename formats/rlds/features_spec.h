// TFDS `features.json` as a flat map from the keys used in the serialized tf.train.Example
// ("steps/observation/image_0", "steps/action", "episode_metadata/file_path") to what each holds.
//
// TFDS serialises a FeaturesDict by joining nested names with '/', and a Dataset/Sequence feature
// by concatenating its per-element values, so a feature inside `steps` is stored as one list of
// T * prod(shape) values for an episode of T steps.
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(FeatureSpecMap spec, LoadFeaturesJson(dir + "/features.json"));
//   const FeatureSpec& action = spec.at("steps/action");  // kTensor, float32, shape {7}, in_steps
#pragma once

#include <cstdint>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pipeline/status.h"

namespace lastcot {

enum class FeatureKind {
  kTensor,  // tfds.features.Tensor
  kScalar,  // tfds.features.Scalar (and ClassLabel: an int64 scalar)
  kImage,   // tfds.features.Image: encoded bytes, one per element
  kText,    // tfds.features.Text: one UTF-8 string per element
  kOther,   // a feature type lastcot does not read (Video, Audio, ...); an error only when mapped
};

const char* FeatureKindName(FeatureKind kind);

// Which list of a tf.train.Feature holds the values (TFDS' example_serializer rules).
enum class WireList { kBytes, kFloat, kInt64 };

const char* WireListName(WireList list);

struct FeatureSpec {
  FeatureKind kind = FeatureKind::kOther;
  std::string type_name;       // last component of pythonClassName ("Tensor", "Image"), for errors
  std::string dtype;           // "float32", "int64", "bool", "uint8", "string", ...
  std::vector<int64_t> shape;  // per element of the enclosing sequence; {} scalar; -1 = variable
  std::string encoding;        // Image: "jpeg"/"png"; Tensor: "none", "bytes" or "zlib"
  bool in_steps = false;       // inside a Dataset/Sequence (RLDS `steps`): one value set per step

  // Number of values per element, or -1 when the shape has a variable dimension.
  int64_t ElementSize() const;
  // Entries of the tf.train.Feature list per element: one encoded blob for images, text and
  // encoded tensors, else ElementSize().
  int64_t ListEntriesPerElement() const;
  WireList wire_list() const;
  bool is_numeric() const;  // a float/int/bool tensor or scalar stored unencoded
};

using FeatureSpecMap = std::map<std::string, FeatureSpec>;

// Parses the JSON form of a TFDS FeatureConnector tree. Any nesting of FeaturesDict and
// Dataset/Sequence is accepted; the first sequence level sets in_steps, deeper levels add a
// leading dimension to the shape. Errors name the offending key.
Result<FeatureSpecMap> ParseFeaturesJson(const nlohmann::json& root);
Result<FeatureSpecMap> LoadFeaturesJson(const std::string& path);

}  // namespace lastcot
