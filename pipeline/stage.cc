#include "pipeline/stage.h"

#include <CLI/CLI.hpp>

#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <thread>

#include "pipeline/files.h"
#include "pipeline/log.h"
#include "pipeline/record_store.h"

namespace lastcot {
namespace fs = std::filesystem;

int CommonOptions::ResolvedThreads() const {
  if (threads > 0) return threads;
  const unsigned hw = std::thread::hardware_concurrency();
  return hw > 0 ? static_cast<int>(hw) : 1;
}

void AddCommonFlags(CLI::App* app, CommonOptions* opts) {
  app->add_option("--workspace,-w", opts->workspace, "workspace directory")->required();
  app->add_option("--recipe,-r", opts->recipe,
                  "recipe YAML (default: the workspace's recipe.json from the last run)");
  app->add_option("--set", opts->overrides,
                  "override a recipe value, e.g. --set keyframes.policy=stride (repeatable)");
  app->add_option("--threads,-j", opts->threads, "worker threads (0 = all cores)")
      ->check(CLI::NonNegativeNumber);
  app->add_flag("--force", opts->force, "run even when the outputs are up to date");
  app->add_flag("--quiet,-q", opts->quiet, "print warnings and errors only");
}

std::string StageDir(const std::string& workspace, const std::string& stage) {
  return workspace + "/" + stage;
}

Result<Json> LoadRecipe(const CommonOptions& opts) {
  Json recipe;
  if (!opts.recipe.empty()) {
    LASTCOT_ASSIGN_OR_RETURN(recipe, LoadYamlFile(opts.recipe));
  } else {
    const std::string saved = opts.workspace + "/recipe.json";
    if (!fs::exists(saved)) {
      return InvalidArgument("no --recipe given and " + saved +
                             " does not exist (run lastcot-ingest or lastcot-run with --recipe)");
    }
    LASTCOT_ASSIGN_OR_RETURN(recipe, LoadJsonFile(saved));
  }
  if (!recipe.is_object()) return InvalidArgument("recipe must be a mapping");
  for (const std::string& o : opts.overrides) LASTCOT_RETURN_IF_ERROR(ApplyOverride(&recipe, o));
  // A top-level section set to null (`--set encode=null`, or `encode: ~` in the YAML) is a
  // section the recipe does not have: its optional stage (pointcloud, validate, encode) does not
  // run, and the other sections fall back to their defaults. Only top-level keys: inside a
  // section null can mean something of its own (`pointcloud.crop: null` = no crop).
  for (auto it = recipe.begin(); it != recipe.end();) {
    it = it->is_null() ? recipe.erase(it) : std::next(it);
  }
  return recipe;
}

Status SaveRecipe(const std::string& workspace, const Json& recipe) {
  LASTCOT_RETURN_IF_ERROR(MakeDirs(workspace));
  // A run killed while writing the recipe leaves its temporary here (stages clean only their own
  // folders).
  LASTCOT_RETURN_IF_ERROR(RemoveStaleTemporaries(workspace));
  const std::string path = workspace + "/recipe.json";
  const std::string text = DumpJson(recipe);
  // Unchanged: nothing is written, so an up-to-date workspace on read-only storage still runs.
  if (Result<std::string> old = ReadFileToString(path); old.ok() && *old == text) {
    return Status::Ok();
  }
  return WriteFileAtomic(path, text);
}

Result<Json> LoadStageManifest(const std::string& workspace, const std::string& stage) {
  return LoadJsonFile(StageDir(workspace, stage) + "/manifest.json");
}

Result<std::string> StageFingerprint(const std::string& workspace, const std::string& stage,
                                     const Json& options,
                                     const std::vector<std::string>& upstream_stages,
                                     const Json& extra_inputs) {
  Json f;
  f["stage"] = stage;
  f["tool_version"] = LASTCOT_VERSION;
  f["options"] = options;
  f["extra_inputs"] = extra_inputs;
  for (const std::string& up : upstream_stages) {
    const std::string path = StageDir(workspace, up) + "/manifest.json";
    Result<std::string> h = Sha256OfFile(path);
    if (!h.ok()) {
      return NotFound("stage '" + stage + "' needs the output of stage '" + up + "' (" + path +
                      " is missing): run lastcot-" + up + " first");
    }
    f["upstream"][up] = *h;
  }
  return Sha256Hex(DumpLine(f));
}

bool StageUpToDate(const std::string& workspace, const std::string& stage,
                   const std::string& fingerprint, int64_t* recorded_failed) {
  Result<Json> m = LoadStageManifest(workspace, stage);
  if (!m.ok() || !m->is_object()) return false;
  if (m->value("fingerprint", "") != fingerprint) return false;
  const std::string dir = StageDir(workspace, stage);
  for (const Json& o : m->value("outputs", Json::array())) {
    std::error_code ec;
    const std::string p = dir + "/" + o.value("file", "");
    if (!fs::exists(p, ec) || fs::file_size(p, ec) != o.value("bytes", uint64_t{0})) return false;
  }
  if (recorded_failed) *recorded_failed = m->value("/counts/failed"_json_pointer, int64_t{0});
  return true;
}

Status WriteStageManifest(const std::string& workspace, const std::string& stage, Json manifest) {
  manifest["stage"] = stage;
  manifest["tool_version"] = LASTCOT_VERSION;
  const std::string path = StageDir(workspace, stage) + "/manifest.json";
  const std::string old = path + ".old";
  const std::string text = DumpJson(manifest);
  Result<std::string> previous = ReadFileToString(old);
  if (previous.ok() && *previous == text && std::rename(old.c_str(), path.c_str()) == 0) {
    return Status::Ok();  // unchanged: the old file (and its mtime) stays
  }
  LASTCOT_RETURN_IF_ERROR(WriteFileAtomic(path, text));
  std::remove(old.c_str());
  return Status::Ok();
}

Result<StageStart> BeginStage(const CommonOptions& common, const std::string& stage,
                              const Json& options, const std::vector<std::string>& upstream,
                              const Json& extra_inputs,
                              const std::function<bool()>& also_up_to_date) {
  LASTCOT_ASSIGN_OR_RETURN(StageStart start, CheckUpToDate(common, stage, options, upstream,
                                                           extra_inputs, also_up_to_date));
  if (start.skipped) return start;
  LASTCOT_RETURN_IF_ERROR(MakeDirs(start.dir));
  LASTCOT_RETURN_IF_ERROR(RemoveStaleTemporaries(start.dir));
  // The old manifest is moved aside first: if this run dies half-way, the shards it already
  // renamed must not pass for the old run's outputs, so the stage reads as not run until it
  // completes. WriteStageManifest puts an identical old manifest back (keeping its mtime).
  const std::string manifest = start.dir + "/manifest.json";
  if (fs::exists(manifest) && std::rename(manifest.c_str(), (manifest + ".old").c_str()) != 0) {
    return IoError("cannot move " + manifest + " aside: " + std::strerror(errno));
  }
  return start;
}

Result<StageStart> CheckUpToDate(const CommonOptions& common, const std::string& stage,
                                 const Json& options, const std::vector<std::string>& upstream,
                                 const Json& extra_inputs,
                                 const std::function<bool()>& also_up_to_date) {
  StageStart start;
  start.dir = StageDir(common.workspace, stage);
  LASTCOT_ASSIGN_OR_RETURN(start.fingerprint, StageFingerprint(common.workspace, stage, options,
                                                               upstream, extra_inputs));
  int64_t recorded_failed = 0;
  // A shard ("<stage>/shards/<part>") of a stage that is complete with the same options and
  // inputs (its reduce ran, or a single run) has nothing left to do: its part was merged and
  // removed. A re-submitted job chain then skips the finished stages' shards.
  if (const size_t cut = stage.find("/shards/"); !common.force && cut != std::string::npos) {
    const std::string whole = stage.substr(0, cut);
    Json whole_extra = extra_inputs;
    if (whole_extra.is_object()) whole_extra.erase("shard");
    if (whole_extra.is_object() && whole_extra.empty()) whole_extra = Json();
    LASTCOT_ASSIGN_OR_RETURN(std::string fp, StageFingerprint(common.workspace, whole, options,
                                                              upstream, whole_extra));
    if (StageUpToDate(common.workspace, whole, fp, &recorded_failed)) {
      LogInfo(stage + ": up to date, nothing to do (" + whole + " is complete)");
      start.skipped = StageOutcome{true, 0, 0};
      return start;
    }
  }
  if (!common.force && StageUpToDate(common.workspace, stage, start.fingerprint, &recorded_failed) &&
      (!also_up_to_date || also_up_to_date())) {
    LogInfo(stage + ": up to date, nothing to do");
    start.skipped = StageOutcome{true, 0, recorded_failed};
    // A reduce (or single run) killed after its manifest and before removing the parts leaves
    // them behind; the complete stage never needs them again.
    if (stage.find("/shards/") == std::string::npos) RemoveShardParts(start.dir);
    return start;
  }
  return start;
}

Json OutputEntry(const std::string& file, const FileInfo& info) {
  return {{"file", file}, {"bytes", info.num_bytes}, {"sha256", info.sha256}};
}

std::string ShardPart(const std::string& stage, const ShardSpec& shard, int64_t i) {
  return stage + "/shards/" + shard.PartName(i);
}

Json ShardPartExtra(const ShardSpec& shard, int64_t i, const Json& stage_extra) {
  Json e = stage_extra.is_object() ? stage_extra : Json::object();
  e["shard"] = shard.PartName(i);
  return e;
}

Result<Json> LoadFinishedPart(const CommonOptions& common, const std::string& stage,
                              const Json& options, const std::vector<std::string>& upstream,
                              int64_t i, const Json& stage_extra) {
  const ShardSpec& shard = common.shard;
  const std::string part = ShardPart(stage, shard, i);
  LASTCOT_ASSIGN_OR_RETURN(std::string fp,
                           StageFingerprint(common.workspace, part, options, upstream,
                                            ShardPartExtra(shard, i, stage_extra)));
  if (!StageUpToDate(common.workspace, part, fp, nullptr)) {
    return NotFound(stage + ": shard " + shard.PartName(i) + " is missing, incomplete or from "
                    "other options or inputs (run lastcot-" + stage + " --shard-index " +
                    std::to_string(i) + " --num-shards " + std::to_string(shard.count) + " first)");
  }
  return LoadStageManifest(common.workspace, part);
}

Status WriteRecordPart(const CommonOptions& common, const std::string& part,
                       const std::string& fingerprint, const Json& options,
                       const std::vector<ShardFile>& files, int64_t episodes) {
  Json outputs = Json::array(), shard_list = Json::array();
  for (const ShardFile& s : files) {
    outputs.push_back(OutputEntry(s.file, s.info));
    shard_list.push_back({{"file", s.file}, {"records", s.num_records}});
  }
  Json manifest;
  manifest["fingerprint"] = fingerprint;
  manifest["options"] = options;
  manifest["outputs"] = outputs;
  manifest["shards"] = shard_list;
  manifest["counts"] = {{"episodes", episodes}, {"failed", 0}};
  return WriteStageManifest(common.workspace, part, manifest);
}

Status ReplayRecordParts(const CommonOptions& common, const std::string& stage,
                         const Json& options, const std::vector<std::string>& upstream,
                         const std::function<Status(const std::string& record,
                                                    const std::string& where)>& fn) {
  for (int64_t i = 0; i < common.shard.count; ++i) {
    LASTCOT_ASSIGN_OR_RETURN(Json m, LoadFinishedPart(common, stage, options, upstream, i));
    std::vector<std::string> files;
    for (const Json& sh : m.at("shards")) files.push_back(sh.at("file").get<std::string>());
    const std::string dir = StageDir(common.workspace, ShardPart(stage, common.shard, i));
    ShardedRecordReader in(dir, files);
    std::string record;
    for (int64_t n = 0;; ++n) {
      LASTCOT_ASSIGN_OR_RETURN(bool more, in.Next(&record));
      if (!more) break;
      LASTCOT_RETURN_IF_ERROR(fn(record, dir + " record " + std::to_string(n)));
    }
  }
  return Status::Ok();
}

void RemoveShardParts(const std::string& stage_dir) {
  std::error_code ec;
  fs::remove_all(stage_dir + "/shards", ec);
}

StageOutcome ReduceDone(const std::string& stage, const std::string& stage_dir, int64_t num_shards,
                        int64_t ok, int64_t failed) {
  RemoveShardParts(stage_dir);
  LogInfo(stage + ": merged " + std::to_string(num_shards) + " shards, " + std::to_string(ok) +
          " episodes, " + std::to_string(failed) + " failed");
  return StageOutcome{false, ok, failed};
}

namespace {
// Writes the outcome line to the fd lastcot-run gave (best effort: lastcot-run treats a missing
// line as an error of its own).
void ReportOutcome(const StageOutcome& o) {
  const char* fd_text = std::getenv(kOutcomeFdEnv);
  if (fd_text == nullptr || *fd_text == '\0') return;
  char* end = nullptr;
  const long fd = std::strtol(fd_text, &end, 10);
  if (*end != '\0' || fd < 0) return;
  const std::string line = DumpLine(Json{{"skipped", o.skipped},
                                         {"processed", o.processed},
                                         {"failed", o.failed},
                                         {"gate_failed", o.gate_failed}}) + "\n";
  size_t done = 0;
  while (done < line.size()) {
    const ssize_t n = ::write(static_cast<int>(fd), line.data() + done, line.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return;
    done += static_cast<size_t>(n);
  }
}
}  // namespace

int ExitCodeFor(const Result<StageOutcome>& r) {
  if (!r.ok()) {
    LogError(r.status().ToString());
    return kExitFatal;
  }
  ReportOutcome(*r);
  if (r->gate_failed) return kExitGateFailed;
  return r->failed > 0 ? kExitEpisodesFailed : kExitOk;
}

Result<StageOutcome> ParseOutcome(const std::string& line) {
  Json j;
  try {
    j = Json::parse(line);
  } catch (const std::exception&) {
    return InvalidData("not a stage outcome line: '" + line + "'");
  }
  if (!j.is_object()) return InvalidData("not a stage outcome line: '" + line + "'");
  StageOutcome o;
  try {
    o.skipped = j.at("skipped").get<bool>();
    o.processed = j.at("processed").get<int64_t>();
    o.failed = j.at("failed").get<int64_t>();
    o.gate_failed = j.at("gate_failed").get<bool>();
  } catch (const std::exception& e) {
    return InvalidData("not a stage outcome line: '" + line + "': " + e.what());
  }
  return o;
}

}  // namespace lastcot
