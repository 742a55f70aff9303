#include "stages/tokenize/tokenize_stage.h"

#include <algorithm>
#include <optional>

#include "pipeline/episode_io.h"
#include "pipeline/files.h"
#include "pipeline/ingested.h"
#include "pipeline/log.h"
#include "pipeline/ordered_pipeline.h"
#include "pipeline/record_store.h"
#include "stages/tokenize/normalize.h"
#include "pipeline/statistics.h"
#include "stages/tokenize/tokenizer.h"

namespace lastcot {

using tokenize::ActionTokenizer;
using lastcot::DimStats;
using tokenize::NormalizeOptions;
using tokenize::Normalizer;
using lastcot::StatsAccumulator;
using tokenize::TokenizerOptions;

namespace {

struct TokenizeOptions {
  NormalizeOptions state, action;
  TokenizerOptions tokenizer;
  static Result<TokenizeOptions> FromJson(const Json& j) {
    TokenizeOptions o;
    LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(j, {"state", "action", "tokenizer"}, "tokenize"));
    if (j.is_object() && j.contains("state")) {
      auto r = NormalizeOptions::FromJson(j["state"]);
      if (!r.ok()) return r.status().WithContext("tokenize.state");
      o.state = *r;
    }
    if (j.is_object() && j.contains("action")) {
      auto r = NormalizeOptions::FromJson(j["action"]);
      if (!r.ok()) return r.status().WithContext("tokenize.action");
      o.action = *r;
    }
    if (j.is_object() && j.contains("tokenizer")) {
      auto r = TokenizerOptions::FromJson(j["tokenizer"]);
      if (!r.ok()) return r.status().WithContext("tokenize.tokenizer");
      o.tokenizer = *r;
    }
    return o;
  }
  Json ToJson() const {
    return {
        {"state", state.ToJson()}, {"action", action.ToJson()}, {"tokenizer", tokenizer.ToJson()}};
  }
};

Json StatsToJson(const std::vector<DimStats>& s) {
  Json a = Json::array();
  for (const DimStats& d : s) {
    a.push_back({{"name", d.name},
                 {"mean", d.mean},
                 {"std", d.std},
                 {"min", d.min},
                 {"max", d.max},
                 {"q01", d.q01},
                 {"q99", d.q99}});
  }
  return a;
}

}  // namespace

Result<StageOutcome> RunTokenize(const CommonOptions& common, const Json& recipe) {
  const std::string stage = "tokenize";
  LASTCOT_ASSIGN_OR_RETURN(TokenizeOptions opts,
                           TokenizeOptions::FromJson(recipe.value(stage, Json::object())));
  const std::string dataset_name = recipe.value("name", std::string("dataset"));
  const Json options = {{"tokenize", opts.ToJson()}, {"name", dataset_name}};
  LASTCOT_ASSIGN_OR_RETURN(StageStart start, BeginStage(common, stage, options, {"ingest"}));
  if (start.skipped) return *start.skipped;
  const std::string& dir = start.dir;

  LASTCOT_ASSIGN_OR_RETURN(IngestedEpisodes first, IngestedEpisodes::Open(common.workspace, true));
  const Json& schema = first.manifest()["schema"];
  if (first.num_episodes() == 0 || schema.is_null()) {
    return InvalidData("tokenize: the ingest output has no episodes");
  }
  const auto state_names = schema["state_names"].get<std::vector<std::string>>();
  const auto action_names = schema["action_names"].get<std::vector<std::string>>();
  const int sd = static_cast<int>(state_names.size());
  const int ad = static_cast<int>(action_names.size());

  // Pass 1: exact statistics over every step of every episode (spilled to disk past a memory
  // cap, so memory does not grow with the dataset).
  Progress p1("tokenize (statistics)", "episodes", first.num_episodes());
  StatsAccumulator state_acc(sd, state_names, dir);
  StatsAccumulator action_acc(std::max(ad, 1), ad ? action_names : std::vector<std::string>{"none"},
                              dir);
  int64_t transitions = 0, trajectories = 0;
  std::string record;
  while (true) {
    LASTCOT_ASSIGN_OR_RETURN(bool more, first.NextRecord(&record));
    if (!more) break;
    LASTCOT_ASSIGN_OR_RETURN(Episode ep, ParseEpisode(record, first.where()));
    for (int64_t t = 0; t < ep.num_steps(); ++t) {
      LASTCOT_RETURN_IF_ERROR(state_acc.Add(ep.state.row(t)));
      if (ad) LASTCOT_RETURN_IF_ERROR(action_acc.Add(ep.action.row(t)));
    }
    transitions += ep.num_steps();
    ++trajectories;
    p1.Add();
  }
  LASTCOT_ASSIGN_OR_RETURN(std::vector<DimStats> state_stats, state_acc.Finish());
  std::vector<DimStats> action_stats;
  if (ad) {
    LASTCOT_ASSIGN_OR_RETURN(action_stats, action_acc.Finish());
  }
  p1.Finish(std::to_string(transitions) + " steps");

  const std::vector<bool> state_mask = opts.state.ResolveMask(state_names);
  const std::vector<bool> action_mask = opts.action.ResolveMask(action_names);
  LASTCOT_ASSIGN_OR_RETURN(Normalizer state_norm, Normalizer::Create(opts.state, state_stats));
  std::optional<Normalizer> action_norm;
  if (ad) {
    LASTCOT_ASSIGN_OR_RETURN(Normalizer n, Normalizer::Create(opts.action, action_stats));
    action_norm = std::move(n);
  }
  LASTCOT_ASSIGN_OR_RETURN(ActionTokenizer tokenizer, ActionTokenizer::Create(opts.tokenizer));

  // Pass 2: normalise and tokenise every step, in parallel, written in ingest order.
  LASTCOT_ASSIGN_OR_RETURN(IngestedEpisodes second, IngestedEpisodes::Open(common.workspace, true));
  const Json& ingest_shards = second.manifest()["shards"]["lowdim"];
  ShardedRecordWriter writer(
      dir, "tokens",
      {ingest_shards.empty() ? 1 : ingest_shards[0]["records"].get<int64_t>(), int64_t{1} << 40});
  struct Item {
    std::string record, where;
  };
  struct Out {
    Status status;
    std::string bytes;
    std::vector<double> norm;  // for the round-trip error
  };
  tokenize::RoundTripAccumulator round_trip(tokenizer, sd);
  Progress p2("tokenize (tokens)", "episodes", second.num_episodes());
  const int threads = common.ResolvedThreads();
  Status run = RunOrdered<Item, Out>(
      threads, 2 * threads,
      [&](Item* it) -> Result<bool> {
        LASTCOT_ASSIGN_OR_RETURN(bool more, second.NextRecord(&it->record));
        it->where = second.where();
        return more;
      },
      [&](Item&& it) -> Out {
        Out o;
        Result<Episode> ep = ParseEpisode(it.record, it.where);
        if (!ep.ok()) {
          o.status = ep.status();
          return o;
        }
        pb::EpisodeTokens tok;
        tok.set_id(ep->id);
        tok.set_rows(ep->num_steps());
        tok.set_state_dims(sd);
        tok.set_action_dims(ad);
        o.norm.resize(static_cast<size_t>(ep->num_steps()) * sd);
        std::vector<double> row(std::max(sd, ad));
        for (int64_t t = 0; t < ep->num_steps(); ++t) {
          state_norm.Normalize(ep->state.row(t), o.norm.data() + t * sd);
          for (int c = 0; c < sd; ++c) {
            const double v = o.norm[t * sd + c];
            tok.add_state_norm(static_cast<float>(v));
            tok.add_state_tokens(tokenizer.EncodeToken(v));
          }
          if (ad) {
            action_norm->Normalize(ep->action.row(t), row.data());
            for (int c = 0; c < ad; ++c) tok.add_action_norm(static_cast<float>(row[c]));
          }
        }
        o.bytes = tok.SerializeAsString();
        return o;
      },
      [&](Out&& o) -> Status {
        p2.Add();
        LASTCOT_RETURN_IF_ERROR(o.status);
        for (size_t t = 0; t < o.norm.size() / std::max(sd, 1); ++t)
          round_trip.Add(o.norm.data() + t * sd);
        return writer.Add(o.bytes);
      });
  LASTCOT_RETURN_IF_ERROR(run);
  LASTCOT_ASSIGN_OR_RETURN(std::vector<ShardFile> shards, writer.Finish());

  Json stats_json = MakeDatasetStatisticsJson(
      dataset_name, action_stats, action_mask, state_stats, state_mask, transitions, trajectories);
  stats_json[dataset_name]["normalization"] = {
      {"state", tokenize::ModeName(state_norm.mode())},
      {"action", ad ? tokenize::ModeName(action_norm->mode()) : ""}};
  FileInfo stats_info;
  LASTCOT_RETURN_IF_ERROR(
      WriteFileAtomic(dir + "/dataset_statistics.json", DumpJson(stats_json), &stats_info));

  std::vector<double> zero(sd, 0.0), zero_norm(sd);
  state_norm.Normalize(zero.data(), zero_norm.data());
  std::vector<int32_t> zero_tokens;
  for (double v : zero_norm) zero_tokens.push_back(tokenizer.EncodeToken(v));

  Json rt = Json::array();
  const auto errors = round_trip.Finish();
  for (int c = 0; c < sd; ++c) {
    rt.push_back({{"name", state_names[c]},
                  {"max_abs", errors[c].max_abs},
                  {"mean_abs", errors[c].mean_abs}});
  }
  Json outputs = Json::array();
  Json shard_list = Json::array();
  for (const ShardFile& s : shards) {
    shard_list.push_back({{"file", s.file}, {"records", s.num_records}, {"sha256", s.info.sha256}});
    outputs.push_back(OutputEntry(s.file, s.info));
  }
  outputs.push_back({{"file", "dataset_statistics.json"},
                     {"bytes", stats_info.num_bytes},
                     {"sha256", stats_info.sha256}});
  Json manifest;
  manifest["fingerprint"] = start.fingerprint;
  manifest["options"] = options["tokenize"];
  manifest["options"]["state"]["mask"] = state_mask;
  manifest["options"]["action"]["mask"] = action_mask;
  manifest["outputs"] = outputs;
  manifest["shards"] = shard_list;
  manifest["statistics"] = {{"state", StatsToJson(state_stats)},
                            {"action", StatsToJson(action_stats)}};
  manifest["state_round_trip_error"] = rt;
  manifest["zero_state_tokens"] = zero_tokens;
  manifest["counts"] = {{"episodes", trajectories}, {"steps", transitions}, {"failed", 0}};
  LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, stage, manifest));
  // The worst dimension is named: a large error there usually means a dimension left out of the
  // normalisation mask (raw values, as OpenVLA and LaST0 tokenize them) lies outside [-1, 1] and
  // is clipped by the tokenizer.
  double worst = 0;
  int worst_dim = 0;
  for (int c = 0; c < sd; ++c) {
    if (errors[c].max_abs > worst) {
      worst = errors[c].max_abs;
      worst_dim = c;
    }
  }
  std::string worst_what = " (normalised units)";
  if (sd > 0) {
    worst_what = " in '" + state_names[worst_dim] + "' (normalised units" +
                 (state_mask[worst_dim] ? std::string(")")
                                        : std::string("; not normalised by the mask, values outside "
                                                      "[-1, 1] are clipped)"));
  }
  p2.Finish(std::to_string(trajectories) + " episodes; state token round-trip max abs error " +
            std::to_string(worst) + worst_what);
  return StageOutcome{false, trajectories, 0};
}

}  // namespace lastcot
