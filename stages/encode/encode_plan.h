// What the encode stage decides before any model is loaded: its options, each encoder's identity
// (model sha256, architecture, preprocessing or grouping, dtype), the upstream stages, and so its
// fingerprint. No libtorch: lastcot-encode checks with this whether the stage is up to date and
// starts the libtorch half (lastcot-encode-torch, the stage itself) only when there is work, so an
// up-to-date encode (or `--help`) never maps libtorch's ~150 shared libraries.
//
//   LASTCOT_ASSIGN_OR_RETURN(std::optional<StageOutcome> done, EncodeUpToDate(common, recipe));
//   if (done) return *done;  // else exec lastcot-encode-torch
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "pipeline/json_util.h"
#include "pipeline/stage.h"
#include "stages/encode/options.h"

namespace lastcot {

inline constexpr int kVisual = 0, kGeometric = 1;
inline constexpr const char* kModality[2] = {"visual", "geometric"};

// One configured encoder's identity. A different identity is a different cache folder.
struct EncoderPlan {
  int modality = kVisual;
  std::string model_sha256;
  Json identity;
  std::string key;        // sha256(identity)[:16]
  std::string cache_rel;  // "cache/<modality>-<key>", relative to the stage dir
};

struct EncodePlan {
  encode::EncodeOptions opts;
  Json options;                       // opts.ToJson(): the fingerprinted options
  Json extra;                         // {"<modality>": {"model_sha256", "key"}}: extra inputs
  std::vector<std::string> upstream;  // ingest [, keyframes] [, pointcloud]
  std::vector<EncoderPlan> encoders;  // the enabled ones, visual first
  // What this invocation runs (common.shard): "encode" (a single run or the reduce) or a shard's
  // part, and its extra inputs.
  std::string run_stage;
  Json run_extra;
};

// The options of encoder `modality` (kVisual: opts.visual, kGeometric: opts.geometric).
const encode::EncoderOptions& EncoderOptionsOf(const encode::EncodeOptions& opts, int modality);

// Parses recipe["encode"] and hashes the model files. Errors: bad options, a missing model file
// (named, with the export script), a sha256 other than the recipe's `sha256`.
Result<EncodePlan> PlanEncode(const CommonOptions& common, const Json& recipe);

// The skipped outcome when this invocation (single run, shard or reduce) is up to date, as
// BeginStage decides and logs it; nullopt when it has work to do.
Result<std::optional<StageOutcome>> EncodeUpToDate(const CommonOptions& common, const Json& recipe);

}  // namespace lastcot
