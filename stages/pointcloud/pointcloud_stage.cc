#include "stages/pointcloud/pointcloud_stage.h"

#include <algorithm>
#include <atomic>
#include <bit>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <optional>
#include <set>
#include <unistd.h>

#include "pipeline/episode_io.h"
#include "pipeline/files.h"
#include "pipeline/frames.h"
#include "pipeline/ingested.h"
#include "pipeline/log.h"
#include "pipeline/ordered_pipeline.h"
#include "pipeline/record_store.h"
#include "pipeline/cloud.pb.h"
#include "pipeline/geometry.pb.h"
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include "stages/pointcloud/inspect.h"
#include "stages/pointcloud/options.h"
#include "stages/pointcloud/pointcloud.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;
constexpr size_t kPreview = 100;  // failed episodes and warnings listed in the manifest
using pointcloud::FrameCloud;
using pointcloud::FrameCounts;
using pointcloud::Options;

// Byte fields are written as the in-memory float/uint8 arrays: documented as little-endian.
static_assert(std::endian::native == std::endian::little, "cloud.proto byte fields are little-endian");

template <typename T>
std::string Bytes(const std::vector<T>& v) {
  return std::string(reinterpret_cast<const char*>(v.data()), v.size() * sizeof(T));
}

void CountsToProto(const FrameCounts& c, pb::pointcloud::CleaningCounts* p) {
  p->set_pixels(c.pixels);
  p->set_nonfinite(c.nonfinite);
  p->set_low_confidence(c.low_confidence);
  p->set_no_depth(c.no_depth);
  p->set_near_far(c.near_far);
  p->set_crop(c.crop);
  p->set_fusion(c.fusion);
  p->set_outliers(c.outliers);
  p->set_voxel(c.voxel);
  p->set_cleaned(c.cleaned);
  p->set_color_outside(c.color_outside);
  p->set_color_missing(c.color_missing);
  p->set_fusion_carved(c.fusion_carved);
}

Json CountsToJson(const FrameCounts& c) {
  return {{"pixels", c.pixels},     {"nonfinite", c.nonfinite},
          {"low_confidence", c.low_confidence},
          {"no_depth", c.no_depth}, {"near_far", c.near_far},
          {"crop", c.crop},         {"fusion", c.fusion},
          {"fusion_carved", c.fusion_carved},
          {"outliers", c.outliers}, {"voxel", c.voxel},
          {"cleaned", c.cleaned},   {"color_outside", c.color_outside},
          {"color_missing", c.color_missing}};
}

struct Item {
  std::string record, where;
  int64_t ordinal = 0;
  Json keyframes;  // the episode's keyframes.jsonl line (frames: keyframes)
  std::string geometry;  // the geometry stage's record (source: predicted)
  Json calibration;      // the episode's calibrate.jsonl line (the recipe has calibrate:)
};

struct InspectFile {
  std::string rel;  // relative to the stage dir
  std::string bytes;
};

struct Out {
  Status fatal;          // stops the stage (inconsistent workspace)
  std::string id, error;  // error: the episode failed
  std::string bytes;     // serialised EpisodeClouds
  int64_t frames = 0, valid = 0, padded = 0, nonfinite_frames = 0;
  int64_t cameras_calibrated = 0, cameras_source = 0;  // whose extrinsic (calibrate: in the recipe)
  FrameCounts counts;
  std::map<std::string, int64_t> invalid_by_reason;
  std::vector<std::string> warnings;  // "episode E step S: ..."
  std::vector<InspectFile> inspect;
};

// Removes files under `root` that are not in `keep` (relative paths), then empty folders: what an
// earlier run with other inspection options left.
Status PruneInspect(const std::string& stage_dir, const std::set<std::string>& keep) {
  const fs::path root = fs::path(stage_dir) / "inspect";
  std::error_code ec;
  if (!fs::exists(root, ec)) return Status::Ok();
  std::vector<fs::path> files, dirs;
  for (fs::recursive_directory_iterator it(root, ec), end; !ec && it != end; it.increment(ec)) {
    if (it->is_directory(ec)) {
      dirs.push_back(it->path());
    } else if (!keep.count(fs::relative(it->path(), stage_dir).string())) {
      files.push_back(it->path());
    }
  }
  if (ec) return IoError("cannot list " + root.string() + ": " + ec.message());
  for (const fs::path& f : files) fs::remove(f, ec);
  std::sort(dirs.rbegin(), dirs.rend());  // children before parents
  for (const fs::path& d : dirs) {
    if (fs::is_empty(d, ec)) fs::remove(d, ec);
  }
  if (fs::is_empty(root, ec)) fs::remove(root, ec);
  return Status::Ok();
}

// source: predicted. Replaces each camera's depth, intrinsics and extrinsics at `steps` with the
// geometry stage's (depth on the colour grid, so colour becomes registered), zeroing the pixels
// below its confidence threshold; *low gets, per step, how many pixels that zeroed (on the
// resized grid when pointcloud.resize is set, counted as BuildFrame will see them).
Status UsePredicted(const std::string& record, const Options& opts,
                    const std::vector<int64_t>& steps, Episode* ep,
                    std::map<int64_t, int64_t>* low) {
  pb::geometry::EpisodeGeometry g;
  if (!g.ParseFromString(record)) {
    return DataLoss("unreadable geometry record (re-run lastcot-geometry)");
  }
  if (g.id() != ep->id) {
    return Internal("the geometry output is out of step with the ingest output (record for '" +
                    g.id() + "'); re-run lastcot-geometry");
  }
  if (!g.error().empty()) {
    return InvalidData("the geometry stage failed on this episode: " + g.error());
  }
  bool first_camera_frame = false;
  for (const std::string& name : opts.cameras) {
    const pb::geometry::CameraGeometry* cg = nullptr;
    for (const pb::geometry::CameraGeometry& c : g.cameras()) {
      if (c.name() == name) cg = &c;
    }
    if (!cg) {
      return NotFound("camera " + name + " has no predicted geometry (add it to "
                      "geometry.cameras)");
    }
    first_camera_frame |= cg->frame() != "dataset";
    auto cam = std::find_if(ep->cameras.begin(), ep->cameras.end(),
                            [&](const CameraStream& c) { return c.name == name; });
    if (cam == ep->cameras.end()) return NotFound("camera " + name + " is not in the episode");
    const size_t n = static_cast<size_t>(ep->num_steps());
    const int w = cg->width(), h = cg->height();
    cam->depth_width = w;
    cam->depth_height = h;
    cam->depth_m.assign(n, {});
    cam->intrinsics.assign(n, Mat3{});
    cam->world_from_camera.assign(n, Mat4{});
    cam->color_intrinsics.clear();
    cam->color_from_depth.clear();
    cam->near_m.clear();
    cam->far_m.clear();
    std::map<int64_t, const pb::geometry::PredictedFrame*> frames;
    for (const pb::geometry::PredictedFrame& f : cg->frames()) frames[f.step()] = &f;
    for (int64_t step : steps) {
      auto it = frames.find(step);
      if (it == frames.end()) {
        return NotFound("camera " + name + " step " + std::to_string(step) +
                        ": the geometry stage predicted no depth for this step (geometry.frames "
                        "must equal pointcloud.frames)");
      }
      const pb::geometry::PredictedFrame& f = *it->second;
      const size_t px = static_cast<size_t>(w) * h;
      if (f.depth().size() != 4 * px || f.confidence().size() != 4 * px ||
          f.intrinsics_size() != 9 || f.world_from_camera_size() != 16) {
        return DataLoss("camera " + name + " step " + std::to_string(step) +
                        ": malformed geometry record (re-run lastcot-geometry)");
      }
      std::vector<float> depth(px), conf(px);
      std::memcpy(depth.data(), f.depth().data(), 4 * px);
      std::memcpy(conf.data(), f.confidence().data(), 4 * px);
      cv::Mat mask(h, w, CV_8U, cv::Scalar(0));
      for (size_t k = 0; k < px; ++k) {
        if (depth[k] > 0 && conf[k] < f.confidence_threshold()) {
          depth[k] = 0;
          mask.data[k] = 1;
        }
      }
      if (opts.resize && (opts.resize->width != w || opts.resize->height != h)) {
        cv::Mat resized;
        cv::resize(mask, resized, cv::Size(opts.resize->width, opts.resize->height), 0, 0,
                   cv::INTER_NEAREST);
        mask = resized;
      }
      (*low)[step] += cv::countNonZero(mask);
      cam->depth_m[step] = std::move(depth);
      std::copy(f.intrinsics().begin(), f.intrinsics().end(), cam->intrinsics[step].begin());
      std::copy(f.world_from_camera().begin(), f.world_from_camera().end(),
                cam->world_from_camera[step].begin());
    }
  }
  if (first_camera_frame && opts.cameras.size() > 1) {
    return InvalidArgument("pointcloud.cameras lists several cameras, but their predictions are "
                           "each in their own first camera's frame, which cannot be merged: set "
                           "geometry.frame: dataset (or use one camera)");
  }
  return Status::Ok();
}

// The calibrate stage's refined world_from_camera for every camera of `opts.cameras` whose verdict
// is ok, for all steps; the others keep the episode's own. `used` gets, per camera, which.
Status UseCalibration(const Json& line, const Options& opts, Episode* ep,
                      std::vector<std::string>* used) {
  used->assign(opts.cameras.size(), "source");
  if (line.contains("error")) return Status::Ok();  // calibration failed: the source's poses
  const Json cameras = line.value("cameras", Json::array());
  if (!cameras.is_array()) {
    return Internal("calibrate.jsonl: episode " + ep->id + " has no cameras list (re-run "
                    "lastcot-calibrate)");
  }
  for (size_t k = 0; k < opts.cameras.size(); ++k) {
    const Json* entry = nullptr;
    for (const Json& c : cameras) {
      if (c.value("camera", std::string()) == opts.cameras[k]) entry = &c;
    }
    if (!entry || !entry->is_object() || entry->value("verdict", std::string()) != "ok") continue;
    const Json& w = (*entry)["world_from_camera"];
    if (!w.is_array() || w.size() != 16) {
      return Internal("calibrate.jsonl: camera " + opts.cameras[k] + " of episode " + ep->id +
                      " has verdict ok but no world_from_camera (re-run lastcot-calibrate)");
    }
    auto to_pose = [](const Json& m) {
      Mat4 pose{};
      for (int i = 0; i < 16; ++i) pose[i] = m[i].get<double>();
      return pose;
    };
    // A wrist camera (calibrate.wrist_cameras) moves with the arm: a pose per step.
    const Json per_step = entry->value("world_from_camera_per_step", Json());
    if (!per_step.is_null() &&
        (!per_step.is_array() || per_step.size() != static_cast<size_t>(ep->num_steps()) ||
         !std::all_of(per_step.begin(), per_step.end(),
                      [](const Json& m) { return m.is_array() && m.size() == 16; }))) {
      return Internal("calibrate.jsonl: camera " + opts.cameras[k] + " of episode " + ep->id +
                      " has world_from_camera_per_step that is not one pose per step of the "
                      "episode's " + std::to_string(ep->num_steps()) + " (re-run lastcot-calibrate)");
    }
    for (CameraStream& cam : ep->cameras) {
      if (cam.name != opts.cameras[k]) continue;
      if (per_step.is_null()) {
        cam.world_from_camera.assign(static_cast<size_t>(ep->num_steps()), to_pose(w));
      } else {
        cam.world_from_camera.clear();
        for (const Json& m : per_step) cam.world_from_camera.push_back(to_pose(m));
      }
      (*used)[k] = "calibrated";
    }
  }
  return Status::Ok();
}

Out ProcessEpisode(Item&& it, const Options& opts, const std::string& stage_dir) {
  Out o;
  Result<Episode> ep = ParseEpisode(it.record, it.where);
  if (!ep.ok()) {
    o.error = ep.status().message();
    return o;
  }
  o.id = ep->id;
  pb::pointcloud::EpisodeClouds rec;
  rec.set_id(ep->id);
  rec.set_num_points(opts.num_points);
  for (const std::string& c : opts.cameras) rec.add_cameras(c);
  auto fail = [&](const Status& s) {
    o.error = s.WithContext("episode " + ep->id).message();
    rec.clear_frames();
    rec.set_error(o.error);
    o.bytes = rec.SerializeAsString();
    o.inspect.clear();
    o.warnings.clear();
    o.frames = o.valid = o.padded = o.nonfinite_frames = 0;
    o.counts = FrameCounts();
    o.invalid_by_reason.clear();
    return std::move(o);
  };

  std::vector<int64_t> steps;
  if (opts.frames == pointcloud::FrameSelection::kKeyframes) {
    const Json& line = it.keyframes;
    if (line.value("id", std::string()) != ep->id) {
      o.fatal = InvalidData("keyframes.jsonl line " + std::to_string(it.ordinal + 1) +
                            " is for episode '" + line.value("id", std::string()) +
                            "' but ingest record " + std::to_string(it.ordinal) + " is '" + ep->id +
                            "' (re-run lastcot-keyframes)");
      return o;
    }
    if (line.contains("error")) {
      return fail(InvalidData("the keyframes stage failed on this episode: " +
                              line["error"].get<std::string>()));
    }
    Result<std::vector<int64_t>> s = NeededSteps(line, ep->num_steps());
    if (!s.ok()) return fail(s.status());
    steps = std::move(s).value();
  } else {
    for (int64_t t = 0; t < ep->num_steps(); ++t) steps.push_back(t);
  }

  const bool predicted = opts.source == pointcloud::GeometrySource::kPredicted;
  rec.set_geometry(predicted ? "predicted" : "measured");
  std::map<int64_t, int64_t> low_confidence;  // per step (source: predicted)
  if (predicted) {
    if (Status s = UsePredicted(it.geometry, opts, steps, &*ep, &low_confidence); !s.ok()) {
      if (s.code() == StatusCode::kInternal) {
        o.fatal = s;
        return o;
      }
      return fail(s);
    }
  }
  if (!it.calibration.is_null() && !predicted) {
    if (it.calibration.value("id", std::string()) != ep->id) {
      o.fatal = InvalidData("calibrate.jsonl line " + std::to_string(it.ordinal + 1) +
                            " is for episode '" + it.calibration.value("id", std::string()) +
                            "' but ingest record " + std::to_string(it.ordinal) + " is '" +
                            ep->id + "' (re-run lastcot-calibrate)");
      return o;
    }
    std::vector<std::string> used;
    if (Status s = UseCalibration(it.calibration, opts, &*ep, &used); !s.ok()) {
      o.fatal = s;
      return o;
    }
    for (const std::string& u : used) {
      rec.add_extrinsics(u);
      ++(u == "calibrated" ? o.cameras_calibrated : o.cameras_source);
    }
  } else {
    for (size_t k = 0; k < opts.cameras.size(); ++k) rec.add_extrinsics(predicted ? "predicted" : "source");
  }
  Result<std::vector<int>> cams = pointcloud::ResolveCameras(*ep, opts);
  if (!cams.ok()) return fail(cams.status());
  const std::string inspect_dir = "inspect/" + pointcloud::SafeFileName(it.ordinal, ep->id);
  int inspected = 0;
  for (int64_t step : steps) {
    Result<FrameCloud> f = pointcloud::BuildFrame(*ep, *cams, step, opts);
    if (!f.ok()) return fail(f.status());
    if (predicted) {
      // The zeroed pixels reached BuildFrame as "no depth"; they are low confidence.
      f->counts.low_confidence = low_confidence[step];
      f->counts.no_depth -= low_confidence[step];
    }
    pb::pointcloud::Frame* pf = rec.add_frames();
    pf->set_step(step);
    pf->set_valid(f->valid);
    pf->set_reason(f->reason);
    CountsToProto(f->counts, pf->mutable_counts());
    for (const std::string& w : f->warnings) {
      pf->add_warnings(w);
      o.warnings.push_back("episode " + ep->id + " step " + std::to_string(step) + ": " + w);
    }
    ++o.frames;
    o.counts += f->counts;
    if (f->counts.nonfinite > 0) ++o.nonfinite_frames;
    if (!f->valid) {
      ++o.invalid_by_reason[f->reason];
      continue;
    }
    ++o.valid;
    const pointcloud::SampledCloud& s = f->sample;
    if (s.num_valid < s.num_points) ++o.padded;
    pf->set_num_points(s.num_points);
    pf->set_num_valid(s.num_valid);
    pf->set_fps_start(s.fps_start);
    pf->set_xyz(Bytes(s.xyz));
    pf->set_rgb(Bytes(s.rgb));
    pf->set_mask(Bytes(s.mask));
    if (opts.normalize) {
      pf->set_xyz_normalized(Bytes(s.xyz_normalized));
      for (double c : s.center) pf->add_center(c);
      pf->set_scale(s.scale);
    }
    if (opts.inspect.enabled() &&
        (opts.inspect.max_frames == 0 || inspected < opts.inspect.max_frames)) {
      ++inspected;
      char name[32];
      std::snprintf(name, sizeof(name), "/%06lld", static_cast<long long>(step));
      const std::string base = inspect_dir + name;
      if (opts.inspect.cloud != pointcloud::CloudFormat::kNone) {
        const std::string ext =
            opts.inspect.cloud == pointcloud::CloudFormat::kPly ? ".ply" : ".pcd";
        // pcl::io writes only to files: a scratch file per thread and episode, removed at once.
        static std::atomic<int64_t> scratch_counter{0};
        const std::string scratch = stage_dir + "/scratch.tmp." + std::to_string(::getpid()) +
                                    "." + std::to_string(scratch_counter++) + ext;
        Result<std::string> bytes =
            pointcloud::EncodeCloudFile(f->cleaned, opts.inspect.cloud, scratch);
        if (!bytes.ok()) return fail(bytes.status().WithContext("step " + std::to_string(step)));
        o.inspect.push_back({base + ext, std::move(bytes).value()});
      }
      if (opts.inspect.preview) {
        Result<std::string> png = pointcloud::RenderPreviewPng(s, opts.crop);
        if (!png.ok()) return fail(png.status().WithContext("step " + std::to_string(step)));
        o.inspect.push_back({base + ".png", std::move(png).value()});
      }
    }
  }
  o.bytes = rec.SerializeAsString();
  return o;
}


// source: predicted: the geometry stage's records from episode `first` on, after checking that
// it predicted the frames this stage builds.
Result<std::unique_ptr<ShardedRecordReader>> OpenGeometry(const CommonOptions& common,
                                                          const Options& opts, int64_t first) {
  Result<Json> m = LoadStageManifest(common.workspace, "geometry");
  if (!m.ok()) {
    return NotFound("pointcloud.source is predicted but the geometry stage has not run (add a "
                    "geometry: section to the recipe, or run lastcot-geometry): " +
                    m.status().message());
  }
  const std::string frames = (*m)["options"].value("frames", std::string());
  if (frames != pointcloud::FrameSelectionName(opts.frames)) {
    return InvalidArgument(std::string("pointcloud.frames is ") +
                           pointcloud::FrameSelectionName(opts.frames) +
                           " but the geometry stage predicted geometry.frames: " + frames +
                           "; set both to the same");
  }
  std::vector<std::string> files;
  for (const Json& f : (*m)["shards"]) files.push_back(f["file"].get<std::string>());
  auto reader = std::make_unique<ShardedRecordReader>(StageDir(common.workspace, "geometry"), files);
  LASTCOT_RETURN_IF_ERROR(reader->Skip(first));
  return reader;
}

// The stage's work over episodes [first, last) of ingest's order (last < 0: to the end) into
// `dir`: clouds-NNNNN.tfrecord, failed.jsonl, inspect/. Returns the manifest without its
// fingerprint and options; a shard's part manifest and the single run's have the same fields.
Result<Json> ComputeRange(const CommonOptions& common, const Options& opts, const std::string& dir,
                          bool use_keyframes, bool use_calibration, int64_t first, int64_t last,
                          const std::string& label) {
  LASTCOT_ASSIGN_OR_RETURN(IngestedEpisodes episodes,
                           IngestedEpisodes::Open(common.workspace, /*lowdim=*/false));
  if (last < 0) last = episodes.num_episodes();
  LASTCOT_RETURN_IF_ERROR(episodes.Restrict(first, last));
  std::optional<JsonLines> keyframes;
  if (use_keyframes) {
    LASTCOT_ASSIGN_OR_RETURN(keyframes,
                             JsonLines::Open(StageDir(common.workspace, "keyframes") +
                                                 "/keyframes.jsonl",
                                             "lastcot-keyframes, or set pointcloud.frames: all"));
    for (int64_t i = 0; i < first; ++i) LASTCOT_RETURN_IF_ERROR(keyframes->Next().status());
  }
  std::optional<JsonLines> calibration;
  if (use_calibration) {
    LASTCOT_ASSIGN_OR_RETURN(calibration,
                             JsonLines::Open(StageDir(common.workspace, "calibrate") +
                                                 "/calibrate.jsonl",
                                             "lastcot-calibrate"));
    for (int64_t i = 0; i < first; ++i) LASTCOT_RETURN_IF_ERROR(calibration->Next().status());
  }
  std::unique_ptr<ShardedRecordReader> geometry;
  if (opts.source == pointcloud::GeometrySource::kPredicted) {
    LASTCOT_ASSIGN_OR_RETURN(geometry, OpenGeometry(common, opts, first));
  }
  const Json& ingest_shards = episodes.manifest()["shards"]["episodes"];
  ShardedRecordWriter writer(
      dir, "clouds",
      {ingest_shards.empty() ? 256 : ingest_shards[0]["records"].get<int64_t>(), int64_t{1} << 30});
  LASTCOT_ASSIGN_OR_RETURN(auto failed_file, AtomicFile::Create(dir + "/failed.jsonl"));

  Progress progress(label, "episodes", last - first);
  int64_t ok = 0, failed = 0, frames = 0, valid = 0, padded = 0, ordinal = first, logged = 0;
  int64_t nonfinite_frames = 0, cameras_calibrated = 0, cameras_source = 0;
  int64_t warning_count = 0;
  FrameCounts totals;
  std::map<std::string, int64_t> invalid_by_reason;
  Json failed_preview = Json::array(), warnings_preview = Json::array();
  Json inspect_outputs = Json::array();
  std::set<std::string> inspect_files;
  constexpr int64_t kMaxLogged = 20;
  const int threads = common.ResolvedThreads();
  Status run = RunOrdered<Item, Out>(
      threads, 2 * threads,
      [&](Item* it) -> Result<bool> {
        LASTCOT_ASSIGN_OR_RETURN(bool more, episodes.NextRecord(&it->record));
        if (!more) return false;
        it->where = episodes.where();
        it->ordinal = ordinal++;
        if (keyframes) {
          LASTCOT_ASSIGN_OR_RETURN(it->keyframes, keyframes->Next());
        }
        if (calibration) {
          LASTCOT_ASSIGN_OR_RETURN(it->calibration, calibration->Next());
        }
        if (geometry) {
          LASTCOT_ASSIGN_OR_RETURN(bool has, geometry->Next(&it->geometry));
          if (!has) {
            return InvalidData("the geometry stage has fewer records than ingest has episodes "
                               "(re-run lastcot-geometry)");
          }
        }
        return true;
      },
      [&](Item&& it) -> Out { return ProcessEpisode(std::move(it), opts, dir); },
      [&](Out&& o) -> Status {
        progress.Add();
        LASTCOT_RETURN_IF_ERROR(o.fatal);
        if (!o.error.empty()) {
          ++failed;
          LogWarn("pointcloud: episode failed, skipped: " + o.error);
          const Json line = {{"id", o.id}, {"error", o.error}};
          if (failed_preview.size() < kPreview) failed_preview.push_back(line);
          LASTCOT_RETURN_IF_ERROR(failed_file->Write(DumpLine(line) + "\n"));
          if (o.bytes.empty()) {  // not even parsed: still one record per ingested episode
            pb::pointcloud::EpisodeClouds rec;
            rec.set_id(o.id);
            rec.set_error(o.error);
            o.bytes = rec.SerializeAsString();
          }
        } else {
          ++ok;
        }
        frames += o.frames;
        valid += o.valid;
        padded += o.padded;
        nonfinite_frames += o.nonfinite_frames;
        cameras_calibrated += o.cameras_calibrated;
        cameras_source += o.cameras_source;
        totals += o.counts;
        for (const auto& [reason, n] : o.invalid_by_reason) invalid_by_reason[reason] += n;
        for (const std::string& w : o.warnings) {
          ++warning_count;
          if (logged < kMaxLogged) LogWarn("pointcloud: " + w);
          if (++logged == kMaxLogged + 1) {
            LogWarn("pointcloud: further per-frame warnings are counted in the manifest only");
          }
          if (warnings_preview.size() < kPreview) warnings_preview.push_back(w);
        }
        for (const InspectFile& f : o.inspect) {
          const std::string path = dir + "/" + f.rel;
          LASTCOT_RETURN_IF_ERROR(MakeDirs(fs::path(path).parent_path().string()));
          FileInfo info;
          LASTCOT_RETURN_IF_ERROR(WriteFileAtomic(path, f.bytes, &info));
          inspect_outputs.push_back(OutputEntry(f.rel, info));
          inspect_files.insert(f.rel);
        }
        return writer.Add(o.bytes);
      });
  LASTCOT_RETURN_IF_ERROR(run);
  LASTCOT_ASSIGN_OR_RETURN(std::vector<ShardFile> shards, writer.Finish());
  LASTCOT_ASSIGN_OR_RETURN(FileInfo failed_info, failed_file->Commit());
  std::vector<std::string> shard_names;
  for (const ShardFile& s : shards) shard_names.push_back(s.file);
  LASTCOT_RETURN_IF_ERROR(RemoveFilesNotIn(dir, "clouds-", shard_names));
  LASTCOT_RETURN_IF_ERROR(PruneInspect(dir, inspect_files));

  Json outputs = Json::array(), shard_list = Json::array();
  for (const ShardFile& s : shards) {
    shard_list.push_back({{"file", s.file}, {"records", s.num_records}, {"sha256", s.info.sha256}});
    outputs.push_back(OutputEntry(s.file, s.info));
  }
  outputs.push_back(OutputEntry("failed.jsonl", failed_info));
  for (const Json& e : inspect_outputs) outputs.push_back(e);
  Json reasons = Json::object();
  for (const auto& [reason, n] : invalid_by_reason) reasons[reason] = n;
  Json manifest;
  manifest["outputs"] = outputs;
  manifest["shards"] = shard_list;
  manifest["counts"] = {{"episodes", ok},
                        {"failed", failed},
                        {"frames", frames},
                        {"frames_valid", valid},
                        {"frames_invalid", frames - valid},
                        {"frames_padded", padded},
                        {"frames_with_nonfinite_depth", nonfinite_frames},
                        {"extrinsics", {{"calibrated", cameras_calibrated},
                                        {"source", cameras_source}}},
                        {"invalid_by_reason", reasons},
                        {"points", CountsToJson(totals)},
                        {"warnings", warning_count},
                        {"inspect_files", inspect_outputs.size()}};
  manifest["warnings_preview"] = warnings_preview;
  manifest["failed_preview"] = failed_preview;
  progress.Finish(std::to_string(ok) + " episodes, " + std::to_string(frames) + " frames (" +
                  std::to_string(frames - valid) + " invalid, " + std::to_string(padded) +
                  " padded), " + std::to_string(failed) + " failed");
  return manifest;
}

Json FormatJson(const Options& opts) {
  return {
      {"record", "lastcot.pb.pointcloud.EpisodeClouds (pipeline/cloud.proto)"},
      {"per_frame", "xyz float32 N x 3 world metres; rgb uint8 N x 3; mask uint8 N (1 real); "
                    "little-endian, row-major"},
      {"frame", opts.source == pointcloud::GeometrySource::kPredicted
                    ? "the geometry stage's world_from_camera: the robot base with "
                      "geometry.frame dataset, else the episode's first predicted camera"
                    : "world_from_camera of the canonical episode (robot base)"},
      {"geometry", opts.source == pointcloud::GeometrySource::kPredicted
                       ? "predicted (depth from a model: DIR/geometry, see its manifest for the "
                         "scale and its source)"
                       : "measured (recorded depth)"},
      {"extrinsics", "per camera in EpisodeClouds.extrinsics: calibrated (the calibrate stage's "
                     "refined pose, verdict ok; counts.extrinsics), source (the episode's) or "
                     "predicted"},
      {"pixel_convention", "pixel (u, v) = (column, row), no +0.5: world = R K^-1 [u d, v d, d] + C "
                           "(RLBench / PyRep pointcloud_from_depth_and_camera_params)"},
      {"sampling", "farthest point sampling from index 0 of the cleaned cloud, float64 squared "
                   "distances, ties to the lowest index; clouds of at most N points are kept in "
                   "cleaned order and padded"},
      {"num_points", opts.num_points},
      {"padding", pointcloud::PaddingName(opts.padding)}};
}

// The single run's manifest from the fields ComputeRange (or the reduce) filled in.
Json FullManifest(const std::string& fingerprint, const Json& options, const Options& opts,
                  Json m) {
  Json manifest;
  manifest["fingerprint"] = fingerprint;
  manifest["options"] = options;
  manifest["outputs"] = std::move(m["outputs"]);
  manifest["shards"] = std::move(m["shards"]);
  manifest["format"] = FormatJson(opts);
  manifest["counts"] = std::move(m["counts"]);
  manifest["warnings_preview"] = std::move(m["warnings_preview"]);
  manifest["failed_preview"] = std::move(m["failed_preview"]);
  return manifest;
}


// Merges the parts in shard order: cloud records re-framed through the single run's writer,
// failed.jsonl appended, inspect files moved into place, counts added, previews cut at 100.
Result<StageOutcome> Reduce(const CommonOptions& common, const Json& options, const Options& opts,
                            const std::vector<std::string>& upstream) {
  const ShardSpec& shard = common.shard;
  LASTCOT_ASSIGN_OR_RETURN(StageStart start, BeginStage(common, "pointcloud", options, upstream));
  if (start.skipped) return *start.skipped;
  const std::string& dir = start.dir;
  LASTCOT_ASSIGN_OR_RETURN(IngestedEpisodes episodes, IngestedEpisodes::Open(common.workspace, true));
  const Json& ingest_shards = episodes.manifest()["shards"]["episodes"];
  ShardedRecordWriter writer(
      dir, "clouds",
      {ingest_shards.empty() ? 256 : ingest_shards[0]["records"].get<int64_t>(), int64_t{1} << 30});
  LASTCOT_ASSIGN_OR_RETURN(auto failed_file, AtomicFile::Create(dir + "/failed.jsonl"));
  Json counts, inspect_outputs = Json::array();
  Json warnings_preview = Json::array(), failed_preview = Json::array();
  std::set<std::string> inspect_files;
  for (int64_t i = 0; i < shard.count; ++i) {
    const std::string part = ShardPart("pointcloud", shard, i);
    const std::string part_dir = StageDir(common.workspace, part);
    LASTCOT_ASSIGN_OR_RETURN(Json m, LoadFinishedPart(common, "pointcloud", options, upstream, i));
    AddCounts(&counts, m["counts"]);
    AppendPreview(&warnings_preview, m["warnings_preview"], kPreview);
    AppendPreview(&failed_preview, m["failed_preview"], kPreview);
    std::vector<std::string> files;
    for (const Json& f : m["shards"]) files.push_back(f["file"].get<std::string>());
    ShardedRecordReader clouds(part_dir, files);
    std::string record;
    while (true) {
      LASTCOT_ASSIGN_OR_RETURN(bool more, clouds.Next(&record));
      if (!more) break;
      LASTCOT_RETURN_IF_ERROR(writer.Add(record));
    }
    LASTCOT_RETURN_IF_ERROR(AppendFileTo(part_dir + "/failed.jsonl", failed_file.get()));
    for (const Json& o : m["outputs"]) {
      const std::string rel = o["file"].get<std::string>();
      if (!rel.starts_with("inspect/")) continue;
      LASTCOT_RETURN_IF_ERROR(MakeDirs(fs::path(dir + "/" + rel).parent_path().string()));
      std::error_code ec;
      fs::rename(part_dir + "/" + rel, dir + "/" + rel, ec);
      if (ec) return IoError("cannot move " + part_dir + "/" + rel + ": " + ec.message());
      inspect_outputs.push_back(o);
      inspect_files.insert(rel);
    }
  }
  LASTCOT_ASSIGN_OR_RETURN(std::vector<ShardFile> shards, writer.Finish());
  LASTCOT_ASSIGN_OR_RETURN(FileInfo failed_info, failed_file->Commit());
  LASTCOT_RETURN_IF_ERROR(PruneInspect(dir, inspect_files));
  Json m;
  m["outputs"] = Json::array();
  m["shards"] = Json::array();
  for (const ShardFile& s : shards) {
    m["shards"].push_back({{"file", s.file}, {"records", s.num_records}, {"sha256", s.info.sha256}});
    m["outputs"].push_back(OutputEntry(s.file, s.info));
  }
  m["outputs"].push_back(OutputEntry("failed.jsonl", failed_info));
  for (const Json& e : inspect_outputs) m["outputs"].push_back(e);
  m["counts"] = counts;
  m["warnings_preview"] = warnings_preview;
  m["failed_preview"] = failed_preview;
  LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, "pointcloud",
                                             FullManifest(start.fingerprint, options, opts, m)));
  return ReduceDone("pointcloud", dir, shard.count, counts["episodes"].get<int64_t>(),
                    counts["failed"].get<int64_t>());
}

}  // namespace

Result<StageOutcome> RunPointcloud(const CommonOptions& common, const Json& recipe) {
  const std::string stage = "pointcloud";
  LASTCOT_ASSIGN_OR_RETURN(Options opts, Options::FromJson(recipe.value(stage, Json())));
  const Json options = opts.ToJson();
  const bool use_keyframes = opts.frames == pointcloud::FrameSelection::kKeyframes;
  // frames: all does not depend on the keyframes stage, so a keyframe change leaves it up to date.
  std::vector<std::string> upstream =
      use_keyframes ? std::vector<std::string>{"ingest", "keyframes"}
                    : std::vector<std::string>{"ingest"};
  if (opts.source == pointcloud::GeometrySource::kPredicted) upstream.push_back("geometry");
  // With a calibrate: section the refined extrinsics are used (depth source only: predicted
  // geometry has its own cameras), so a new calibration re-runs the clouds.
  const bool use_calibration = recipe.contains("calibrate") && !recipe["calibrate"].is_null() &&
                               opts.source == pointcloud::GeometrySource::kDepth;
  if (use_calibration) upstream.push_back("calibrate");
  if (common.shard.reduce) return Reduce(common, options, opts, upstream);
  if (common.shard.sharded()) {
    const std::string part = ShardPart("pointcloud", common.shard, common.shard.index);
    LASTCOT_ASSIGN_OR_RETURN(StageStart start, BeginStage(common, part, options, upstream,
                                                          ShardPartExtra(common.shard, common.shard.index)));
    if (start.skipped) return *start.skipped;
    LASTCOT_ASSIGN_OR_RETURN(IngestedEpisodes episodes, IngestedEpisodes::Open(common.workspace, true));
    const auto [first, last] =
        ShardRange(episodes.num_episodes(), common.shard.index, common.shard.count);
    LASTCOT_ASSIGN_OR_RETURN(Json m, ComputeRange(common, opts, start.dir, use_keyframes,
                                                  use_calibration, first, last, part));
    m["fingerprint"] = start.fingerprint;
    m["options"] = options;
    LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, part, m));
    return StageOutcome{false, m["counts"]["episodes"].get<int64_t>(),
                        m["counts"]["failed"].get<int64_t>()};
  }
  LASTCOT_ASSIGN_OR_RETURN(StageStart start, BeginStage(common, stage, options, upstream));
  if (start.skipped) return *start.skipped;
  LASTCOT_ASSIGN_OR_RETURN(Json m, ComputeRange(common, opts, start.dir, use_keyframes,
                                                  use_calibration, 0, -1, stage));
  const int64_t ok = m["counts"]["episodes"].get<int64_t>();
  const int64_t failed = m["counts"]["failed"].get<int64_t>();
  LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, stage,
                                             FullManifest(start.fingerprint, options, opts, std::move(m))));
  RemoveShardParts(start.dir);
  return StageOutcome{false, ok, failed};
}

}  // namespace lastcot
