// What every stage shares: the workspace layout, the recipe, stage manifests, the up-to-date
// check and exit codes. Stages meet only through these files; a stage never includes another
// stage's headers (tests/python/layering_test.py checks it).
//
// Workspace layout (DIR is --workspace; the stages in lastcot-run's order, each stage's header
// describes its files):
//   DIR/recipe.json            the effective recipe of the last run (stages run alone read it)
//   DIR/<stage>/manifest.json  what the stage produced, from what, with which options
//   DIR/<stage>/shards/IIIII-of-NNNNN/  shard I's partial output and manifest (--shard-index,
//                              --num-shards); the reduce (--reduce) merges them, then removes them
//   DIR/ingest/                episodes-NNNNN.tfrecord, lowdim-NNNNN.tfrecord (sharded runs:
//                              episodes-UUUUU-KKK.tfrecord ...), episodes.jsonl, failed.jsonl
//   DIR/keyframes/             keyframes.jsonl
//   DIR/validate/              findings.jsonl, report.json, report.html, quarantine.json
//   DIR/pointcloud/            clouds-NNNNN.tfrecord, failed.jsonl, inspect/
//   DIR/encode/                cache/<modality>-<key>/ (the latent cache), latents.jsonl,
//                              failed.jsonl
//   DIR/tokenize/              dataset_statistics.json, tokens-NNNNN.tfrecord
//   DIR/assemble/              <dataset>-<split>-NNNNNN.tar (WebDataset shards), episodes.jsonl,
//                              dataset_statistics.json, last0/ (writers: [..., last0])
//
// A stage is up to date when its manifest exists, its fingerprint equals the one computed now
// (stage name, tool version, effective options, and the sha256 of each upstream manifest) and
// every output file it lists exists with the recorded size. Upstream manifests are byte-identical
// when their contents are, so a re-run that changes nothing upstream skips everything downstream.
#pragma once

#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "pipeline/files.h"
#include "pipeline/json_util.h"
#include "pipeline/shard.h"
#include "pipeline/status.h"

namespace CLI {
class App;
}

namespace lastcot {

// Exit codes of every executable.
inline constexpr int kExitOk = 0;
inline constexpr int kExitEpisodesFailed = 1;  // ran to the end; some episodes failed (listed)
inline constexpr int kExitFatal = 2;           // could not run (bad options, unreadable input)
inline constexpr int kExitGateFailed = 3;      // lastcot-validate's quality gate failed

struct CommonOptions {
  std::string workspace;              // --workspace DIR (required)
  std::string recipe;                 // --recipe FILE; default DIR/recipe.json
  std::vector<std::string> overrides; // --set key.path=value (YAML value), applied in order
  int threads = 0;                    // --threads N; 0 = all hardware threads
  bool force = false;                 // --force: run even when up to date
  bool quiet = false;                 // --quiet: warnings and errors only
  ShardSpec shard;                    // --shard-index / --num-shards / --reduce (pipeline/shard.h)
  int ResolvedThreads() const;
};

void AddCommonFlags(CLI::App* app, CommonOptions* opts);

// Loads the recipe (YAML) from opts.recipe or DIR/recipe.json, applies --set overrides, then
// drops every top-level key whose value is null: `--set encode=null` switches a section (and so
// its optional stage) off.
Result<Json> LoadRecipe(const CommonOptions& opts);
// Writes DIR/recipe.json (only when it changed).
Status SaveRecipe(const std::string& workspace, const Json& recipe);

std::string StageDir(const std::string& workspace, const std::string& stage);

struct StageOutcome {
  bool skipped = false;     // up to date, nothing done
  int64_t processed = 0;    // episodes (or samples) done
  int64_t failed = 0;       // episodes failed (this run or, when skipped, the recorded run)
  bool gate_failed = false; // validate: the quality gate failed (this run or the recorded one)
};

// Fingerprint of a stage run: sha256 over stage, tool version, options and upstream manifests.
Result<std::string> StageFingerprint(const std::string& workspace, const std::string& stage,
                                     const Json& options,
                                     const std::vector<std::string>& upstream_stages,
                                     const Json& extra_inputs = Json());
// True when DIR/<stage>/manifest.json has this fingerprint and all its outputs exist.
bool StageUpToDate(const std::string& workspace, const std::string& stage,
                   const std::string& fingerprint, int64_t* recorded_failed);
Result<Json> LoadStageManifest(const std::string& workspace, const std::string& stage);
// Writes the manifest atomically. It must contain "outputs": [{"file", "bytes", "sha256"}].
Status WriteStageManifest(const std::string& workspace, const std::string& stage, Json manifest);

// The start every stage shares: computes the fingerprint and, unless --force, returns a skipped
// outcome when the stage is up to date (and `also_up_to_date`, when given, agrees); otherwise
// creates the stage directory, removes temporaries a killed run left there, and removes the
// stage's old manifest (a stage is complete exactly when its manifest exists).
//   LASTCOT_ASSIGN_OR_RETURN(StageStart start, BeginStage(common, "keyframes", options, {"ingest"}));
//   if (start.skipped) return *start.skipped;
struct StageStart {
  std::string fingerprint;
  std::string dir;
  std::optional<StageOutcome> skipped;
};
Result<StageStart> BeginStage(const CommonOptions& common, const std::string& stage,
                              const Json& options, const std::vector<std::string>& upstream,
                              const Json& extra_inputs = Json(),
                              const std::function<bool()>& also_up_to_date = nullptr);
// BeginStage's first half: the fingerprint and, when the stage (or shard) is up to date, the
// skipped outcome (logged as BeginStage logs it); it prepares nothing. For an executable that
// decides whether to load its heavy half at all (lastcot-encode and libtorch).
Result<StageStart> CheckUpToDate(const CommonOptions& common, const std::string& stage,
                                 const Json& options, const std::vector<std::string>& upstream,
                                 const Json& extra_inputs = Json(),
                                 const std::function<bool()>& also_up_to_date = nullptr);

// {"file": name, "bytes": ..., "sha256": ...}: an entry of a manifest's "outputs".
Json OutputEntry(const std::string& file, const FileInfo& info);

// The exit status of a stage executable for its outcome (logging the error when there is one).
// When the environment has LASTCOT_OUTCOME_FD (lastcot-run starts every stage as a child process,
// tools/stage_process.h), the outcome is also written there as one JSON line, e.g.
// {"skipped":false,"processed":25,"failed":0,"gate_failed":false}, for lastcot-run's summary.
int ExitCodeFor(const Result<StageOutcome>& r);
inline constexpr char kOutcomeFdEnv[] = "LASTCOT_OUTCOME_FD";
// That line back; an error when it is not one.
Result<StageOutcome> ParseOutcome(const std::string& line);

// Sharded stages (pipeline/shard.h). Part i of `stage` is the stage "<stage>/shards/IIIII-of-NNNNN"
// with the stage's options and upstream stages and, as extra inputs, the stage's own plus
// {"shard": "IIIII-of-NNNNN"}.
std::string ShardPart(const std::string& stage, const ShardSpec& shard, int64_t i);
Json ShardPartExtra(const ShardSpec& shard, int64_t i, const Json& stage_extra = Json());
// The reduce's check of part i: complete and made with these options and inputs (else NotFound
// naming the shard and the command that makes it). Returns the part's manifest.
Result<Json> LoadFinishedPart(const CommonOptions& common, const std::string& stage,
                              const Json& options, const std::vector<std::string>& upstream,
                              int64_t i, const Json& stage_extra = Json());

// Stages whose shards keep one record per episode for the reduce to replay in order (validate,
// assemble): the part manifest listing the record files, and the replay over all parts in shard
// order (the episodes in order), `fn(record, where)` for each.
struct ShardFile;
Status WriteRecordPart(const CommonOptions& common, const std::string& part,
                       const std::string& fingerprint, const Json& options,
                       const std::vector<ShardFile>& files, int64_t episodes);
Status ReplayRecordParts(const CommonOptions& common, const std::string& stage,
                         const Json& options, const std::vector<std::string>& upstream,
                         const std::function<Status(const std::string& record,
                                                    const std::string& where)>& fn);

// Once the stage manifest is written: RemoveShardParts removes
// DIR/<stage>/shards (a single run's stale parts of an earlier sharded attempt); ReduceDone also
// logs the merge and returns the reduce's outcome. The stage reads as complete without its parts.
void RemoveShardParts(const std::string& stage_dir);
StageOutcome ReduceDone(const std::string& stage, const std::string& stage_dir, int64_t num_shards,
                        int64_t ok, int64_t failed);

}  // namespace lastcot
