#include "stages/validate/validate_stage.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <regex>
#include <set>
#include <unordered_map>

#include "pipeline/cloud.pb.h"
#include "pipeline/episode_io.h"
#include "pipeline/files.h"
#include "pipeline/frames.h"
#include "pipeline/image.h"
#include "pipeline/ingested.h"
#include "pipeline/latents.pb.h"
#include "pipeline/log.h"
#include "pipeline/ordered_pipeline.h"
#include "pipeline/record_store.h"
#include "pipeline/shard.h"
#include "pipeline/stage.h"
#include "pipeline/statistics.h"
#include "stages/validate/checks.h"
#include "stages/validate/diagnostics.h"
#include "stages/validate/report_html.h"

namespace lastcot {
namespace {

constexpr int kHistogramBins = 30;
constexpr int kThumbnailWidth = 96;
constexpr int kMaxWorst = 10;  // worst findings listed per check
constexpr size_t kMaxSectionFindings = 50;  // findings listed in an episode's report section
// Latent diagnostics use the first episodes only: the covariance update costs dims^2 per vector
// (2048-d SigLIP latents: ~1,500 vectors/s), so a whole large dataset would take hours.
constexpr int64_t kMaxLatentEpisodes = 500;

std::string Base64(const std::string& in) {
  static const char* kTable = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  out.reserve((in.size() + 2) / 3 * 4);
  size_t i = 0;
  for (; i + 2 < in.size(); i += 3) {
    const uint32_t v = (uint8_t(in[i]) << 16) | (uint8_t(in[i + 1]) << 8) | uint8_t(in[i + 2]);
    for (int s : {18, 12, 6, 0}) out.push_back(kTable[(v >> s) & 63]);
  }
  if (i < in.size()) {
    uint32_t v = uint8_t(in[i]) << 16;
    if (i + 1 < in.size()) v |= uint8_t(in[i + 1]) << 8;
    out.push_back(kTable[(v >> 18) & 63]);
    out.push_back(kTable[(v >> 12) & 63]);
    out.push_back(i + 1 < in.size() ? kTable[(v >> 6) & 63] : '=');
    out.push_back('=');
  }
  return out;
}

Json FindingJson(const Finding& f, const std::string& id, int64_t ordinal) {
  return {{"episode", id},
          {"ordinal", ordinal},
          {"check", f.check},
          {"severity", SeverityName(f.severity)},
          {"step", f.step},
          {"camera", f.camera},
          {"value", std::isfinite(f.value) ? Json(f.value) : Json(nullptr)},
          {"message", f.message}};
}

// An ingest error message names its step ("... step 4: ..."): the finding's step.
int64_t StepInMessage(const std::string& m) {
  static const std::regex kStep("step ([0-9]+)");
  std::smatch match;
  return std::regex_search(m, match, kStep) ? std::stoll(match[1]) : -1;
}

struct Item {
  int64_t ordinal = 0;
  std::string record, where;
  Json keyframes;
  std::string clouds;  // the pointcloud stage's record, when it ran
  Json latents;        // the episode's line of DIR/encode/latents.jsonl, when encode ran
};

// A latent modality for the diagnostics, from the encode stage's manifest.
struct LatentSource {
  std::string modality, camera, key;
  int64_t dims = 0;  // tokens_per_modality x dim (the pooled latent, flattened)
};

struct Checked {
  Status status;  // fatal (the workspace is inconsistent)
  std::string id, instruction, hash;
  int64_t ordinal = 0, steps = 0;
  double rate_hz = 0;
  std::vector<Finding> findings;
  std::vector<double> state, action;  // row-major values, for statistics and diagnostics
  int64_t state_dims = 0, action_dims = 0;
  std::vector<int64_t> keyframes;
  std::optional<Json> section;  // the report's episode section (traces, thumbnails)
  // Per latent modality: steps x dims latents when every step of the episode has one; empty
  // (with `latent_gap` set) otherwise.
  std::vector<std::vector<double>> latents;
  std::vector<std::string> latent_gap;
  std::vector<std::vector<double>> residuals;  // per validate.action_relation pair
};

std::vector<int64_t> KeyframeSteps(const Json& kf) {
  std::vector<int64_t> out;
  if (!kf.is_object() || !kf.contains("keyframes")) return out;
  for (const Json& k : kf["keyframes"]) {
    if (k.is_object() && k.contains("index")) out.push_back(k["index"].get<int64_t>());
  }
  std::sort(out.begin(), out.end());
  return out;
}

// Downsampled per-dimension traces for the report.
Json Traces(const NamedMatrix& m, const std::vector<int64_t>& rows) {
  Json values = Json::array();
  for (int64_t c = 0; c < m.cols(); ++c) {
    Json v = Json::array();
    for (int64_t r : rows) v.push_back(m.at(r, c));
    values.push_back(v);
  }
  return {{"names", m.names}, {"values", values}};
}

Json Section(const Episode& ep, int64_t ordinal, const std::vector<Finding>& findings,
             const std::vector<int64_t>& keyframes, const ValidateOptions& o) {
  const int64_t n = ep.num_steps();
  std::vector<int64_t> rows;
  const int64_t every = std::max<int64_t>(1, (n + o.trace_points - 1) / o.trace_points);
  for (int64_t t = 0; t < n; t += every) rows.push_back(t);
  Json s;
  s["id"] = ep.id;
  s["ordinal"] = ordinal;
  s["steps"] = n;
  s["instruction"] = ep.instruction;
  int64_t errors = 0, warnings = 0;
  Json fl = Json::array();
  for (const Finding& f : findings) {
    errors += f.severity == Severity::kError;
    warnings += f.severity == Severity::kWarning;
    if (fl.size() < kMaxSectionFindings) {
      fl.push_back({{"check", f.check}, {"severity", SeverityName(f.severity)}, {"step", f.step},
                    {"message", f.message}});
    }
  }
  s["errors"] = errors;
  s["warnings"] = warnings;
  s["findings"] = fl;
  Json tr;
  tr["steps"] = rows;
  tr["state"] = Traces(ep.state, rows);
  if (!ep.action.empty()) tr["action"] = Traces(ep.action, rows);
  if (!ep.gripper_open.empty()) {
    Json g = Json::array();
    for (int64_t r : rows) g.push_back(ep.gripper_open[r]);
    tr["gripper_open"] = g;
  }
  s["traces"] = tr;
  s["keyframes"] = keyframes;
  // Thumbnails of the keyframes (else the first, middle and last frame) of the first camera.
  Json thumbs = Json::array();
  const CameraStream* cam = nullptr;
  for (const CameraStream& c : ep.cameras) {
    if (!c.rgb.empty()) {
      cam = &c;
      break;
    }
  }
  if (cam != nullptr) {
    std::vector<int64_t> steps = keyframes;
    if (steps.empty()) steps = {0, n / 2, n - 1};
    std::set<int64_t> unique(steps.begin(), steps.end());
    int shown = 0;
    for (int64_t t : unique) {
      if (t < 0 || t >= static_cast<int64_t>(cam->rgb.size()) || shown >= 8) continue;
      Result<cv::Mat> img = DecodeImage(cam->rgb[t], cv::IMREAD_COLOR);
      if (!img.ok()) continue;
      cv::Mat small;
      const double scale = static_cast<double>(kThumbnailWidth) / std::max(img->cols, 1);
      cv::resize(*img, small, cv::Size(), std::min(scale, 1.0), std::min(scale, 1.0),
                 cv::INTER_AREA);
      Result<std::string> jpg = EncodeImage(".jpg", small, {cv::IMWRITE_JPEG_QUALITY, 80});
      if (!jpg.ok()) continue;
      thumbs.push_back({{"step", t},
                        {"camera", cam->name},
                        {"data_uri", "data:image/jpeg;base64," + Base64(*jpg)}});
      ++shown;
    }
  }
  s["thumbnails"] = thumbs;
  return s;
}

// Top views (x, y) of the clouds at the keyframes (else the first frames), 256 points each.
Json CloudPreviews(const pb::pointcloud::EpisodeClouds& clouds, const std::vector<int64_t>& keyframes) {
  Json out = Json::array();
  std::set<int64_t> wanted(keyframes.begin(), keyframes.end());
  for (const pb::pointcloud::Frame& f : clouds.frames()) {
    if (out.size() >= 4) break;
    if (!f.valid() || (!wanted.empty() && !wanted.count(f.step()))) continue;
    const int64_t n = f.num_points();
    if (f.xyz().size() != static_cast<size_t>(n) * 12 || n == 0) continue;
    const float* xyz = reinterpret_cast<const float*>(f.xyz().data());
    const int64_t every = std::max<int64_t>(1, n / 256);
    Json pts = Json::array();
    for (int64_t i = 0; i < n; i += every) pts.push_back({xyz[3 * i], xyz[3 * i + 1]});
    out.push_back({{"step", f.step()}, {"points", pts}, {"view", "top (x, y)"}});
  }
  return out;
}

// The episode's latents of `src` as a dense steps x dims matrix, or why not (a step without a
// latent: the encode stage ran on keyframes only).
Result<std::vector<double>> DenseLatents(const Json& line, const LatentSource& src,
                                         const std::string& encode_dir, int64_t steps,
                                         std::string* gap) {
  if (!line.contains(src.modality)) {
    *gap = "no " + src.modality + " latents for this episode";
    return std::vector<double>();
  }
  const std::string path = encode_dir + "/" + line[src.modality]["file"].get<std::string>();
  LASTCOT_ASSIGN_OR_RETURN(std::string bytes, ReadFileToString(path));
  pb::encode::EpisodeLatents rec;
  if (!rec.ParseFromString(bytes) || rec.encoder_key() != src.key) {
    return DataLoss(path + " is not a latent cache of encoder " + src.key);
  }
  std::vector<double> out(static_cast<size_t>(steps) * src.dims, 0.0);
  std::vector<char> seen(steps, 0);
  for (const pb::encode::FrameLatent& f : rec.frames()) {
    if (f.camera() != src.camera || f.step() < 0 || f.step() >= steps) continue;
    if (f.latent().size() != static_cast<size_t>(src.dims) * 4) {
      return DataLoss(path + ": step " + std::to_string(f.step()) + ": latent size " +
                      std::to_string(f.latent().size() / 4) + ", expected " + std::to_string(src.dims));
    }
    const float* v = reinterpret_cast<const float*>(f.latent().data());
    std::copy(v, v + src.dims, out.begin() + f.step() * src.dims);
    seen[f.step()] = 1;
  }
  const int64_t have = std::count(seen.begin(), seen.end(), 1);
  if (have != steps) {
    *gap = std::to_string(have) + " of " + std::to_string(steps) + " steps have " + src.modality +
           " latents";
    return std::vector<double>();
  }
  return out;
}

Checked CheckOne(Item&& it, const ValidateOptions& o, bool keyframe_policy,
                 const std::vector<LatentSource>& latent_sources, const std::string& encode_dir) {
  Checked c;
  c.ordinal = it.ordinal;
  Result<Episode> parsed = ParseEpisode(it.record, it.where);
  if (!parsed.ok()) {
    c.status = parsed.status();
    return c;
  }
  const Episode& ep = *parsed;
  c.id = ep.id;
  c.instruction = ep.instruction;
  c.steps = ep.num_steps();
  c.rate_hz = ep.control_rate_hz;
  if (!it.keyframes.is_null() && it.keyframes.value("id", std::string()) != ep.id) {
    c.status = Internal("keyframes.jsonl is out of step with the ingest output (found '" +
                        it.keyframes.value("id", std::string()) + "' for '" + ep.id +
                        "'); re-run lastcot-keyframes");
    return c;
  }
  c.findings = CheckEpisode(ep, keyframe_policy ? it.keyframes : Json(), o);
  pb::pointcloud::EpisodeClouds clouds;
  const bool have_clouds = !it.clouds.empty();
  if (have_clouds) {
    if (!clouds.ParseFromString(it.clouds) || clouds.id() != ep.id) {
      c.status = Internal("the pointcloud output is out of step with the ingest output; re-run "
                          "lastcot-pointcloud");
      return c;
    }
    const CheckConfig& empty = o.checks.at("cloud_empty");
    const CheckConfig& low = o.checks.at("cloud_low_confidence");
    for (const pb::pointcloud::Frame& f : clouds.frames()) {
      if (empty.enabled && !f.valid()) {
        c.findings.push_back({"cloud_empty", empty.severity, f.step(), "", 0.0,
                              "point cloud left empty: " + f.reason()});
      }
      const double px = static_cast<double>(f.counts().pixels());
      const double frac = px > 0 ? f.counts().low_confidence() / px : 0.0;
      if (low.enabled && frac > low.Get("max_fraction")) {
        c.findings.push_back({"cloud_low_confidence", low.severity, f.step(), "", frac,
                              std::to_string(f.counts().low_confidence()) + " of " +
                                  std::to_string(f.counts().pixels()) +
                                  " predicted depth pixels below the confidence threshold"});
      }
    }
  }
  c.hash = ContentHash(ep);
  c.residuals = ActionResiduals(ep, o.relation);
  c.state = ep.state.values;
  c.state_dims = ep.state.cols();
  c.action = ep.action.values;
  c.action_dims = ep.action.cols();
  c.keyframes = KeyframeSteps(it.keyframes);
  const bool notable = std::any_of(c.findings.begin(), c.findings.end(), [](const Finding& f) {
    return f.severity != Severity::kInfo;
  });
  for (const LatentSource& src : latent_sources) {
    std::string gap;
    if (it.latents.is_null()) {
      c.latents.emplace_back();
      c.latent_gap.push_back("not read");
      continue;
    }
    if (it.latents.value("id", std::string()) != ep.id) {
      c.status = Internal("encode latents.jsonl is out of step with the ingest output; re-run "
                          "lastcot-encode");
      return c;
    }
    Result<std::vector<double>> z = DenseLatents(it.latents, src, encode_dir, c.steps, &gap);
    if (!z.ok()) {
      c.status = z.status().WithContext("episode " + ep.id);
      return c;
    }
    c.latents.push_back(std::move(z).value());
    c.latent_gap.push_back(gap);
  }
  if (notable || it.ordinal < o.report_episodes) {
    c.section = Section(ep, it.ordinal, c.findings, c.keyframes, o);
    if (have_clouds) (*c.section)["clouds"] = CloudPreviews(clouds, c.keyframes);
  }
  return c;
}

// Per check: counts and the worst findings (highest value first for numeric checks; else the
// first ones in episode order).
// Episodes are counted, not kept: an episode's findings are recorded together and episodes come
// in ordinal order (ingest's failures first, at negative ordinals), so a change of ordinal is a
// new episode. Memory stays independent of the episode count.
struct EpisodeCounter {
  int64_t count = 0;
  int64_t last = 0;
  void Add(int64_t ordinal) {
    if (count == 0 || ordinal != last) ++count;
    last = ordinal;
  }
};

struct CheckSummary {
  int64_t findings = 0;
  EpisodeCounter episodes;
  std::vector<Json> worst;
};

// The duplicate-episode check keeps one entry per distinct episode for the whole run: the raw
// 32-byte sha256 of its states and actions and its ordinal (~80 bytes with the hash table's node,
// 8 MB per 100,000 episodes), not the hex digest and the episode id; a duplicate's finding reads
// the first episode's id back from ingest's index (IngestIds).
using ContentDigest = std::array<unsigned char, 32>;
struct ContentDigestHash {
  size_t operator()(const ContentDigest& d) const {
    size_t h;
    std::memcpy(&h, d.data(), sizeof(h));  // already uniformly distributed
    return h;
  }
};
ContentDigest DigestFromHex(const std::string& hex) {
  ContentDigest d{};
  auto nibble = [](char c) { return c <= '9' ? c - '0' : (c | 0x20) - 'a' + 10; };
  for (size_t i = 0; i < d.size() && 2 * i + 1 < hex.size(); ++i) {
    d[i] = static_cast<unsigned char>(nibble(hex[2 * i]) << 4 | nibble(hex[2 * i + 1]));
  }
  return d;
}

// Episode ids by ordinal, from ingest/episodes.jsonl (one line per episode, in ordinal order),
// for a finding that names another episode (a duplicate names the first one by id: its ordinal
// alone reads like an id's number, and it shifts when an earlier episode failed to ingest). The
// line offsets are read on first use: a dataset without duplicates pays nothing, one with them
// 8 bytes per episode instead of every id.
class IngestIds {
 public:
  explicit IngestIds(std::string path) : path_(std::move(path)) {}

  Result<std::string> Id(int64_t ordinal) {
    if (!in_.is_open()) {
      in_.open(path_, std::ios::binary);
      if (!in_) return NotFound("cannot open " + path_ + " (re-run lastcot-ingest)");
      std::string line;
      for (std::streamoff at = 0; std::getline(in_, line); at = in_.tellg()) offsets_.push_back(at);
    }
    if (ordinal < 0 || ordinal >= static_cast<int64_t>(offsets_.size())) {
      return Internal(path_ + " has " + std::to_string(offsets_.size()) +
                      " lines, no line for episode ordinal " + std::to_string(ordinal) +
                      " (re-run lastcot-ingest)");
    }
    in_.clear();
    in_.seekg(offsets_[ordinal]);
    std::string line;
    std::getline(in_, line);
    const Json j = Json::parse(line, nullptr, false);
    if (!j.is_object() || !j.contains("id") || !j["id"].is_string()) {
      return DataLoss(path_ + " line " + std::to_string(ordinal + 1) + ": no episode id");
    }
    return j["id"].get<std::string>();
  }

 private:
  std::string path_;
  std::ifstream in_;
  std::vector<std::streamoff> offsets_;
};

// A shard's checked episodes, one record each (CBOR; the doubles as raw little-endian bytes),
// replayed by the reduce through the same aggregation as a single run: the reduce's outputs are
// the single run's, byte for byte, by construction.
std::string CheckedToRecord(const Checked& c) {
  Json findings = Json::array();
  for (const Finding& f : c.findings) {
    findings.push_back({f.check, static_cast<int>(f.severity), f.step, f.camera, f.value, f.message});
  }
  Json latents = Json::array(), residuals = Json::array();
  for (const auto& z : c.latents) latents.push_back(DoublesJson(z));
  for (const auto& r : c.residuals) residuals.push_back(DoublesJson(r));
  Json j = {{"id", c.id},
            {"instruction", c.instruction},
            {"hash", c.hash},
            {"ordinal", c.ordinal},
            {"steps", c.steps},
            {"rate_hz", c.rate_hz},
            {"findings", findings},
            {"state", DoublesJson(c.state)},
            {"action", DoublesJson(c.action)},
            {"state_dims", c.state_dims},
            {"action_dims", c.action_dims},
            {"keyframes", c.keyframes},
            {"latents", latents},
            {"latent_gap", c.latent_gap},
            {"residuals", residuals}};
  if (c.section) j["section"] = *c.section;
  const std::vector<uint8_t> bytes = Json::to_cbor(j);
  return std::string(bytes.begin(), bytes.end());
}

Result<Checked> CheckedFromRecord(const std::string& record, const std::string& where) {
  Checked c;
  try {
    const Json j = Json::from_cbor(record);
    c.id = j.at("id").get<std::string>();
    c.instruction = j.at("instruction").get<std::string>();
    c.hash = j.at("hash").get<std::string>();
    c.ordinal = j.at("ordinal").get<int64_t>();
    c.steps = j.at("steps").get<int64_t>();
    c.rate_hz = j.at("rate_hz").get<double>();
    for (const Json& f : j.at("findings")) {
      const int severity = f.at(1).get<int>();
      if (severity < 0 || severity > 2) return InvalidData(where + ": bad finding severity");
      c.findings.push_back({f.at(0).get<std::string>(), static_cast<Severity>(severity),
                            f.at(2).get<int64_t>(), f.at(3).get<std::string>(),
                            f.at(4).is_null() ? std::nan("") : f.at(4).get<double>(),
                            f.at(5).get<std::string>()});
    }
    LASTCOT_ASSIGN_OR_RETURN(c.state, DoublesFromBinaryJson(j.at("state")));
    LASTCOT_ASSIGN_OR_RETURN(c.action, DoublesFromBinaryJson(j.at("action")));
    c.state_dims = j.at("state_dims").get<int64_t>();
    c.action_dims = j.at("action_dims").get<int64_t>();
    c.keyframes = j.at("keyframes").get<std::vector<int64_t>>();
    for (const Json& z : j.at("latents")) {
      LASTCOT_ASSIGN_OR_RETURN(std::vector<double> v, DoublesFromBinaryJson(z));
      c.latents.push_back(std::move(v));
    }
    c.latent_gap = j.at("latent_gap").get<std::vector<std::string>>();
    for (const Json& r : j.at("residuals")) {
      LASTCOT_ASSIGN_OR_RETURN(std::vector<double> v, DoublesFromBinaryJson(r));
      c.residuals.push_back(std::move(v));
    }
    if (j.contains("section")) c.section = j.at("section");
  } catch (const Json::exception& e) {
    return InvalidData(where + ": " + e.what());
  }
  // The aggregation indexes these by each other: a damaged record must not reach it.
  if (c.steps < 0 || c.state_dims < 0 || c.action_dims < 0 ||
      c.state.size() != static_cast<size_t>(c.steps * c.state_dims) ||
      c.action.size() != static_cast<size_t>(c.steps * c.action_dims) ||
      c.latents.size() != c.latent_gap.size()) {
    return InvalidData(where + ": inconsistent checked-episode record");
  }
  return c;
}


}  // namespace

Result<StageOutcome> RunValidate(const CommonOptions& common, const Json& recipe) {
  const std::string stage = "validate";
  LASTCOT_ASSIGN_OR_RETURN(ValidateOptions opts,
                           ValidateOptions::FromJson(recipe.value(stage, Json::object())));
  DiagnosticsOptions dopts;
  if (recipe.contains(stage) && recipe[stage].contains("diagnostics")) {
    LASTCOT_ASSIGN_OR_RETURN(dopts, DiagnosticsOptions::FromJson(recipe[stage]["diagnostics"]));
  }
  const std::string dataset_name = recipe.value("name", std::string("dataset"));
  const Json options = {{"validate", opts.ToJson()}, {"diagnostics", dopts.ToJson()},
                        {"name", dataset_name}};
  Result<Json> kf_manifest = LoadStageManifest(common.workspace, "keyframes");
  const bool have_keyframes = kf_manifest.ok();
  // A stride policy has no keyframes to count or space: its lines are not checked for them.
  const bool keyframe_policy =
      have_keyframes && (*kf_manifest)["options"].value("policy", std::string()) != "stride";
  std::vector<std::string> upstream = {"ingest"};
  if (have_keyframes) upstream.push_back("keyframes");
  // Predicted geometry (the geometry stage runs before validate): its summary goes into the
  // report; its per-frame low-confidence fractions are checked on the clouds once pointcloud ran.
  Result<Json> geo_manifest = LoadStageManifest(common.workspace, "geometry");
  if (geo_manifest.ok()) upstream.push_back("geometry");
  // Camera calibration (the calibrate stage runs before validate): its verdicts go into the report.
  Result<Json> cal_manifest = LoadStageManifest(common.workspace, "calibrate");
  if (cal_manifest.ok()) upstream.push_back("calibrate");
  Result<Json> pc_manifest = LoadStageManifest(common.workspace, "pointcloud");
  const bool have_clouds = pc_manifest.ok();
  if (have_clouds) upstream.push_back("pointcloud");
  Result<Json> enc_manifest = LoadStageManifest(common.workspace, "encode");
  const bool have_encode = enc_manifest.ok();
  if (have_encode) upstream.push_back("encode");
  // Sharded (pipeline/shard.h): a shard checks its range of episodes and keeps the results as
  // records; the reduce aggregates them in episode order (duplicates, statistics, the report).
  const ShardSpec& shard = common.shard;
  const bool shard_run = shard.sharded();
  const std::string run_stage = shard_run ? ShardPart("validate", shard, shard.index) : stage;
  LASTCOT_ASSIGN_OR_RETURN(StageStart start,
                           BeginStage(common, run_stage, options, upstream,
                                      shard_run ? ShardPartExtra(shard, shard.index) : Json()));
  if (start.skipped && shard_run) return *start.skipped;
  if (start.skipped) {
    // The recorded run's gate decides again: a failing dataset keeps failing until it changes.
    Result<Json> m = LoadStageManifest(common.workspace, stage);
    if (m.ok()) start.skipped->gate_failed = !(*m)["gate"].value("passed", true);
    return *start.skipped;
  }
  const std::string& dir = start.dir;

  LASTCOT_ASSIGN_OR_RETURN(IngestedEpisodes episodes, IngestedEpisodes::Open(common.workspace, false));
  int64_t first = 0, last = episodes.num_episodes();
  if (shard_run) {
    std::tie(first, last) = ShardRange(episodes.num_episodes(), shard.index, shard.count);
    LASTCOT_RETURN_IF_ERROR(episodes.Restrict(first, last));
  }
  const Json& schema = episodes.manifest()["schema"];
  const std::vector<std::string> state_names = schema["state_names"].get<std::vector<std::string>>();
  const std::vector<std::string> action_names =
      schema.value("action_names", std::vector<std::string>());
  std::optional<JsonLines> kf_in;
  if (have_keyframes) {
    LASTCOT_ASSIGN_OR_RETURN(kf_in, JsonLines::Open(StageDir(common.workspace, "keyframes") +
                                                        "/keyframes.jsonl",
                                                    "lastcot-keyframes"));
  }

  // Clouds of the pointcloud stage, when it has run (an earlier lastcot-run, or lastcot-validate
  // run again after it): empty clouds are findings, the report shows top views.
  std::unique_ptr<ShardedRecordReader> clouds_in;
  if (have_clouds) {
    std::vector<std::string> files;
    for (const Json& sh : (*pc_manifest)["shards"]) files.push_back(sh["file"].get<std::string>());
    clouds_in = std::make_unique<ShardedRecordReader>(StageDir(common.workspace, "pointcloud"), files);
    LASTCOT_RETURN_IF_ERROR(clouds_in->Skip(first));
  }
  for (int64_t i = 0; kf_in && i < first; ++i) {
    LASTCOT_RETURN_IF_ERROR(kf_in->Next().status());
  }

  // Latent diagnostics, when the encode stage has run (lastcot-validate again after encode):
  // each latent modality's pooled latents, compared in their own units (standardize off: one
  // feature space, and a single pass over the cache files).
  std::vector<LatentSource> latent_sources;
  std::vector<std::unique_ptr<StrideDiagnostics>> latent_diag;
  std::vector<int64_t> latent_episodes, latent_skipped;
  std::vector<std::string> latent_first_gap;
  std::optional<JsonLines> latents_in;
  const std::string encode_dir = StageDir(common.workspace, "encode");
  if (have_encode) {
    const Json& encoders = (*enc_manifest)["encoders"];
    for (const char* m : {"visual", "geometric"}) {
      if (!encoders.contains(m)) continue;
      const Json& eo = (*enc_manifest)["options"][m];
      if (eo.value("pooling", std::string()) != "mean") continue;
      LatentSource src;
      src.modality = m;
      src.key = encoders[m]["key"].get<std::string>();
      src.dims = eo["dim"].get<int64_t>() * eo["tokens_per_modality"].get<int64_t>();
      if (src.modality == "geometric") {
        src.camera = "cloud";
      } else {
        const std::vector<std::string> cams = eo["cameras"].get<std::vector<std::string>>();
        if (cams.empty()) continue;  // every camera: which one to compare is ambiguous
        src.camera = cams[0];
      }
      DiagnosticsOptions lo = dopts;
      lo.standardize = false;
      latent_diag.push_back(std::make_unique<StrideDiagnostics>(static_cast<int>(src.dims), lo));
      latent_sources.push_back(src);
    }
    latent_episodes.assign(latent_sources.size(), 0);
    latent_skipped.assign(latent_sources.size(), 0);
    latent_first_gap.assign(latent_sources.size(), "");
    if (!latent_sources.empty()) {
      LASTCOT_ASSIGN_OR_RETURN(latents_in, JsonLines::Open(encode_dir + "/latents.jsonl", "lastcot-encode"));
      for (int64_t i = 0; i < first; ++i) {
        LASTCOT_RETURN_IF_ERROR(latents_in->Next().status());
      }
    }
  }

  const int threads = common.ResolvedThreads();
  int64_t ordinal = first;
  auto produce = [&](Item* it) -> Result<bool> {
    LASTCOT_ASSIGN_OR_RETURN(bool more, episodes.NextRecord(&it->record));
    if (!more) return false;
    it->where = episodes.where();
    it->ordinal = ordinal++;
    if (kf_in) {
      LASTCOT_ASSIGN_OR_RETURN(it->keyframes, kf_in->Next());
    }
    if (clouds_in) {
      LASTCOT_ASSIGN_OR_RETURN(bool has, clouds_in->Next(&it->clouds));
      if (!has) {
        return InvalidData("the pointcloud stage has fewer records than ingest has episodes "
                           "(re-run lastcot-pointcloud)");
      }
    }
    if (latents_in) {
      LASTCOT_ASSIGN_OR_RETURN(Json line, latents_in->Next());
      if (it->ordinal < kMaxLatentEpisodes) it->latents = std::move(line);
    }
    return true;
  };
  auto check = [&](Item&& it) -> Checked {
    return CheckOne(std::move(it), opts, keyframe_policy, latent_sources, encode_dir);
  };
  if (shard_run) {
    ShardedRecordWriter out(dir, "checked", {int64_t{1} << 40, int64_t{1} << 30});
    Progress progress(run_stage, "episodes", last - first);
    Status run = RunOrdered<Item, Checked>(threads, 2 * threads, produce, check,
                                           [&](Checked&& c) -> Status {
                                             progress.Add();
                                             LASTCOT_RETURN_IF_ERROR(c.status);
                                             return out.Add(CheckedToRecord(c));
                                           });
    LASTCOT_RETURN_IF_ERROR(run);
    LASTCOT_ASSIGN_OR_RETURN(std::vector<ShardFile> files, out.Finish());
    LASTCOT_RETURN_IF_ERROR(
        WriteRecordPart(common, run_stage, start.fingerprint, options, files, last - first));
    progress.Finish(std::to_string(last - first) + " episodes checked (the reduce aggregates them)");
    return StageOutcome{false, last - first, 0};
  }

  LASTCOT_ASSIGN_OR_RETURN(auto findings_file, AtomicFile::Create(dir + "/findings.jsonl"));
  std::map<std::string, CheckSummary> summary;
  int64_t errors = 0, warnings = 0, infos = 0;
  EpisodeCounter episodes_with_errors;
  Json quarantine = Json::array();
  auto record = [&](const Finding& f, const std::string& id, int64_t ordinal,
                    std::map<int64_t, std::vector<std::string>>* reasons) -> Status {
    const Json j = FindingJson(f, id, ordinal);
    LASTCOT_RETURN_IF_ERROR(findings_file->Write(DumpLine(j) + "\n"));
    CheckSummary& s = summary[f.check];
    ++s.findings;
    s.episodes.Add(ordinal);
    if (static_cast<int>(s.worst.size()) < kMaxWorst) s.worst.push_back(j);
    if (f.severity == Severity::kError) {
      ++errors;
      episodes_with_errors.Add(ordinal);
      if (reasons) (*reasons)[ordinal].push_back(f.check + ": " + f.message);
    } else if (f.severity == Severity::kWarning) {
      ++warnings;
    } else {
      ++infos;
    }
    return Status::Ok();
  };

  // Episodes ingest could not read: findings too (their messages name file, episode and step).
  int64_t read_failed = 0;
  {
    Result<std::string> failed = ReadFileToString(StageDir(common.workspace, "ingest") + "/failed.jsonl");
    if (failed.ok()) {
      size_t pos = 0;
      while (pos < failed->size()) {
        const size_t nl = failed->find('\n', pos);
        const std::string line = failed->substr(pos, nl == std::string::npos ? std::string::npos : nl - pos);
        pos = nl == std::string::npos ? failed->size() : nl + 1;
        if (line.empty()) continue;
        Json f = Json::parse(line, nullptr, false);
        if (f.is_discarded()) return DataLoss("ingest/failed.jsonl: a line is not JSON");
        ++read_failed;
        if (!opts.checks.at("read_failed").enabled) continue;
        Finding fd{"read_failed", opts.checks.at("read_failed").severity, -1, "", std::nan(""),
                   f.value("error", std::string())};
        fd.step = StepInMessage(fd.message);
        // Not in the ingest output, so not ordinal-numbered there: -1 - i.
        LASTCOT_RETURN_IF_ERROR(record(fd, f.value("id", std::string()), -read_failed, nullptr));
      }
    }
  }

  StatsAccumulator state_stats(std::max<int>(1, state_names.size()), state_names, dir);
  StatsAccumulator action_stats(std::max<int>(1, action_names.size()), action_names, dir);
  StrideDiagnostics diagnostics(static_cast<int>(state_names.size()), dopts);
  std::unordered_map<ContentDigest, int64_t, ContentDigestHash> hashes;  // -> first ordinal
  IngestIds ingest_ids(StageDir(common.workspace, "ingest") + "/episodes.jsonl");
  std::map<std::string, int64_t> instructions;
  std::vector<Json> sections;  // the worst report.episodes, kept sorted
  auto worse = [](const Json& a, const Json& b) {
    if (a["errors"] != b["errors"]) return a["errors"].get<int64_t>() > b["errors"].get<int64_t>();
    if (a["warnings"] != b["warnings"]) return a["warnings"].get<int64_t>() > b["warnings"].get<int64_t>();
    return a["ordinal"].get<int64_t>() < b["ordinal"].get<int64_t>();
  };
  int64_t checked = 0, total_steps = 0;
  std::map<double, int64_t> rates;  // control rate -> episodes
  // The action-consistency residuals' distribution per declared pair (exact quantiles).
  std::vector<std::unique_ptr<StatsAccumulator>> residual_stats;
  for (size_t i = 0; i < opts.relation.state.size(); ++i) {
    residual_stats.push_back(std::make_unique<StatsAccumulator>(
        1, std::vector<std::string>{opts.relation.action[i]}, dir));
  }
  Progress progress(stage, "episodes", episodes.num_episodes());
  auto consume = [&](Checked&& c) -> Status {
        progress.Add();
        LASTCOT_RETURN_IF_ERROR(c.status);
        ++checked;
        total_steps += c.steps;
        ++instructions[c.instruction];
        ++rates[c.rate_hz];
        const size_t own_findings = c.findings.size();  // those of CheckOne
        if (opts.checks.at("duplicate_episode").enabled) {
          auto [it, inserted] = hashes.emplace(DigestFromHex(c.hash), c.ordinal);
          if (!inserted) {
            // Named by id, looked up by its ordinal (ids are not kept, see ContentDigest). This
            // episode's own line must carry its id, else the index is not in ordinal order.
            LASTCOT_ASSIGN_OR_RETURN(std::string self, ingest_ids.Id(c.ordinal));
            if (self != c.id) {
              return Internal("ingest/episodes.jsonl is out of step with the ingest output (line " +
                              std::to_string(c.ordinal + 1) + " is '" + self + "', the episode '" +
                              c.id + "'); re-run lastcot-ingest");
            }
            LASTCOT_ASSIGN_OR_RETURN(std::string first_id, ingest_ids.Id(it->second));
            c.findings.push_back({"duplicate_episode", opts.checks.at("duplicate_episode").severity,
                                  -1, "", static_cast<double>(it->second),
                                  "states and actions identical to episode " + first_id +
                                      " (ordinal " + std::to_string(it->second) + ")"});
          }
        }
        std::map<int64_t, std::vector<std::string>> reasons;
        for (const Finding& f : c.findings) {
          LASTCOT_RETURN_IF_ERROR(record(f, c.id, c.ordinal, &reasons));
        }
        if (!reasons.empty()) {
          quarantine.push_back({{"episode", c.id}, {"ordinal", c.ordinal}, {"reasons", reasons[c.ordinal]}});
        }
        for (int64_t t = 0; t < c.steps; ++t) {
          if (c.state_dims > 0) LASTCOT_RETURN_IF_ERROR(state_stats.Add(c.state.data() + t * c.state_dims));
          if (c.action_dims > 0 && c.action_dims == static_cast<int64_t>(action_names.size())) {
            LASTCOT_RETURN_IF_ERROR(action_stats.Add(c.action.data() + t * c.action_dims));
          }
        }
        if (c.state_dims > 0) {
          LASTCOT_RETURN_IF_ERROR(diagnostics.AddEpisode(c.state, c.steps, c.keyframes));
        }
        for (size_t i = 0; i < c.residuals.size() && i < residual_stats.size(); ++i) {
          for (double r : c.residuals[i]) LASTCOT_RETURN_IF_ERROR(residual_stats[i]->Add(&r));
        }
        for (size_t m = 0; m < c.latents.size(); ++m) {
          if (c.latent_gap[m] == "not read") continue;
          if (c.latents[m].empty()) {
            ++latent_skipped[m];
            if (latent_first_gap[m].empty()) latent_first_gap[m] = c.id + ": " + c.latent_gap[m];
            continue;
          }
          LASTCOT_RETURN_IF_ERROR(latent_diag[m]->AddEpisode(c.latents[m], c.steps, c.keyframes));
          ++latent_episodes[m];
        }
        if (c.section) {
          Json& s = *c.section;
          // Findings added here (duplicates) count and are listed in the section too: first,
          // so that the cap never drops them.
          int64_t e = 0, w = 0;
          for (const Finding& f : c.findings) {
            e += f.severity == Severity::kError;
            w += f.severity == Severity::kWarning;
          }
          s["errors"] = e;
          s["warnings"] = w;
          Json& listed = s["findings"];
          for (size_t i = c.findings.size(); i-- > own_findings;) {
            const Finding& f = c.findings[i];
            listed.insert(listed.begin(), Json{{"check", f.check},
                                               {"severity", SeverityName(f.severity)},
                                               {"step", f.step},
                                               {"message", f.message}});
            if (listed.size() > kMaxSectionFindings) listed.erase(listed.end() - 1);
          }
          sections.insert(std::upper_bound(sections.begin(), sections.end(), s, worse), std::move(s));
          if (static_cast<int64_t>(sections.size()) > opts.report_episodes) sections.pop_back();
        }
        return Status::Ok();
      };
  if (shard.reduce) {
    LASTCOT_RETURN_IF_ERROR(ReplayRecordParts(
        common, stage, options, upstream,
        [&](const std::string& record, const std::string& where) -> Status {
          LASTCOT_ASSIGN_OR_RETURN(Checked c, CheckedFromRecord(record, where));
          return consume(std::move(c));
        }));
  } else {
    Status run = RunOrdered<Item, Checked>(threads, 2 * threads, produce, check, consume);
    LASTCOT_RETURN_IF_ERROR(run);
  }
  if (checked != episodes.num_episodes()) {
    return Internal("validate: checked " + std::to_string(checked) + " episodes of " +
                    std::to_string(episodes.num_episodes()));
  }
  LASTCOT_ASSIGN_OR_RETURN(FileInfo findings_info, findings_file->Commit());

  // Histograms: a second pass over the light copy (no images), now that the ranges are known.
  std::vector<DimStats> ss, as;
  if (state_stats.rows() > 0) {
    LASTCOT_ASSIGN_OR_RETURN(ss, state_stats.Finish());
  }
  if (action_stats.rows() > 0) {
    LASTCOT_ASSIGN_OR_RETURN(as, action_stats.Finish());
  }
  std::vector<std::vector<int64_t>> state_hist(ss.size(), std::vector<int64_t>(kHistogramBins)),
      action_hist(as.size(), std::vector<int64_t>(kHistogramBins));
  auto bin = [](double v, const DimStats& d) {
    if (!(d.max > d.min)) return 0;
    const int b = static_cast<int>((v - d.min) / (d.max - d.min) * kHistogramBins);
    return std::clamp(b, 0, kHistogramBins - 1);
  };
  // The same pass feeds the diagnostics' second pass (distances of standardised vectors, which
  // need the dataset's mean and std first), with the same episodes and keyframes in order.
  const bool diag_pass2 = diagnostics.WantsSecondPass() && !state_names.empty();
  if (diag_pass2) LASTCOT_RETURN_IF_ERROR(diagnostics.StartSecondPass());
  {
    LASTCOT_ASSIGN_OR_RETURN(IngestedEpisodes light, IngestedEpisodes::Open(common.workspace, true));
    std::optional<JsonLines> kf2;
    if (have_keyframes) {
      LASTCOT_ASSIGN_OR_RETURN(kf2, JsonLines::Open(StageDir(common.workspace, "keyframes") +
                                                        "/keyframes.jsonl",
                                                    "lastcot-keyframes"));
    }
    std::string rec;
    while (true) {
      LASTCOT_ASSIGN_OR_RETURN(bool more, light.NextRecord(&rec));
      if (!more) break;
      LASTCOT_ASSIGN_OR_RETURN(Episode ep, ParseEpisode(rec, light.where()));
      Json kf;
      if (kf2) {
        LASTCOT_ASSIGN_OR_RETURN(kf, kf2->Next());
      }
      if (diag_pass2) {
        LASTCOT_RETURN_IF_ERROR(diagnostics.AddEpisode(ep.state.values, ep.num_steps(), KeyframeSteps(kf)));
      }
      for (int64_t t = 0; t < ep.num_steps(); ++t) {
        for (size_t c = 0; c < ss.size() && static_cast<int64_t>(c) < ep.state.cols(); ++c) {
          ++state_hist[c][bin(ep.state.at(t, c), ss[c])];
        }
        for (size_t c = 0; c < as.size() && static_cast<int64_t>(c) < ep.action.cols(); ++c) {
          ++action_hist[c][bin(ep.action.at(t, c), as[c])];
        }
      }
    }
  }
  auto histograms = [&](const std::vector<DimStats>& st, const std::vector<std::vector<int64_t>>& h,
                        const std::vector<std::string>& names) {
    Json out = Json::array();
    for (size_t c = 0; c < st.size(); ++c) {
      Json edges = Json::array();
      for (int b = 0; b <= kHistogramBins; ++b) {
        edges.push_back(st[c].min + (st[c].max - st[c].min) * b / kHistogramBins);
      }
      out.push_back({{"name", names[c]}, {"edges", edges}, {"counts", h[c]}, {"q01", st[c].q01},
                     {"q99", st[c].q99}, {"min", st[c].min}, {"max", st[c].max},
                     {"mean", st[c].mean}, {"std", st[c].std}});
    }
    return out;
  };

  // Gate.
  const int64_t total = checked + read_failed;
  const double error_fraction =
      total > 0 ? static_cast<double>(episodes_with_errors.count) / total : 0.0;
  std::string gate_reason;
  if (opts.max_errors >= 0 && errors > opts.max_errors) {
    gate_reason = std::to_string(errors) + " error findings > max_errors " + std::to_string(opts.max_errors);
  } else if (opts.max_error_fraction >= 0 && error_fraction > opts.max_error_fraction) {
    gate_reason = std::to_string(episodes_with_errors.count) + " of " + std::to_string(total) +
                  " episodes have errors (" + std::to_string(error_fraction) +
                  " > max_error_fraction " + std::to_string(opts.max_error_fraction) + ")";
  }
  const bool gate_on = opts.max_errors >= 0 || opts.max_error_fraction >= 0;
  const Json gate = {{"enabled", gate_on},
                     {"max_errors", opts.max_errors},
                     {"max_error_fraction", opts.max_error_fraction},
                     {"errors", errors},
                     {"episodes_with_errors", episodes_with_errors.count},
                     {"passed", gate_reason.empty()},
                     {"reason", gate_reason.empty() ? (gate_on ? "within the limits" : "no gate set")
                                                    : gate_reason}};

  Json checks = Json::array();
  for (const std::string& name : CheckNames()) {
    const CheckConfig& cfg = opts.checks.at(name);
    const CheckSummary& s = summary[name];
    Json th = Json::object();
    for (const auto& [k, v] : cfg.thresholds) th[k] = v;
    checks.push_back({{"name", name},
                      {"severity", SeverityName(cfg.severity)},
                      {"enabled", cfg.enabled},
                      {"description", CheckDescription(name)},
                      {"threshold", th},
                      {"findings", s.findings},
                      {"episodes", s.episodes.count},
                      {"worst", s.worst}});
  }
  Json instr = Json::array();
  for (const auto& [text, n] : instructions) instr.push_back({{"text", text}, {"episodes", n}});
  Json cameras = Json::array();
  for (const Json& c : schema["cameras"]) cameras.push_back(c["name"]);
  LASTCOT_ASSIGN_OR_RETURN(Json diag, diagnostics.Finish());
  diag["modality"] = "state";

  // The rate most episodes have (0 = unknown), and every rate seen when they differ.
  Json rate_json = 0.0;
  if (!rates.empty()) {
    auto most = std::max_element(rates.begin(), rates.end(),
                                 [](const auto& a, const auto& b) { return a.second < b.second; });
    rate_json = most->first;
  }
  Json report;
  if (rates.size() > 1) {
    Json all = Json::array();
    for (const auto& [r, n] : rates) all.push_back({{"rate_hz", r}, {"episodes", n}});
    report["control_rates"] = all;
  }
  report["title"] = "lastcot validation: " + dataset_name;
  report["dataset"] = {{"name", dataset_name},
                       {"episodes", checked},
                       {"failed_to_read", read_failed},
                       {"steps", total_steps},
                       {"cameras", cameras},
                       {"control_rate_hz", rate_json},
                       {"instructions", instr}};
  report["summary"] = {{"errors", errors},
                       {"warnings", warnings},
                       {"infos", infos},
                       {"episodes_with_errors", episodes_with_errors.count},
                       {"quarantined", opts.quarantine ? quarantine.size() : 0}};
  if (geo_manifest.ok()) {
    const Json& gc = (*geo_manifest)["counts"];
    const double px = gc.value("pixels", 0.0);
    report["predicted_geometry"] = {
        {"episodes", gc.value("episodes", 0)},
        {"failed", gc.value("failed", 0)},
        {"frames", gc.value("frames", 0)},
        {"low_confidence_fraction", px > 0 ? gc.value("low_confidence", 0.0) / px : 0.0},
        {"frames_mostly_low_confidence", gc.value("frames_mostly_low_confidence", 0)},
        {"passes_aligned", gc.value("passes_aligned", 0)},
        {"failed_preview", (*geo_manifest)["failed_preview"]},
        {"scales_preview", (*geo_manifest)["scales_preview"]}};
  }
  if (cal_manifest.ok()) {
    const Json& cc = (*cal_manifest)["counts"];
    report["calibration"] = {{"episodes", cc.value("episodes", 0)},
                             {"failed", cc.value("failed", 0)},
                             {"cameras_ok", cc.value("cameras_ok", 0)},
                             {"cameras_degenerate", cc.value("cameras_degenerate", 0)},
                             {"cameras_failed", cc.value("cameras_failed", 0)},
                             {"failed_preview", (*cal_manifest)["failed_preview"]},
                             {"cameras_preview", (*cal_manifest)["cameras_preview"]}};
  }
  report["gate"] = gate;
  report["checks"] = checks;
  report["quarantine"] = {{"enabled", opts.quarantine}, {"episodes", quarantine}};
  report["histograms"] = {{"state", histograms(ss, state_hist, state_names)},
                          {"action", histograms(as, action_hist, action_names)}};
  report["episodes"] = sections;
  report["diagnostics"] = diag;
  Json latent_reports = Json::array();
  for (size_t m = 0; m < latent_sources.size(); ++m) {
    Json d;
    if (latent_episodes[m] > 0) {
      LASTCOT_ASSIGN_OR_RETURN(d, latent_diag[m]->Finish());
    }
    d["modality"] = latent_sources[m].modality;
    d["camera"] = latent_sources[m].camera;
    d["episodes"] = latent_episodes[m];
    d["episodes_skipped"] = latent_skipped[m];
    if (latent_skipped[m] > 0) {
      d["skipped_because"] = latent_first_gap[m] + " (stride distances need a latent for every "
                             "step: run lastcot-encode with encode.frames: all)";
    }
    latent_reports.push_back(d);
  }
  // The states' diagnostics first (the report shows report["diagnostics"]), then each latent.
  report["latent_diagnostics"] = latent_reports;
  if (!opts.relation.kind.empty()) {
    Json pairs = Json::array();
    for (size_t i = 0; i < residual_stats.size(); ++i) {
      Json p = {{"state", opts.relation.state[i]}, {"action", opts.relation.action[i]},
                {"rows", residual_stats[i]->rows()}};
      if (residual_stats[i]->rows() > 0) {
        LASTCOT_ASSIGN_OR_RETURN(std::vector<DimStats> st, residual_stats[i]->Finish());
        p["mean"] = st[0].mean;
        p["std"] = st[0].std;
        p["min"] = st[0].min;
        p["q01"] = st[0].q01;
        p["q99"] = st[0].q99;
        p["max"] = st[0].max;
      }
      pairs.push_back(p);
    }
    report["consistency"] = {{"kind", opts.relation.kind}, {"pairs", pairs}};
  }

  FileInfo report_info, html_info, quarantine_info;
  LASTCOT_RETURN_IF_ERROR(WriteFileAtomic(dir + "/report.json", DumpJson(report), &report_info));
  LASTCOT_RETURN_IF_ERROR(WriteFileAtomic(dir + "/report.html", RenderReportHtml(report), &html_info));
  LASTCOT_RETURN_IF_ERROR(WriteFileAtomic(
      dir + "/quarantine.json",
      DumpJson({{"enabled", opts.quarantine}, {"episodes", quarantine}}), &quarantine_info));

  Json manifest;
  manifest["fingerprint"] = start.fingerprint;
  manifest["options"] = options;
  manifest["outputs"] = Json::array({OutputEntry("findings.jsonl", findings_info),
                                     OutputEntry("report.json", report_info),
                                     OutputEntry("report.html", html_info),
                                     OutputEntry("quarantine.json", quarantine_info)});
  manifest["counts"] = {{"episodes", checked}, {"failed", read_failed}, {"errors", errors},
                        {"warnings", warnings}, {"infos", infos},
                        {"quarantined", opts.quarantine ? quarantine.size() : 0}};
  manifest["gate"] = gate;
  LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, stage, manifest));
  progress.Finish(std::to_string(checked) + " episodes, " + std::to_string(errors) + " errors, " +
                  std::to_string(warnings) + " warnings, " + std::to_string(infos) +
                  " infos; gate " + (gate_reason.empty() ? "passed" : "FAILED: " + gate_reason) +
                  "; report " + dir + "/report.html");
  StageOutcome out{false, checked, read_failed};
  if (shard.reduce) {
    out = ReduceDone(stage, dir, shard.count, checked, read_failed);
  } else {
    RemoveShardParts(dir);
  }
  out.gate_failed = !gate_reason.empty();
  if (out.gate_failed) LogError("validate: gate failed: " + gate_reason);
  return out;
}

}  // namespace lastcot
