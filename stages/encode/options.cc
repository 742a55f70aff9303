#include "stages/encode/options.h"

#include <algorithm>

namespace lastcot::encode {
namespace {

constexpr char kWhere[] = "encode";

Status ReadEncoder(const Json& j, const std::string& where, std::vector<std::string> extra_keys,
                   EncoderOptions* o) {
  std::vector<std::string> keys = {"model", "sha256", "architecture", "layer", "projection",
                                   "pooling", "tokens_per_modality", "dim", "num_tokens",
                                   "store_tokens"};
  keys.insert(keys.end(), extra_keys.begin(), extra_keys.end());
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(j, keys, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "model", &o->model, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "sha256", &o->sha256, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "architecture", &o->architecture, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "layer", &o->layer, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "projection", &o->projection, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "pooling", &o->pooling, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "tokens_per_modality", &o->tokens_per_modality, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "dim", &o->dim, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "num_tokens", &o->num_tokens, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "store_tokens", &o->store_tokens, where));
  return Status::Ok();
}

Json EncoderJson(const EncoderOptions& o) {
  return {{"model", o.model},
          {"sha256", o.sha256},
          {"architecture", o.architecture},
          {"layer", o.layer},
          {"projection", o.projection},
          {"pooling", o.pooling},
          {"tokens_per_modality", o.tokens_per_modality},
          {"dim", o.dim},
          {"num_tokens", o.num_tokens},
          {"store_tokens", o.store_tokens}};
}

Status ValidateEncoder(const EncoderOptions& o, const std::string& where) {
  if (!o.enabled()) return Status::Ok();
  if (o.dim < 1) return InvalidArgument(where + ".dim must be >= 1 (the model's token width)");
  if (o.num_tokens < 0) return InvalidArgument(where + ".num_tokens must be >= 0");
  if (o.pooling != "mean" && o.pooling != "none") {
    return InvalidArgument(where + ".pooling must be mean or none, not '" + o.pooling + "'");
  }
  if (o.pooling == "none" && !o.store_tokens) {
    return InvalidArgument(where + ".pooling none keeps no pooled latent: set store_tokens: true");
  }
  if (o.tokens_per_modality < 1) return InvalidArgument(where + ".tokens_per_modality must be >= 1");
  if (o.num_tokens > 0 && o.num_tokens % o.tokens_per_modality != 0) {
    return InvalidArgument(where + ".tokens_per_modality must divide num_tokens");
  }
  if (!o.sha256.empty() && (o.sha256.size() != 64 ||
                            o.sha256.find_first_not_of("0123456789abcdef") != std::string::npos)) {
    return InvalidArgument(where + ".sha256 must be 64 lowercase hex digits");
  }
  return Status::Ok();
}

}  // namespace

VisualOptions::VisualOptions() {
  architecture = "siglip_vit+janus_aligner";
  projection = "janus_aligner";
  dim = 2048;
  num_tokens = 576;
}

GeometricOptions::GeometricOptions() {
  architecture = "uni3d_pointcloud_encoder";
  projection = "trans2embed";
  dim = 1024;
  num_tokens = 512;
}

Status EncodeOptions::Validate() const {
  if (frames != "keyframes" && frames != "all") {
    return InvalidArgument("encode.frames must be keyframes or all, not '" + frames + "'");
  }
  if (batch_size < 1) return InvalidArgument("encode.batch_size must be >= 1");
  if (dtype != "fp32" && dtype != "bf16" && dtype != "fp16") {
    return InvalidArgument("encode.dtype must be fp32, bf16 or fp16, not '" + dtype + "'");
  }
  if (!visual.enabled() && !geometric.enabled()) {
    return InvalidArgument("encode: neither visual.model nor geometric.model is set");
  }
  LASTCOT_RETURN_IF_ERROR(ValidateEncoder(visual, "encode.visual"));
  LASTCOT_RETURN_IF_ERROR(ValidateEncoder(geometric, "encode.geometric"));
  if (visual.enabled()) LASTCOT_RETURN_IF_ERROR(visual.preprocess.Validate());
  if (geometric.enabled()) {
    LASTCOT_RETURN_IF_ERROR(geometric.group.Validate());
    if (geometric.output != "groups" && geometric.output != "cls") {
      return InvalidArgument("encode.geometric.output must be groups or cls");
    }
    if (geometric.output == "groups" && geometric.num_tokens != 0 &&
        geometric.num_tokens != geometric.group.num_group) {
      return InvalidArgument("encode.geometric.num_tokens must equal num_group (" +
                             std::to_string(geometric.group.num_group) + ") for output groups");
    }
  }
  return Status::Ok();
}

Json EncodeOptions::ToJson() const {
  Json v = EncoderJson(visual);
  v["cameras"] = visual.cameras;
  const PreprocessOptions& p = visual.preprocess;
  v["preprocess"] = {{"mode", p.mode},
                     {"image_size", p.image_size},
                     {"min_size", p.min_size},
                     {"mean", p.mean},
                     {"std", p.std},
                     {"resample", "PIL BICUBIC (bit-exact, Pillow 9.4)"}};
  Json g = EncoderJson(geometric);
  g["output"] = geometric.output;
  g["num_group"] = geometric.group.num_group;
  g["group_size"] = geometric.group.group_size;
  g["input"] = geometric.group.rgb ? "xyz_rgb" : "xyz";
  g["normalize"] = geometric.group.normalize;
  g["fps_start"] = 0;
  return {{"frames", frames}, {"batch_size", batch_size}, {"device", device},
          {"dtype", dtype},   {"visual", v},              {"geometric", g}};
}

Result<EncodeOptions> EncodeOptions::FromJson(const Json& j) {
  EncodeOptions o;
  if (j.is_null()) {
    LASTCOT_RETURN_IF_ERROR(o.Validate());
    return o;
  }
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(
      j, {"frames", "batch_size", "device", "dtype", "visual", "geometric"}, kWhere));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "frames", &o.frames, kWhere));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "batch_size", &o.batch_size, kWhere));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "device", &o.device, kWhere));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "dtype", &o.dtype, kWhere));
  if (j.contains("visual") && !j["visual"].is_null()) {
    const Json& v = j["visual"];
    const std::string w = "encode.visual";
    LASTCOT_RETURN_IF_ERROR(ReadEncoder(v, w, {"cameras", "preprocess"}, &o.visual));
    if (v.contains("cameras") && v["cameras"].is_string()) {
      o.visual.cameras = {v["cameras"].get<std::string>()};
    } else {
      LASTCOT_RETURN_IF_ERROR(GetOptional(v, "cameras", &o.visual.cameras, w));
    }
    if (v.contains("preprocess")) {
      const Json& p = v["preprocess"];
      const std::string wp = w + ".preprocess";
      LASTCOT_RETURN_IF_ERROR(
          CheckKnownKeys(p, {"mode", "image_size", "min_size", "mean", "std", "resample"}, wp));
      PreprocessOptions& po = o.visual.preprocess;
      LASTCOT_RETURN_IF_ERROR(GetOptional(p, "mode", &po.mode, wp));
      LASTCOT_RETURN_IF_ERROR(GetOptional(p, "image_size", &po.image_size, wp));
      LASTCOT_RETURN_IF_ERROR(GetOptional(p, "min_size", &po.min_size, wp));
      LASTCOT_RETURN_IF_ERROR(GetOptional(p, "mean", &po.mean, wp));
      LASTCOT_RETURN_IF_ERROR(GetOptional(p, "std", &po.std, wp));
    }
  }
  if (j.contains("geometric") && !j["geometric"].is_null()) {
    const Json& g = j["geometric"];
    const std::string w = "encode.geometric";
    LASTCOT_RETURN_IF_ERROR(ReadEncoder(
        g, w, {"output", "num_group", "group_size", "input", "normalize", "fps_start"},
        &o.geometric));
    LASTCOT_RETURN_IF_ERROR(GetOptional(g, "output", &o.geometric.output, w));
    LASTCOT_RETURN_IF_ERROR(GetOptional(g, "num_group", &o.geometric.group.num_group, w));
    LASTCOT_RETURN_IF_ERROR(GetOptional(g, "group_size", &o.geometric.group.group_size, w));
    LASTCOT_RETURN_IF_ERROR(GetOptional(g, "normalize", &o.geometric.group.normalize, w));
    std::string input = "xyz";
    LASTCOT_RETURN_IF_ERROR(GetOptional(g, "input", &input, w));
    if (input != "xyz" && input != "xyz_rgb") {
      return InvalidArgument(w + ".input must be xyz or xyz_rgb, not '" + input + "'");
    }
    o.geometric.group.rgb = input == "xyz_rgb";
    int64_t start = 0;
    LASTCOT_RETURN_IF_ERROR(GetOptional(g, "fps_start", &start, w));
    if (start != 0) return InvalidArgument(w + ".fps_start: only 0 is supported (deterministic)");
    if (o.geometric.output == "cls" && !g.contains("num_tokens")) o.geometric.num_tokens = 1;
    if (o.geometric.output == "groups" && !g.contains("num_tokens")) {
      o.geometric.num_tokens = o.geometric.group.num_group;
    }
  }
  LASTCOT_RETURN_IF_ERROR(o.Validate());
  return o;
}

}  // namespace lastcot::encode
