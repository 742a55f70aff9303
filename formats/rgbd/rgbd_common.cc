#include "formats/rgbd/rgbd_common.h"

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <opencv2/imgcodecs.hpp>
#include <set>
#include <utility>

#include "pipeline/files.h"
#include "pipeline/image.h"
#include "pipeline/json_util.h"

namespace lastcot::rgbd {

namespace {

fs::path Normalised(const std::string& input) {
  fs::path p = fs::absolute(fs::path(input)).lexically_normal();
  if (p.filename().empty()) p = p.parent_path();  // trailing slash
  return p;
}

}  // namespace

// ---- options ----

const std::vector<std::string>& CommonOptions::Keys() {
  static const std::vector<std::string> kKeys = {
      "dataset",           "camera",           "instruction",      "state",  "intrinsics",
      "world_from_camera", "color_from_depth", "color_intrinsics", "format", "path",
      "missing_frames"};
  return kKeys;
}

Result<std::optional<std::string>> OptionalString(const nlohmann::json& j, const char* key,
                                                  const std::string& where) {
  if (!j.is_object() || !j.contains(key) || j.at(key).is_null()) {
    return std::optional<std::string>();
  }
  if (!j.at(key).is_string()) return InvalidArgument(where + "." + key + ": expected a string");
  std::string v = j.at(key).get<std::string>();
  if (v.empty()) return InvalidArgument(where + "." + key + ": must not be empty");
  return std::optional<std::string>(std::move(v));
}

Status CheckPositiveFinite(double v, const std::string& what) {
  if (!std::isfinite(v) || v <= 0) return InvalidArgument(what + ": must be a positive number");
  return Status::Ok();
}

Result<Mat3> IntrinsicsFromJson(const nlohmann::json& v, const std::string& what) {
  if (!v.is_object()) return InvalidArgument(what + ": expected a mapping {fx, fy, cx, cy}");
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(v, {"fx", "fy", "cx", "cy"}, what));
  double f[4];
  const char* names[4] = {"fx", "fy", "cx", "cy"};
  for (int i = 0; i < 4; ++i) {
    if (!v.contains(names[i]) || !v.at(names[i]).is_number()) {
      return InvalidArgument(what + "." + names[i] + ": missing or not a number");
    }
    f[i] = v.at(names[i]).get<double>();
    if (!std::isfinite(f[i])) return InvalidArgument(what + "." + names[i] + ": not finite");
  }
  if (f[0] == 0 || f[1] == 0) return InvalidArgument(what + ": fx and fy must not be 0");
  return PinholeK(f[0], f[1], f[2], f[3]);
}

nlohmann::json IntrinsicsToJson(const Mat3& k) {
  return nlohmann::json{{"fx", k[0]}, {"fy", k[4]}, {"cx", k[2]}, {"cy", k[5]}};
}

Result<Mat4> Matrix4FromJson(const nlohmann::json& v, const std::string& what) {
  std::vector<double> flat;
  auto number = [&](const nlohmann::json& x) -> Status {
    if (!x.is_number()) return InvalidArgument(what + ": has a non-number element");
    flat.push_back(x.get<double>());
    return Status::Ok();
  };
  if (!v.is_array()) return InvalidArgument(what + ": expected 4 rows of 4 numbers or 16 numbers");
  if (v.size() == 4 && v[0].is_array()) {
    for (const auto& row : v) {
      if (!row.is_array() || row.size() != 4) {
        return InvalidArgument(what + ": expected 4 rows of 4 numbers");
      }
      for (const auto& x : row) LASTCOT_RETURN_IF_ERROR(number(x));
    }
  } else if (v.size() == 16) {
    for (const auto& x : v) LASTCOT_RETURN_IF_ERROR(number(x));
  } else {
    return InvalidArgument(what + ": expected 4 rows of 4 numbers or 16 numbers");
  }
  Mat4 m;
  std::copy(flat.begin(), flat.end(), m.begin());
  Status rigid = CheckRigid(m);
  if (!rigid.ok()) return InvalidArgument(what + ": " + rigid.message());
  return m;
}

nlohmann::json Matrix4ToJson(const Mat4& m) {
  nlohmann::json rows = nlohmann::json::array();
  for (int r = 0; r < 4; ++r) rows.push_back({m[r * 4], m[r * 4 + 1], m[r * 4 + 2], m[r * 4 + 3]});
  return rows;
}

Result<CommonOptions> CommonOptions::FromJson(const nlohmann::json& j, const std::string& where) {
  CommonOptions o;
  LASTCOT_ASSIGN_OR_RETURN(o.dataset, OptionalString(j, "dataset", where));
  LASTCOT_ASSIGN_OR_RETURN(o.instruction, OptionalString(j, "instruction", where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "camera", &o.camera, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "state", &o.state, where));
  if (o.camera.empty()) return InvalidArgument(where + ".camera: must not be empty");
  if (o.state != "camera_pose" && o.state != "timestamp") {
    return InvalidArgument(where + ".state: '" + o.state +
                           "' is not one of camera_pose, timestamp");
  }
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "missing_frames", &o.missing_frames, where));
  if (o.missing_frames != "error" && o.missing_frames != "drop") {
    return InvalidArgument(where + ".missing_frames: '" + o.missing_frames +
                           "' is not one of error, drop");
  }
  auto present = [&](const char* key) {
    return j.is_object() && j.contains(key) && !j.at(key).is_null();
  };
  if (present("intrinsics")) {
    LASTCOT_ASSIGN_OR_RETURN(o.intrinsics,
                             IntrinsicsFromJson(j.at("intrinsics"), where + ".intrinsics"));
  }
  if (present("color_intrinsics")) {
    LASTCOT_ASSIGN_OR_RETURN(
        o.color_intrinsics, IntrinsicsFromJson(j.at("color_intrinsics"), where + ".color_intrinsics"));
  }
  if (present("world_from_camera")) {
    LASTCOT_ASSIGN_OR_RETURN(
        o.world_from_camera, Matrix4FromJson(j.at("world_from_camera"), where + ".world_from_camera"));
  }
  if (present("color_from_depth")) {
    LASTCOT_ASSIGN_OR_RETURN(
        o.color_from_depth, Matrix4FromJson(j.at("color_from_depth"), where + ".color_from_depth"));
  }
  if (o.color_intrinsics && !o.color_from_depth) {
    return InvalidArgument(where +
                           ".color_intrinsics: only meaningful with color_from_depth (colour not "
                           "registered to depth); registered colour uses the depth intrinsics");
  }
  return o;
}

void CommonOptions::AddToJson(nlohmann::json* j) const {
  auto opt = [](const std::optional<std::string>& s) {
    return s ? nlohmann::json(*s) : nlohmann::json(nullptr);
  };
  (*j)["dataset"] = opt(dataset);
  (*j)["camera"] = camera;
  (*j)["instruction"] = opt(instruction);
  (*j)["state"] = state;
  (*j)["intrinsics"] = intrinsics ? IntrinsicsToJson(*intrinsics) : nlohmann::json(nullptr);
  (*j)["world_from_camera"] =
      world_from_camera ? Matrix4ToJson(*world_from_camera) : nlohmann::json(nullptr);
  (*j)["color_from_depth"] =
      color_from_depth ? Matrix4ToJson(*color_from_depth) : nlohmann::json(nullptr);
  (*j)["color_intrinsics"] =
      color_intrinsics ? IntrinsicsToJson(*color_intrinsics) : nlohmann::json(nullptr);
  (*j)["missing_frames"] = missing_frames;
}

// ---- folders ----

bool IsDir(const fs::path& p) {
  std::error_code ec;
  return fs::is_directory(p, ec);
}
bool IsFile(const fs::path& p) {
  std::error_code ec;
  return fs::is_regular_file(p, ec);
}

Result<std::vector<fs::path>> FilesIn(const fs::path& dir) {
  std::vector<fs::path> out;
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    if (IsFile(it->path())) out.push_back(it->path());
  }
  if (ec) return IoError("cannot list " + dir.string() + ": " + ec.message());
  std::sort(out.begin(), out.end());
  return out;
}

Result<fs::path> FileInFolder(const fs::path& dir, const std::string& name,
                              const std::string& what) {
  const fs::path rel = fs::path(name).lexically_normal();
  if (name.empty() || rel.is_absolute() || rel.empty() || *rel.begin() == "..") {
    return InvalidData(what + ": '" + name + "' is not a path inside the folder");
  }
  return dir / rel;
}

Status MissingFramesError(const fs::path& dir, int64_t step, const ListedFile& first,
                          int64_t missing, int64_t total) {
  std::string where = first.index;
  if (first.line > 0) where += ": line " + std::to_string(first.line);
  const std::string full = (dir / first.file).lexically_normal().string();
  return NotFound("step " + std::to_string(step) + ": " + where + ": " + first.file +
                  " is not in the folder (" + full + "); " + std::to_string(missing) + " of the " +
                  std::to_string(total) +
                  " listed steps lack a file (a partial copy?): set input.missing_frames: drop to "
                  "leave such steps out");
}

Result<std::vector<fs::path>> EpisodeFolders(const std::string& input,
                                             const std::function<bool(const fs::path&)>& is_episode,
                                             const std::string& layout) {
  const fs::path root = Normalised(input);
  if (!IsDir(root)) return NotFound(input + ": not a folder");
  if (is_episode(root)) return std::vector<fs::path>{root};
  std::vector<fs::path> out;
  std::error_code ec;
  for (fs::directory_iterator it(root, ec), end; !ec && it != end; it.increment(ec)) {
    if (IsDir(it->path()) && is_episode(it->path())) out.push_back(it->path());
  }
  if (ec) return IoError("cannot list " + root.string() + ": " + ec.message());
  if (out.empty()) {
    return NotFound(input + ": no episode folder (expected " + layout +
                    " in it or in its sub-folders)");
  }
  std::sort(out.begin(), out.end());
  return out;
}

bool SniffFolders(const std::string& input,
                  const std::function<bool(const fs::path&)>& is_episode) {
  const fs::path root = Normalised(input);
  if (!IsDir(root)) return false;
  if (is_episode(root)) return true;
  std::error_code ec;
  for (fs::directory_iterator it(root, ec), end; !ec && it != end; it.increment(ec)) {
    if (IsDir(it->path()) && is_episode(it->path())) return true;
  }
  return false;
}

// ---- text ----

Result<std::vector<TextLine>> ReadTextLines(const fs::path& path, bool commas) {
  LASTCOT_ASSIGN_OR_RETURN(std::string text, ReadFileToString(path.string()));
  std::vector<TextLine> out;
  int64_t line_no = 0;
  size_t pos = 0;
  while (pos < text.size()) {
    size_t end = text.find('\n', pos);
    if (end == std::string::npos) end = text.size();
    std::string line = text.substr(pos, end - pos);
    pos = end + 1;
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    TextLine tl;
    tl.line = line_no;
    std::string field;
    auto flush = [&] {
      if (!field.empty()) tl.fields.push_back(std::move(field));
      field.clear();
    };
    for (char c : line) {
      if (c == ' ' || c == '\t' || c == '\v' || c == '\f' || (commas && c == ',')) {
        flush();
      } else {
        field.push_back(c);
      }
    }
    flush();
    if (tl.fields.empty() || tl.fields[0][0] == '#') continue;
    out.push_back(std::move(tl));
  }
  return out;
}

Result<double> ParseDouble(const std::string& s, const std::string& what) {
  if (s.empty()) return InvalidData(what + ": empty number");
  errno = 0;
  char* end = nullptr;
  const double v = std::strtod(s.c_str(), &end);
  if (end != s.c_str() + s.size() || errno == ERANGE || !std::isfinite(v)) {
    return InvalidData(what + ": '" + s + "' is not a finite number");
  }
  return v;
}

Result<int64_t> ParseInt(const std::string& s, const std::string& what) {
  if (s.empty()) return InvalidData(what + ": empty number");
  errno = 0;
  char* end = nullptr;
  const long long v = std::strtoll(s.c_str(), &end, 10);
  if (end != s.c_str() + s.size() || errno == ERANGE) {
    return InvalidData(what + ": '" + s + "' is not an integer");
  }
  return static_cast<int64_t>(v);
}

// ---- images ----

Result<cv::Mat> DecodeDepth16(const std::string& bytes) {
  if (bytes.empty()) return DataLoss("empty file");
  LASTCOT_ASSIGN_OR_RETURN(cv::Mat img, DecodeImage(bytes, cv::IMREAD_UNCHANGED));
  if (img.depth() != CV_16U || img.channels() != 1) {
    return InvalidData("expected a 16-bit single-channel depth image, got " +
                       std::to_string(img.channels()) + " channel(s) of " +
                       (img.depth() == CV_8U ? "8-bit" : img.depth() == CV_16U ? "16-bit" : "other") +
                       " data");
  }
  return img;
}

std::vector<float> DepthDivided(const cv::Mat& raw16, double units_per_metre) {
  std::vector<float> out(static_cast<size_t>(raw16.rows) * raw16.cols);
  for (int r = 0; r < raw16.rows; ++r) {
    const uint16_t* p = raw16.ptr<uint16_t>(r);
    float* o = out.data() + static_cast<size_t>(r) * raw16.cols;
    for (int c = 0; c < raw16.cols; ++c) o[c] = static_cast<float>(p[c] / units_per_metre);
  }
  return out;
}

std::vector<float> DepthMultiplied(const cv::Mat& raw16, double factor) {
  std::vector<float> out(static_cast<size_t>(raw16.rows) * raw16.cols);
  for (int r = 0; r < raw16.rows; ++r) {
    const uint16_t* p = raw16.ptr<uint16_t>(r);
    float* o = out.data() + static_cast<size_t>(r) * raw16.cols;
    for (int c = 0; c < raw16.cols; ++c) o[c] = static_cast<float>(p[c] * factor);
  }
  return out;
}

// ---- poses ----


Result<Mat4> PoseFromQuaternion(double tx, double ty, double tz, double qx, double qy, double qz,
                                double qw) {
  const double n = std::sqrt(qx * qx + qy * qy + qz * qz + qw * qw);
  if (!(n > 1e-12) || !std::isfinite(n)) return InvalidData("quaternion is zero or not finite");
  const double x = qx / n, y = qy / n, z = qz / n, w = qw / n;
  return Mat4{1 - 2 * (y * y + z * z), 2 * (x * y - z * w),     2 * (x * z + y * w),     tx,
              2 * (x * y + z * w),     1 - 2 * (x * x + z * z), 2 * (y * z - x * w),     ty,
              2 * (x * z - y * w),     2 * (y * z + x * w),     1 - 2 * (x * x + y * y), tz,
              0,                       0,                       0,                       1};
}

std::array<double, 4> QuaternionFromPose(const Mat4& t) {
  const double r00 = t[0], r01 = t[1], r02 = t[2];
  const double r10 = t[4], r11 = t[5], r12 = t[6];
  const double r20 = t[8], r21 = t[9], r22 = t[10];
  double x, y, z, w;
  const double tr = r00 + r11 + r22;
  if (tr > 0) {
    const double s = std::sqrt(tr + 1.0) * 2;
    w = s / 4;
    x = (r21 - r12) / s;
    y = (r02 - r20) / s;
    z = (r10 - r01) / s;
  } else if (r00 > r11 && r00 > r22) {
    const double s = std::sqrt(1.0 + r00 - r11 - r22) * 2;
    w = (r21 - r12) / s;
    x = s / 4;
    y = (r01 + r10) / s;
    z = (r02 + r20) / s;
  } else if (r11 > r22) {
    const double s = std::sqrt(1.0 + r11 - r00 - r22) * 2;
    w = (r02 - r20) / s;
    x = (r01 + r10) / s;
    y = s / 4;
    z = (r12 + r21) / s;
  } else {
    const double s = std::sqrt(1.0 + r22 - r00 - r11) * 2;
    w = (r10 - r01) / s;
    x = (r02 + r20) / s;
    y = (r12 + r21) / s;
    z = s / 4;
  }
  const double n = std::sqrt(x * x + y * y + z * z + w * w);
  const double sign = w < 0 ? -1.0 : 1.0;
  return {sign * x / n + 0.0, sign * y / n + 0.0, sign * z / n + 0.0, sign * w / n + 0.0};
}

Mat3 PinholeK(double fx, double fy, double cx, double cy) {
  return Mat3{fx, 0, cx, 0, fy, cy, 0, 0, 1};
}

// ---- episode ----

Status CheckRegisteredSize(const CommonOptions& options, int32_t rgb_w, int32_t rgb_h,
                           int32_t depth_w, int32_t depth_h, const std::string& rgb_name,
                           const std::string& depth_name) {
  if (options.color_from_depth || (rgb_w == depth_w && rgb_h == depth_h)) return Status::Ok();
  return InvalidData(rgb_name + " is " + std::to_string(rgb_w) + "x" + std::to_string(rgb_h) +
                     " but " + depth_name + " is " + std::to_string(depth_w) + "x" +
                     std::to_string(depth_h) +
                     ", and there is no registration data (colour of another size cannot be "
                     "registered to depth pixel by pixel; give input.color_from_depth and "
                     "input.color_intrinsics if the sensors differ)");
}

Status SameSize(const std::string& name, int32_t w, int32_t h, int32_t* width, int32_t* height) {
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

Result<Episode> FinishEpisode(const std::string& format, const fs::path& dir,
                              const CommonOptions& options, FolderFrames frames) {
  const int64_t n = static_cast<int64_t>(frames.timestamps_s.size());
  if (n == 0) return InvalidData("no frames");
  Episode ep;
  ep.id = format + "/" + dir.filename().string();
  ep.dataset = options.dataset.value_or(dir.filename().string());
  ep.instruction = options.instruction.value_or("");
  ep.control_rate_hz = frames.control_rate_hz;
  ep.timestamps_s = std::move(frames.timestamps_s);
  ep.timestamps_synthetic = frames.timestamps_synthetic;
  for (int64_t i = 1; i < n; ++i) {
    if (ep.timestamps_s[i] < ep.timestamps_s[i - 1]) {
      return InvalidData("step " + std::to_string(i) + ": timestamp " +
                         std::to_string(ep.timestamps_s[i]) + " is before the previous step's " +
                         std::to_string(ep.timestamps_s[i - 1]));
    }
  }
  CameraStream& cam = frames.camera;
  cam.name = options.camera;

  // Poses: the folder's own, or the recipe's static pose; never both.
  if (options.world_from_camera) {
    if (frames.has_poses) {
      return InvalidArgument("input.world_from_camera is set but the folder has its own poses (" +
                             frames.pose_source + "); remove one of them");
    }
    cam.world_from_camera.assign(n, *options.world_from_camera);
  }
  // Colour registration.
  if (options.color_from_depth && !cam.rgb.empty()) {
    if (cam.color_intrinsics.empty()) {
      if (!options.color_intrinsics) {
        return InvalidArgument(
            "input.color_from_depth is set but there are no colour intrinsics: give "
            "input.color_intrinsics");
      }
      cam.color_intrinsics.assign(n, *options.color_intrinsics);
    } else if (options.color_intrinsics) {
      cam.color_intrinsics.assign(n, *options.color_intrinsics);
    }
    cam.color_from_depth.assign(n, *options.color_from_depth);
  }

  if (options.state == "camera_pose") {
    if (cam.world_from_camera.empty()) {
      return InvalidArgument(
          "state camera_pose needs camera poses, and this folder has none (" +
          frames.no_pose_hint +
          "); set input.state: timestamp for a 1-d state time_s, or input.world_from_camera for a "
          "static camera");
    }
    ep.state = NamedMatrix({"cam_x", "cam_y", "cam_z", "cam_qx", "cam_qy", "cam_qz", "cam_qw"}, n);
    for (int64_t i = 0; i < n; ++i) {
      const Mat4& t = cam.world_from_camera[i];
      const std::array<double, 4> q = QuaternionFromPose(t);
      double* r = ep.state.row(i);
      r[0] = t[3];
      r[1] = t[7];
      r[2] = t[11];
      std::copy(q.begin(), q.end(), r + 3);
    }
  } else {
    ep.state = NamedMatrix({"time_s"}, n);
    for (int64_t i = 0; i < n; ++i) ep.state.at(i, 0) = ep.timestamps_s[i] - ep.timestamps_s[0];
  }
  ep.cameras.push_back(std::move(cam));
  ep.provenance = Provenance{format, dir.string(), 0};
  return ep;
}

// ---- reader skeleton ----

namespace {

class FolderCursor : public ItemCursor {
 public:
  FolderCursor(std::vector<fs::path> dirs, std::vector<std::string> ids)
      : dirs_(std::move(dirs)), ids_(std::move(ids)) {}
  Result<std::optional<RawItem>> Next() override {
    if (next_ >= dirs_.size()) return std::optional<RawItem>();
    RawItem item;
    item.ordinal = static_cast<int64_t>(next_);
    item.source_file = dirs_[next_].string();
    item.record_index = 0;
    item.episode_hint = ids_[next_];
    ++next_;
    return std::optional<RawItem>(std::move(item));
  }
  int64_t expected_items() const override { return static_cast<int64_t>(dirs_.size()); }

 private:
  std::vector<fs::path> dirs_;
  std::vector<std::string> ids_;
  size_t next_ = 0;
};

}  // namespace

std::string FolderReader::EpisodeId(const fs::path& dir) const {
  return name() + "/" + dir.filename().string();
}

Result<std::vector<std::string>> FolderReader::InputFiles(const std::string& input) const {
  LASTCOT_ASSIGN_OR_RETURN(
      std::vector<fs::path> dirs,
      EpisodeFolders(input, [this](const fs::path& d) { return IsEpisodeFolder(d); },
                     LayoutDescription()));
  std::set<std::string> files;
  for (const fs::path& dir : dirs) {
    Result<std::vector<std::string>> f = FilesOf(dir);
    if (f.ok()) {
      files.insert(f->begin(), f->end());
      continue;
    }
    // Decode() fails this episode with the same error; its fingerprint is everything the folder
    // holds now, so that mending the folder (or its index) re-runs ingest.
    std::error_code ec;
    for (fs::recursive_directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
      if (IsFile(it->path())) files.insert(it->path().string());
    }
    if (ec) return IoError("cannot list " + dir.string() + ": " + ec.message());
  }
  return std::vector<std::string>(files.begin(), files.end());
}

Result<std::unique_ptr<ItemCursor>> FolderReader::Open(const std::string& input) const {
  LASTCOT_ASSIGN_OR_RETURN(
      std::vector<fs::path> dirs,
      EpisodeFolders(input, [this](const fs::path& d) { return IsEpisodeFolder(d); },
                     LayoutDescription()));
  std::vector<std::string> ids;
  for (const fs::path& d : dirs) ids.push_back(EpisodeId(d));
  return std::unique_ptr<ItemCursor>(new FolderCursor(std::move(dirs), std::move(ids)));
}

Result<Episode> FolderReader::Decode(const RawItem& item) const {
  if (!item.read_status.ok()) return item.read_status;
  const fs::path dir(item.source_file);
  int64_t dropped = 0;
  Result<Episode> ep = DecodeFolder(dir, &dropped);
  if (!ep.ok()) return ep.status().WithContext("episode " + EpisodeId(dir));
  LASTCOT_RETURN_IF_ERROR(ep->ValidateStructure());
  missing_dropped_ += dropped;
  if (dropped > 0) ++episodes_with_missing_;
  return ep;
}

nlohmann::json FolderReader::Counts() const {
  if (!Common().drop_missing_frames()) return nlohmann::json::object();
  return {{"missing_frames_dropped", missing_dropped_.load()},
          {"episodes_with_missing_frames", episodes_with_missing_.load()}};
}

}  // namespace lastcot::rgbd
