#include "formats/rgbd/tum_reader.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>
#include <tuple>
#include <utility>

#include "pipeline/files.h"
#include "pipeline/json_util.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;

std::string Time(double t) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%.6f", t);
  return buf;
}

struct Frame {
  double t = 0;
  std::string file;
  int64_t line = 0;
};

struct PoseSample {
  double t = 0;
  std::array<double, 3> p{};
  std::array<double, 4> q{};  // x, y, z, w; normalised
  int64_t line = 0;
};

// What Decode reads, worked out from the text files and which frame files exist.
struct Plan {
  std::vector<std::string> text_files;         // relative names
  std::vector<std::pair<Frame, Frame>> steps;  // (rgb, depth), both files present
  std::vector<Mat4> poses;                     // per step when groundtruth is used
  bool has_poses = false;
  std::string pose_source;
  int64_t missing_dropped = 0;  // listed steps left out (missing_frames: drop)
};

// "timestamp filename" lists (rgb.txt / depth.txt), sorted by timestamp.
Result<std::vector<Frame>> ReadFrameList(const fs::path& dir, const std::string& name) {
  if (!rgbd::IsFile(dir / name)) return NotFound(name + ": missing");
  Result<std::vector<rgbd::TextLine>> lines = rgbd::ReadTextLines(dir / name, true);
  if (!lines.ok()) return lines.status().WithContext(name);
  std::vector<Frame> out;
  for (const rgbd::TextLine& l : *lines) {
    const std::string where = name + ": line " + std::to_string(l.line);
    if (l.fields.size() != 2) {
      return InvalidData(where + ": expected 'timestamp filename', got " +
                         std::to_string(l.fields.size()) + " fields");
    }
    LASTCOT_ASSIGN_OR_RETURN(double t, rgbd::ParseDouble(l.fields[0], where + ": timestamp"));
    out.push_back(Frame{t, l.fields[1], l.line});
  }
  if (out.empty()) return InvalidData(name + ": lists no frames");
  std::stable_sort(out.begin(), out.end(), [](const Frame& a, const Frame& b) { return a.t < b.t; });
  for (size_t i = 1; i < out.size(); ++i) {
    if (out[i].t == out[i - 1].t) {
      return InvalidData(name + ": lines " + std::to_string(out[i - 1].line) + " and " +
                         std::to_string(out[i].line) + " have the same timestamp " +
                         Time(out[i].t));
    }
  }
  return out;
}

// "rgb_ts rgb_file depth_ts depth_file" (or depth first), in file order, which must follow the
// colour timestamps.
Result<std::vector<std::pair<Frame, Frame>>> ReadAssociations(const fs::path& dir,
                                                              const std::string& name,
                                                              bool rgb_first) {
  if (!rgbd::IsFile(dir / name)) return NotFound(name + ": missing (input.associations)");
  Result<std::vector<rgbd::TextLine>> lines = rgbd::ReadTextLines(dir / name, true);
  if (!lines.ok()) return lines.status().WithContext(name);
  std::vector<std::pair<Frame, Frame>> out;
  for (const rgbd::TextLine& l : *lines) {
    const std::string where = name + ": line " + std::to_string(l.line);
    if (l.fields.size() != 4) {
      return InvalidData(where + ": expected '" +
                         std::string(rgb_first ? "rgb_timestamp rgb_file depth_timestamp depth_file"
                                               : "depth_timestamp depth_file rgb_timestamp rgb_file") +
                         "', got " + std::to_string(l.fields.size()) + " fields");
    }
    LASTCOT_ASSIGN_OR_RETURN(double t0, rgbd::ParseDouble(l.fields[0], where + ": timestamp"));
    LASTCOT_ASSIGN_OR_RETURN(double t1, rgbd::ParseDouble(l.fields[2], where + ": timestamp"));
    Frame a{t0, l.fields[1], l.line}, b{t1, l.fields[3], l.line};
    out.emplace_back(rgb_first ? a : b, rgb_first ? b : a);
    if (out.size() > 1 && out.back().first.t < out[out.size() - 2].first.t) {
      return InvalidData(where + ": colour timestamp " + Time(out.back().first.t) +
                         " is before the previous line's " + Time(out[out.size() - 2].first.t) +
                         " (associations must be in time order)");
    }
  }
  if (out.empty()) return InvalidData(name + ": lists no associations");
  return out;
}

Result<std::vector<PoseSample>> ReadGroundtruth(const fs::path& dir, const std::string& name) {
  if (!rgbd::IsFile(dir / name)) return NotFound(name + ": missing (input.groundtruth)");
  Result<std::vector<rgbd::TextLine>> lines = rgbd::ReadTextLines(dir / name, true);
  if (!lines.ok()) return lines.status().WithContext(name);
  std::vector<PoseSample> out;
  for (const rgbd::TextLine& l : *lines) {
    const std::string where = name + ": line " + std::to_string(l.line);
    if (l.fields.size() != 8) {
      return InvalidData(where + ": expected 'timestamp tx ty tz qx qy qz qw', got " +
                         std::to_string(l.fields.size()) + " fields");
    }
    double v[8];
    for (int i = 0; i < 8; ++i) {
      LASTCOT_ASSIGN_OR_RETURN(v[i], rgbd::ParseDouble(l.fields[i], where));
    }
    const double n = std::sqrt(v[4] * v[4] + v[5] * v[5] + v[6] * v[6] + v[7] * v[7]);
    if (!(n > 1e-12)) return InvalidData(where + ": the quaternion is zero");
    out.push_back(PoseSample{v[0], {v[1], v[2], v[3]}, {v[4] / n, v[5] / n, v[6] / n, v[7] / n},
                             l.line});
  }
  if (out.empty()) return InvalidData(name + ": lists no poses");
  std::stable_sort(out.begin(), out.end(),
                   [](const PoseSample& a, const PoseSample& b) { return a.t < b.t; });
  for (size_t i = 1; i < out.size(); ++i) {
    if (out[i].t == out[i - 1].t) {
      return InvalidData(name + ": lines " + std::to_string(out[i - 1].line) + " and " +
                         std::to_string(out[i].line) + " have the same timestamp " +
                         Time(out[i].t));
    }
  }
  return out;
}

std::array<double, 4> Slerp(std::array<double, 4> a, std::array<double, 4> b, double u) {
  const double dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
  if (dot < 0) {  // q and -q are the same rotation: take the short way
    for (double& x : b) x = -x;
  }
  // The angle between them, accurate for small angles too: theta = 2 atan2(|a - b|, |a + b|).
  double diff = 0, sum = 0;
  for (int i = 0; i < 4; ++i) {
    diff += (a[i] - b[i]) * (a[i] - b[i]);
    sum += (a[i] + b[i]) * (a[i] + b[i]);
  }
  const double theta = 2 * std::atan2(std::sqrt(diff), std::sqrt(sum));
  std::array<double, 4> out;
  if (theta < 1e-9) {  // (nearly) the same rotation
    for (int i = 0; i < 4; ++i) out[i] = a[i] + u * (b[i] - a[i]);
  } else {
    const double s = std::sin(theta);
    const double wa = std::sin((1 - u) * theta) / s, wb = std::sin(u * theta) / s;
    for (int i = 0; i < 4; ++i) out[i] = wa * a[i] + wb * b[i];
  }
  const double n = std::sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2] + out[3] * out[3]);
  for (double& x : out) x /= n;
  return out;
}

// The pose at time t, or nullopt when none is within the tolerance.
std::optional<PoseSample> PoseAt(const std::vector<PoseSample>& gt, double t,
                                 const TumOptions& o) {
  const double tol = o.pose_tolerance_s;
  auto upper = std::lower_bound(gt.begin(), gt.end(), t,
                                [](const PoseSample& s, double v) { return s.t < v; });
  // upper: first sample with s.t >= t.
  if (upper != gt.end() && upper->t == t) return *upper;
  const PoseSample* before = upper == gt.begin() ? nullptr : &*(upper - 1);
  const PoseSample* after = upper == gt.end() ? nullptr : &*upper;
  const bool before_ok = before != nullptr && t - before->t <= tol;
  const bool after_ok = after != nullptr && after->t - t <= tol;
  if (o.pose_interpolation == "nearest" || before == nullptr || after == nullptr) {
    if (before_ok && after_ok) return (t - before->t <= after->t - t) ? *before : *after;
    if (before_ok) return *before;
    if (after_ok) return *after;
    return std::nullopt;
  }
  if (!before_ok || !after_ok) return std::nullopt;
  const double u = (t - before->t) / (after->t - before->t);
  PoseSample s;
  s.t = t;
  for (int i = 0; i < 3; ++i) s.p[i] = before->p[i] + u * (after->p[i] - before->p[i]);
  s.q = Slerp(before->q, after->q, u);
  return s;
}

class TumReader : public rgbd::FolderReader {
 public:
  explicit TumReader(TumOptions options) : options_(std::move(options)) {}

  std::string name() const override { return "tum"; }
  nlohmann::json EffectiveOptions() const override { return options_.ToJson(); }

 protected:
  bool IsEpisodeFolder(const fs::path& dir) const override { return IsTumFolder(dir); }
  const rgbd::CommonOptions& Common() const override { return options_.common; }
  std::string LayoutDescription() const override {
    return "a TUM RGB-D sequence folder with rgb.txt and depth.txt";
  }

  Result<std::vector<std::string>> FilesOf(const fs::path& dir) const override {
    LASTCOT_ASSIGN_OR_RETURN(Plan plan, MakePlan(dir));
    std::vector<std::string> files;
    for (const std::string& f : plan.text_files) files.push_back((dir / f).string());
    for (const auto& [rgb, depth] : plan.steps) {
      files.push_back((dir / rgb.file).lexically_normal().string());
      files.push_back((dir / depth.file).lexically_normal().string());
    }
    return files;
  }

  Result<Episode> DecodeFolder(const fs::path& dir, int64_t* missing_dropped) const override {
    LASTCOT_ASSIGN_OR_RETURN(Plan plan, MakePlan(dir));
    *missing_dropped = plan.missing_dropped;
    const Mat3 k = options_.common.intrinsics.value_or(TumDefaultIntrinsics());
    rgbd::FolderFrames frames;
    frames.camera.source_key = "rgb.txt+depth.txt";
    frames.has_poses = plan.has_poses;
    frames.pose_source = plan.pose_source;
    frames.no_pose_hint = "no groundtruth.txt";
    CameraStream& cam = frames.camera;
    for (size_t i = 0; i < plan.steps.size(); ++i) {
      const auto& [rgb, depth] = plan.steps[i];
      Status st = [&]() -> Status {
        // Paths checked and files found by MakePlan a moment ago.
        const fs::path rgb_path = (dir / rgb.file).lexically_normal();
        const fs::path depth_path = (dir / depth.file).lexically_normal();
        if (!rgbd::IsFile(rgb_path)) return NotFound(rgb.file + ": vanished while it was read");
        Result<std::string> rgb_bytes = ReadFileToString(rgb_path.string());
        if (!rgb_bytes.ok()) return rgb_bytes.status().WithContext(rgb.file);
        Result<rgbd::EncodedImageInfo> info = rgbd::InspectEncodedImage(*rgb_bytes);
        if (!info.ok()) return info.status().WithContext(rgb.file);
        if (cam.rgb_encoding.empty()) cam.rgb_encoding = info->encoding;
        if (info->encoding != cam.rgb_encoding) {
          return InvalidData(rgb.file + ": is " + info->encoding + ", earlier steps are " +
                             cam.rgb_encoding);
        }
        LASTCOT_RETURN_IF_ERROR(
            rgbd::SameSize(rgb.file, info->width, info->height, &cam.width, &cam.height));

        if (!rgbd::IsFile(depth_path)) {
          return NotFound(depth.file + ": vanished while it was read");
        }
        Result<std::string> depth_bytes = ReadFileToString(depth_path.string());
        if (!depth_bytes.ok()) return depth_bytes.status().WithContext(depth.file);
        Result<cv::Mat> raw = rgbd::DecodeDepth16(*depth_bytes);
        if (!raw.ok()) return raw.status().WithContext(depth.file);
        LASTCOT_RETURN_IF_ERROR(rgbd::SameSize(depth.file, raw->cols, raw->rows,
                                               &cam.depth_width, &cam.depth_height));
        LASTCOT_RETURN_IF_ERROR(rgbd::CheckRegisteredSize(options_.common, info->width,
                                                          info->height, raw->cols, raw->rows,
                                                          rgb.file, depth.file));
        cam.rgb.push_back(std::move(rgb_bytes).value());
        cam.depth_m.push_back(rgbd::DepthDivided(*raw, options_.depth_scale));
        cam.intrinsics.push_back(k);
        if (plan.has_poses) cam.world_from_camera.push_back(plan.poses[i]);
        frames.timestamps_s.push_back(rgb.t);
        return Status::Ok();
      }();
      if (!st.ok()) return st.WithContext("step " + std::to_string(i));
    }
    return rgbd::FinishEpisode(name(), dir, options_.common, std::move(frames));
  }

 private:
  // The associated steps whose colour and depth files are both in the folder. Association
  // happens first, on the lists as written (what associate.py computes for the complete
  // sequence); a step with either file missing is then an error naming its index line, or, with
  // missing_frames: drop, left out whole (its partner is not re-associated).
  Status KeepPresentFrames(const fs::path& dir, const std::string& assoc_file,
                           std::vector<std::pair<Frame, Frame>>* steps, int64_t* dropped) const {
    std::vector<std::pair<Frame, Frame>> kept;
    std::optional<rgbd::ListedFile> first;
    int64_t first_step = 0, missing = 0;
    for (size_t i = 0; i < steps->size(); ++i) {
      const auto& [rgb, depth] = (*steps)[i];
      std::optional<rgbd::ListedFile> absent;
      for (const auto& [f, list, what] : {std::tuple{&rgb, "rgb.txt", "colour file"},
                                          std::tuple{&depth, "depth.txt", "depth file"}}) {
        Result<fs::path> path = rgbd::FileInFolder(dir, f->file, what);
        if (!path.ok()) return path.status().WithContext("step " + std::to_string(i));
        if (!absent && !rgbd::IsFile(*path)) {
          absent = rgbd::ListedFile{assoc_file.empty() ? list : assoc_file, f->line, f->file};
        }
      }
      if (!absent) {
        kept.push_back((*steps)[i]);
        continue;
      }
      if (missing++ == 0) {
        first = absent;
        first_step = static_cast<int64_t>(i);
      }
    }
    const int64_t total = static_cast<int64_t>(steps->size());
    if (missing == 0) return Status::Ok();
    Status st = rgbd::MissingFramesError(dir, first_step, *first, missing, total);
    if (!options_.common.drop_missing_frames()) return st;
    if (kept.empty()) return st.WithContext("no step left (missing_frames: drop)");
    *dropped = missing;
    *steps = std::move(kept);
    return Status::Ok();
  }

  static bool IsTumFolder(const fs::path& dir) {
    return rgbd::IsFile(dir / "rgb.txt") && rgbd::IsFile(dir / "depth.txt");
  }

  Result<Plan> MakePlan(const fs::path& dir) const {
    Plan plan;
    // Associations.
    std::string assoc_file;
    if (!options_.associations) {
      if (rgbd::IsFile(dir / "associations.txt")) assoc_file = "associations.txt";
    } else if (*options_.associations != "timestamps") {
      assoc_file = *options_.associations;
    }
    if (!assoc_file.empty()) {
      // Only a path inside the folder.
      LASTCOT_RETURN_IF_ERROR(
          rgbd::FileInFolder(dir, assoc_file, "input.associations").status());
      LASTCOT_ASSIGN_OR_RETURN(
          plan.steps,
          ReadAssociations(dir, assoc_file, options_.associations_order == "rgb_depth"));
      plan.text_files.push_back(assoc_file);
    } else {
      LASTCOT_ASSIGN_OR_RETURN(std::vector<Frame> rgb, ReadFrameList(dir, "rgb.txt"));
      LASTCOT_ASSIGN_OR_RETURN(std::vector<Frame> depth, ReadFrameList(dir, "depth.txt"));
      plan.text_files.push_back("depth.txt");
      plan.text_files.push_back("rgb.txt");
      std::vector<double> ta, tb;
      for (const Frame& f : rgb) ta.push_back(f.t);
      for (const Frame& f : depth) tb.push_back(f.t);
      for (const auto& [a, b] :
           AssociateTimestamps(ta, tb, options_.time_offset_s, options_.max_difference_s)) {
        plan.steps.emplace_back(rgb[a], depth[b]);
      }
      if (plan.steps.empty()) {
        return InvalidData("no colour frame of rgb.txt has a depth frame of depth.txt within " +
                           std::to_string(options_.max_difference_s) +
                           " s (input.max_difference_s)");
      }
    }
    LASTCOT_RETURN_IF_ERROR(KeepPresentFrames(dir, assoc_file, &plan.steps, &plan.missing_dropped));

    // Poses.
    std::string gt_file;
    if (!options_.groundtruth) {
      if (rgbd::IsFile(dir / "groundtruth.txt")) gt_file = "groundtruth.txt";
    } else {
      gt_file = *options_.groundtruth;  // "" = ignore
    }
    if (!gt_file.empty()) {
      LASTCOT_RETURN_IF_ERROR(rgbd::FileInFolder(dir, gt_file, "input.groundtruth").status());
      LASTCOT_ASSIGN_OR_RETURN(std::vector<PoseSample> gt, ReadGroundtruth(dir, gt_file));
      plan.text_files.push_back(gt_file);
      plan.has_poses = true;
      plan.pose_source = gt_file;
      std::vector<std::pair<Frame, Frame>> kept;
      for (size_t i = 0; i < plan.steps.size(); ++i) {
        const Frame& rgb = plan.steps[i].first;
        std::optional<PoseSample> s = PoseAt(gt, rgb.t, options_);
        if (!s) {
          if (options_.missing_pose == "drop") continue;
          return InvalidData("step " + std::to_string(kept.size()) + ": " + rgb.file + " at " +
                             Time(rgb.t) + " s: " + gt_file + " has no pose within " +
                             std::to_string(options_.pose_tolerance_s) +
                             " s (input.pose_tolerance_s; its poses span " + Time(gt.front().t) +
                             " to " + Time(gt.back().t) +
                             "); set input.missing_pose: drop to leave such frames out");
        }
        Result<Mat4> pose = rgbd::PoseFromQuaternion(s->p[0], s->p[1], s->p[2], s->q[0], s->q[1],
                                                     s->q[2], s->q[3]);
        if (!pose.ok()) return pose.status().WithContext(gt_file);
        plan.poses.push_back(*pose);
        kept.push_back(plan.steps[i]);
      }
      if (kept.empty()) {
        return InvalidData("no frame has a pose in " + gt_file + " within " +
                           std::to_string(options_.pose_tolerance_s) + " s");
      }
      plan.steps = std::move(kept);
    }
    std::sort(plan.text_files.begin(), plan.text_files.end());
    return plan;
  }

  TumOptions options_;
};

}  // namespace

Mat3 TumDefaultIntrinsics() { return rgbd::PinholeK(525.0, 525.0, 319.5, 239.5); }

std::vector<std::pair<size_t, size_t>> AssociateTimestamps(const std::vector<double>& first,
                                                           const std::vector<double>& second,
                                                           double offset, double max_difference) {
  // associate.py: potential matches (|a - (b + offset)|, a, b) below max_difference, sorted, then
  // taken greedily while both frames are unused; the result sorted by a.
  std::vector<size_t> order(second.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::sort(order.begin(), order.end(), [&](size_t x, size_t y) {
    return second[x] + offset < second[y] + offset;
  });
  std::vector<double> shifted(order.size());
  for (size_t i = 0; i < order.size(); ++i) shifted[i] = second[order[i]] + offset;
  std::vector<std::tuple<double, double, double, size_t, size_t>> candidates;
  for (size_t ia = 0; ia < first.size(); ++ia) {
    const double a = first[ia];
    // A generous window, then the exact test.
    const double slack = max_difference * 1e-6 + 1e-9;
    auto lo = std::lower_bound(shifted.begin(), shifted.end(), a - max_difference - slack);
    for (auto it = lo; it != shifted.end() && *it <= a + max_difference + slack; ++it) {
      const size_t ib = order[it - shifted.begin()];
      const double diff = std::abs(a - (second[ib] + offset));
      if (diff < max_difference) candidates.emplace_back(diff, a, second[ib], ia, ib);
    }
  }
  std::sort(candidates.begin(), candidates.end());
  std::vector<bool> used_a(first.size()), used_b(second.size());
  std::vector<std::pair<size_t, size_t>> matches;
  for (const auto& [diff, a, b, ia, ib] : candidates) {
    if (used_a[ia] || used_b[ib]) continue;
    used_a[ia] = used_b[ib] = true;
    matches.emplace_back(ia, ib);
  }
  std::sort(matches.begin(), matches.end(), [&](const auto& x, const auto& y) {
    return std::make_pair(first[x.first], second[x.second]) <
           std::make_pair(first[y.first], second[y.second]);
  });
  return matches;
}

Result<TumOptions> TumOptions::FromJson(const nlohmann::json& j) {
  const std::string where = "tum options";
  std::vector<std::string> known = rgbd::CommonOptions::Keys();
  for (const char* k : {"depth_scale", "associations", "associations_order", "max_difference_s",
                        "time_offset_s", "groundtruth", "pose_interpolation", "pose_tolerance_s",
                        "missing_pose"}) {
    known.push_back(k);
  }
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(j, known, where));
  TumOptions o;
  LASTCOT_ASSIGN_OR_RETURN(o.common, rgbd::CommonOptions::FromJson(j, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "depth_scale", &o.depth_scale, where));
  LASTCOT_ASSIGN_OR_RETURN(o.associations, rgbd::OptionalString(j, "associations", where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "associations_order", &o.associations_order, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "max_difference_s", &o.max_difference_s, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "time_offset_s", &o.time_offset_s, where));
  if (j.is_object() && j.contains("groundtruth") && !j.at("groundtruth").is_null()) {
    const nlohmann::json& g = j.at("groundtruth");
    if (g.is_boolean() && !g.get<bool>()) {
      o.groundtruth = std::string();
    } else if (g.is_string() && !g.get<std::string>().empty()) {
      o.groundtruth = g.get<std::string>();
    } else {
      return InvalidArgument(where + ".groundtruth: expected null, false or a file name");
    }
  }
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "pose_interpolation", &o.pose_interpolation, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "pose_tolerance_s", &o.pose_tolerance_s, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "missing_pose", &o.missing_pose, where));

  LASTCOT_RETURN_IF_ERROR(rgbd::CheckPositiveFinite(o.depth_scale, where + ".depth_scale"));
  LASTCOT_RETURN_IF_ERROR(
      rgbd::CheckPositiveFinite(o.max_difference_s, where + ".max_difference_s"));
  if (!std::isfinite(o.time_offset_s)) {
    return InvalidArgument(where + ".time_offset_s: must be a finite number");
  }
  if (!std::isfinite(o.pose_tolerance_s) || o.pose_tolerance_s < 0) {
    return InvalidArgument(where + ".pose_tolerance_s: must be >= 0");
  }
  if (o.associations_order != "rgb_depth" && o.associations_order != "depth_rgb") {
    return InvalidArgument(where + ".associations_order: '" + o.associations_order +
                           "' is not one of rgb_depth, depth_rgb");
  }
  if (o.pose_interpolation != "linear" && o.pose_interpolation != "nearest") {
    return InvalidArgument(where + ".pose_interpolation: '" + o.pose_interpolation +
                           "' is not one of linear, nearest");
  }
  if (o.missing_pose != "error" && o.missing_pose != "drop") {
    return InvalidArgument(where + ".missing_pose: '" + o.missing_pose +
                           "' is not one of error, drop");
  }
  return o;
}

nlohmann::json TumOptions::ToJson() const {
  nlohmann::json j;
  common.AddToJson(&j);
  j["intrinsics"] = rgbd::IntrinsicsToJson(common.intrinsics.value_or(TumDefaultIntrinsics()));
  j["depth_scale"] = depth_scale;
  j["associations"] = associations ? nlohmann::json(*associations) : nlohmann::json(nullptr);
  j["associations_order"] = associations_order;
  j["max_difference_s"] = max_difference_s;
  j["time_offset_s"] = time_offset_s;
  if (!groundtruth) {
    j["groundtruth"] = nullptr;
  } else if (groundtruth->empty()) {
    j["groundtruth"] = false;
  } else {
    j["groundtruth"] = *groundtruth;
  }
  j["pose_interpolation"] = pose_interpolation;
  j["pose_tolerance_s"] = pose_tolerance_s;
  j["missing_pose"] = missing_pose;
  return j;
}

ReaderRegistration TumReaderRegistration() {
  return ReaderRegistration{
      "tum",
      "TUM RGB-D benchmark sequence folders: rgb.txt, depth.txt (+ groundtruth.txt, "
      "associations.txt), 16-bit depth PNGs at 5000 per metre",
      [](const std::string& input) {
        return rgbd::SniffFolders(input, [](const fs::path& d) {
          return rgbd::IsFile(d / "rgb.txt") && rgbd::IsFile(d / "depth.txt");
        });
      },
      [](const nlohmann::json& options) -> Result<std::unique_ptr<EpisodeReader>> {
        LASTCOT_ASSIGN_OR_RETURN(TumOptions o, TumOptions::FromJson(options));
        return std::unique_ptr<EpisodeReader>(new TumReader(std::move(o)));
      }};
}

}  // namespace lastcot
