#include "stages/encode/encode_plan.h"

#include <filesystem>

#include "pipeline/files.h"
#include "pipeline/shard.h"

namespace lastcot {
namespace {

using encode::EncodeOptions;
using encode::EncoderOptions;

Json Identity(int modality, const EncodeOptions& o, const std::string& sha) {
  const EncoderOptions& e = EncoderOptionsOf(o, modality);
  Json id = {{"modality", kModality[modality]},
             {"model_sha256", sha},
             {"architecture", e.architecture},
             {"layer", e.layer},
             {"projection", e.projection},
             {"pooling", e.pooling},
             {"tokens_per_modality", e.tokens_per_modality},
             {"dim", e.dim},
             {"num_tokens", e.num_tokens},
             {"dtype", o.dtype}};
  const Json all = o.ToJson();
  if (modality == kVisual) {
    id["preprocess"] = all["visual"]["preprocess"];
  } else {
    const Json& g = all["geometric"];
    id["grouping"] = {{"num_group", g["num_group"]}, {"group_size", g["group_size"]},
                      {"input", g["input"]},         {"normalize", g["normalize"]},
                      {"fps_start", g["fps_start"]}, {"output", g["output"]},
                      {"arithmetic", "float32 (dx*dx + dy*dy) + dz*dz, ties to the lowest index"}};
  }
  return id;
}

}  // namespace

const EncoderOptions& EncoderOptionsOf(const EncodeOptions& opts, int modality) {
  return modality == kVisual ? static_cast<const EncoderOptions&>(opts.visual)
                             : static_cast<const EncoderOptions&>(opts.geometric);
}

Result<EncodePlan> PlanEncode(const CommonOptions& common, const Json& recipe) {
  EncodePlan plan;
  LASTCOT_ASSIGN_OR_RETURN(plan.opts, EncodeOptions::FromJson(recipe.value("encode", Json())));
  plan.options = plan.opts.ToJson();
  // Identity first: the fingerprint needs the model files' hashes.
  plan.extra = Json::object();
  for (int m : {kVisual, kGeometric}) {
    const EncoderOptions& eo = EncoderOptionsOf(plan.opts, m);
    if (!eo.enabled()) continue;
    EncoderPlan e;
    e.modality = m;
    std::error_code ec;
    if (!std::filesystem::is_regular_file(eo.model, ec)) {
      return NotFound(std::string("encode.") + kModality[m] + ".model " + eo.model +
                      ": no such file (export it with tools/export_encoders.py)");
    }
    LASTCOT_ASSIGN_OR_RETURN(e.model_sha256, Sha256OfFile(eo.model));
    if (!eo.sha256.empty() && eo.sha256 != e.model_sha256) {
      return InvalidData(std::string("encode.") + kModality[m] + ".model " + eo.model +
                         " has sha256 " + e.model_sha256 + " but the recipe expects " + eo.sha256);
    }
    e.identity = Identity(m, plan.opts, e.model_sha256);
    e.key = Sha256Hex(DumpLine(e.identity)).substr(0, 16);
    e.cache_rel = std::string("cache/") + kModality[m] + "-" + e.key;
    plan.extra[kModality[m]] = {{"model_sha256", e.model_sha256}, {"key", e.key}};
    plan.encoders.push_back(std::move(e));
  }
  plan.upstream = {"ingest"};
  if (plan.opts.frames == "keyframes") plan.upstream.push_back("keyframes");
  if (plan.opts.geometric.enabled()) plan.upstream.push_back("pointcloud");
  const ShardSpec& shard = common.shard;
  if (shard.sharded()) {
    plan.run_stage = ShardPart("encode", shard, shard.index);
    plan.run_extra = ShardPartExtra(shard, shard.index, plan.extra);
  } else {
    plan.run_stage = "encode";
    plan.run_extra = plan.extra;
  }
  return plan;
}

Result<std::optional<StageOutcome>> EncodeUpToDate(const CommonOptions& common,
                                                   const Json& recipe) {
  LASTCOT_ASSIGN_OR_RETURN(EncodePlan plan, PlanEncode(common, recipe));
  LASTCOT_ASSIGN_OR_RETURN(StageStart start, CheckUpToDate(common, plan.run_stage, plan.options,
                                                           plan.upstream, plan.run_extra));
  return start.skipped;
}

}  // namespace lastcot
