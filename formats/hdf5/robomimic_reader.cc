#include "formats/hdf5/robomimic_reader.h"

#include <H5Cpp.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <memory>
#include <mutex>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <set>
#include <string_view>
#include <utility>

#include "formats/hdf5/hdf5_access.h"
#include "pipeline/json_util.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;
using hdf5::Array;
using hdf5::Hdf5Mutex;
using hdf5::H5Message;
using hdf5::Images;
using hdf5::OpenFile;
using hdf5::PathExists;
using hdf5::NumberAttr;
using hdf5::StringAttr;

std::optional<int64_t> DemoNumber(std::string_view name) {
  constexpr std::string_view kPrefix = "demo_";
  if (name.size() <= kPrefix.size() || name.substr(0, kPrefix.size()) != kPrefix) return {};
  std::string_view digits = name.substr(kPrefix.size());
  if (digits.size() > 15) return {};
  int64_t v = 0;
  for (char c : digits) {
    if (c < '0' || c > '9') return {};
    v = v * 10 + (c - '0');
  }
  return v;
}

// demo numbers under /data, sorted. Mutex held.
Result<std::vector<int64_t>> ListDemos(const std::string& file) {
  LASTCOT_ASSIGN_OR_RETURN(H5::H5File f, OpenFile(file));
  try {
    if (H5Lexists(f.getId(), "data", H5P_DEFAULT) <= 0 ||
        f.childObjType("data") != H5O_TYPE_GROUP) {
      return InvalidData(file + ": no group /data (not a robomimic-layout file)");
    }
    H5::Group data = f.openGroup("data");
    std::vector<int64_t> out;
    const hsize_t n = data.getNumObjs();
    for (hsize_t i = 0; i < n; ++i) {
      std::optional<int64_t> num = DemoNumber(data.getObjnameByIdx(i));
      if (num) out.push_back(*num);
    }
    std::sort(out.begin(), out.end());
    return out;
  } catch (const H5::Exception& e) {
    return DataLoss(file + ": cannot list /data: " + H5Message(e));
  }
}

// ---- input layout ----

// The .hdf5/.h5 files of the input (itself, or a folder's, sorted by name).
Result<std::vector<std::string>> InputHdf5Files(const std::string& input) {
  const fs::path root = hdf5::NormalisedInput(input);
  std::error_code ec;
  if (fs::is_regular_file(root, ec)) return std::vector<std::string>{root.string()};
  if (!fs::is_directory(root, ec)) return NotFound(input + ": no such file or folder");
  std::vector<std::string> out;
  for (fs::directory_iterator it(root, ec), end; !ec && it != end; it.increment(ec)) {
    if (hdf5::HasHdf5Extension(it->path().string()) && it->is_regular_file(ec)) out.push_back(it->path().string());
  }
  if (ec) return IoError("cannot list " + root.string() + ": " + ec.message());
  std::sort(out.begin(), out.end());
  if (out.empty()) return NotFound(input + ": no .hdf5 / .h5 files");
  return out;
}

bool SniffFile(const fs::path& p) {
  if (!hdf5::HasHdf5Extension(p.string())) return false;
  std::lock_guard<std::mutex> lock(Hdf5Mutex());
  Result<std::vector<int64_t>> demos = ListDemos(p.string());
  return demos.ok() && !demos->empty();
}

bool Sniff(const std::string& input) {
  const fs::path root = hdf5::NormalisedInput(input);
  std::error_code ec;
  if (fs::is_regular_file(root, ec)) return SniffFile(root);
  if (!fs::is_directory(root, ec)) return false;
  Result<std::vector<std::string>> files = InputHdf5Files(input);
  return files.ok() && SniffFile((*files)[0]);
}

std::string DemoId(const std::string& file, int64_t n) {
  return fs::path(file).stem().string() + "/demo_" + std::to_string(n);
}

// ---- options ----

// ---- the reader ----

struct RawDemo {
  std::optional<double> num_samples;
  std::map<std::string, Array> arrays;   // by key
  std::map<std::string, Images> images;  // by camera name
  std::optional<std::string> problem_info;
  std::optional<std::string> image_convention;  // data@macros_image_convention
  std::optional<double> success;
};

class RobomimicReader : public EpisodeReader {
 public:
  explicit RobomimicReader(RobomimicOptions options) : options_(std::move(options)) {}

  std::string name() const override { return "robomimic"; }
  nlohmann::json EffectiveOptions() const override { return options_.ToJson(); }
  nlohmann::json Counts() const override {
    if (!options_.noop_filter) return Json::object();
    return {{"noop_steps_dropped", noop_steps_dropped_.load()},
            {"demos_with_noops_dropped", demos_with_noops_.load()}};
  }

  Result<std::vector<std::string>> InputFiles(const std::string& input) const override {
    return InputHdf5Files(input);
  }

  Result<std::unique_ptr<ItemCursor>> Open(const std::string& input) const override {
    LASTCOT_ASSIGN_OR_RETURN(std::vector<std::string> files, InputHdf5Files(input));
    std::vector<RawItem> items;
    for (const std::string& file : files) {
      Result<std::vector<int64_t>> demos = [&] {
        std::lock_guard<std::mutex> lock(Hdf5Mutex());
        return ListDemos(file);
      }();
      if (!demos.ok()) return demos.status();
      for (int64_t n : *demos) {
        RawItem item;
        item.ordinal = static_cast<int64_t>(items.size());
        item.source_file = file;
        item.record_index = n;
        item.episode_hint = DemoId(file, n);
        items.push_back(std::move(item));
      }
    }
    if (items.empty()) return NotFound(input + ": no data/demo_<N> groups");
    return std::unique_ptr<ItemCursor>(new ListCursor(std::move(items)));
  }

  Result<Episode> Decode(const RawItem& item) const override {
    if (!item.read_status.ok()) return item.read_status;
    const std::string demo = "demo_" + std::to_string(item.record_index);
    int64_t dropped = 0;
    Result<Episode> ep = DecodeDemo(item.source_file, item.record_index, &dropped);
    if (!ep.ok()) {
      return ep.status().WithContext("episode " + DemoId(item.source_file, item.record_index) +
                                     ": " + fs::path(item.source_file).filename().string() + ": " +
                                     demo);
    }
    LASTCOT_RETURN_IF_ERROR(ep->ValidateStructure());
    if (options_.noop_filter) {
      noop_steps_dropped_ += dropped;
      if (dropped > 0) ++demos_with_noops_;
    }
    return ep;
  }

 private:
  // The numeric keys a demo needs, deduplicated.
  std::vector<std::string> NumericKeys() const {
    std::vector<std::string> keys;
    auto add = [&](const std::string& k) { hdf5::AddUniqueKey(&keys, k); };
    add(options_.action.key);
    for (const RobomimicKey& s : options_.state) {
      add(s.key);
      add(s.quaternion);
    }
    add(options_.joint_velocities.key);
    if (options_.gripper_open) add(options_.gripper_open->key);
    return keys;
  }

  // Everything HDF5 for one demo, with the mutex held.
  Result<RawDemo> ReadDemo(const std::string& file, const std::string& demo_name) const {
    std::lock_guard<std::mutex> lock(Hdf5Mutex());
    LASTCOT_ASSIGN_OR_RETURN(H5::H5File f, OpenFile(file));
    RawDemo raw;
    try {
      if (!PathExists(f.getId(), "data/" + demo_name)) return NotFound("no group /data/" + demo_name);
      H5::Group data = f.openGroup("data");
      H5::Group demo = data.openGroup(demo_name);
      LASTCOT_ASSIGN_OR_RETURN(raw.num_samples, NumberAttr(demo, "num_samples"));
      LASTCOT_ASSIGN_OR_RETURN(raw.success, NumberAttr(demo, "success"));
      if (!options_.instruction) {
        Result<std::optional<std::string>> pi = StringAttr(data, "problem_info");
        if (!pi.ok()) return pi.status().WithContext("/data");
        raw.problem_info = *pi;
      }
      if (!options_.cameras.empty()) {
        Result<std::optional<std::string>> c = StringAttr(data, "macros_image_convention");
        if (!c.ok()) return c.status().WithContext("/data");
        raw.image_convention = *c;
      }
      for (const std::string& key : NumericKeys()) {
        LASTCOT_ASSIGN_OR_RETURN(Array a, hdf5::ReadNumeric(demo, key));
        raw.arrays.emplace(key, std::move(a));
      }
      for (const auto& [cam, key] : options_.cameras) {
        LASTCOT_ASSIGN_OR_RETURN(Images im, hdf5::ReadImages(demo, key));
        raw.images.emplace(cam, std::move(im));
      }
    } catch (const H5::Exception& e) {
      return DataLoss(H5Message(e));
    }
    return raw;
  }

  Result<Episode> DecodeDemo(const std::string& file, int64_t n, int64_t* noops_dropped) const {
    const std::string demo_name = "demo_" + std::to_string(n);
    LASTCOT_ASSIGN_OR_RETURN(RawDemo raw, ReadDemo(file, demo_name));

    // Number of steps.
    int64_t steps = -1;
    std::string steps_from;
    if (raw.num_samples) {
      if (*raw.num_samples < 0 || *raw.num_samples != std::floor(*raw.num_samples)) {
        return InvalidData("@num_samples: " + std::to_string(*raw.num_samples) +
                           " is not a count");
      }
      steps = static_cast<int64_t>(*raw.num_samples);
    } else if (!raw.arrays.empty() || !raw.images.empty()) {
      const std::vector<hsize_t>& d = !options_.action.key.empty()
                                          ? raw.arrays.at(options_.action.key).dims
                                      : !raw.arrays.empty() ? raw.arrays.begin()->second.dims
                                                            : raw.images.begin()->second.dims;
      if (d.empty()) return InvalidData("a scalar dataset where (T, ...) is expected");
      steps = static_cast<int64_t>(d[0]);
    } else {
      return InvalidArgument("nothing to read: no @num_samples and the recipe names no dataset");
    }
    if (steps == 0) return InvalidData("no steps");

    Episode ep;
    ep.id = DemoId(file, n);
    ep.dataset = options_.dataset.value_or(fs::path(file).stem().string());
    ep.provenance = {"robomimic", file, n};
    if (raw.success) ep.success = *raw.success != 0;
    if (options_.instruction) {
      ep.instruction = *options_.instruction;
    } else if (raw.problem_info) {
      Json pi = Json::parse(*raw.problem_info, nullptr, /*allow_exceptions=*/false);
      if (pi.is_discarded()) return InvalidData("/data@problem_info: not JSON");
      if (pi.is_object() && pi.contains("language_instruction")) {
        if (!pi["language_instruction"].is_string()) {
          return InvalidData("/data@problem_info: language_instruction is not a string");
        }
        ep.instruction = pi["language_instruction"].get<std::string>();
      }
    }

    // Per-step numbers.
    std::vector<const RobomimicKey*> state_keys;
    for (const RobomimicKey& k : options_.state) state_keys.push_back(&k);
    auto matrix = [&](const std::vector<const RobomimicKey*>& keys) {
      return hdf5::ConcatColumns(keys, raw.arrays, steps);
    };
    LASTCOT_ASSIGN_OR_RETURN(ep.state, matrix(state_keys));
    if (!options_.action.key.empty()) {
      LASTCOT_ASSIGN_OR_RETURN(ep.action, matrix({&options_.action}));
    }
    if (!options_.joint_velocities.key.empty()) {
      LASTCOT_ASSIGN_OR_RETURN(ep.joint_velocities, matrix({&options_.joint_velocities}));
    }
    if (options_.gripper_open) {
      LASTCOT_ASSIGN_OR_RETURN(ep.gripper_open,
                               hdf5::GripperOpenSignal(*options_.gripper_open,
                                                       raw.arrays.at(options_.gripper_open->key), steps));
    }
    for (const auto& [cam, im] : raw.images) {
      if (static_cast<int64_t>(im.dims[0]) != steps) {
        return InvalidData(options_.cameras.at(cam) + ": has " + std::to_string(im.dims[0]) +
                           " steps, expected " + std::to_string(steps));
      }
    }

    // OpenVLA's no-op filter.
    std::vector<int64_t> kept;
    if (options_.noop_filter) {
      const int64_t w = ep.action.cols();
      if (w < 2) return InvalidArgument("noop_filter needs an action with at least 2 dims");
      const double* prev = nullptr;
      for (int64_t t = 0; t < steps; ++t) {
        const double* a = ep.action.row(t);
        double norm2 = 0;
        for (int64_t i = 0; i + 1 < w; ++i) norm2 += a[i] * a[i];
        const bool small = std::sqrt(norm2) < options_.noop_threshold;
        const bool noop = small && (prev == nullptr || a[w - 1] == prev[w - 1]);
        if (noop) continue;
        kept.push_back(t);
        prev = a;
      }
      if (kept.empty()) return InvalidData("every step is a no-op (noop_filter)");
    } else {
      kept.resize(steps);
      for (int64_t t = 0; t < steps; ++t) kept[t] = t;
    }
    const int64_t k = static_cast<int64_t>(kept.size());
    *noops_dropped = steps - k;
    if (k != steps) {
      auto select = [&](NamedMatrix* m) {
        if (m->names.empty() && m->rows == 0) return;
        NamedMatrix out(m->names, k);
        for (int64_t i = 0; i < k; ++i) std::copy(m->row(kept[i]), m->row(kept[i]) + m->cols(),
                                                  out.row(i));
        *m = std::move(out);
      };
      select(&ep.state);
      select(&ep.action);
      select(&ep.joint_velocities);
      if (!ep.gripper_open.empty()) {
        std::vector<double> g(k);
        for (int64_t i = 0; i < k; ++i) g[i] = ep.gripper_open[kept[i]];
        ep.gripper_open = std::move(g);
      }
    }
    ep.timestamps_s.resize(k);
    for (int64_t i = 0; i < k; ++i) {
      ep.timestamps_s[i] = options_.control_rate_hz > 0
                               ? static_cast<double>(kept[i]) / options_.control_rate_hz
                               : static_cast<double>(kept[i]);
    }
    ep.timestamps_synthetic = true;
    ep.control_rate_hz = options_.control_rate_hz;
    // A state of no columns still has a row per step.
    if (ep.state.names.empty()) ep.state.rows = k;

    // LIBERO records how its images are stored: "opengl" (upside down, LIBERO's default) or
    // "opencv" (upright). Rotating upright images would silently corrupt them.
    std::string rotation = options_.image_rotation;
    if (!raw.images.empty()) {
      const std::string convention = raw.image_convention.value_or("");
      if (rotation == "auto") {
        rotation = convention == "opencv" ? "none" : "rot180";
      } else if (convention == "opencv" && rotation != "none") {
        return InvalidData("/data@macros_image_convention is \"opencv\" (images stored upright) "
                           "but image_rotation is " + rotation + ": set image_rotation to none "
                           "or auto");
      }
    }

    // Cameras: outside the HDF5 lock.
    for (const auto& [cam, im] : raw.images) {
      CameraStream s;
      s.name = cam;
      s.source_key = options_.cameras.at(cam);
      s.rgb_encoding = "png";
      s.height = static_cast<int32_t>(im.dims[1]);
      s.width = static_cast<int32_t>(im.dims[2]);
      s.rgb.reserve(k);
      for (int64_t i = 0; i < k; ++i) {
        Result<std::string> png =
            hdf5::EncodePng(im, kept[i], /*flip_x=*/rotation == "rot180",
                            /*flip_y=*/rotation != "none", /*source_is_bgr=*/false);
        if (!png.ok()) {
          return png.status().WithContext(s.source_key + ": step " + std::to_string(kept[i]));
        }
        s.rgb.push_back(std::move(png).value());
      }
      ep.cameras.push_back(std::move(s));
    }
    return ep;
  }

  RobomimicOptions options_;
  mutable std::atomic<int64_t> noop_steps_dropped_{0};
  mutable std::atomic<int64_t> demos_with_noops_{0};
};

}  // namespace

Result<RobomimicOptions> RobomimicOptions::FromJson(const nlohmann::json& j) {
  const std::string w = "robomimic options";
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(
      j,
      {"dataset", "cameras", "image_rotation", "state", "action", "joint_velocities",
       "instruction", "gripper_open", "control_rate_hz", "noop_filter", "format", "path"},
      w));
  RobomimicOptions o;
  if (!j.is_object()) return o;
  if (j.contains("dataset") && !j["dataset"].is_null()) {
    std::string d;
    LASTCOT_RETURN_IF_ERROR(GetOptional(j, "dataset", &d, w));
    if (d.empty()) return InvalidArgument(w + ".dataset: must not be empty");
    o.dataset = d;
  }
  if (j.contains("instruction") && !j["instruction"].is_null()) {
    std::string s;
    LASTCOT_RETURN_IF_ERROR(GetOptional(j, "instruction", &s, w));
    o.instruction = s;
  }
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "cameras", &o.cameras, w));
  for (const auto& [cam, key] : o.cameras) {
    if (cam.empty() || key.empty()) {
      return InvalidArgument(w + ".cameras: names and keys must not be empty");
    }
  }
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "image_rotation", &o.image_rotation, w));
  if (o.image_rotation != "rot180" && o.image_rotation != "flip_vertical" &&
      o.image_rotation != "none" && o.image_rotation != "auto") {
    return InvalidArgument(w + ".image_rotation: '" + o.image_rotation +
                           "' is not one of rot180, flip_vertical, none, auto");
  }
  if (j.contains("state") && !j["state"].is_null()) {
    const Json& s = j["state"];
    if (!s.is_array()) return InvalidArgument(w + ".state: expected a list of dataset keys");
    for (size_t i = 0; i < s.size(); ++i) {
      const std::string where = w + ".state[" + std::to_string(i) + "]";
      LASTCOT_ASSIGN_OR_RETURN(RobomimicKey k, hdf5::ParseKey(s[i], where));
      if (k.key.empty()) return InvalidArgument(where + ": empty key");
      o.state.push_back(std::move(k));
    }
  }
  if (j.contains("action") && !j["action"].is_null()) {
    LASTCOT_ASSIGN_OR_RETURN(o.action, hdf5::ParseNonStateKey(j["action"], w + ".action"));
  }
  if (j.contains("joint_velocities") && !j["joint_velocities"].is_null()) {
    LASTCOT_ASSIGN_OR_RETURN(o.joint_velocities,
                             hdf5::ParseNonStateKey(j["joint_velocities"], w + ".joint_velocities"));
  }
  if (j.contains("gripper_open") && !j["gripper_open"].is_null()) {
    LASTCOT_ASSIGN_OR_RETURN(o.gripper_open, hdf5::ParseGripperOpen(j["gripper_open"], w + ".gripper_open"));
  }
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "control_rate_hz", &o.control_rate_hz, w));
  if (!std::isfinite(o.control_rate_hz) || o.control_rate_hz < 0) {
    return InvalidArgument(w + ".control_rate_hz: must be >= 0 (0 = unknown)");
  }
  if (j.contains("noop_filter") && !j["noop_filter"].is_null()) {
    const Json& f = j["noop_filter"];
    if (f.is_boolean()) {
      o.noop_filter = f.get<bool>();
    } else if (f.is_object()) {
      LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(f, {"threshold"}, w + ".noop_filter"));
      o.noop_filter = true;
      LASTCOT_RETURN_IF_ERROR(GetOptional(f, "threshold", &o.noop_threshold, w + ".noop_filter"));
      if (!(o.noop_threshold > 0) || !std::isfinite(o.noop_threshold)) {
        return InvalidArgument(w + ".noop_filter.threshold: must be > 0");
      }
    } else {
      return InvalidArgument(w + ".noop_filter: expected true, false or {threshold}");
    }
    if (o.noop_filter && o.action.key.empty()) {
      return InvalidArgument(w + ".noop_filter: needs an action");
    }
  }
  return o;
}

nlohmann::json RobomimicOptions::ToJson() const {
  Json j;
  j["dataset"] = dataset ? Json(*dataset) : Json(nullptr);
  j["cameras"] = Json(cameras);
  j["image_rotation"] = image_rotation;
  Json s = Json::array();
  for (const RobomimicKey& k : state) s.push_back(hdf5::KeyJson(k));
  j["state"] = s;
  j["action"] = hdf5::KeyJson(action);
  j["joint_velocities"] = hdf5::KeyJson(joint_velocities);
  j["instruction"] = instruction ? Json(*instruction) : Json(nullptr);
  j["gripper_open"] = gripper_open ? hdf5::GripperOpenJson(*gripper_open) : Json(nullptr);
  j["control_rate_hz"] = control_rate_hz;
  j["noop_filter"] = noop_filter ? Json{{"threshold", noop_threshold}} : Json(false);
  return j;
}

ReaderRegistration RobomimicReaderRegistration() {
  return ReaderRegistration{
      "robomimic",
      "robomimic / LIBERO / robosuite HDF5: data/demo_<N> groups in .hdf5 files",
      Sniff, [](const nlohmann::json& options) -> Result<std::unique_ptr<EpisodeReader>> {
        LASTCOT_ASSIGN_OR_RETURN(RobomimicOptions o, RobomimicOptions::FromJson(options));
        return std::unique_ptr<EpisodeReader>(new RobomimicReader(std::move(o)));
      }};
}

}  // namespace lastcot
