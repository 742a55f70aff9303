#include "stages/calibrate/calibrate_stage.h"

#include <filesystem>

#include "pipeline/episode_io.h"
#include "pipeline/files.h"
#include "pipeline/ingested.h"
#include "pipeline/log.h"
#include "pipeline/ordered_pipeline.h"
#include "pipeline/shard.h"
#include "stages/calibrate/calibrate.h"

namespace lastcot {
namespace {

constexpr size_t kPreview = 100;
using calibrate::Options;

struct Item {
  std::string record, where;
  int64_t ordinal = 0;
};

struct Out {
  std::string id, error;
  Json line;
  std::vector<std::pair<std::string, std::string>> previews;  // file name, PNG bytes
  int64_t ok = 0, degenerate = 0, failed_cameras = 0;
};

// File-name-safe form of an episode id or camera name.
std::string Safe(const std::string& s) {
  std::string r;
  for (char c : s) r += (std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '.') ? c : '_';
  return r;
}

Out ProcessEpisode(Item&& it, const Options& opts, const calibrate::RobotSurfaceModel& robot) {
  Out o;
  Result<Episode> ep = ParseEpisode(it.record, it.where);
  if (!ep.ok()) {
    o.error = ep.status().message();
    o.line = {{"id", ""}, {"error", o.error}};
    return o;
  }
  o.id = ep->id;
  Result<calibrate::EpisodeCalibration> c = calibrate::CalibrateEpisode(*ep, robot, opts);
  if (!c.ok()) {
    o.error = c.status().WithContext("episode " + ep->id).message();
    o.line = {{"id", ep->id}, {"error", o.error}};
    return o;
  }
  o.line = c->line;
  for (const calibrate::CameraCalibration& cc : c->cameras) {
    switch (cc.verdict) {
      case calibrate::Verdict::kOk: ++o.ok; break;
      case calibrate::Verdict::kDegenerate: ++o.degenerate; break;
      case calibrate::Verdict::kFailed: ++o.failed_cameras; break;
    }
    if (it.ordinal >= opts.previews || !cc.registered || cc.steps.empty()) continue;
    const CameraStream* cam = nullptr;
    for (const CameraStream& s : ep->cameras) {
      if (s.name == cc.camera) cam = &s;
    }
    const int64_t step = cc.steps.front();
    Result<std::vector<std::vector<double>>> q = robot.JointValues(*ep);
    if (!cam || !q.ok()) continue;
    Result<calibrate::PosedSurface> surface = robot.Posed((*q)[step]);
    if (!surface.ok()) continue;
    const Mat4 base_from_world = calibrate::InverseRigid(c->world_from_base);
    Mat4 before = cc.prior ? calibrate::Compose(base_from_world, *cc.prior)
                           : cc.registration.base_from_camera;
    Mat4 after = cc.registration.base_from_camera;
    if (!cc.link.empty()) {  // a wrist camera: where the arm put it at this step
      using calibrate::Compose;
      after = Compose(base_from_world, cc.world_from_camera_per_step[step]);
      before = cc.link_from_camera_prior
                   ? Compose(Compose(after, calibrate::InverseRigid(cc.link_from_camera)),
                             *cc.link_from_camera_prior)
                   : after;
    }
    Result<std::string> png = calibrate::RenderOverlay(*cam, step, *surface, before, after);
    if (png.ok()) o.previews.emplace_back(Safe(ep->id) + "__" + Safe(cc.camera) + ".png", *png);
  }
  return o;
}

// The stage's files in `dir`: calibrate.jsonl, failed.jsonl and previews/ (emptied first, so a
// run leaves only its own previews), opened and finished in one place for the run and the reduce.
struct Files {
  std::unique_ptr<AtomicFile> lines, failed;
  std::string previews_dir;
  Json previews = Json::array();  // manifest output entries of the previews written

  static Result<Files> Open(const std::string& dir) {
    Files f;
    LASTCOT_ASSIGN_OR_RETURN(f.lines, AtomicFile::Create(dir + "/calibrate.jsonl"));
    LASTCOT_ASSIGN_OR_RETURN(f.failed, AtomicFile::Create(dir + "/failed.jsonl"));
    f.previews_dir = dir + "/previews";
    std::error_code ec;
    std::filesystem::remove_all(f.previews_dir, ec);
    std::filesystem::create_directories(f.previews_dir, ec);
    if (ec) return IoError(f.previews_dir + ": " + ec.message());
    return f;
  }
  Status AddPreview(const std::string& name, std::string_view png) {
    FileInfo info;
    LASTCOT_RETURN_IF_ERROR(WriteFileAtomic(previews_dir + "/" + name, png, &info));
    previews.push_back(OutputEntry("previews/" + name, info));
    return Status::Ok();
  }
  // Commits the two files; the manifest's "outputs".
  Result<Json> Finish() {
    LASTCOT_ASSIGN_OR_RETURN(FileInfo lines_info, lines->Commit());
    LASTCOT_ASSIGN_OR_RETURN(FileInfo failed_info, failed->Commit());
    Json out = Json::array({OutputEntry("calibrate.jsonl", lines_info),
                            OutputEntry("failed.jsonl", failed_info)});
    for (const Json& p : previews) out.push_back(p);
    return out;
  }
};

Result<Json> ComputeRange(const CommonOptions& common, const Options& opts,
                          const calibrate::RobotSurfaceModel& robot, const std::string& dir,
                          int64_t first, int64_t last, const std::string& label) {
  LASTCOT_ASSIGN_OR_RETURN(IngestedEpisodes episodes,
                           IngestedEpisodes::Open(common.workspace, /*lowdim=*/false));
  if (last < 0) last = episodes.num_episodes();
  LASTCOT_RETURN_IF_ERROR(episodes.Restrict(first, last));
  LASTCOT_ASSIGN_OR_RETURN(Files files, Files::Open(dir));
  Progress progress(label, "episodes", last - first);
  int64_t ordinal = first;
  Json counts = {{"episodes", 0}, {"failed", 0}, {"cameras_ok", 0}, {"cameras_degenerate", 0},
                 {"cameras_failed", 0}};
  Json failed_preview = Json::array(), cameras_preview = Json::array();
  const int threads = common.ResolvedThreads();
  Status run = RunOrdered<Item, Out>(
      threads, 2 * threads,
      [&](Item* it) -> Result<bool> {
        LASTCOT_ASSIGN_OR_RETURN(bool more, episodes.NextRecord(&it->record));
        if (!more) return false;
        it->where = episodes.where();
        it->ordinal = ordinal++;
        return true;
      },
      [&](Item&& it) -> Out { return ProcessEpisode(std::move(it), opts, robot); },
      [&](Out&& o) -> Status {
        progress.Add();
        if (!o.error.empty()) {
          counts["failed"] = counts["failed"].get<int64_t>() + 1;
          LogWarn("calibrate: episode failed, skipped: " + o.error);
          const Json line = {{"id", o.id}, {"error", o.error}};
          if (failed_preview.size() < kPreview) failed_preview.push_back(line);
          LASTCOT_RETURN_IF_ERROR(files.failed->Write(DumpLine(line) + "\n"));
        } else {
          counts["episodes"] = counts["episodes"].get<int64_t>() + 1;
        }
        counts["cameras_ok"] = counts["cameras_ok"].get<int64_t>() + o.ok;
        counts["cameras_degenerate"] = counts["cameras_degenerate"].get<int64_t>() + o.degenerate;
        counts["cameras_failed"] = counts["cameras_failed"].get<int64_t>() + o.failed_cameras;
        if (o.line.contains("cameras")) {
          for (const Json& c : o.line["cameras"]) {
            if (cameras_preview.size() >= kPreview) break;
            Json s = {{"id", o.id}};
            for (const char* k : {"camera", "verdict", "reasons", "change_mm", "change_deg",
                                  "rms_mm", "inlier_fraction", "robot_points",
                                  "rotation_std_deg", "translation_std_mm"}) {
              if (c.contains(k)) s[k] = c[k];
            }
            cameras_preview.push_back(s);
          }
        }
        for (const auto& [name, png] : o.previews) {
          LASTCOT_RETURN_IF_ERROR(files.AddPreview(name, png));
        }
        return files.lines->Write(DumpLine(o.line) + "\n");
      });
  LASTCOT_RETURN_IF_ERROR(run);
  Json m;
  LASTCOT_ASSIGN_OR_RETURN(m["outputs"], files.Finish());
  m["counts"] = counts;
  m["failed_preview"] = failed_preview;
  m["cameras_preview"] = cameras_preview;
  progress.Finish(std::to_string(counts["episodes"].get<int64_t>()) + " episodes: " +
                  std::to_string(counts["cameras_ok"].get<int64_t>()) + " cameras ok, " +
                  std::to_string(counts["cameras_degenerate"].get<int64_t>()) + " degenerate, " +
                  std::to_string(counts["cameras_failed"].get<int64_t>()) + " failed");
  return m;
}

Json FullManifest(const std::string& fingerprint, const Json& options, const Json& extra, Json m) {
  Json out;
  out["fingerprint"] = fingerprint;
  out["options"] = options;
  out["inputs"] = extra;
  out["format"] = {
      {"calibrate.jsonl", "one line per ingested episode in ingest order (docs/calibrate.md)"},
      {"world_from_camera", "row-major 4x4, the episode's world frame; the refined pose is used "
                            "downstream only for verdict ok"},
      {"covariance", "6x6 row-major, tangent space of base_from_camera: rotation (rad, base "
                     "side) then translation (m)"}};
  out["outputs"] = std::move(m["outputs"]);
  out["counts"] = std::move(m["counts"]);
  out["failed_preview"] = std::move(m["failed_preview"]);
  out["cameras_preview"] = std::move(m["cameras_preview"]);
  return out;
}

Result<StageOutcome> Reduce(const CommonOptions& common, const Json& options, const Json& extra,
                            const std::vector<std::string>& upstream) {
  const ShardSpec& shard = common.shard;
  LASTCOT_ASSIGN_OR_RETURN(StageStart start,
                           BeginStage(common, "calibrate", options, upstream, extra));
  if (start.skipped) return *start.skipped;
  const std::string& dir = start.dir;
  LASTCOT_ASSIGN_OR_RETURN(Files files, Files::Open(dir));
  Json counts, failed_preview = Json::array(), cameras_preview = Json::array(), robot;
  for (int64_t i = 0; i < shard.count; ++i) {
    const std::string part_dir = StageDir(common.workspace, ShardPart("calibrate", shard, i));
    LASTCOT_ASSIGN_OR_RETURN(Json m, LoadFinishedPart(common, "calibrate", options, upstream, i,
                                                      extra));
    AddCounts(&counts, m["counts"]);
    // Every part loaded the same URDF (its hash is in the fingerprint): the first's summary.
    if (i == 0 && m.contains("robot")) robot = m["robot"];
    AppendPreview(&failed_preview, m["failed_preview"], kPreview);
    AppendPreview(&cameras_preview, m["cameras_preview"], kPreview);
    LASTCOT_RETURN_IF_ERROR(AppendFileTo(part_dir + "/calibrate.jsonl", files.lines.get()));
    LASTCOT_RETURN_IF_ERROR(AppendFileTo(part_dir + "/failed.jsonl", files.failed.get()));
    // The part's previews, in its manifest's order (the shards' episode order).
    for (const Json& o : m["outputs"]) {
      const std::string rel = o.value("file", std::string());
      if (!rel.starts_with("previews/")) continue;
      LASTCOT_ASSIGN_OR_RETURN(std::string png, ReadFileToString(part_dir + "/" + rel));
      LASTCOT_RETURN_IF_ERROR(files.AddPreview(rel.substr(std::string("previews/").size()), png));
    }
  }
  Json m;
  LASTCOT_ASSIGN_OR_RETURN(m["outputs"], files.Finish());
  m["counts"] = counts;
  m["failed_preview"] = failed_preview;
  m["cameras_preview"] = cameras_preview;
  Json full = FullManifest(start.fingerprint, options, extra, std::move(m));
  if (!robot.is_null()) full["robot"] = robot;
  LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, "calibrate", full));
  return ReduceDone("calibrate", dir, shard.count, counts["episodes"].get<int64_t>(),
                    counts["failed"].get<int64_t>());
}

}  // namespace

Result<StageOutcome> RunCalibrate(const CommonOptions& common, const Json& recipe) {
  if (!recipe.contains("calibrate")) {
    return InvalidArgument("the recipe has no calibrate: section (docs/calibrate.md)");
  }
  LASTCOT_ASSIGN_OR_RETURN(Options opts, Options::FromJson(recipe.at("calibrate")));
  const Json options = opts.ToJson();
  // The robot model is an input: the URDF's bytes and the meshes as loaded (a changed mesh file
  // re-runs the stage too). Loading it costs ~1 s, also when the stage turns out up to date.
  LASTCOT_ASSIGN_OR_RETURN(calibrate::RobotSurfaceModel robot,
                           calibrate::RobotSurfaceModel::Load(opts));
  const std::string& urdf_sha = robot.sha256();
  const Json extra = {{"urdf_sha256", urdf_sha}, {"meshes_sha256", robot.meshes_sha256()}};
  const std::vector<std::string> upstream = {"ingest"};
  if (common.shard.reduce) return Reduce(common, options, extra, upstream);
  const bool sharded = common.shard.sharded();
  const std::string name = sharded ? ShardPart("calibrate", common.shard, common.shard.index)
                                   : "calibrate";
  const Json run_extra = sharded ? ShardPartExtra(common.shard, common.shard.index, extra) : extra;
  LASTCOT_ASSIGN_OR_RETURN(StageStart start, BeginStage(common, name, options, upstream, run_extra));
  if (start.skipped) return *start.skipped;
  int64_t first = 0, last = -1;
  if (sharded) {
    LASTCOT_ASSIGN_OR_RETURN(IngestedEpisodes episodes,
                             IngestedEpisodes::Open(common.workspace, true));
    std::tie(first, last) =
        ShardRange(episodes.num_episodes(), common.shard.index, common.shard.count);
  }
  LASTCOT_ASSIGN_OR_RETURN(Json m, ComputeRange(common, opts, robot, start.dir, first, last, name));
  m["robot"] = {{"urdf", opts.urdf}, {"urdf_sha256", urdf_sha},
                {"joints", robot.robot().joint_names()}, {"surface_samples", robot.samples()}};
  const int64_t ok = m["counts"]["episodes"].get<int64_t>();
  const int64_t failed = m["counts"]["failed"].get<int64_t>();
  if (sharded) {
    m["fingerprint"] = start.fingerprint;
    m["options"] = options;
    LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, name, m));
    return StageOutcome{false, ok, failed};
  }
  Json robot_json = m["robot"];
  Json full = FullManifest(start.fingerprint, options, extra, std::move(m));
  full["robot"] = robot_json;
  LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, "calibrate", full));
  RemoveShardParts(start.dir);
  return StageOutcome{false, ok, failed};
}

}  // namespace lastcot
