#include "stages/ingest/ingest_stage.h"

#include <sys/stat.h>

#include <filesystem>
#include <fstream>
#include <limits>

#include "pipeline/episode_io.h"
#include "pipeline/files.h"
#include "pipeline/log.h"
#include "pipeline/ordered_pipeline.h"
#include "pipeline/reader.h"
#include "pipeline/record_store.h"

namespace lastcot {
namespace fs = std::filesystem;

Status IngestOptions::Validate() const {
  if (episodes_per_shard < 1) return InvalidArgument("ingest.episodes_per_shard must be >= 1");
  if (shard_max_bytes < 1024) return InvalidArgument("ingest.shard_max_bytes must be >= 1024");
  return Status::Ok();
}

Json IngestOptions::ToJson() const {
  Json j = {{"episodes_per_shard", episodes_per_shard}, {"shard_max_bytes", shard_max_bytes}};
  // Only when set, so that workspaces ingested before these options existed stay up to date.
  if (post_read.drop_trailing_nonfinite) j["drop_trailing_nonfinite"] = true;
  if (post_read.derive_actions) j["derive_actions"] = post_read.derive_actions->ToJson();
  return j;
}

Result<IngestOptions> IngestOptions::FromJson(const Json& j) {
  IngestOptions o;
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(j, {"episodes_per_shard", "shard_max_bytes",
                                             "drop_trailing_nonfinite", "derive_actions"},
                                         "ingest"));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "episodes_per_shard", &o.episodes_per_shard, "ingest"));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "shard_max_bytes", &o.shard_max_bytes, "ingest"));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "drop_trailing_nonfinite",
                                      &o.post_read.drop_trailing_nonfinite, "ingest"));
  if (j.contains("derive_actions") && !j["derive_actions"].is_null() &&
      !(j["derive_actions"].is_boolean() && !j["derive_actions"].get<bool>())) {
    LASTCOT_ASSIGN_OR_RETURN(o.post_read.derive_actions,
                             DeriveActionsOptions::FromJson(j["derive_actions"],
                                                            "ingest.derive_actions"));
  }
  LASTCOT_RETURN_IF_ERROR(o.Validate());
  return o;
}

namespace {

struct Decoded {
  int64_t ordinal = 0;
  std::string hint, source_file;
  int64_t record_index = 0;
  Status status;
  std::string id;
  int64_t steps = 0;
  int64_t nonfinite_dropped = 0;  // trailing steps ingest.drop_trailing_nonfinite dropped
  std::string full, lowdim, sha256;
  Json schema;
};

std::string Relative(const std::string& path, const std::string& root) {
  std::error_code ec;
  fs::path base = fs::is_directory(root, ec) ? fs::path(root) : fs::path(root).parent_path();
  fs::path rel = fs::relative(path, base, ec);
  if (ec || rel.empty() || rel.string().starts_with("..")) return path;
  return rel.string();
}

Json SchemaOf(const Episode& ep) {
  Json cams = Json::array();
  for (const auto& c : ep.cameras) {
    cams.push_back({{"name", c.name},
                    {"rgb_encoding", c.rgb_encoding},
                    {"has_depth", !c.depth_m.empty()},
                    {"has_camera_parameters", !c.intrinsics.empty()}});
  }
  return {{"state_names", ep.state.names},
          {"action_names", ep.action.names},
          {"joint_velocity_names", ep.joint_velocities.names},
          {"has_gripper_open", !ep.gripper_open.empty()},
          {"cameras", cams}};
}

constexpr size_t kFailedPreview = 100;  // failed episodes listed in the manifest (the first)

Json IndexLine(const std::string& id, int64_t shard, int64_t index, int64_t steps,
               const std::string& sha256, const std::string& source_file, int64_t record_index) {
  return {{"id", id},         {"shard", shard},   {"index", index},
          {"steps", steps},   {"sha256", sha256}, {"source_file", source_file},
          {"record_index", record_index}};
}

Json IngestManifest(const std::string& fingerprint, const Json& options, const Json& input_files,
                    const std::vector<ShardFile>& full_shards,
                    const std::vector<ShardFile>& lowdim_shards, const FileInfo& index_info,
                    const FileInfo& failed_info, const Json& counts, const Json& schema,
                    const Json& failed_preview) {
  Json outputs = Json::array();
  auto shard_list = [&](const std::vector<ShardFile>& shards) {
    Json a = Json::array();
    for (const ShardFile& s : shards) {
      a.push_back({{"file", s.file}, {"records", s.num_records}, {"sha256", s.info.sha256}});
      outputs.push_back(OutputEntry(s.file, s.info));
    }
    return a;
  };
  Json manifest;
  manifest["fingerprint"] = fingerprint;
  manifest["options"] = options;
  manifest["inputs"] = {{"files", input_files}};
  manifest["shards"] = {{"episodes", shard_list(full_shards)}, {"lowdim", shard_list(lowdim_shards)}};
  outputs.push_back(OutputEntry("episodes.jsonl", index_info));
  outputs.push_back(OutputEntry("failed.jsonl", failed_info));
  manifest["outputs"] = outputs;
  manifest["counts"] = counts;
  manifest["schema"] = schema;
  manifest["failed_preview"] = failed_preview;
  manifest["conventions"] = {{"camera_pose", "world_from_camera, 4x4 row-major"},
                             {"intrinsics", "3x3 row-major K as stored by the source"},
                             {"depth", "metres, float32, 0 = no measurement"},
                             {"rgb", "the source's encoded bytes, never re-encoded; sources with raw or TIFF pixels (ROS bags, PCL grabber) store lossless PNG"}};
  return manifest;
}

std::string ShardStage(const ShardSpec& s, int64_t i) { return "ingest/shards/" + s.PartName(i); }
Json ShardExtra(const Json& input_files, const ShardSpec& s, int64_t i) {
  return {{"input_files", input_files}, {"shard", s.PartName(i)}};
}

// Links `from` to `to` (same file system: no copy; a re-run after a kill finds `to` already
// there), copying only across file systems.
Status LinkOrCopy(const std::string& from, const std::string& to) {
  std::error_code ec;
  if (fs::exists(to, ec) && fs::equivalent(from, to, ec)) return Status::Ok();
  fs::remove(to, ec);
  fs::create_hard_link(from, to, ec);
  if (!ec) return Status::Ok();
  fs::copy_file(from, to, fs::copy_options::overwrite_existing, ec);
  if (ec) return IoError("cannot link or copy " + from + " to " + to + ": " + ec.message());
  return Status::Ok();
}

// Merges the parts in shard order. Their episode files are the single run's files (whole work
// units, see RunIngest), so they are linked into place, not copied; the index lines get their
// file positions in the merged list; counts add up. The parts are removed once the manifest is
// written, so a reduce killed half-way can run again.
Result<StageOutcome> ReduceIngest(const CommonOptions& common, const Json& options,
                                  const Json& input_files, const StageStart& start,
                                  const std::string& stamp_path, const std::string& stamp_text,
                                  const IngestOptions& opts) {
  const ShardSpec& shard = common.shard;
  const std::string& dir = start.dir;
  LASTCOT_ASSIGN_OR_RETURN(auto index_file, AtomicFile::Create(dir + "/episodes.jsonl"));
  LASTCOT_ASSIGN_OR_RETURN(auto failed_file, AtomicFile::Create(dir + "/failed.jsonl"));
  Json counts = {{"episodes", 0}, {"failed", 0}, {"steps", 0}, {"reader", Json::object()}};
  Json schema, failed_preview = Json::array();
  std::vector<ShardFile> full_shards, lowdim_shards;
  for (int64_t i = 0; i < shard.count; ++i) {
    const std::string part = ShardStage(shard, i);
    const std::string part_dir = StageDir(common.workspace, part);
    LASTCOT_ASSIGN_OR_RETURN(std::string fp, StageFingerprint(common.workspace, part, options, {},
                                                              ShardExtra(input_files, shard, i)));
    Result<std::string> part_stamp = ReadFileToString(part_dir + "/.stamp.json");
    if (!StageUpToDate(common.workspace, part, fp, nullptr) || !part_stamp.ok() ||
        *part_stamp != stamp_text) {
      return NotFound("ingest: shard " + shard.PartName(i) + " is missing, incomplete or from "
                      "other options or inputs (run lastcot-ingest --shard-index " +
                      std::to_string(i) + " --num-shards " + std::to_string(shard.count) + ")");
    }
    LASTCOT_ASSIGN_OR_RETURN(Json m, LoadStageManifest(common.workspace, part));
    const Json& part_schema = m["schema"];
    if (schema.is_null()) {
      schema = part_schema;
    } else if (!part_schema.is_null() && part_schema != schema) {
      // A single run would fail the episodes whose layout differs from the first one's; a shard
      // compared them with its own first episode. Mixed layouts cannot be merged faithfully.
      return InvalidData("ingest: shard " + shard.PartName(i) + " has the episode layout " +
                         DumpLine(part_schema) + ", an earlier shard had " + DumpLine(schema) +
                         ": a dataset with mixed layouts must be ingested as one task");
    }
    for (const char* k : {"episodes", "failed", "steps"}) {
      counts[k] = counts[k].get<int64_t>() + m["counts"][k].get<int64_t>();
    }
    AddCounts(&counts["reader"], m["counts"].value("reader", Json::object()));
    if (m["counts"].contains("post_read")) AddCounts(&counts["post_read"], m["counts"]["post_read"]);
    AppendPreview(&failed_preview, m.value("failed_preview", Json::array()), kFailedPreview);
    const int64_t offset = static_cast<int64_t>(full_shards.size());
    for (const auto& [kind, list] : {std::pair{"episodes", &full_shards},
                                     std::pair{"lowdim", &lowdim_shards}}) {
      for (const Json& f : m["shards"][kind]) {
        ShardFile s;
        s.file = f["file"].get<std::string>();
        s.num_records = f["records"].get<int64_t>();
        s.info.sha256 = f["sha256"].get<std::string>();
        LASTCOT_RETURN_IF_ERROR(LinkOrCopy(part_dir + "/" + s.file, dir + "/" + s.file));
        std::error_code ec;
        s.info.num_bytes = fs::file_size(dir + "/" + s.file, ec);
        if (ec) return IoError("cannot stat " + dir + "/" + s.file + ": " + ec.message());
        list->push_back(std::move(s));
      }
    }
    std::ifstream index(part_dir + "/episodes.jsonl");
    std::string line;
    while (std::getline(index, line)) {
      Json j = Json::parse(line);
      j["shard"] = j["shard"].get<int64_t>() + offset;
      LASTCOT_RETURN_IF_ERROR(index_file->Write(DumpLine(j) + "\n"));
    }
    LASTCOT_RETURN_IF_ERROR(AppendFileTo(part_dir + "/failed.jsonl", failed_file.get()));
  }
  // Files of an earlier run that the merged list does not name are stale.
  for (const auto& [prefix, list] : {std::pair{"episodes-", &full_shards},
                                     std::pair{"lowdim-", &lowdim_shards}}) {
    std::vector<std::string> keep;
    for (const ShardFile& s : *list) keep.push_back(s.file);
    LASTCOT_RETURN_IF_ERROR(RemoveFilesNotIn(dir, prefix, keep));
  }
  LASTCOT_ASSIGN_OR_RETURN(FileInfo index_info, index_file->Commit());
  LASTCOT_ASSIGN_OR_RETURN(FileInfo failed_info, failed_file->Commit());
  const Json manifest = IngestManifest(start.fingerprint, options, input_files, full_shards,
                                       lowdim_shards, index_info, failed_info, counts, schema,
                                       failed_preview);
  LASTCOT_RETURN_IF_ERROR(WriteFileAtomic(stamp_path, stamp_text));
  LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, "ingest", manifest));
  return ReduceDone("ingest", dir, shard.count, counts["episodes"].get<int64_t>(),
                    counts["failed"].get<int64_t>());
}

}  // namespace

Status StatInputFiles(const std::vector<std::string>& files, const std::string& input,
                      Json* input_files, Json* stamp) {
  *input_files = Json::array();
  *stamp = Json::array();
  for (const std::string& f : files) {
    struct stat st {};
    if (::stat(f.c_str(), &st) != 0) {
      // Readers list only files that exist (a file an index names but the folder lacks is that
      // episode's error), so this one was there a moment ago.
      return NotFound("input file " + f + " vanished: it was there when the " +
                      "input was listed (is something moving or deleting input files during the "
                      "run?)");
    }
    input_files->push_back({{"file", Relative(f, input)}, {"bytes", st.st_size}});
    stamp->push_back({f, st.st_size, st.st_mtim.tv_sec, st.st_mtim.tv_nsec});
  }
  return Status::Ok();
}

Result<StageOutcome> RunIngest(const CommonOptions& common, const Json& recipe,
                               const std::string& input_arg) {
  const std::string stage = "ingest";
  const Json input_section = recipe.value("input", Json::object());
  LASTCOT_ASSIGN_OR_RETURN(IngestOptions opts,
                           IngestOptions::FromJson(recipe.value("ingest", Json::object())));
  std::string input = input_arg.empty() ? input_section.value("path", "") : input_arg;
  if (input.empty()) return InvalidArgument("no input: pass --input PATH or set input.path");
  if (!fs::exists(input)) return NotFound("input " + input + " does not exist");

  std::string format = input_section.value("format", "");
  if (format.empty()) {
    LASTCOT_ASSIGN_OR_RETURN(format, SniffFormat(input));
  }
  Json reader_options = input_section;
  reader_options.erase("format");
  reader_options.erase("path");
  LASTCOT_ASSIGN_OR_RETURN(auto reader, CreateReader(format, reader_options));
  LASTCOT_ASSIGN_OR_RETURN(std::vector<std::string> files, reader->InputFiles(input));

  // Fingerprint: options and the input files (relative names and sizes). Modification times go
  // only into the stamp: a touched input re-runs ingest, which rewrites nothing when the bytes
  // are the same, so later stages stay up to date.
  Json input_files, stamp;
  LASTCOT_RETURN_IF_ERROR(StatInputFiles(files, input, &input_files, &stamp));
  const Json options = {{"format", format},
                        {"reader", reader->EffectiveOptions()},
                        {"ingest", opts.ToJson()}};
  // A shard is a stage of its own under ingest/shards/ (pipeline/shard.h).
  const std::string stage_name = common.shard.sharded() ? ShardStage(common.shard, common.shard.index) : stage;
  const std::string label = stage_name;
  const std::string stamp_path = StageDir(common.workspace, stage_name) + "/.stamp.json";
  const std::string stamp_text = DumpJson({{"input", input}, {"files", stamp}});
  const Json extra = common.shard.sharded() ? ShardExtra(input_files, common.shard, common.shard.index)
                                            : input_files;
  if (common.shard.sharded() && !common.force) {
    // The whole stage complete for these inputs (its reduce ran, or a single run): the shard has
    // nothing left to do (BeginStage's own check for this cannot see ingest's stamp).
    LASTCOT_ASSIGN_OR_RETURN(std::string fp,
                             StageFingerprint(common.workspace, stage, options, {}, input_files));
    Result<std::string> whole_stamp = ReadFileToString(StageDir(common.workspace, stage) + "/.stamp.json");
    if (StageUpToDate(common.workspace, stage, fp, nullptr) && whole_stamp.ok() &&
        *whole_stamp == stamp_text) {
      LogInfo(stage_name + ": up to date, nothing to do (ingest is complete)");
      return StageOutcome{true, 0, 0};
    }
  }
  LASTCOT_ASSIGN_OR_RETURN(
      StageStart start, BeginStage(common, stage_name, options, {}, extra, [&] {
        Result<std::string> old = ReadFileToString(stamp_path);
        return old.ok() && *old == stamp_text;
      }));
  if (start.skipped) return *start.skipped;
  const std::string& out_dir = start.dir;
  if (common.shard.reduce) {
    return ReduceIngest(common, options, input_files, start, stamp_path, stamp_text, opts);
  }
  LogInfo(label + ": " + format + " from " + input + " with " +
          std::to_string(common.ResolvedThreads()) + " threads");
  LASTCOT_ASSIGN_OR_RETURN(auto cursor, reader->Open(input));
  // Work units: items [u U, (u + 1) U) of the cursor's order, U = episodes_per_shard. A unit's
  // episodes go to files of their own (ShardedRecordWriter::StartUnit), so the files depend on
  // nothing outside the unit. A shard takes a contiguous block of whole units and writes exactly
  // the single run's files for them, which the reduce links into place without copying. The last
  // shard takes whatever follows its first item, so a wrong count costs balance, never data.
  const int64_t unit_items = opts.episodes_per_shard;
  int64_t first = 0, last = -1;
  if (common.shard.sharded()) {
    int64_t n = cursor->expected_items();
    if (n <= 0) {
      // The source's metadata does not say (e.g. an RLDS folder without shardLengths): count the
      // items with a second cursor. Skip() passes over items without decoding them (RLDS seeks
      // from record header to record header), so this costs a walk over the files' framing.
      LASTCOT_ASSIGN_OR_RETURN(auto counter, reader->Open(input));
      LASTCOT_ASSIGN_OR_RETURN(n, counter->Skip(std::numeric_limits<int64_t>::max()));
    }
    const int64_t units = (n + unit_items - 1) / unit_items;
    const auto [first_unit, last_unit] = ShardRange(units, common.shard.index, common.shard.count);
    first = first_unit * unit_items;
    last = common.shard.index + 1 == common.shard.count ? -1 : last_unit * unit_items;
    LASTCOT_ASSIGN_OR_RETURN(int64_t skipped, cursor->Skip(first));
    if (skipped < first) last = first;  // the input has fewer items than it said: none left
  }
  const int64_t expected = last >= 0 ? last - first : cursor->expected_items() - first;

  const ShardLimits limits{opts.episodes_per_shard, opts.shard_max_bytes};
  ShardedRecordWriter full_writer(out_dir, "episodes", limits);
  ShardedRecordWriter lowdim_writer(out_dir, "lowdim", limits);
  LASTCOT_ASSIGN_OR_RETURN(auto index_file, AtomicFile::Create(out_dir + "/episodes.jsonl"));
  LASTCOT_ASSIGN_OR_RETURN(auto failed_file, AtomicFile::Create(out_dir + "/failed.jsonl"));

  Progress progress(label, "episodes", std::max<int64_t>(expected, 0));
  int64_t ok_count = 0, failed_count = 0, steps = 0, taken = 0;
  int64_t nonfinite_steps_dropped = 0, nonfinite_episodes = 0;
  Json schema;
  Json failed_preview = Json::array();

  const int threads = common.ResolvedThreads();
  Status run = RunOrdered<RawItem, Decoded>(
      threads, 2 * threads,
      [&](RawItem* item) -> Result<bool> {
        if (last >= 0 && first + taken >= last) return false;
        LASTCOT_ASSIGN_OR_RETURN(std::optional<RawItem> next, cursor->Next());
        if (!next) return false;
        *item = std::move(*next);
        item->ordinal = first + taken++;  // the position in the cursor's order decides the unit
        return true;
      },
      [&](RawItem&& item) -> Decoded {
        Decoded d;
        d.ordinal = item.ordinal;
        d.hint = item.episode_hint;
        d.source_file = Relative(item.source_file, input);
        d.record_index = item.record_index;
        Result<Episode> ep = reader->Decode(item);
        if (!ep.ok()) {
          d.status = ep.status();
          return d;
        }
        // Readers check their episodes' structure; the numbers are checked here, after the
        // fix-ups that may drop trailing non-finite steps or derive actions. Checked here for
        // every reader, too, so that none can store an episode whose names (camera names become
        // parts of file names downstream) or text the later stages rely on were not checked.
        Result<int64_t> dropped = ApplyPostRead(opts.post_read, &*ep);
        if (!dropped.ok()) {
          d.status = dropped.status();
          return d;
        }
        d.nonfinite_dropped = *dropped;
        ep->provenance.source_file = d.source_file;
        d.id = ep->id;
        d.steps = ep->num_steps();
        d.schema = SchemaOf(*ep);
        d.full = EpisodeToProto(*ep, false).SerializeAsString();
        d.lowdim = EpisodeToProto(*ep, true).SerializeAsString();
        d.sha256 = Sha256Hex(d.full);
        return d;
      },
      [&](Decoded&& d) -> Status {
        progress.Add();
        // Ids are unique by construction (every reader derives them from a distinct source file
        // and record); no set of seen ids is kept, so memory does not grow with the dataset.
        Status st = d.status;
        if (st.ok()) {
          if (schema.is_null()) {
            schema = d.schema;
          } else if (schema != d.schema) {
            st = InvalidData("episode " + d.id + ": layout (state/action names, cameras) " +
                             DumpLine(d.schema) + " differs from the dataset's " + DumpLine(schema));
          }
        }
        if (!st.ok()) {
          ++failed_count;
          LogWarn("ingest: episode failed, skipped: " + st.message());
          Json f = {{"id", d.id.empty() ? d.hint : d.id},
                    {"source_file", d.source_file},
                    {"record_index", d.record_index},
                    {"error", st.message()}};
          if (failed_preview.size() < kFailedPreview) failed_preview.push_back(f);
          return failed_file->Write(DumpLine(f) + "\n");
        }
        int64_t shard = 0, index = 0;
        LASTCOT_RETURN_IF_ERROR(full_writer.StartUnit(d.ordinal / unit_items));
        LASTCOT_RETURN_IF_ERROR(lowdim_writer.StartUnit(d.ordinal / unit_items));
        LASTCOT_RETURN_IF_ERROR(full_writer.Add(d.full, &shard, &index));
        LASTCOT_RETURN_IF_ERROR(lowdim_writer.Add(d.lowdim));
        ++ok_count;
        steps += d.steps;
        nonfinite_steps_dropped += d.nonfinite_dropped;
        if (d.nonfinite_dropped > 0) ++nonfinite_episodes;
        return index_file->Write(DumpLine(IndexLine(d.id, shard, index, d.steps, d.sha256,
                                                    d.source_file, d.record_index)) + "\n");
      });
  if (!run.ok()) return run.WithContext("ingest of " + input);

  LASTCOT_ASSIGN_OR_RETURN(std::vector<ShardFile> full_shards, full_writer.Finish());
  LASTCOT_ASSIGN_OR_RETURN(std::vector<ShardFile> lowdim_shards, lowdim_writer.Finish());
  LASTCOT_ASSIGN_OR_RETURN(FileInfo index_info, index_file->Commit());
  LASTCOT_ASSIGN_OR_RETURN(FileInfo failed_info, failed_file->Commit());
  Json counts = {{"episodes", ok_count}, {"failed", failed_count}, {"steps", steps},
                 {"reader", reader->Counts()}};
  if (opts.post_read.drop_trailing_nonfinite) {
    counts["post_read"] = {{"trailing_nonfinite_steps_dropped", nonfinite_steps_dropped},
                           {"episodes_with_trailing_nonfinite_dropped", nonfinite_episodes}};
  }
  const Json manifest = IngestManifest(start.fingerprint, options, input_files, full_shards,
                                       lowdim_shards, index_info, failed_info, counts, schema,
                                       failed_preview);
  // The stamp first: the stage is complete once its manifest exists, and a run killed between
  // the two writes must not leave a complete manifest without its stamp (ingest would run again).
  LASTCOT_RETURN_IF_ERROR(WriteFileAtomic(stamp_path, stamp_text));
  LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, stage_name, manifest));
  if (!common.shard.sharded()) RemoveShardParts(out_dir);
  progress.Finish(std::to_string(ok_count) + " episodes, " + std::to_string(steps) + " steps, " +
                  std::to_string(failed_count) + " failed");
  return StageOutcome{false, ok_count, failed_count};
}

}  // namespace lastcot
