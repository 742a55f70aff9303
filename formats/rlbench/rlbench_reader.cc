#include "formats/rlbench/rlbench_reader.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <map>
#include <memory>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <set>
#include <string_view>
#include <utility>

#include "formats/pickle/unpickler.h"
#include "pipeline/files.h"
#include "pipeline/image.h"
#include "pipeline/json_util.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;
using pickle::Kind;
using pickle::Value;

// RLBench packs normalised depth into 24 bits (rlbench/backend/utils.py, DEPTH_SCALE).
constexpr double kDepthScale = 16777215.0;  // 2^24 - 1

// ---- layout ----

// Numbers in "variation12" / "episode3" / "7.png"; nullopt when `name` is not prefix + digits +
// suffix.
std::optional<int64_t> NumberIn(std::string_view name, std::string_view prefix,
                                std::string_view suffix = "") {
  if (name.size() <= prefix.size() + suffix.size() || name.substr(0, prefix.size()) != prefix ||
      name.substr(name.size() - suffix.size()) != suffix) {
    return std::nullopt;
  }
  std::string_view digits = name.substr(prefix.size(), name.size() - prefix.size() - suffix.size());
  if (digits.size() > 15) return std::nullopt;
  int64_t v = 0;
  for (char c : digits) {
    if (c < '0' || c > '9') return std::nullopt;
    v = v * 10 + (c - '0');
  }
  return v;
}

struct EpisodeRef {
  std::string task;
  int64_t variation = 0;
  int64_t episode = 0;
  fs::path dir;      // the episode folder
  fs::path var_dir;  // its variation folder (empty for a lone episode folder)
  std::string id() const {
    return task + "/variation" + std::to_string(variation) + "/episode" + std::to_string(episode);
  }
};

fs::path Normalised(const std::string& input) {
  fs::path p = fs::absolute(fs::path(input)).lexically_normal();
  if (p.filename().empty()) p = p.parent_path();  // trailing slash
  return p;
}

bool IsDir(const fs::path& p) {
  std::error_code ec;
  return fs::is_directory(p, ec);
}
bool IsFile(const fs::path& p) {
  std::error_code ec;
  return fs::is_regular_file(p, ec);
}

// Sub-folders of `dir` named prefix<N>, sorted by N.
Result<std::vector<std::pair<int64_t, fs::path>>> NumberedDirs(const fs::path& dir,
                                                               std::string_view prefix) {
  std::vector<std::pair<int64_t, fs::path>> out;
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    std::optional<int64_t> n = NumberIn(it->path().filename().string(), prefix);
    if (n && IsDir(it->path())) out.emplace_back(*n, it->path());
  }
  if (ec) return IoError("cannot list " + dir.string() + ": " + ec.message());
  std::sort(out.begin(), out.end());
  return out;
}

// Names an episode folder from its place in the layout.
Result<EpisodeRef> ResolveEpisodeDir(const fs::path& dir) {
  EpisodeRef ref;
  ref.dir = dir;
  std::optional<int64_t> e = NumberIn(dir.filename().string(), "episode");
  if (!e) return InvalidArgument(dir.string() + ": an RLBench episode folder is named episode<N>");
  ref.episode = *e;
  if (dir.parent_path().filename() == "episodes") {
    ref.var_dir = dir.parent_path().parent_path();
    ref.variation = NumberIn(ref.var_dir.filename().string(), "variation").value_or(0);
    ref.task = ref.var_dir.parent_path().filename().string();
  } else {
    ref.task = dir.parent_path().filename().string();
  }
  return ref;
}

Result<std::vector<EpisodeRef>> ListEpisodes(const std::string& input) {
  const fs::path root = Normalised(input);
  if (!IsDir(root)) return NotFound(input + ": not a folder");
  std::vector<EpisodeRef> out;
  if (IsFile(root / "low_dim_obs.pkl")) {
    LASTCOT_ASSIGN_OR_RETURN(EpisodeRef ref, ResolveEpisodeDir(root));
    out.push_back(std::move(ref));
    return out;
  }
  std::vector<fs::path> variations;
  if (IsDir(root / "episodes")) {
    variations.push_back(root);
  } else {
    LASTCOT_ASSIGN_OR_RETURN(auto numbered, NumberedDirs(root, "variation"));
    for (auto& [n, p] : numbered) variations.push_back(p);
  }
  for (const fs::path& var : variations) {
    LASTCOT_ASSIGN_OR_RETURN(auto episodes, NumberedDirs(var / "episodes", "episode"));
    for (auto& [n, p] : episodes) {
      LASTCOT_ASSIGN_OR_RETURN(EpisodeRef ref, ResolveEpisodeDir(p));
      out.push_back(std::move(ref));
    }
  }
  if (out.empty()) {
    return NotFound(input +
                    ": no RLBench episodes (expected low_dim_obs.pkl, episodes/episode<N>/ "
                    "or variation<N>/episodes/episode<N>/)");
  }
  return out;
}

bool Sniff(const std::string& input) {
  const fs::path root = Normalised(input);
  if (!IsDir(root)) return false;
  if (IsFile(root / "low_dim_obs.pkl") || IsDir(root / "episodes")) return true;
  Result<std::vector<std::pair<int64_t, fs::path>>> vars = NumberedDirs(root, "variation");
  return vars.ok() && !vars->empty();
}

// ---- pickle access; errors name the field, callers add step and file ----

Result<std::vector<double>> Numbers(const Value* v, const std::string& what, size_t n) {
  if (v == nullptr) return NotFound(what + ": missing");
  std::vector<double> out;
  if (v->kind == Kind::kNdArray) {
    Result<std::vector<double>> d = v->array->ToDoubles();
    if (!d.ok()) return d.status().WithContext(what);
    out = std::move(d).value();
  } else if (v->kind == Kind::kList || v->kind == Kind::kTuple) {
    for (const Value* i : v->items) {
      if (!i->is_number()) return InvalidData(what + ": has a non-number element");
      out.push_back(i->AsDouble());
    }
  } else {
    return InvalidData(what + ": is a " + pickle::KindName(v->kind) + ", expected an array");
  }
  if (n != 0 && out.size() != n) {
    return InvalidData(what + ": has " + std::to_string(out.size()) + " values, expected " +
                       std::to_string(n));
  }
  return out;
}

Result<double> Number(const Value* v, const std::string& what) {
  if (v == nullptr) return NotFound(what + ": missing");
  if (v->is_number()) return v->AsDouble();
  if (v->kind == Kind::kNdArray && v->array->size() == 1) {
    LASTCOT_ASSIGN_OR_RETURN(std::vector<double> d, Numbers(v, what, 1));
    return d[0];
  }
  return InvalidData(what + ": is a " + pickle::KindName(v->kind) + ", expected a number");
}

Result<pickle::Document> LoadPickle(const fs::path& path) {
  LASTCOT_ASSIGN_OR_RETURN(std::string bytes, ReadFileToString(path.string()));
  return pickle::Unpickle(bytes);
}

// The per-step observations: rlbench.demo.Demo._observations (or a bare list of them).
Result<std::vector<const Value*>> Observations(const Value& root) {
  const Value* list = root.kind == Kind::kList ? &root : root.Find("_observations");
  if (list == nullptr || list->kind != Kind::kList) {
    return InvalidData(std::string("expected an rlbench Demo with _observations, got a ") +
                       pickle::KindName(root.kind) + (root.text.empty() ? "" : " " + root.text));
  }
  for (size_t i = 0; i < list->items.size(); ++i) {
    const Kind k = list->items[i]->kind;
    if (k != Kind::kObject && k != Kind::kDict) {
      return InvalidData("observation " + std::to_string(i) + " is a " + pickle::KindName(k));
    }
  }
  if (list->items.empty()) return InvalidData("no observations");
  return list->items;
}

// ---- PNG ----

// Width and height from the PNG header (pipeline/image.h); the IEND trailer check catches the most
// common damage (a truncated copy) without decoding the colour image.
Status PngSize(const std::string& png, int32_t* width, int32_t* height) {
  if (png.size() < 8 || png.compare(0, 8, "\x89PNG\r\n\x1a\n", 8) != 0) {
    return DataLoss("not a PNG file");
  }
  LASTCOT_ASSIGN_OR_RETURN(EncodedImageInfo info, InspectEncodedImage(png));
  *width = info.width;
  *height = info.height;
  return Status::Ok();
}

class RlbenchReader : public EpisodeReader {
 public:
  explicit RlbenchReader(RlbenchOptions options) : options_(std::move(options)) {}

  std::string name() const override { return "rlbench"; }
  nlohmann::json EffectiveOptions() const override { return options_.ToJson(); }
  // With missing_frames: drop: steps dropped and episodes that had any (decoded episodes only).
  nlohmann::json Counts() const override {
    if (options_.missing_frames != "drop") return nlohmann::json::object();
    return {{"missing_frames_dropped", missing_dropped_.load()},
            {"episodes_with_missing_frames", episodes_with_missing_.load()}};
  }

  Result<std::vector<std::string>> InputFiles(const std::string& input) const override {
    LASTCOT_ASSIGN_OR_RETURN(std::vector<EpisodeRef> refs, ListEpisodes(input));
    std::set<std::string> files;
    for (const EpisodeRef& ref : refs) {
      std::error_code ec;
      for (fs::recursive_directory_iterator it(ref.dir, ec), end; !ec && it != end;
           it.increment(ec)) {
        if (it->is_regular_file(ec)) files.insert(it->path().string());
      }
      if (ec) return IoError("cannot list " + ref.dir.string() + ": " + ec.message());
      if (!ref.var_dir.empty() && IsFile(ref.var_dir / "variation_descriptions.pkl")) {
        files.insert((ref.var_dir / "variation_descriptions.pkl").string());
      }
    }
    return std::vector<std::string>(files.begin(), files.end());
  }

  Result<std::unique_ptr<ItemCursor>> Open(const std::string& input) const override {
    LASTCOT_ASSIGN_OR_RETURN(std::vector<EpisodeRef> refs, ListEpisodes(input));
    return std::unique_ptr<ItemCursor>(new Cursor(std::move(refs)));
  }

  Result<Episode> Decode(const RawItem& item) const override {
    if (!item.read_status.ok()) return item.read_status;
    LASTCOT_ASSIGN_OR_RETURN(EpisodeRef ref, ResolveEpisodeDir(fs::path(item.source_file)));
    int64_t dropped = 0;
    Result<Episode> ep = DecodeEpisode(ref, &dropped);
    if (!ep.ok()) return ep.status().WithContext("episode " + ref.id());
    LASTCOT_RETURN_IF_ERROR(ep->ValidateStructure());
    missing_dropped_ += dropped;
    if (dropped > 0) ++episodes_with_missing_;
    return ep;
  }

 private:
  class Cursor : public ItemCursor {
   public:
    explicit Cursor(std::vector<EpisodeRef> refs) : refs_(std::move(refs)) {}
    Result<std::optional<RawItem>> Next() override {
      if (next_ >= refs_.size()) return std::optional<RawItem>();
      const EpisodeRef& ref = refs_[next_];
      RawItem item;
      item.ordinal = static_cast<int64_t>(next_++);
      item.source_file = ref.dir.string();
      item.record_index = 0;
      item.episode_hint = ref.id();
      return std::optional<RawItem>(std::move(item));
    }
    int64_t expected_items() const override { return static_cast<int64_t>(refs_.size()); }

   private:
    std::vector<EpisodeRef> refs_;
    size_t next_ = 0;
  };

  // The observations whose PNGs (colour, and depth when read, of every camera) are all present.
  struct Steps {
    std::vector<int64_t> index;              // observation numbers, ascending
    std::map<std::string, int64_t> missing;  // per PNG folder ("front_depth"): files absent
    int64_t dropped = 0;
  };
  Result<Steps> PresentSteps(const fs::path& dir, const std::vector<std::string>& cameras,
                             size_t n) const {
    Steps steps;
    std::string first;
    int64_t first_step = 0;
    for (size_t i = 0; i < n; ++i) {
      const std::string png = std::to_string(i) + ".png";
      std::string absent;
      for (const std::string& cam : cameras) {
        for (const char* kind : {"_rgb", "_depth"}) {
          if (kind == std::string("_depth") && !options_.depth) continue;
          const std::string folder = cam + kind;
          if (IsFile(dir / folder / png)) continue;
          ++steps.missing[folder];
          if (absent.empty()) absent = folder + "/" + png;
        }
      }
      if (absent.empty()) {
        steps.index.push_back(static_cast<int64_t>(i));
      } else if (steps.dropped++ == 0) {
        first = absent;
        first_step = static_cast<int64_t>(i);
      }
    }
    if (steps.dropped == 0) return steps;
    // The wording of formats/rgbd's MissingFramesError: distinct from ingest's "vanished".
    Status st = NotFound("step " + std::to_string(first_step) + ": low_dim_obs.pkl: " + first +
                         " is not in the folder (" + (dir / first).string() + "); " +
                         std::to_string(steps.dropped) + " of the " + std::to_string(n) +
                         " listed steps lack a file (a partial copy?): set "
                         "input.missing_frames: drop to leave such steps out");
    if (options_.missing_frames != "drop") return st;
    if (steps.index.empty()) return st.WithContext("no step left (missing_frames: drop)");
    return steps;
  }

  Result<Episode> DecodeEpisode(const EpisodeRef& ref, int64_t* missing_dropped) const {
    Result<pickle::Document> doc = LoadPickle(ref.dir / "low_dim_obs.pkl");
    if (!doc.ok()) return doc.status().WithContext("low_dim_obs.pkl");
    Result<std::vector<const Value*>> obs_or = Observations(doc->root());
    if (!obs_or.ok()) return obs_or.status().WithContext("low_dim_obs.pkl");
    std::vector<std::string> cameras;
    if (options_.cameras) {
      cameras = *options_.cameras;
    } else {
      for (const std::string& cam : RlbenchCameraNames()) {
        if (IsDir(ref.dir / (cam + "_rgb"))) cameras.push_back(cam);
      }
    }
    LASTCOT_ASSIGN_OR_RETURN(Steps steps, PresentSteps(ref.dir, cameras, obs_or->size()));
    *missing_dropped = steps.dropped;
    std::vector<const Value*> obs;
    for (int64_t i : steps.index) obs.push_back((*obs_or)[i]);

    Episode ep;
    ep.id = ref.id();
    ep.dataset = options_.dataset.value_or(ref.task);
    LASTCOT_ASSIGN_OR_RETURN(ep.instruction, Instruction(ref));
    ep.control_rate_hz = options_.control_rate_hz;
    ep.timestamps_synthetic = true;
    for (int64_t i : steps.index) {  // the observation's number: a dropped step leaves its gap
      ep.timestamps_s.push_back(options_.control_rate_hz > 0 ? i / options_.control_rate_hz
                                                             : static_cast<double>(i));
    }
    LASTCOT_RETURN_IF_ERROR(ReadLowDim(obs, steps.index, &ep));

    for (const std::string& cam : cameras) {
      CameraStream stream;
      LASTCOT_RETURN_IF_ERROR(ReadCamera(ref.dir, cam, obs, steps, &stream));
      ep.cameras.push_back(std::move(stream));
    }
    ep.success = true;
    ep.provenance = Provenance{"rlbench", ref.dir.string(), 0};
    return ep;
  }

  // The first description of variation_descriptions.pkl, else the fallback.
  Result<std::string> Instruction(const EpisodeRef& ref) const {
    for (const fs::path& dir : {ref.dir, ref.var_dir}) {
      const fs::path path = dir / "variation_descriptions.pkl";
      if (dir.empty() || !IsFile(path)) continue;
      Result<pickle::Document> doc = LoadPickle(path);
      if (!doc.ok()) {
        return doc.status().WithContext(dir == ref.dir ? "variation_descriptions.pkl"
                                                       : path.string());
      }
      const Value& root = doc->root();
      if (root.kind == Kind::kList && !root.items.empty() &&
          std::all_of(root.items.begin(), root.items.end(),
                      [](const Value* v) { return v->kind == Kind::kString; })) {
        return root.items[0]->text;
      }
      break;  // present but not descriptions (the RLBench test assets hold an Observation)
    }
    if (options_.instruction) return *options_.instruction;
    std::string text = ref.task;
    std::replace(text.begin(), text.end(), '_', ' ');
    return text;
  }

  // obs[i] is observation number[i] (the numbers name the step in errors).
  Status ReadLowDim(const std::vector<const Value*>& obs, const std::vector<int64_t>& number,
                    Episode* ep) const {
    const int64_t n = static_cast<int64_t>(obs.size());
    std::vector<std::array<double, 7>> pose(n);
    std::vector<std::vector<double>> joints_pos(n), joints_vel(n);
    ep->gripper_open.resize(n);
    const std::vector<std::string>& extra = options_.extra_state;
    const bool needs_joint_positions =
        options_.state == "joint_positions" ||
        std::find(extra.begin(), extra.end(), "joint_positions") != extra.end();
    for (int64_t i = 0; i < n; ++i) {
      Status st = [&]() -> Status {
        LASTCOT_ASSIGN_OR_RETURN(std::vector<double> p,
                                 Numbers(obs[i]->Find("gripper_pose"), "gripper_pose", 7));
        std::copy(p.begin(), p.end(), pose[i].begin());
        if (p[3] == 0 && p[4] == 0 && p[5] == 0 && p[6] == 0) {
          return InvalidData("gripper_pose: the quaternion is zero");
        }
        LASTCOT_ASSIGN_OR_RETURN(ep->gripper_open[i],
                                 Number(obs[i]->Find("gripper_open"), "gripper_open"));
        const size_t joints = i == 0 ? 0 : joints_vel[0].size();
        LASTCOT_ASSIGN_OR_RETURN(
            joints_vel[i], Numbers(obs[i]->Find("joint_velocities"), "joint_velocities", joints));
        if (needs_joint_positions) {
          LASTCOT_ASSIGN_OR_RETURN(joints_pos[i], Numbers(obs[i]->Find("joint_positions"),
                                                          "joint_positions", joints_vel[0].size()));
        }
        return Status::Ok();
      }();
      if (!st.ok())
        return st.WithContext("step " + std::to_string(number[i]) + ": low_dim_obs.pkl");
    }

    auto joint_names = [](size_t count) {
      std::vector<std::string> names;
      for (size_t j = 0; j < count; ++j) names.push_back("joint_" + std::to_string(j));
      return names;
    };
    std::vector<std::array<double, 3>> euler(n);
    for (int64_t i = 0; i < n; ++i) {
      euler[i] = EulerXyzFromQuaternion(pose[i][3], pose[i][4], pose[i][5], pose[i][6]);
      for (double& a : euler[i]) a = WrapToTwoPi(a);
    }
    if (options_.state == "last0") {
      ep->state = NamedMatrix({"x", "y", "z", "euler_x", "euler_y", "euler_z", "gripper_open"}, n);
      for (int64_t i = 0; i < n; ++i) {
        double* r = ep->state.row(i);
        std::copy(pose[i].begin(), pose[i].begin() + 3, r);
        std::copy(euler[i].begin(), euler[i].end(), r + 3);
        r[6] = ep->gripper_open[i];
      }
    } else if (options_.state == "gripper_pose") {
      ep->state = NamedMatrix({"x", "y", "z", "qx", "qy", "qz", "qw", "gripper_open"}, n);
      for (int64_t i = 0; i < n; ++i) {
        std::copy(pose[i].begin(), pose[i].end(), ep->state.row(i));
        ep->state.at(i, 7) = ep->gripper_open[i];
      }
    } else {  // joint_positions
      std::vector<std::string> names = joint_names(joints_pos[0].size());
      names.push_back("gripper_open");
      ep->state = NamedMatrix(names, n);
      for (int64_t i = 0; i < n; ++i) {
        std::copy(joints_pos[i].begin(), joints_pos[i].end(), ep->state.row(i));
        ep->state.at(i, ep->state.cols() - 1) = ep->gripper_open[i];
      }
    }

    // extra_state: more columns after the state's own (gripper_open included), in list order.
    if (!extra.empty()) {
      std::vector<std::string> names = ep->state.names;
      for (const std::string& e : extra) {
        if (e == "gripper_pose") {
          for (const char* c : {"x", "y", "z", "qx", "qy", "qz", "qw"}) names.push_back(c);
        } else {  // joint_positions
          for (const std::string& j : joint_names(joints_pos[0].size())) names.push_back(j);
        }
      }
      NamedMatrix state(names, n);
      for (int64_t i = 0; i < n; ++i) {
        double* r = std::copy(ep->state.row(i), ep->state.row(i) + ep->state.cols(), state.row(i));
        for (const std::string& e : extra) {
          if (e == "gripper_pose") {
            r = std::copy(pose[i].begin(), pose[i].end(), r);
          } else {
            r = std::copy(joints_pos[i].begin(), joints_pos[i].end(), r);
          }
        }
      }
      ep->state = std::move(state);
    }

    // LaST0's step action: translation delta to the next step, the next absolute orientation and
    // gripper; the last step stays where it is.
    ep->action =
        NamedMatrix({"dx", "dy", "dz", "euler_x", "euler_y", "euler_z", "gripper_open"}, n);
    for (int64_t i = 0; i < n; ++i) {
      const int64_t next = std::min(i + 1, n - 1);
      double* r = ep->action.row(i);
      for (int k = 0; k < 3; ++k) r[k] = pose[next][k] - pose[i][k];
      std::copy(euler[next].begin(), euler[next].end(), r + 3);
      r[6] = ep->gripper_open[next];
    }

    ep->joint_velocities = NamedMatrix(joint_names(joints_vel[0].size()), n);
    for (int64_t i = 0; i < n; ++i) {
      std::copy(joints_vel[i].begin(), joints_vel[i].end(), ep->joint_velocities.row(i));
    }
    return Status::Ok();
  }

  // obs[i] is observation steps.index[i], whose PNGs are named by that number.
  Status ReadCamera(const fs::path& dir, const std::string& cam,
                    const std::vector<const Value*>& obs, const Steps& steps,
                    CameraStream* s) const {
    const int64_t n = static_cast<int64_t>(obs.size());
    s->name = cam;
    s->source_key = cam + "_rgb";
    s->rgb_encoding = "png";
    for (int64_t i = 0; i < n; ++i) {
      const std::string png = std::to_string(steps.index[i]) + ".png";
      Status st = [&]() -> Status {
        // Camera parameters of this step (misc of the observation).
        const Value* misc = obs[i]->Find("misc");
        if (misc == nullptr || misc->kind != Kind::kDict)
          return NotFound("low_dim_obs.pkl: no misc dict");
        auto key = [&](const char* what) { return cam + "_camera_" + what; };
        auto misc_error = [&](Status st2) { return st2.WithContext("low_dim_obs.pkl: misc"); };
        Result<double> near = Number(misc->Find(key("near")), "'" + key("near") + "'");
        if (!near.ok()) return misc_error(near.status());
        Result<double> far = Number(misc->Find(key("far")), "'" + key("far") + "'");
        if (!far.ok()) return misc_error(far.status());
        Result<std::vector<double>> k =
            Numbers(misc->Find(key("intrinsics")), "'" + key("intrinsics") + "'", 9);
        if (!k.ok()) return misc_error(k.status());
        Result<std::vector<double>> x =
            Numbers(misc->Find(key("extrinsics")), "'" + key("extrinsics") + "'", 16);
        if (!x.ok()) return misc_error(x.status());
        s->near_m.push_back(*near);
        s->far_m.push_back(*far);
        s->intrinsics.emplace_back();
        std::copy(k->begin(), k->end(), s->intrinsics.back().begin());
        s->world_from_camera.emplace_back();
        std::copy(x->begin(), x->end(), s->world_from_camera.back().begin());

        // Colour: kept encoded.
        const std::string rgb_name = cam + "_rgb/" + png;
        LASTCOT_ASSIGN_OR_RETURN(std::string rgb, ReadPng(dir, rgb_name));
        int32_t w = 0, h = 0;
        LASTCOT_RETURN_IF_ERROR(PngSize(rgb, &w, &h).WithContext(rgb_name));
        LASTCOT_RETURN_IF_ERROR(SameSize(rgb_name, w, h, &s->width, &s->height));
        s->rgb.push_back(std::move(rgb));

        if (options_.depth) {
          const std::string depth_name = cam + "_depth/" + png;
          LASTCOT_ASSIGN_OR_RETURN(std::string bytes, ReadPng(dir, depth_name));
          Result<cv::Mat> img = DecodePackedDepth(bytes);
          if (!img.ok()) return img.status().WithContext(depth_name);
          LASTCOT_RETURN_IF_ERROR(
              SameSize(depth_name, img->cols, img->rows, &s->depth_width, &s->depth_height));
          s->depth_m.push_back(DepthMetres(*img, *near, *far));
        }
        return Status::Ok();
      }();
      if (!st.ok()) return st.WithContext("step " + std::to_string(steps.index[i]));
    }
    const int64_t listed = steps.dropped + n;
    for (const std::string& folder : {cam + "_rgb", cam + "_depth"}) {
      if (folder == cam + "_depth" && !options_.depth) continue;
      auto absent = steps.missing.find(folder);
      LASTCOT_RETURN_IF_ERROR(
          CheckPngCount(dir, folder, listed, absent == steps.missing.end() ? 0 : absent->second));
    }
    return Status::Ok();
  }

  static Result<std::string> ReadPng(const fs::path& dir, const std::string& name) {
    // PresentSteps found it a moment ago.
    if (!IsFile(dir / name)) return NotFound(name + ": vanished while it was read");
    Result<std::string> bytes = ReadFileToString((dir / name).string());
    if (!bytes.ok()) return bytes.status().WithContext(name);
    return bytes;
  }

  static Status SameSize(const std::string& name, int32_t w, int32_t h, int32_t* width,
                         int32_t* height) {
    if (*width == 0) {
      *width = w;
      *height = h;
    } else if (w != *width || h != *height) {
      return InvalidData(name + ": " + std::to_string(w) + "x" + std::to_string(h) +
                         ", earlier steps are " + std::to_string(*width) + "x" +
                         std::to_string(*height));
    }
    return Status::Ok();
  }

  static Result<cv::Mat> DecodePackedDepth(const std::string& bytes) {
    int32_t w = 0, h = 0;
    LASTCOT_RETURN_IF_ERROR(PngSize(bytes, &w, &h));
    LASTCOT_ASSIGN_OR_RETURN(cv::Mat img, DecodeImage(bytes, cv::IMREAD_UNCHANGED));
    if (img.depth() != CV_8U || (img.channels() != 3 && img.channels() != 4)) {
      return InvalidData("expected an 8-bit RGB packed-depth PNG, got " +
                         std::to_string(img.channels()) + " channel(s) of " +
                         (img.depth() == CV_16U ? "16" : "non-8") + "-bit");
    }
    return img;
  }

  // OpenCV gives B, G, R(, A); R is the high byte.
  static std::vector<float> DepthMetres(const cv::Mat& img, double near, double far) {
    std::vector<float> out(static_cast<size_t>(img.rows) * img.cols);
    const int ch = img.channels();
    for (int r = 0; r < img.rows; ++r) {
      const uint8_t* p = img.ptr<uint8_t>(r);
      for (int c = 0; c < img.cols; ++c, p += ch) {
        const double d = (p[2] * 65536.0 + p[1] * 256.0 + p[0]) / kDepthScale;
        out[static_cast<size_t>(r) * img.cols + c] = static_cast<float>(near + d * (far - near));
      }
    }
    return out;
  }

  // Every kept step's PNG was found and `absent` of the n listed ones are not there; more
  // numbered PNGs than that means the folder and low_dim_obs.pkl disagree.
  static Status CheckPngCount(const fs::path& dir, const std::string& folder, int64_t n,
                              int64_t absent) {
    int64_t count = 0;
    std::error_code ec;
    for (fs::directory_iterator it(dir / folder, ec), end; !ec && it != end; it.increment(ec)) {
      if (NumberIn(it->path().filename().string(), "", ".png")) ++count;
    }
    if (ec) return IoError(folder + ": cannot list: " + ec.message());
    if (count != n - absent) {
      return InvalidData(folder + ": " + std::to_string(count) + " PNGs for " + std::to_string(n) +
                         " observations in low_dim_obs.pkl" +
                         (absent > 0 ? " (" + std::to_string(absent) + " of them absent)" : ""));
    }
    return Status::Ok();
  }

  RlbenchOptions options_;
  mutable std::atomic<int64_t> missing_dropped_{0};
  mutable std::atomic<int64_t> episodes_with_missing_{0};
};

}  // namespace

const std::vector<std::string>& RlbenchCameraNames() {
  static const std::vector<std::string> kNames = {"front", "left_shoulder", "right_shoulder",
                                                  "overhead", "wrist"};
  return kNames;
}

Result<RlbenchOptions> RlbenchOptions::FromJson(const nlohmann::json& j) {
  const std::string where = "rlbench options";
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(j,
                                         {"dataset", "cameras", "depth", "state", "control_rate_hz",
                                          "extra_state", "instruction", "missing_frames",
                                          "format", "path"},
                                         where));
  RlbenchOptions o;
  auto optional_string = [&](const char* key, std::optional<std::string>* out) -> Status {
    if (!j.is_object() || !j.contains(key) || j.at(key).is_null()) return Status::Ok();
    std::string v;
    LASTCOT_RETURN_IF_ERROR(GetOptional(j, key, &v, where));
    *out = v;
    return Status::Ok();
  };
  LASTCOT_RETURN_IF_ERROR(optional_string("dataset", &o.dataset));
  LASTCOT_RETURN_IF_ERROR(optional_string("instruction", &o.instruction));
  if (j.is_object() && j.contains("cameras") && !j.at("cameras").is_null()) {
    std::vector<std::string> cams;
    LASTCOT_RETURN_IF_ERROR(GetOptional(j, "cameras", &cams, where));
    o.cameras = cams;
  }
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "depth", &o.depth, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "state", &o.state, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "control_rate_hz", &o.control_rate_hz, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "missing_frames", &o.missing_frames, where));
  if (o.missing_frames != "error" && o.missing_frames != "drop") {
    return InvalidArgument(where + ": missing_frames: '" + o.missing_frames +
                           "' is not one of error, drop");
  }

  if (o.dataset && o.dataset->empty())
    return InvalidArgument(where + ": dataset: must not be empty");
  if (o.state != "last0" && o.state != "gripper_pose" && o.state != "joint_positions") {
    return InvalidArgument(where + ": state: '" + o.state +
                           "' is not one of last0, gripper_pose, joint_positions");
  }
  if (j.is_object() && j.contains("extra_state") && !j.at("extra_state").is_null()) {
    LASTCOT_RETURN_IF_ERROR(GetOptional(j, "extra_state", &o.extra_state, where));
  }
  for (size_t i = 0; i < o.extra_state.size(); ++i) {
    const std::string& e = o.extra_state[i];
    if (e != "gripper_pose" && e != "joint_positions") {
      return InvalidArgument(where + ": extra_state: '" + e +
                             "' is not one of gripper_pose, joint_positions");
    }
    if (std::find(o.extra_state.begin(), o.extra_state.begin() + i, e) !=
        o.extra_state.begin() + i) {
      return InvalidArgument(where + ": extra_state: '" + e + "' is listed twice");
    }
    // The same quantity twice, or x, y, z twice (last0 has them too): column names would repeat.
    if (e == o.state || (e == "gripper_pose" && o.state == "last0")) {
      return InvalidArgument(where + ": extra_state: '" + e + "' repeats columns of state: " +
                             o.state + " (x, y, z / the joints would appear twice)");
    }
  }
  if (!std::isfinite(o.control_rate_hz) || o.control_rate_hz < 0) {
    return InvalidArgument(where + ": control_rate_hz: must be >= 0 (0 = unknown)");
  }
  if (o.cameras) {
    const auto& known = RlbenchCameraNames();
    for (size_t i = 0; i < o.cameras->size(); ++i) {
      const std::string& c = (*o.cameras)[i];
      if (std::find(known.begin(), known.end(), c) == known.end()) {
        return InvalidArgument(where + ": cameras: '" + c +
                               "' is not an RLBench camera (front, left_shoulder, right_shoulder, "
                               "overhead, wrist)");
      }
      if (std::find(o.cameras->begin(), o.cameras->begin() + i, c) != o.cameras->begin() + i) {
        return InvalidArgument(where + ": cameras: '" + c + "' is listed twice");
      }
    }
  }
  return o;
}

nlohmann::json RlbenchOptions::ToJson() const {
  nlohmann::json j;
  j["dataset"] = dataset ? nlohmann::json(*dataset) : nlohmann::json(nullptr);
  j["cameras"] = cameras ? nlohmann::json(*cameras) : nlohmann::json(nullptr);
  j["depth"] = depth;
  j["state"] = state;
  j["extra_state"] = extra_state;
  j["control_rate_hz"] = control_rate_hz;
  j["instruction"] = instruction ? nlohmann::json(*instruction) : nlohmann::json(nullptr);
  j["missing_frames"] = missing_frames;
  return j;
}

ReaderRegistration RlbenchReaderRegistration() {
  return ReaderRegistration{
      "rlbench",
      "RLBench demos: <task>/variation<V>/episodes/episode<E>/ with low_dim_obs.pkl and per-camera "
      "PNGs",
      Sniff, [](const nlohmann::json& options) -> Result<std::unique_ptr<EpisodeReader>> {
        LASTCOT_ASSIGN_OR_RETURN(RlbenchOptions o, RlbenchOptions::FromJson(options));
        return std::unique_ptr<EpisodeReader>(new RlbenchReader(std::move(o)));
      }};
}

}  // namespace lastcot
