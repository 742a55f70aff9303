#include "stages/keyframes/keyframes_stage.h"

#include "pipeline/episode_io.h"
#include "pipeline/files.h"
#include "pipeline/ingested.h"
#include "pipeline/log.h"
#include "pipeline/ordered_pipeline.h"
#include "stages/keyframes/keyframes.h"

namespace lastcot {

Result<StageOutcome> RunKeyframes(const CommonOptions& common, const Json& recipe) {
  const std::string stage = "keyframes";
  LASTCOT_ASSIGN_OR_RETURN(keyframes::Options opts,
                           keyframes::Options::FromJson(recipe.value(stage, Json::object())));
  const Json options = opts.ToJson();
  LASTCOT_ASSIGN_OR_RETURN(StageStart start, BeginStage(common, stage, options, {"ingest"}));
  if (start.skipped) return *start.skipped;
  const std::string& dir = start.dir;
  LASTCOT_ASSIGN_OR_RETURN(IngestedEpisodes episodes, IngestedEpisodes::Open(common.workspace, true));
  LASTCOT_ASSIGN_OR_RETURN(auto out, AtomicFile::Create(dir + "/keyframes.jsonl"));

  struct Item {
    std::string record, where;
  };
  Progress progress(stage, "episodes", episodes.num_episodes());
  int64_t ok = 0, failed = 0, samples = 0, keyframe_count = 0, fallback = 0;
  Json failed_preview = Json::array();
  const int threads = common.ResolvedThreads();
  Status run = RunOrdered<Item, Json>(
      threads, 2 * threads,
      [&](Item* it) -> Result<bool> {
        LASTCOT_ASSIGN_OR_RETURN(bool more, episodes.NextRecord(&it->record));
        it->where = episodes.where();
        return more;
      },
      [&](Item&& it) -> Json {
        Result<Episode> ep = ParseEpisode(it.record, it.where);
        if (!ep.ok()) return Json{{"id", ""}, {"error", ep.status().message()}};
        Result<keyframes::EpisodeKeyframes> k = keyframes::ComputeEpisodeKeyframes(*ep, opts);
        if (!k.ok()) {
          return Json{{"id", ep->id}, {"error", k.status().WithContext("episode " + ep->id).message()}};
        }
        Json line = keyframes::ToJson(*k);
        line["id"] = ep->id;
        line["num_steps"] = ep->num_steps();
        return line;
      },
      [&](Json&& line) -> Status {
        progress.Add();
        if (line.contains("error")) {
          ++failed;
          LogWarn("keyframes: episode failed, skipped: " + line["error"].get<std::string>());
          if (failed_preview.size() < 100) failed_preview.push_back(line);
        } else {
          ++ok;
          samples += line["samples"].size();
          keyframe_count += line["keyframes"].size();
          fallback += line.value("used_velocity_fallback", false) ? 1 : 0;
        }
        return out->Write(DumpLine(line) + "\n");
      });
  LASTCOT_RETURN_IF_ERROR(run);
  LASTCOT_ASSIGN_OR_RETURN(FileInfo info, out->Commit());
  Json manifest;
  manifest["fingerprint"] = start.fingerprint;
  manifest["options"] = options;
  manifest["outputs"] = Json::array({OutputEntry("keyframes.jsonl", info)});
  manifest["counts"] = {{"episodes", ok},
                        {"failed", failed},
                        {"samples", samples},
                        {"keyframes", keyframe_count},
                        {"episodes_using_velocity_fallback", fallback}};
  manifest["failed_preview"] = failed_preview;
  LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, stage, manifest));
  progress.Finish(std::to_string(ok) + " episodes, " + std::to_string(samples) + " samples, " +
                  std::to_string(failed) + " failed");
  return StageOutcome{false, ok, failed};
}

}  // namespace lastcot
