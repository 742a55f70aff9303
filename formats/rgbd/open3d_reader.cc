#include "formats/rgbd/open3d_reader.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <memory>
#include <set>
#include <utility>

#include "pipeline/files.h"
#include "pipeline/json_util.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;

struct FramePair {
  std::string depth;  // relative to the folder
  std::string color;
  int64_t line = 0;   // of the match file; 0 when the listings were paired
  int64_t index = 0;  // position in the listed sequence (timestamps, poses)
};

struct Plan {
  std::vector<std::string> text_files;  // relative names
  std::vector<FramePair> frames;        // both files present
  std::string match_file;  // "" when the listings were paired
  std::optional<std::string> intrinsics_file;
  std::vector<Mat4> poses;  // per listed frame (FramePair::index)
  std::string trajectory_file;
  int64_t listed = 0;           // frames of the listed sequence
  bool paired_by_name = false;  // no match file: color/ and depth/ names paired
  int64_t missing_dropped = 0;  // listed frames left out (missing_frames: drop)
};

std::string Stem(const std::string& rel) { return fs::path(rel).stem().string(); }

std::string Lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

bool HasExtension(const fs::path& p, std::initializer_list<const char*> exts) {
  const std::string e = Lower(p.extension().string());
  for (const char* x : exts) {
    if (e == x) return true;
  }
  return false;
}

// Auto (nullopt) = `fallback` when present; "" = none; else the file, which must exist.
Result<std::string> OptionalFile(const fs::path& dir, const std::optional<std::string>& option,
                                 const std::string& fallback, const std::string& key) {
  if (!option) return rgbd::IsFile(dir / fallback) ? fallback : std::string();
  if (option->empty()) return std::string();
  LASTCOT_ASSIGN_OR_RETURN(fs::path p, rgbd::FileInFolder(dir, *option, key));
  if (!rgbd::IsFile(p)) return NotFound(*option + ": missing (" + key + ")");
  return *option;
}

Result<std::vector<Mat4>> ReadTrajectoryLog(const fs::path& dir, const std::string& name) {
  Result<std::vector<rgbd::TextLine>> lines = rgbd::ReadTextLines(dir / name, false);
  if (!lines.ok()) return lines.status().WithContext(name);
  std::vector<Mat4> out;
  const std::vector<rgbd::TextLine>& l = *lines;
  for (size_t i = 0; i < l.size(); i += 5) {
    const std::string where = name + ": line " + std::to_string(l[i].line);
    if (l[i].fields.size() != 3) {
      return InvalidData(where + ": expected the metadata line 'id id frame', got " +
                         std::to_string(l[i].fields.size()) + " fields");
    }
    int64_t meta[3];
    for (int k = 0; k < 3; ++k) {
      LASTCOT_ASSIGN_OR_RETURN(meta[k], rgbd::ParseInt(l[i].fields[k], where + ": metadata"));
    }
    const int64_t entry = static_cast<int64_t>(out.size());
    if (meta[2] != entry + 1) {
      return InvalidData(where + ": entry " + std::to_string(entry) + " is for frame number " +
                         std::to_string(meta[2]) + ", expected " + std::to_string(entry + 1) +
                         " (Redwood .log: the third number is the frame number, from 1)");
    }
    if (i + 4 >= l.size()) {
      return InvalidData(where + ": entry " + std::to_string(entry) +
                         " is cut short (a metadata line and 4 matrix rows per frame)");
    }
    Mat4 m;
    for (int r = 0; r < 4; ++r) {
      const rgbd::TextLine& row = l[i + 1 + r];
      const std::string rw = name + ": line " + std::to_string(row.line);
      if (row.fields.size() != 4) {
        return InvalidData(rw + ": expected 4 numbers, got " + std::to_string(row.fields.size()));
      }
      for (int c = 0; c < 4; ++c) {
        LASTCOT_ASSIGN_OR_RETURN(m[r * 4 + c], rgbd::ParseDouble(row.fields[c], rw));
      }
    }
    Status rigid = rgbd::CheckRigid(m);
    if (!rigid.ok()) return rigid.WithContext(where + ": frame " + std::to_string(entry));
    out.push_back(m);
  }
  if (out.empty()) return InvalidData(name + ": holds no poses");
  return out;
}

class Open3dReader : public rgbd::FolderReader {
 public:
  explicit Open3dReader(Open3dOptions options) : options_(std::move(options)) {}

  std::string name() const override { return "open3d_rgbd"; }
  nlohmann::json EffectiveOptions() const override { return options_.ToJson(); }

  static bool IsOpen3dFolder(const fs::path& dir) {
    return rgbd::IsDir(dir / "color") && rgbd::IsDir(dir / "depth");
  }

 protected:
  bool IsEpisodeFolder(const fs::path& dir) const override { return IsOpen3dFolder(dir); }
  const rgbd::CommonOptions& Common() const override { return options_.common; }
  std::string LayoutDescription() const override {
    return "an Open3D RGB-D folder with color/ and depth/";
  }

  Result<std::vector<std::string>> FilesOf(const fs::path& dir) const override {
    LASTCOT_ASSIGN_OR_RETURN(Plan plan, MakePlan(dir));
    std::vector<std::string> files;
    for (const std::string& f : plan.text_files) files.push_back((dir / f).string());
    for (const FramePair& f : plan.frames) {
      files.push_back((dir / f.color).lexically_normal().string());
      files.push_back((dir / f.depth).lexically_normal().string());
    }
    return files;
  }

  Result<Episode> DecodeFolder(const fs::path& dir, int64_t* missing_dropped) const override {
    LASTCOT_ASSIGN_OR_RETURN(Plan plan, MakePlan(dir));
    *missing_dropped = plan.missing_dropped;
    Mat3 k{};
    int32_t json_w = 0, json_h = 0;
    if (options_.common.intrinsics) {
      k = *options_.common.intrinsics;
    } else {
      const std::string& name = *plan.intrinsics_file;
      Result<std::string> text = ReadFileToString((dir / name).string());
      if (!text.ok()) return text.status().WithContext(name);
      LASTCOT_RETURN_IF_ERROR(ParseOpen3dIntrinsicJson(*text, &k, &json_w, &json_h).WithContext(name));
    }
    const int64_t n = static_cast<int64_t>(plan.frames.size());
    rgbd::FolderFrames frames;
    frames.camera.source_key = "color+depth";
    frames.has_poses = !plan.poses.empty();
    frames.pose_source = plan.trajectory_file;
    frames.no_pose_hint = "no trajectory.log";
    frames.timestamps_synthetic = true;
    frames.control_rate_hz = options_.control_rate_hz;
    CameraStream& cam = frames.camera;
    for (int64_t i = 0; i < n; ++i) {
      const FramePair& f = plan.frames[i];
      Status st = [&]() -> Status {
        // Paths checked and files found by MakePlan a moment ago.
        const fs::path color_path = (dir / f.color).lexically_normal();
        const fs::path depth_path = (dir / f.depth).lexically_normal();
        if (!rgbd::IsFile(color_path)) return NotFound(f.color + ": vanished while it was read");
        Result<std::string> rgb = ReadFileToString(color_path.string());
        if (!rgb.ok()) return rgb.status().WithContext(f.color);
        Result<rgbd::EncodedImageInfo> info = rgbd::InspectEncodedImage(*rgb);
        if (!info.ok()) return info.status().WithContext(f.color);
        if (cam.rgb_encoding.empty()) cam.rgb_encoding = info->encoding;
        if (info->encoding != cam.rgb_encoding) {
          return InvalidData(f.color + ": is " + info->encoding + ", earlier steps are " +
                             cam.rgb_encoding);
        }
        LASTCOT_RETURN_IF_ERROR(
            rgbd::SameSize(f.color, info->width, info->height, &cam.width, &cam.height));

        if (!rgbd::IsFile(depth_path)) return NotFound(f.depth + ": vanished while it was read");
        Result<std::string> bytes = ReadFileToString(depth_path.string());
        if (!bytes.ok()) return bytes.status().WithContext(f.depth);
        Result<cv::Mat> raw = rgbd::DecodeDepth16(*bytes);
        if (!raw.ok()) {
          return raw.status().WithContext(
              f.depth + (plan.match_file.empty()
                             ? std::string()
                             : " (first column of " + plan.match_file + ", the depth image)"));
        }
        LASTCOT_RETURN_IF_ERROR(
            rgbd::SameSize(f.depth, raw->cols, raw->rows, &cam.depth_width, &cam.depth_height));
        if (json_w != 0 && (json_w != raw->cols || json_h != raw->rows)) {
          return InvalidData(f.depth + ": is " + std::to_string(raw->cols) + "x" +
                             std::to_string(raw->rows) + " but " + *plan.intrinsics_file +
                             " declares " + std::to_string(json_w) + "x" + std::to_string(json_h));
        }
        LASTCOT_RETURN_IF_ERROR(rgbd::CheckRegisteredSize(options_.common, info->width,
                                                          info->height, raw->cols, raw->rows,
                                                          f.color, f.depth));
        cam.rgb.push_back(std::move(rgb).value());
        cam.depth_m.push_back(rgbd::DepthDivided(*raw, options_.depth_scale));
        cam.intrinsics.push_back(k);
        if (frames.has_poses) cam.world_from_camera.push_back(plan.poses[f.index]);
        // The listed position, so that a dropped frame leaves its gap in time.
        frames.timestamps_s.push_back(options_.control_rate_hz > 0
                                          ? static_cast<double>(f.index) / options_.control_rate_hz
                                          : static_cast<double>(f.index));
        return Status::Ok();
      }();
      if (!st.ok()) return st.WithContext("step " + std::to_string(i));
    }
    return rgbd::FinishEpisode(name(), dir, options_.common, std::move(frames));
  }

 private:
  Result<Plan> MakePlan(const fs::path& dir) const {
    Plan plan;
    // Frames.
    LASTCOT_ASSIGN_OR_RETURN(std::string match,
                             OptionalFile(dir, options_.match, "rgbd.match", "input.match"));
    if (!match.empty()) {
      plan.match_file = match;
      plan.text_files.push_back(match);
      Result<std::vector<rgbd::TextLine>> lines = rgbd::ReadTextLines(dir / match, false);
      if (!lines.ok()) return lines.status().WithContext(match);
      for (const rgbd::TextLine& l : *lines) {
        if (l.fields.size() != 2) {
          return InvalidData(match + ": line " + std::to_string(l.line) +
                             ": expected 'depth_file colour_file', got " +
                             std::to_string(l.fields.size()) + " fields");
        }
        plan.frames.push_back(
            FramePair{l.fields[0], l.fields[1], l.line, static_cast<int64_t>(plan.frames.size())});
      }
      if (plan.frames.empty()) return InvalidData(match + ": lists no frames");
      plan.listed = static_cast<int64_t>(plan.frames.size());
    } else {
      LASTCOT_ASSIGN_OR_RETURN(std::vector<fs::path> colors, rgbd::FilesIn(dir / "color"));
      LASTCOT_ASSIGN_OR_RETURN(std::vector<fs::path> depths, rgbd::FilesIn(dir / "depth"));
      std::vector<std::string> c, d;
      for (const fs::path& p : colors) {
        if (HasExtension(p, {".jpg", ".jpeg", ".png"})) c.push_back("color/" + p.filename().string());
      }
      for (const fs::path& p : depths) {
        if (HasExtension(p, {".png"})) d.push_back("depth/" + p.filename().string());
      }
      if (c.empty() && d.empty()) return InvalidData("color/ and depth/ hold no images");
      if (SharesAName(c, d)) {
        LASTCOT_RETURN_IF_ERROR(PairByName(c, d, &plan));
      } else if (c.size() == d.size()) {
        for (size_t i = 0; i < c.size(); ++i) {
          plan.frames.push_back(FramePair{d[i], c[i], 0, static_cast<int64_t>(i)});
        }
        plan.listed = static_cast<int64_t>(c.size());
      } else {
        return InvalidData("color/ has " + std::to_string(c.size()) + " images and depth/ has " +
                           std::to_string(d.size()) +
                           " and no file name in common; without a match file (rgbd.match) they "
                           "are then paired by position and must agree");
      }
    }

    // Intrinsics.
    if (!options_.common.intrinsics) {
      if (options_.intrinsics_file) {
        LASTCOT_ASSIGN_OR_RETURN(fs::path p, rgbd::FileInFolder(dir, *options_.intrinsics_file,
                                                                "input.intrinsics_file"));
        if (!rgbd::IsFile(p)) {
          return NotFound(*options_.intrinsics_file + ": missing (input.intrinsics_file)");
        }
        plan.intrinsics_file = *options_.intrinsics_file;
      } else {
        LASTCOT_ASSIGN_OR_RETURN(std::vector<fs::path> files, rgbd::FilesIn(dir));
        std::vector<std::string> json;
        for (const fs::path& p : files) {
          if (HasExtension(p, {".json"})) json.push_back(p.filename().string());
        }
        if (json.empty()) {
          return NotFound(
              "no camera intrinsics: the folder has no PinholeCameraIntrinsic *.json; give "
              "input.intrinsics {fx, fy, cx, cy} or input.intrinsics_file");
        }
        if (json.size() > 1) {
          std::string list;
          for (const std::string& s : json) list += (list.empty() ? "" : ", ") + s;
          return InvalidArgument("several *.json files (" + list +
                                 "): name the camera intrinsics with input.intrinsics_file");
        }
        plan.intrinsics_file = json[0];
      }
      plan.text_files.push_back(*plan.intrinsics_file);
    }

    // Poses.
    LASTCOT_ASSIGN_OR_RETURN(plan.trajectory_file, OptionalFile(dir, options_.trajectory,
                                                                "trajectory.log", "input.trajectory"));
    if (!plan.trajectory_file.empty()) {
      plan.text_files.push_back(plan.trajectory_file);
      LASTCOT_ASSIGN_OR_RETURN(plan.poses, ReadTrajectoryLog(dir, plan.trajectory_file));
      if (static_cast<int64_t>(plan.poses.size()) != plan.listed) {
        return InvalidData(plan.trajectory_file + ": has " + std::to_string(plan.poses.size()) +
                           " poses for " + std::to_string(plan.listed) + " frames");
      }
    }
    LASTCOT_RETURN_IF_ERROR(KeepPresentFrames(dir, &plan));
    std::sort(plan.text_files.begin(), plan.text_files.end());
    return plan;
  }

  // Listings with a naming scheme in common (color/00001.jpg, depth/00001.png) pair by name
  // (stem); otherwise by position, as Open3D does. For a complete folder the two agree.
  static bool SharesAName(const std::vector<std::string>& c, const std::vector<std::string>& d) {
    std::set<std::string> stems;
    for (const std::string& f : c) stems.insert(Stem(f));
    for (const std::string& f : d) {
      if (stems.count(Stem(f)) > 0) return true;
    }
    return false;
  }

  // Every name of either listing is a frame of the sequence, in name order (its place gives its
  // pose and time); a name one listing lacks is a missing frame file, which KeepPresentFrames
  // reports or drops. The absent colour file is named with the other colour files' extension.
  static Status PairByName(const std::vector<std::string>& c, const std::vector<std::string>& d,
                           Plan* plan) {
    std::map<std::string, std::pair<std::string, std::string>> by_stem;  // stem -> (colour, depth)
    for (const std::string& f : c) {
      auto [it, fresh] = by_stem.emplace(Stem(f), std::pair{f, std::string()});
      if (!fresh) return InvalidData(it->second.first + " and " + f + " have the same name");
    }
    for (const std::string& f : d) {
      std::string& slot = by_stem[Stem(f)].second;
      if (!slot.empty()) return InvalidData(slot + " and " + f + " have the same name");
      slot = f;
    }
    const std::string color_ext = c.empty() ? ".jpg" : fs::path(c[0]).extension().string();
    int64_t index = 0;
    for (const auto& [stem, files] : by_stem) {
      plan->frames.push_back(
          FramePair{files.second.empty() ? "depth/" + stem + ".png" : files.second,
                    files.first.empty() ? "color/" + stem + color_ext : files.first, 0, index++});
    }
    plan->listed = index;
    plan->paired_by_name = true;
    return Status::Ok();
  }

  // The listed frames whose colour and depth files are both present; a frame with a file missing
  // is an error naming the match file's line, or left out (missing_frames: drop) with its pose.
  Status KeepPresentFrames(const fs::path& dir, Plan* plan) const {
    std::vector<FramePair> kept;
    std::optional<rgbd::ListedFile> first;
    int64_t first_step = 0, missing = 0;
    const std::string index = !plan->match_file.empty() ? plan->match_file
                              : plan->paired_by_name    ? "color/ and depth/ (paired by name)"
                                                        : "color/ and depth/ (paired by position)";
    for (size_t i = 0; i < plan->frames.size(); ++i) {
      const FramePair& f = plan->frames[i];
      std::optional<rgbd::ListedFile> absent;
      for (const auto& [file, what] :
           {std::pair{&f.color, "colour file"}, std::pair{&f.depth, "depth file"}}) {
        Result<fs::path> path = rgbd::FileInFolder(dir, *file, what);
        if (!path.ok()) return path.status().WithContext("step " + std::to_string(i));
        if (!absent && !rgbd::IsFile(*path)) absent = rgbd::ListedFile{index, f.line, *file};
      }
      if (!absent) {
        kept.push_back(f);
      } else if (missing++ == 0) {
        first = absent;
        first_step = static_cast<int64_t>(i);
      }
    }
    if (missing == 0) return Status::Ok();
    const int64_t total = static_cast<int64_t>(plan->frames.size());
    Status st = rgbd::MissingFramesError(dir, first_step, *first, missing, total);
    if (!options_.common.drop_missing_frames()) return st;
    if (kept.empty()) return st.WithContext("no step left (missing_frames: drop)");
    plan->missing_dropped += missing;
    plan->frames = std::move(kept);
    return Status::Ok();
  }

  Open3dOptions options_;
};

}  // namespace

Status ParseOpen3dIntrinsicJson(const std::string& text, Mat3* k, int32_t* width, int32_t* height) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(text);
  } catch (const std::exception& e) {
    return InvalidData(std::string("not valid JSON: ") + e.what());
  }
  if (!j.is_object() || !j.contains("intrinsic_matrix")) {
    return InvalidData("not an Open3D PinholeCameraIntrinsic (no intrinsic_matrix)");
  }
  const nlohmann::json& m = j.at("intrinsic_matrix");
  if (!m.is_array() || m.size() != 9) return InvalidData("intrinsic_matrix: expected 9 numbers");
  double c[9];
  for (int i = 0; i < 9; ++i) {
    if (!m[i].is_number()) return InvalidData("intrinsic_matrix: has a non-number element");
    c[i] = m[i].get<double>();
    if (!std::isfinite(c[i])) return InvalidData("intrinsic_matrix: has a non-finite element");
  }
  // Column-major storage: element (r, col) is c[col * 3 + r].
  for (int r = 0; r < 3; ++r) {
    for (int col = 0; col < 3; ++col) (*k)[r * 3 + col] = c[col * 3 + r];
  }
  if ((*k)[6] != 0 || (*k)[7] != 0 || (*k)[8] != 1) {
    return InvalidData(
        "intrinsic_matrix: last row is not 0 0 1 when read column-major (Open3D's order); a "
        "row-major matrix here would give cx, cy, 1");
  }
  if ((*k)[0] == 0 || (*k)[4] == 0 || (*k)[3] != 0) {
    return InvalidData("intrinsic_matrix: not a pinhole K (zero focal length or a nonzero K[1][0])");
  }
  *width = 0;
  *height = 0;
  for (const char* key : {"width", "height"}) {
    if (!j.contains(key) || !j.at(key).is_number_integer() || j.at(key).get<int64_t>() <= 0 ||
        j.at(key).get<int64_t>() > 1 << 20) {
      return InvalidData(std::string(key) + ": missing or not a positive integer");
    }
  }
  *width = j.at("width").get<int32_t>();
  *height = j.at("height").get<int32_t>();
  return Status::Ok();
}

Result<Open3dOptions> Open3dOptions::FromJson(const nlohmann::json& j) {
  const std::string where = "open3d_rgbd options";
  std::vector<std::string> known = rgbd::CommonOptions::Keys();
  for (const char* k : {"depth_scale", "intrinsics_file", "trajectory", "match", "control_rate_hz"}) {
    known.push_back(k);
  }
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(j, known, where));
  Open3dOptions o;
  LASTCOT_ASSIGN_OR_RETURN(o.common, rgbd::CommonOptions::FromJson(j, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "depth_scale", &o.depth_scale, where));
  LASTCOT_ASSIGN_OR_RETURN(o.intrinsics_file, rgbd::OptionalString(j, "intrinsics_file", where));
  auto file_or_false = [&](const char* key, std::optional<std::string>* out) -> Status {
    if (!j.is_object() || !j.contains(key) || j.at(key).is_null()) return Status::Ok();
    const nlohmann::json& v = j.at(key);
    if (v.is_boolean() && !v.get<bool>()) {
      *out = std::string();
    } else if (v.is_string() && !v.get<std::string>().empty()) {
      *out = v.get<std::string>();
    } else {
      return InvalidArgument(where + "." + key + ": expected null, false or a file name");
    }
    return Status::Ok();
  };
  LASTCOT_RETURN_IF_ERROR(file_or_false("trajectory", &o.trajectory));
  LASTCOT_RETURN_IF_ERROR(file_or_false("match", &o.match));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "control_rate_hz", &o.control_rate_hz, where));
  LASTCOT_RETURN_IF_ERROR(rgbd::CheckPositiveFinite(o.depth_scale, where + ".depth_scale"));
  if (!std::isfinite(o.control_rate_hz) || o.control_rate_hz < 0) {
    return InvalidArgument(where + ".control_rate_hz: must be >= 0 (0 = unknown)");
  }
  return o;
}

nlohmann::json Open3dOptions::ToJson() const {
  nlohmann::json j;
  common.AddToJson(&j);
  auto file = [](const std::optional<std::string>& f) {
    if (!f) return nlohmann::json(nullptr);
    if (f->empty()) return nlohmann::json(false);
    return nlohmann::json(*f);
  };
  j["depth_scale"] = depth_scale;
  j["intrinsics_file"] = intrinsics_file ? nlohmann::json(*intrinsics_file) : nlohmann::json(nullptr);
  j["trajectory"] = file(trajectory);
  j["match"] = file(match);
  j["control_rate_hz"] = control_rate_hz;
  return j;
}

ReaderRegistration Open3dReaderRegistration() {
  return ReaderRegistration{
      "open3d_rgbd",
      "Open3D RGB-D folders: color/, depth/ (16-bit PNG, 1000 per metre), PinholeCameraIntrinsic "
      "JSON, trajectory.log, rgbd.match",
      [](const std::string& input) {
        return rgbd::SniffFolders(input, [](const fs::path& d) {
          return Open3dReader::IsOpen3dFolder(d);
        });
      },
      [](const nlohmann::json& options) -> Result<std::unique_ptr<EpisodeReader>> {
        LASTCOT_ASSIGN_OR_RETURN(Open3dOptions o, Open3dOptions::FromJson(options));
        return std::unique_ptr<EpisodeReader>(new Open3dReader(std::move(o)));
      }};
}

}  // namespace lastcot
