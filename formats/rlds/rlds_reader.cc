#include "formats/rlds/rlds_reader.h"

#include <algorithm>
#include <cstdlib>
#include <cmath>
#include <filesystem>
#include <memory>
#include <mutex>
#include <set>
#include <system_error>

#include "example.pb.h"
#include "formats/rlds/features_spec.h"
#include "pipeline/json_util.h"
#include "pipeline/tfrecord.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;
using Json = nlohmann::json;

constexpr const char* kWhere = "rlds options";
constexpr const char* kDefaultLanguageKey = "steps/language_instruction";
constexpr const char* kDefaultActionKey = "steps/action";
constexpr const char* kCameraPrefix = "steps/observation/";
// The step count comes from this feature when present: one bool per step in every RLDS dataset.
constexpr const char* kStepCountKey = "steps/is_first";

std::string LastKeyPart(const std::string& key) { return key.substr(key.rfind('/') + 1); }

// ---------------------------------------------------------------------------------------------
// Options

Status ParseVector(const Json& j, const std::string& where, RldsVectorOptions* out) {
  if (j.is_string()) {
    out->key = j.get<std::string>();
    return Status::Ok();
  }
  if (!j.is_object()) return InvalidArgument(where + ": expected a feature key or a mapping");
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(j, {"key", "names", "indices", "pose"}, where));
  if (!j.contains("key")) return InvalidArgument(where + ".key: required");
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "key", &out->key, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "names", &out->names, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "indices", &out->indices, where));
  std::string pose = "none";
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "pose", &pose, where));
  LASTCOT_ASSIGN_OR_RETURN(out->pose, ParsePoseLayout(pose, where + ".pose"));
  return Status::Ok();
}

Json VectorToJson(const RldsVectorOptions& v) {
  Json j{{"key", v.key}, {"names", v.names}, {"indices", v.indices}};
  if (v.pose != PoseLayout::kNone) j["pose"] = PoseLayoutName(v.pose);
  return j;
}

}  // namespace

Result<RldsOptions> RldsOptions::FromJson(const Json& j) {
  RldsOptions o;
  const std::string w = kWhere;
  if (!j.is_null() && !j.is_object()) return InvalidArgument(w + ": expected a mapping");
  LASTCOT_RETURN_IF_ERROR(
      CheckKnownKeys(j,
                     {"split", "dataset", "cameras", "state", "action", "language", "gripper_open",
                      "control_rate_hz", "success_key", "format", "path"},
                     w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "split", &o.split, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "dataset", &o.dataset, w));
  if (j.contains("cameras") && !j["cameras"].is_null()) {
    o.cameras.emplace();
    LASTCOT_RETURN_IF_ERROR(GetOptional(j, "cameras", &*o.cameras, w));
  }
  if (!j.is_object() || !j.contains("state") || j["state"].is_null()) {
    return InvalidArgument(w + ".state: required (e.g. {key: steps/observation/state})");
  }
  LASTCOT_RETURN_IF_ERROR(ParseVector(j["state"], w + ".state", &o.state));
  if (j.contains("action") && !j["action"].is_null()) {
    o.action.emplace();
    LASTCOT_RETURN_IF_ERROR(ParseVector(j["action"], w + ".action", &*o.action));
  }
  if (j.contains("language") && !j["language"].is_null()) {
    o.language.emplace();
    LASTCOT_RETURN_IF_ERROR(GetOptional(j, "language", &*o.language, w));
  }
  if (j.contains("gripper_open") && !j["gripper_open"].is_null()) {
    const Json& g = j["gripper_open"];
    const std::string gw = w + ".gripper_open";
    LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(g, {"source", "index", "threshold", "open_above"}, gw));
    if (!g.contains("index")) return InvalidArgument(gw + ".index: required");
    RldsGripperOptions& go = o.gripper_open.emplace();
    LASTCOT_RETURN_IF_ERROR(GetOptional(g, "source", &go.source, gw));
    LASTCOT_RETURN_IF_ERROR(GetOptional(g, "index", &go.index, gw));
    LASTCOT_RETURN_IF_ERROR(GetOptional(g, "threshold", &go.threshold, gw));
    LASTCOT_RETURN_IF_ERROR(GetOptional(g, "open_above", &go.open_above, gw));
  }
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "control_rate_hz", &o.control_rate_hz, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "success_key", &o.success_key, w));
  LASTCOT_RETURN_IF_ERROR(o.Validate());
  return o;
}

Status RldsOptions::Validate() const {
  const std::string w = kWhere;
  if (split.empty()) return InvalidArgument(w + ".split: must not be empty (\"*\" = all)");
  if (state.key.empty()) return InvalidArgument(w + ".state.key: must not be empty");
  for (const auto* v : {&state, action ? &*action : nullptr}) {
    if (v == nullptr) continue;
    const std::string vw = w + (v == &state ? ".state" : ".action");
    if (v->key.empty() && (!v->names.empty() || !v->indices.empty())) {
      return InvalidArgument(vw + ": names/indices given without a key");
    }
    for (int64_t i : v->indices) {
      if (i < 0) return InvalidArgument(vw + ".indices: negative index " + std::to_string(i));
    }
    if (v->pose == PoseLayout::kNone && !v->names.empty() && !v->indices.empty() &&
        v->names.size() != v->indices.size()) {
      return InvalidArgument(vw + ": " + std::to_string(v->names.size()) + " names for " +
                             std::to_string(v->indices.size()) + " indices");
    }
    if (std::set<std::string>(v->names.begin(), v->names.end()).size() != v->names.size()) {
      return InvalidArgument(vw + ".names: duplicate names");
    }
  }
  if (cameras) {
    for (const auto& [name, key] : *cameras) {
      if (name.empty() || key.empty()) {
        return InvalidArgument(w + ".cameras: empty camera name or feature key");
      }
    }
  }
  if (gripper_open) {
    if (gripper_open->source != "state" && gripper_open->source != "action") {
      return InvalidArgument(w + ".gripper_open.source: must be \"state\" or \"action\", not \"" +
                             gripper_open->source + "\"");
    }
    if (gripper_open->index < 0) return InvalidArgument(w + ".gripper_open.index: must be >= 0");
    if (!std::isfinite(gripper_open->threshold)) {
      return InvalidArgument(w + ".gripper_open.threshold: must be finite");
    }
  }
  if (!std::isfinite(control_rate_hz) || control_rate_hz < 0) {
    return InvalidArgument(w + ".control_rate_hz: must be >= 0 (0 = unknown)");
  }
  return Status::Ok();
}

Json RldsOptions::ToJson() const {
  Json j = {{"split", split},
            {"dataset", dataset},
            {"state", VectorToJson(state)},
            {"control_rate_hz", control_rate_hz},
            {"success_key", success_key}};
  j["cameras"] = cameras ? Json(*cameras) : Json();
  j["action"] = action ? VectorToJson(*action) : Json();
  j["language"] = language ? Json(*language) : Json();
  if (gripper_open) {
    j["gripper_open"] = {{"source", gripper_open->source},
                         {"index", gripper_open->index},
                         {"threshold", gripper_open->threshold},
                         {"open_above", gripper_open->open_above}};
  } else {
    j["gripper_open"] = Json();
  }
  return j;
}

namespace {

// ---------------------------------------------------------------------------------------------
// Layout: the options resolved against one input folder's features.json. Built once per folder,
// then shared read-only by the cursor and every concurrent Decode().

struct VectorLayout {
  std::string key;
  FeatureSpec spec;
  int64_t width = 0;             // values per step in the feature
  std::vector<int64_t> indices;  // selected values, in column order
  std::vector<std::string> names;
  PoseLayout pose = PoseLayout::kNone;  // the selected values are converted (names: 6 columns)
};

struct CameraLayout {
  std::string name, key, encoding;
  int32_t width = 0, height = 0;
};

struct Layout {
  std::string dir;      // folder holding features.json
  std::string dataset;  // name used in ids
  FeatureSpecMap spec;
  std::string step_count_key;
  VectorLayout state;
  std::optional<VectorLayout> action;
  std::vector<CameraLayout> cameras;
  std::string language_key;          // "" = none
  bool gripper_from_action = false;  // gripper_open's source (options hold the rest)
  std::string success_key;           // "" = none
};

std::string DatasetNameFromFolder(const std::string& dir) {
  fs::path p = fs::absolute(dir.empty() ? "." : dir).lexically_normal();
  if (!p.has_filename()) p = p.parent_path();
  std::string name = p.filename().string();
  // TFDS layout is <data_dir>/<name>/<version>: a version-like folder is not the name.
  const bool version_like =
      !name.empty() && name.find_first_not_of("0123456789.") == std::string::npos;
  if (version_like && p.has_parent_path()) name = p.parent_path().filename().string();
  return name;
}

std::string CandidateKeys(const FeatureSpecMap& spec, bool (*accept)(const FeatureSpec&)) {
  std::string out;
  for (const auto& [k, s] : spec) {
    if (accept(s)) out += (out.empty() ? "" : ", ") + k;
  }
  return out.empty() ? "none" : out;
}

Result<VectorLayout> ResolveVector(const FeatureSpecMap& spec, const RldsVectorOptions& o,
                                   const std::string& what) {
  const std::string w = std::string(kWhere) + "." + what;
  const auto it = spec.find(o.key);
  auto numeric_steps = [](const FeatureSpec& s) { return s.is_numeric() && s.in_steps; };
  if (it == spec.end()) {
    return NotFound(w + ".key: feature '" + o.key + "' is not in features.json (numeric step " +
                    "features: " + CandidateKeys(spec, numeric_steps) + ")");
  }
  const FeatureSpec& s = it->second;
  if (!numeric_steps(s)) {
    return InvalidArgument(w + ".key: feature '" + o.key + "' is a " + FeatureKindName(s.kind) +
                           " feature of dtype " + s.dtype + (s.in_steps ? "" : " outside steps") +
                           ", not a numeric per-step feature");
  }
  VectorLayout v;
  v.key = o.key;
  v.spec = s;
  v.width = s.ElementSize();
  if (v.width <= 0) {
    return InvalidArgument(w + ".key: feature '" + o.key + "' has no fixed size per step");
  }
  v.indices = o.indices;
  if (v.indices.empty()) {
    for (int64_t i = 0; i < v.width; ++i) v.indices.push_back(i);
  }
  for (int64_t i : v.indices) {
    if (i >= v.width) {
      return InvalidArgument(w + ".indices: index " + std::to_string(i) + " is out of range for '" +
                             o.key + "' (" + std::to_string(v.width) + " values per step)");
    }
  }
  v.names = o.names;
  v.pose = o.pose;
  if (v.pose != PoseLayout::kNone) {
    if (static_cast<int64_t>(v.indices.size()) != PoseLayoutWidth(v.pose)) {
      return InvalidArgument(w + ".pose: " + PoseLayoutName(v.pose) + " needs " +
                             std::to_string(PoseLayoutWidth(v.pose)) + " values, '" + o.key +
                             "' gives " + std::to_string(v.indices.size()) +
                             " (select them with indices)");
    }
    if (v.names.empty()) {
      for (const std::string& s : Last0PoseSuffixes()) v.names.push_back(LastKeyPart(o.key) + "_" + s);
    } else if (v.names.size() != Last0PoseSuffixes().size()) {
      return InvalidArgument(w + ".names: a pose gives 6 columns (x, y, z, euler_x, euler_y, "
                             "euler_z), the recipe names " + std::to_string(v.names.size()));
    }
    return v;
  }
  if (v.names.empty()) {
    for (int64_t i : v.indices) v.names.push_back(LastKeyPart(o.key) + "_" + std::to_string(i));
  } else if (v.names.size() != v.indices.size()) {
    return InvalidArgument(w + ".names: " + std::to_string(v.names.size()) + " names for " +
                           std::to_string(v.indices.size()) + " values of '" + o.key + "'");
  }
  return v;
}

Result<std::shared_ptr<const Layout>> ResolveLayout(const RldsOptions& o, const std::string& dir) {
  auto layout = std::make_shared<Layout>();
  layout->dir = dir;
  const std::string features_path = (fs::path(dir) / "features.json").string();
  LASTCOT_ASSIGN_OR_RETURN(layout->spec, LoadFeaturesJson(features_path));
  const FeatureSpecMap& spec = layout->spec;
  Status st = [&]() -> Status {
    layout->dataset = o.dataset;
    const std::string info_path = (fs::path(dir) / "dataset_info.json").string();
    if (layout->dataset.empty() && fs::exists(info_path)) {
      LASTCOT_ASSIGN_OR_RETURN(Json info, LoadJsonFile(info_path));
      if (info.is_object() && info.contains("name") && info["name"].is_string()) {
        layout->dataset = info["name"].get<std::string>();
      }
    }
    if (layout->dataset.empty()) layout->dataset = DatasetNameFromFolder(dir);

    LASTCOT_ASSIGN_OR_RETURN(layout->state, ResolveVector(spec, o.state, "state"));
    if (o.action) {
      if (!o.action->key.empty()) {
        LASTCOT_ASSIGN_OR_RETURN(layout->action, ResolveVector(spec, *o.action, "action"));
      }
    } else if (spec.count(kDefaultActionKey)) {
      LASTCOT_ASSIGN_OR_RETURN(layout->action,
                               ResolveVector(spec, {kDefaultActionKey, {}, {}}, "action"));
    }

    std::map<std::string, std::string> cameras;
    if (o.cameras) {
      cameras = *o.cameras;
    } else {
      for (const auto& [key, s] : spec) {
        if (s.kind == FeatureKind::kImage && s.in_steps && key.rfind(kCameraPrefix, 0) == 0) {
          cameras[LastKeyPart(key)] = key;
        }
      }
    }
    for (const auto& [name, key] : cameras) {
      const auto it = spec.find(key);
      auto is_image = [](const FeatureSpec& s) { return s.kind == FeatureKind::kImage; };
      if (it == spec.end() || !is_image(it->second) || !it->second.in_steps) {
        return InvalidArgument(std::string(kWhere) + ".cameras." + name + ": '" + key +
                               "' is not a per-step Image feature in features.json (images: " +
                               CandidateKeys(spec, is_image) + ")");
      }
      const FeatureSpec& s = it->second;
      CameraLayout cam{name, key, s.encoding};
      if (s.shape.size() >= 2) {  // HWC as TFDS declares it; -1 = varies
        cam.height = static_cast<int32_t>(std::max<int64_t>(s.shape[0], 0));
        cam.width = static_cast<int32_t>(std::max<int64_t>(s.shape[1], 0));
      }
      layout->cameras.push_back(cam);
    }

    if (o.language) {
      layout->language_key = *o.language;
    } else if (spec.count(kDefaultLanguageKey)) {
      layout->language_key = kDefaultLanguageKey;
    }
    if (!layout->language_key.empty()) {
      const auto it = spec.find(layout->language_key);
      const bool is_text = it != spec.end() && (it->second.kind == FeatureKind::kText ||
                                                (it->second.dtype == "string" &&
                                                 it->second.wire_list() == WireList::kBytes &&
                                                 it->second.kind != FeatureKind::kImage));
      if (!is_text) {
        return InvalidArgument(std::string(kWhere) + ".language: '" + layout->language_key +
                               "' is not a Text feature in features.json");
      }
    }

    if (o.gripper_open) {
      layout->gripper_from_action = o.gripper_open->source == "action";
      if (layout->gripper_from_action && !layout->action) {
        return InvalidArgument(std::string(kWhere) +
                               ".gripper_open.source: \"action\" but no action is read");
      }
      const VectorLayout& src = layout->gripper_from_action ? *layout->action : layout->state;
      if (o.gripper_open->index >= src.width) {
        return InvalidArgument(std::string(kWhere) + ".gripper_open.index: " +
                               std::to_string(o.gripper_open->index) + " is out of range for '" +
                               src.key + "' (" + std::to_string(src.width) + " values per step)");
      }
    }

    layout->success_key = o.success_key;
    if (!o.success_key.empty()) {
      const auto it = spec.find(o.success_key);
      if (it == spec.end() || !it->second.is_numeric() ||
          it->second.wire_list() != WireList::kInt64 || it->second.ElementSize() != 1) {
        return InvalidArgument(std::string(kWhere) + ".success_key: '" + o.success_key +
                               "' is not a bool/int scalar feature in features.json");
      }
    }

    const auto sc = spec.find(kStepCountKey);
    layout->step_count_key = sc != spec.end() && sc->second.in_steps && sc->second.is_numeric() &&
                                     sc->second.ElementSize() == 1
                                 ? kStepCountKey
                                 : layout->state.key;
    return Status::Ok();
  }();
  if (!st.ok()) return st.WithContext(features_path);
  return std::shared_ptr<const Layout>(std::move(layout));
}

// ---------------------------------------------------------------------------------------------
// Shards and ids

struct ShardName {
  bool matches = false;
  std::string split;  // "train"
  std::string index;  // "00000"
};

// `<name>-<split>.tfrecord-NNNNN-of-MMMMM`
ShardName ParseShardName(const std::string& file) {
  ShardName s;
  const size_t tf = file.rfind(".tfrecord-");
  if (tf == std::string::npos) return s;
  const std::string prefix = file.substr(0, tf);
  const std::string suffix = file.substr(tf + 10);
  const size_t dash = prefix.rfind('-');
  const size_t of = suffix.find("-of-");
  if (dash == std::string::npos || dash + 1 == prefix.size() || of == std::string::npos ||
      of == 0 || of + 4 == suffix.size()) {
    return s;
  }
  auto digits = [](const std::string& d) {
    return d.find_first_not_of("0123456789") == std::string::npos;
  };
  s.index = suffix.substr(0, of);
  if (!digits(s.index) || !digits(suffix.substr(of + 4))) return s;
  s.split = prefix.substr(dash + 1);
  s.matches = true;
  return s;
}

std::string EpisodeId(const std::string& dataset, const std::string& file, int64_t record) {
  const std::string base = fs::path(file).filename().string();
  const ShardName s = ParseShardName(base);
  const std::string middle = s.matches ? s.split + "/" + s.index : base;
  return dataset + "/" + middle + "/" + std::to_string(record);
}

std::string FolderOf(const std::string& file) { return fs::path(file).parent_path().string(); }

// The folder holding features.json and the shard files to read, in order.
struct InputLayout {
  std::string dir;
  std::vector<std::string> shards;
};

Result<InputLayout> ListInput(const std::string& input, const std::string& split) {
  InputLayout in;
  std::error_code ec;
  if (fs::is_regular_file(input, ec)) {
    in.dir = FolderOf(input);
    in.shards.push_back(input);
    return in;
  }
  if (!fs::is_directory(input, ec)) {
    return NotFound("input " + input + ": no such file or folder");
  }
  in.dir = (fs::path(input) / "features.json").parent_path().string();
  std::set<std::string> splits_seen;
  for (fs::directory_iterator it(input, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    const ShardName s = ParseShardName(name);
    if (!s.matches || !it->is_regular_file(ec)) continue;
    splits_seen.insert(s.split);
    if (split == "*" || s.split == split) in.shards.push_back((fs::path(in.dir) / name).string());
  }
  if (ec) return IoError("input " + input + ": cannot list folder: " + ec.message());
  std::sort(in.shards.begin(), in.shards.end());
  if (in.shards.empty()) {
    std::string seen;
    for (const std::string& s : splits_seen) seen += (seen.empty() ? "" : ", ") + s;
    return NotFound("input " + input + ": no TFRecord shards for split '" + split +
                    "' (splits found: " + (seen.empty() ? "none" : seen) + ")");
  }
  return in;
}

// ---------------------------------------------------------------------------------------------
// Decoding one tf.train.Example

using FeatureMap = google::protobuf::Map<std::string, tensorflow::Feature>;

int64_t ListSize(const tensorflow::Feature& f) {
  switch (f.kind_case()) {
    case tensorflow::Feature::kBytesList:
      return f.bytes_list().value_size();
    case tensorflow::Feature::kFloatList:
      return f.float_list().value_size();
    case tensorflow::Feature::kInt64List:
      return f.int64_list().value_size();
    default:
      return 0;
  }
}

const char* KindName(const tensorflow::Feature& f) {
  switch (f.kind_case()) {
    case tensorflow::Feature::kBytesList:
      return "bytes_list";
    case tensorflow::Feature::kFloatList:
      return "float_list";
    case tensorflow::Feature::kInt64List:
      return "int64_list";
    default:
      return "an empty feature";
  }
}

// Looks `key` up and checks its list type against features.json and its length against the
// step count (`steps` < 0: the step count is not known yet, length is not checked).
Result<tensorflow::Feature*> GetFeature(FeatureMap& features, const FeatureSpecMap& spec,
                                        const std::string& key, int64_t steps) {
  const auto it = features.find(key);
  if (it == features.end()) return NotFound("missing feature '" + key + "'");
  tensorflow::Feature& f = it->second;
  const FeatureSpec& s = spec.at(key);
  const bool kind_ok = f.kind_case() == tensorflow::Feature::KIND_NOT_SET ||
                       (s.wire_list() == WireList::kBytes && f.has_bytes_list()) ||
                       (s.wire_list() == WireList::kFloat && f.has_float_list()) ||
                       (s.wire_list() == WireList::kInt64 && f.has_int64_list());
  if (!kind_ok) {
    return InvalidData("feature '" + key + "': features.json declares " + s.dtype + " (" +
                       WireListName(s.wire_list()) + "), the record has " + KindName(f));
  }
  if (steps >= 0) {
    const int64_t per_element = s.ListEntriesPerElement();
    const int64_t expected = (s.in_steps ? steps : 1) * per_element;
    if (per_element >= 0 && ListSize(f) != expected) {
      return InvalidData("feature '" + key + "': expected " + std::to_string(expected) +
                         " values (" + (s.in_steps ? std::to_string(steps) + " steps x " : "") +
                         std::to_string(per_element) + "), got " + std::to_string(ListSize(f)));
    }
  }
  return &f;
}

double NumericAt(const tensorflow::Feature& f, int64_t i) {
  return f.has_float_list() ? static_cast<double>(f.float_list().value(i))
                            : static_cast<double>(f.int64_list().value(i));
}

Status CheckFinite(double v, int64_t step, const std::string& key, int64_t index) {
  if (std::isfinite(v)) return Status::Ok();
  const char* what = std::isnan(v) ? "NaN" : (v > 0 ? "+inf" : "-inf");
  return InvalidData("step " + std::to_string(step) + ": " + key + "[" + std::to_string(index) +
                     "] is " + what);
}

Result<NamedMatrix> ReadMatrix(const tensorflow::Feature& f, const VectorLayout& v, int64_t steps) {
  NamedMatrix m(v.names, steps);
  std::vector<double> pose(v.indices.size());
  for (int64_t t = 0; t < steps; ++t) {
    for (size_t c = 0; c < v.indices.size(); ++c) {
      const double x = NumericAt(f, t * v.width + v.indices[c]);
      LASTCOT_RETURN_IF_ERROR(CheckFinite(x, t, v.key, v.indices[c]));
      if (v.pose != PoseLayout::kNone) {
        pose[c] = x;
      } else {
        m.at(t, static_cast<int64_t>(c)) = x;
      }
    }
    if (v.pose != PoseLayout::kNone) {
      Result<std::array<double, 6>> s = PoseToLast0State(pose.data(), v.pose);
      if (!s.ok()) return s.status().WithContext("step " + std::to_string(t) + ": " + v.key);
      std::copy(s->begin(), s->end(), m.row(t));
    }
  }
  return m;
}

Result<Episode> DecodeExample(const Layout& layout, const RldsOptions& o, const RawItem& item,
                              const std::string& id) {
  tensorflow::Example example;
  if (!example.ParseFromString(item.bytes)) {
    return DataLoss("record is not a valid tf.train.Example");
  }
  FeatureMap& features = *example.mutable_features()->mutable_feature();
  const FeatureSpecMap& spec = layout.spec;

  // Step count from one per-step feature; every other feature is checked against it.
  LASTCOT_ASSIGN_OR_RETURN(tensorflow::Feature * count_f,
                           GetFeature(features, spec, layout.step_count_key, -1));
  const int64_t per_step = spec.at(layout.step_count_key).ElementSize();
  const int64_t n = ListSize(*count_f);
  if (n % per_step != 0) {
    return InvalidData("feature '" + layout.step_count_key + "': " + std::to_string(n) +
                       " values is not a whole number of steps of " + std::to_string(per_step));
  }
  const int64_t steps = n / per_step;

  Episode ep;
  ep.id = id;
  ep.dataset = layout.dataset;
  ep.provenance = {"rlds", item.source_file, item.record_index};
  ep.control_rate_hz = o.control_rate_hz;
  ep.timestamps_synthetic = true;
  ep.timestamps_s.resize(steps);
  for (int64_t t = 0; t < steps; ++t) {
    ep.timestamps_s[t] = o.control_rate_hz > 0 ? t / o.control_rate_hz : static_cast<double>(t);
  }

  LASTCOT_ASSIGN_OR_RETURN(tensorflow::Feature * state_f,
                           GetFeature(features, spec, layout.state.key, steps));
  LASTCOT_ASSIGN_OR_RETURN(ep.state, ReadMatrix(*state_f, layout.state, steps));
  tensorflow::Feature* action_f = nullptr;
  if (layout.action) {
    LASTCOT_ASSIGN_OR_RETURN(action_f, GetFeature(features, spec, layout.action->key, steps));
    LASTCOT_ASSIGN_OR_RETURN(ep.action, ReadMatrix(*action_f, *layout.action, steps));
  }

  if (o.gripper_open) {
    const VectorLayout& src = layout.gripper_from_action ? *layout.action : layout.state;
    const tensorflow::Feature& f = layout.gripper_from_action ? *action_f : *state_f;
    const RldsGripperOptions& g = *o.gripper_open;
    ep.gripper_open.resize(steps);
    for (int64_t t = 0; t < steps; ++t) {
      const double x = NumericAt(f, t * src.width + g.index);
      LASTCOT_RETURN_IF_ERROR(CheckFinite(x, t, src.key, g.index));
      ep.gripper_open[t] = (g.open_above ? x > g.threshold : x < g.threshold) ? 1.0 : 0.0;
    }
  }

  for (const CameraLayout& c : layout.cameras) {
    LASTCOT_ASSIGN_OR_RETURN(tensorflow::Feature * f, GetFeature(features, spec, c.key, steps));
    CameraStream cam;
    cam.name = c.name;
    cam.source_key = c.key;
    cam.rgb_encoding = c.encoding;
    cam.width = c.width;
    cam.height = c.height;
    // The parsed Example is ours: move the encoded images out instead of copying them.
    auto* values = f->mutable_bytes_list()->mutable_value();
    cam.rgb.reserve(values->size());
    for (std::string& bytes : *values) cam.rgb.push_back(std::move(bytes));
    ep.cameras.push_back(std::move(cam));
  }

  if (!layout.language_key.empty()) {
    LASTCOT_ASSIGN_OR_RETURN(tensorflow::Feature * f,
                             GetFeature(features, spec, layout.language_key, steps));
    // RLDS repeats the instruction on every step; some datasets leave early steps empty.
    for (const std::string& s : f->bytes_list().value()) {
      if (!s.empty()) {
        ep.instruction = s;
        break;
      }
    }
  }

  if (!layout.success_key.empty()) {
    LASTCOT_ASSIGN_OR_RETURN(tensorflow::Feature * f,
                             GetFeature(features, spec, layout.success_key, steps));
    const int64_t size = ListSize(*f);
    if (size > 0) ep.success = f->int64_list().value(size - 1) != 0;
  }
  return ep;
}

// ---------------------------------------------------------------------------------------------
// Reader and cursor

// Records in `shards` according to dataset_info.json's per-split shardLengths; 0 when any shard
// is not listed there (the count is only used for progress).
int64_t ExpectedRecords(const std::string& dir, const std::vector<std::string>& shards) {
  Result<Json> info = LoadJsonFile((fs::path(dir) / "dataset_info.json").string());
  if (!info.ok() || !info->is_object() || !info->contains("splits")) return 0;
  int64_t total = 0;
  for (const std::string& shard : shards) {
    // <name>-<split>.tfrecord-NNNNN-of-MMMMM
    const std::string base = fs::path(shard).filename().string();
    const size_t tf = base.find(".tfrecord-");
    const size_t dash = base.rfind('-', tf);
    if (tf == std::string::npos || dash == std::string::npos) return 0;
    const std::string split = base.substr(dash + 1, tf - dash - 1);
    const int64_t index = std::atoll(base.c_str() + tf + 10);
    int64_t found = -1;
    for (const Json& s : (*info)["splits"]) {
      if (s.value("name", "") != split || !s.contains("shardLengths")) continue;
      const Json& lengths = s["shardLengths"];
      if (index < static_cast<int64_t>(lengths.size())) {
        const Json& v = lengths[index];
        found = v.is_string() ? std::atoll(v.get<std::string>().c_str()) : v.get<int64_t>();
      }
    }
    if (found < 0) return 0;
    total += found;
  }
  return total;
}

class RldsCursor : public ItemCursor {
 public:
  RldsCursor(std::shared_ptr<const Layout> layout, std::vector<std::string> shards)
      : layout_(std::move(layout)), shards_(std::move(shards)) {
    expected_ = ExpectedRecords(layout_->dir, shards_);
  }

  int64_t expected_items() const override { return expected_; }

  Result<std::optional<RawItem>> Next() override {
    while (true) {
      if (reader_ == nullptr) {
        if (next_shard_ >= shards_.size()) return std::optional<RawItem>();
        LASTCOT_ASSIGN_OR_RETURN(reader_, TfRecordReader::Open(shards_[next_shard_++]));
      }
      RawItem item;
      item.source_file = reader_->path();
      item.record_index = reader_->records_read();
      item.episode_hint = EpisodeId(layout_->dataset, item.source_file, item.record_index);
      Result<bool> more = reader_->Next(&item.bytes);
      if (more.ok() && !*more) {
        reader_.reset();
        continue;
      }
      if (!more.ok()) {
        // A payload-CRC error costs one episode; any other framing error ends this file, since
        // the next record boundary is unknown. Either way it is reported once, as a failed item.
        item.read_status = more.status().WithContext("episode " + item.episode_hint);
        item.bytes.clear();
        if (!reader_->can_continue()) reader_.reset();
      }
      item.ordinal = ordinal_++;
      return std::optional<RawItem>(std::move(item));
    }
  }

  // Seeks over records (TfRecordReader::Skip), counting them exactly as Next() does, so a
  // shard deep into the dataset does not read the episodes before it.
  Result<int64_t> Skip(int64_t n) override {
    int64_t done = 0;
    while (done < n) {
      if (reader_ == nullptr) {
        if (next_shard_ >= shards_.size()) break;
        LASTCOT_ASSIGN_OR_RETURN(reader_, TfRecordReader::Open(shards_[next_shard_++]));
      }
      Result<bool> more = reader_->Skip();
      if (more.ok() && !*more) {
        reader_.reset();
        continue;
      }
      if (!more.ok() && !reader_->can_continue()) reader_.reset();
      ++ordinal_;
      ++done;
    }
    return done;
  }

 private:
  std::shared_ptr<const Layout> layout_;
  std::vector<std::string> shards_;
  size_t next_shard_ = 0;
  std::unique_ptr<TfRecordReader> reader_;
  int64_t ordinal_ = 0;
  int64_t expected_ = 0;
};

class RldsReader : public EpisodeReader {
 public:
  explicit RldsReader(RldsOptions options) : options_(std::move(options)) {}

  std::string name() const override { return "rlds"; }

  Result<std::vector<std::string>> InputFiles(const std::string& input) const override {
    LASTCOT_ASSIGN_OR_RETURN(InputLayout in, ListInput(input, options_.split));
    std::vector<std::string> files = in.shards;
    for (const char* meta : {"features.json", "dataset_info.json"}) {
      const std::string p = (fs::path(in.dir) / meta).string();
      if (fs::exists(p)) files.push_back(p);
    }
    std::sort(files.begin(), files.end());
    return files;
  }

  Result<std::unique_ptr<ItemCursor>> Open(const std::string& input) const override {
    LASTCOT_ASSIGN_OR_RETURN(InputLayout in, ListInput(input, options_.split));
    LASTCOT_ASSIGN_OR_RETURN(std::shared_ptr<const Layout> layout, LayoutFor(in.dir));
    return std::unique_ptr<ItemCursor>(new RldsCursor(std::move(layout), std::move(in.shards)));
  }

  Result<Episode> Decode(const RawItem& item) const override {
    if (!item.read_status.ok()) return item.read_status;
    const std::string where =
        "file " + item.source_file + ": record " + std::to_string(item.record_index);
    Result<std::shared_ptr<const Layout>> layout = LayoutFor(FolderOf(item.source_file));
    if (!layout.ok()) return layout.status().WithContext(where);
    const std::string id = EpisodeId((*layout)->dataset, item.source_file, item.record_index);
    Result<Episode> ep = DecodeExample(**layout, options_, item, id);
    if (!ep.ok()) return ep.status().WithContext(where + ": episode " + id);
    // Validate() names the episode itself.
    LASTCOT_RETURN_IF_ERROR(ep->ValidateStructure().WithContext(where));
    return ep;
  }

  Json EffectiveOptions() const override {
    Json j = options_.ToJson();
    std::shared_ptr<const Layout> layout;
    {
      std::lock_guard<std::mutex> lock(mu_);
      layout = last_layout_;
    }
    if (layout == nullptr) return j;  // nothing opened yet: input-dependent defaults unknown
    j["dataset"] = layout->dataset;
    j["state"] = VectorToJson({layout->state.key, layout->state.names, layout->state.indices,
                                 layout->state.pose});
    j["action"] =
        layout->action
            ? VectorToJson({layout->action->key, layout->action->names, layout->action->indices,
                                         layout->action->pose})
            : VectorToJson({});
    Json cams = Json::object();
    for (const CameraLayout& c : layout->cameras) cams[c.name] = c.key;
    j["cameras"] = cams;
    j["language"] = layout->language_key;
    return j;
  }

 private:
  // One Layout per folder, resolved on first use: Open() normally, or Decode() of an item from
  // a folder this reader has not opened (items are self-describing through source_file).
  Result<std::shared_ptr<const Layout>> LayoutFor(const std::string& dir) const {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = layouts_.find(dir);
    if (it == layouts_.end()) {
      LASTCOT_ASSIGN_OR_RETURN(std::shared_ptr<const Layout> layout, ResolveLayout(options_, dir));
      it = layouts_.emplace(dir, std::move(layout)).first;
    }
    last_layout_ = it->second;
    return it->second;
  }

  const RldsOptions options_;
  mutable std::mutex mu_;
  mutable std::map<std::string, std::shared_ptr<const Layout>> layouts_;
  mutable std::shared_ptr<const Layout> last_layout_;
};

bool SniffRlds(const std::string& input) {
  std::error_code ec;
  if (fs::is_regular_file(input, ec)) {
    return ParseShardName(fs::path(input).filename().string()).matches &&
           fs::exists(fs::path(FolderOf(input)) / "features.json", ec);
  }
  if (!fs::is_directory(input, ec) || !fs::exists(fs::path(input) / "features.json", ec)) {
    return false;
  }
  for (fs::directory_iterator it(input, ec), end; !ec && it != end; it.increment(ec)) {
    if (ParseShardName(it->path().filename().string()).matches) return true;
  }
  return false;
}

}  // namespace

ReaderRegistration RldsReaderRegistration() {
  ReaderRegistration r;
  r.name = "rlds";
  r.description =
      "RLDS/TFDS version folder (features.json + <name>-<split>.tfrecord-NNNNN-of-MMMMM shards of "
      "tf.train.Example episodes), e.g. Open-X-Embodiment";
  r.sniff = SniffRlds;
  r.create = [](const Json& options) -> Result<std::unique_ptr<EpisodeReader>> {
    LASTCOT_ASSIGN_OR_RETURN(RldsOptions o, RldsOptions::FromJson(options));
    return std::unique_ptr<EpisodeReader>(new RldsReader(std::move(o)));
  };
  return r;
}

}  // namespace lastcot
