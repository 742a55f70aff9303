#include "stages/keyframes/keyframes_stage.h"


#include "pipeline/episode_io.h"
#include "pipeline/files.h"
#include "pipeline/ingested.h"
#include "pipeline/log.h"
#include "pipeline/ordered_pipeline.h"
#include "stages/keyframes/keyframes.h"

namespace lastcot {
namespace {

constexpr int kFailedPreview = 100;  // failed episodes listed in the manifest (the first ones)

// What a run over some episodes counts; shards' counts add up to the single run's.
struct Counts {
  int64_t ok = 0, failed = 0, samples = 0, keyframes = 0, fallback = 0;
  Json failed_preview = Json::array();

  Json ToJson() const {
    return {{"episodes", ok},
            {"failed", failed},
            {"samples", samples},
            {"keyframes", keyframes},
            {"episodes_using_velocity_fallback", fallback}};
  }
  void Merge(const Json& counts, const Json& preview) {
    ok += counts.at("episodes").get<int64_t>();
    failed += counts.at("failed").get<int64_t>();
    samples += counts.at("samples").get<int64_t>();
    keyframes += counts.at("keyframes").get<int64_t>();
    fallback += counts.at("episodes_using_velocity_fallback").get<int64_t>();
    for (const Json& f : preview) {
      if (failed_preview.size() < kFailedPreview) failed_preview.push_back(f);
    }
  }
};

Json Manifest(const std::string& fingerprint, const Json& options, const FileInfo& info,
              const Counts& c) {
  Json manifest;
  manifest["fingerprint"] = fingerprint;
  manifest["options"] = options;
  manifest["outputs"] = Json::array({OutputEntry("keyframes.jsonl", info)});
  manifest["counts"] = c.ToJson();
  manifest["failed_preview"] = c.failed_preview;
  return manifest;
}

// The policy over episodes [first, last) of ingest's order, one line each into dir/keyframes.jsonl.
Result<std::pair<FileInfo, Counts>> ComputeRange(const CommonOptions& common,
                                                 const keyframes::Options& opts,
                                                 const std::string& dir, bool whole,
                                                 const std::string& label) {
  LASTCOT_ASSIGN_OR_RETURN(IngestedEpisodes episodes, IngestedEpisodes::Open(common.workspace, true));
  int64_t first = 0, last = episodes.num_episodes();
  if (!whole) {
    std::tie(first, last) = ShardRange(episodes.num_episodes(), common.shard.index, common.shard.count);
    LASTCOT_RETURN_IF_ERROR(episodes.Restrict(first, last));
  }
  LASTCOT_ASSIGN_OR_RETURN(auto out, AtomicFile::Create(dir + "/keyframes.jsonl"));
  struct Item {
    std::string record, where;
  };
  Progress progress(label, "episodes", last - first);
  Counts c;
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
          ++c.failed;
          LogWarn("keyframes: episode failed, skipped: " + line["error"].get<std::string>());
          if (c.failed_preview.size() < kFailedPreview) c.failed_preview.push_back(line);
        } else {
          ++c.ok;
          c.samples += line["samples"].size();
          c.keyframes += line["keyframes"].size();
          c.fallback += line.value("used_velocity_fallback", false) ? 1 : 0;
        }
        return out->Write(DumpLine(line) + "\n");
      });
  LASTCOT_RETURN_IF_ERROR(run);
  LASTCOT_ASSIGN_OR_RETURN(FileInfo info, out->Commit());
  progress.Finish(std::to_string(c.ok) + " episodes, " + std::to_string(c.samples) + " samples, " +
                  std::to_string(c.failed) + " failed");
  return std::make_pair(info, std::move(c));
}


// Merges the parts into keyframes.jsonl: their lines in shard order are the single run's lines.
Result<StageOutcome> Reduce(const CommonOptions& common, const Json& options) {
  const std::string stage = "keyframes";
  const ShardSpec& shard = common.shard;
  LASTCOT_ASSIGN_OR_RETURN(StageStart start, BeginStage(common, stage, options, {"ingest"}));
  if (start.skipped) return *start.skipped;
  LASTCOT_ASSIGN_OR_RETURN(auto out, AtomicFile::Create(start.dir + "/keyframes.jsonl"));
  Counts c;
  for (int64_t i = 0; i < shard.count; ++i) {
    const std::string part = ShardPart("keyframes", shard, i);
    LASTCOT_ASSIGN_OR_RETURN(Json m, LoadFinishedPart(common, "keyframes", options, {"ingest"}, i));
    c.Merge(m.at("counts"), m.value("failed_preview", Json::array()));
    LASTCOT_RETURN_IF_ERROR(
        AppendFileTo(StageDir(common.workspace, part) + "/keyframes.jsonl", out.get()));
  }
  LASTCOT_ASSIGN_OR_RETURN(FileInfo info, out->Commit());
  LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, stage,
                                             Manifest(start.fingerprint, options, info, c)));
  return ReduceDone("keyframes", start.dir, shard.count, c.ok, c.failed);
}

}  // namespace

Result<StageOutcome> RunKeyframes(const CommonOptions& common, const Json& recipe) {
  const std::string stage = "keyframes";
  LASTCOT_ASSIGN_OR_RETURN(keyframes::Options opts,
                           keyframes::Options::FromJson(recipe.value(stage, Json::object())));
  const Json options = opts.ToJson();
  if (common.shard.reduce) return Reduce(common, options);
  if (common.shard.sharded()) {
    const std::string part = ShardPart("keyframes", common.shard, common.shard.index);
    LASTCOT_ASSIGN_OR_RETURN(StageStart start, BeginStage(common, part, options, {"ingest"},
                                                          ShardPartExtra(common.shard, common.shard.index)));
    if (start.skipped) return *start.skipped;
    LASTCOT_ASSIGN_OR_RETURN(auto r, ComputeRange(common, opts, start.dir, false, part));
    LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, part,
                                               Manifest(start.fingerprint, options, r.first, r.second)));
    return StageOutcome{false, r.second.ok, r.second.failed};
  }
  LASTCOT_ASSIGN_OR_RETURN(StageStart start, BeginStage(common, stage, options, {"ingest"}));
  if (start.skipped) return *start.skipped;
  LASTCOT_ASSIGN_OR_RETURN(auto r, ComputeRange(common, opts, start.dir, true, stage));
  LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, stage,
                                             Manifest(start.fingerprint, options, r.first, r.second)));
  RemoveShardParts(start.dir);
  return StageOutcome{false, r.second.ok, r.second.failed};
}

}  // namespace lastcot
