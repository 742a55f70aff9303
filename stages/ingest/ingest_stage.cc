#include "stages/ingest/ingest_stage.h"

#include <sys/stat.h>

#include <filesystem>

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
  return {{"episodes_per_shard", episodes_per_shard}, {"shard_max_bytes", shard_max_bytes}};
}

Result<IngestOptions> IngestOptions::FromJson(const Json& j) {
  IngestOptions o;
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(j, {"episodes_per_shard", "shard_max_bytes"}, "ingest"));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "episodes_per_shard", &o.episodes_per_shard, "ingest"));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "shard_max_bytes", &o.shard_max_bytes, "ingest"));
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

}  // namespace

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
  Json input_files = Json::array();
  Json stamp = Json::array();
  for (const std::string& f : files) {
    struct stat st {};
    if (::stat(f.c_str(), &st) != 0) return NotFound("input file " + f + " vanished");
    input_files.push_back({{"file", Relative(f, input)}, {"bytes", st.st_size}});
    stamp.push_back({f, st.st_size, st.st_mtim.tv_sec, st.st_mtim.tv_nsec});
  }
  const Json options = {{"format", format},
                        {"reader", reader->EffectiveOptions()},
                        {"ingest", opts.ToJson()}};
  const std::string dir = StageDir(common.workspace, stage);
  const std::string stamp_path = dir + "/.stamp.json";
  const std::string stamp_text = DumpJson({{"input", input}, {"files", stamp}});
  LASTCOT_ASSIGN_OR_RETURN(
      StageStart start, BeginStage(common, stage, options, {}, input_files, [&] {
        Result<std::string> old = ReadFileToString(stamp_path);
        return old.ok() && *old == stamp_text;
      }));
  if (start.skipped) return *start.skipped;
  LogInfo("ingest: " + format + " from " + input + " with " +
          std::to_string(common.ResolvedThreads()) + " threads");
  LASTCOT_ASSIGN_OR_RETURN(auto cursor, reader->Open(input));

  const ShardLimits limits{opts.episodes_per_shard, opts.shard_max_bytes};
  ShardedRecordWriter full_writer(dir, "episodes", limits);
  ShardedRecordWriter lowdim_writer(dir, "lowdim", limits);
  LASTCOT_ASSIGN_OR_RETURN(auto index_file, AtomicFile::Create(dir + "/episodes.jsonl"));
  LASTCOT_ASSIGN_OR_RETURN(auto failed_file, AtomicFile::Create(dir + "/failed.jsonl"));

  Progress progress(stage, "episodes", cursor->expected_items());
  int64_t ok_count = 0, failed_count = 0, steps = 0;
  Json schema;
  Json failed_preview = Json::array();

  const int threads = common.ResolvedThreads();
  Status run = RunOrdered<RawItem, Decoded>(
      threads, 2 * threads,
      [&](RawItem* item) -> Result<bool> {
        LASTCOT_ASSIGN_OR_RETURN(std::optional<RawItem> next, cursor->Next());
        if (!next) return false;
        *item = std::move(*next);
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
          if (failed_preview.size() < 100) failed_preview.push_back(f);
          return failed_file->Write(DumpLine(f) + "\n");
        }
        int64_t shard = 0, index = 0;
        LASTCOT_RETURN_IF_ERROR(full_writer.Add(d.full, &shard, &index));
        LASTCOT_RETURN_IF_ERROR(lowdim_writer.Add(d.lowdim));
        ++ok_count;
        steps += d.steps;
        Json line = {{"id", d.id},       {"shard", shard},
                     {"index", index},   {"steps", d.steps},
                     {"sha256", d.sha256}, {"source_file", d.source_file},
                     {"record_index", d.record_index}};
        return index_file->Write(DumpLine(line) + "\n");
      });
  if (!run.ok()) return run.WithContext("ingest of " + input);

  LASTCOT_ASSIGN_OR_RETURN(std::vector<ShardFile> full_shards, full_writer.Finish());
  LASTCOT_ASSIGN_OR_RETURN(std::vector<ShardFile> lowdim_shards, lowdim_writer.Finish());
  LASTCOT_ASSIGN_OR_RETURN(FileInfo index_info, index_file->Commit());
  LASTCOT_ASSIGN_OR_RETURN(FileInfo failed_info, failed_file->Commit());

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
  manifest["fingerprint"] = start.fingerprint;
  manifest["options"] = options;
  manifest["inputs"] = {{"files", input_files}};
  manifest["shards"] = {{"episodes", shard_list(full_shards)}, {"lowdim", shard_list(lowdim_shards)}};
  outputs.push_back(OutputEntry("episodes.jsonl", index_info));
  outputs.push_back(OutputEntry("failed.jsonl", failed_info));
  manifest["outputs"] = outputs;
  manifest["counts"] = {{"episodes", ok_count}, {"failed", failed_count}, {"steps", steps},
                        {"reader", reader->Counts()}};
  manifest["schema"] = schema;
  manifest["failed_preview"] = failed_preview;
  manifest["conventions"] = {{"camera_pose", "world_from_camera, 4x4 row-major"},
                             {"intrinsics", "3x3 row-major K as stored by the source"},
                             {"depth", "metres, float32, 0 = no measurement"},
                             {"rgb", "the source's encoded bytes, never re-encoded; sources with raw or TIFF pixels (ROS bags, PCL grabber) store lossless PNG"}};
  LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, stage, manifest));
  LASTCOT_RETURN_IF_ERROR(WriteFileAtomic(stamp_path, stamp_text));
  progress.Finish(std::to_string(ok_count) + " episodes, " + std::to_string(steps) + " steps, " +
                  std::to_string(failed_count) + " failed");
  return StageOutcome{false, ok_count, failed_count};
}

}  // namespace lastcot
