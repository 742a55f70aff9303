#include "stages/tokenize/tokenize_stage.h"

#include <algorithm>
#include <optional>

#include "pipeline/episode_io.h"
#include "pipeline/files.h"
#include "pipeline/ingested.h"
#include "pipeline/log.h"
#include "pipeline/ordered_pipeline.h"
#include "pipeline/shard.h"
#include "pipeline/stage.h"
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


struct Schema {
  std::vector<std::string> state_names, action_names;
  int sd = 0, ad = 0;
};

Result<Schema> ReadSchema(const IngestedEpisodes& episodes) {
  const Json& schema = episodes.manifest()["schema"];
  if (episodes.num_episodes() == 0 || schema.is_null()) {
    return InvalidData("tokenize: the ingest output has no episodes");
  }
  Schema s;
  s.state_names = schema["state_names"].get<std::vector<std::string>>();
  s.action_names = schema["action_names"].get<std::vector<std::string>>();
  s.sd = static_cast<int>(s.state_names.size());
  s.ad = static_cast<int>(s.action_names.size());
  return s;
}
// Without action dims the action accumulator has one placeholder dim and no rows.
std::vector<std::string> ActionStatNames(const Schema& s) {
  return s.ad ? s.action_names : std::vector<std::string>{"none"};
}

// The dataset statistics the normalisers need, whether from one pass or merged shards.
struct Statistics {
  std::vector<DimStats> state, action;
  int64_t transitions = 0, trajectories = 0;
};

// Pass 1 over the episodes `episodes` reads (all of them, or a shard's range): every step into the
// accumulators (which spill to disk past a memory cap, so memory does not grow with the dataset).
Status Accumulate(IngestedEpisodes* episodes, int64_t count, const Schema& schema,
                  const std::string& label, StatsAccumulator* state_acc,
                  StatsAccumulator* action_acc, Statistics* s) {
  Progress progress(label, "episodes", count);
  std::string record;
  while (true) {
    LASTCOT_ASSIGN_OR_RETURN(bool more, episodes->NextRecord(&record));
    if (!more) break;
    LASTCOT_ASSIGN_OR_RETURN(Episode ep, ParseEpisode(record, episodes->where()));
    for (int64_t t = 0; t < ep.num_steps(); ++t) {
      LASTCOT_RETURN_IF_ERROR(state_acc->Add(ep.state.row(t)));
      if (schema.ad) LASTCOT_RETURN_IF_ERROR(action_acc->Add(ep.action.row(t)));
    }
    s->transitions += ep.num_steps();
    ++s->trajectories;
    progress.Add();
  }
  // The progress counts episodes (its rate is episodes/s); the steps are what was accumulated.
  progress.Finish(std::to_string(s->trajectories) + " episodes, " +
                  std::to_string(s->transitions) + " steps");
  return Status::Ok();
}


// A shard: the statistics partials of its episodes (exact sums, min, max and the values, which the
// quantiles need) in its part folder. The tokens need the whole dataset's statistics, so the
// reduce writes them.
Result<StageOutcome> RunShard(const CommonOptions& common, const Json& options) {
  const ShardSpec& shard = common.shard;
  const std::string part = ShardPart("tokenize", shard, shard.index);
  LASTCOT_ASSIGN_OR_RETURN(StageStart start, BeginStage(common, part, options, {"ingest"},
                                                        ShardPartExtra(shard, shard.index)));
  if (start.skipped) return *start.skipped;
  LASTCOT_ASSIGN_OR_RETURN(IngestedEpisodes episodes, IngestedEpisodes::Open(common.workspace, true));
  LASTCOT_ASSIGN_OR_RETURN(Schema schema, ReadSchema(episodes));
  const auto [first, last] = ShardRange(episodes.num_episodes(), shard.index, shard.count);
  LASTCOT_RETURN_IF_ERROR(episodes.Restrict(first, last));
  StatsAccumulator state_acc(schema.sd, schema.state_names, start.dir);
  StatsAccumulator action_acc(std::max(schema.ad, 1), ActionStatNames(schema), start.dir);
  Statistics s;
  LASTCOT_RETURN_IF_ERROR(
      Accumulate(&episodes, last - first, schema, part, &state_acc, &action_acc, &s));
  Json outputs = Json::array(), partials;
  for (auto [name, acc] : {std::pair{"state", &state_acc}, std::pair{"action", &action_acc}}) {
    const std::string file = std::string(name) + ".f64";
    LASTCOT_ASSIGN_OR_RETURN(StatsPartial p, acc->FinishPartial(start.dir + "/" + file));
    FileInfo info;
    LASTCOT_ASSIGN_OR_RETURN(info.sha256, Sha256OfFile(p.values_path));
    info.num_bytes = static_cast<uint64_t>(p.rows) * acc->dims() * sizeof(double);
    outputs.push_back(OutputEntry(file, info));
    partials[name] = p.ToJson();
  }
  Json manifest;
  manifest["fingerprint"] = start.fingerprint;
  manifest["options"] = options["tokenize"];
  manifest["outputs"] = outputs;
  manifest["statistics_partial"] = partials;
  manifest["counts"] = {{"episodes", s.trajectories}, {"steps", s.transitions}, {"failed", 0}};
  LASTCOT_RETURN_IF_ERROR(WriteStageManifest(common.workspace, part, manifest));
  return StageOutcome{false, s.trajectories, 0};
}

// The reduce: the shards' partials merged exactly (MergeStats: bit-identical to one pass).
Result<Statistics> MergeShardStatistics(const CommonOptions& common, const Json& options,
                                        const Schema& schema) {
  const ShardSpec& shard = common.shard;
  std::vector<StatsPartial> state_parts, action_parts;
  Statistics s;
  for (int64_t i = 0; i < shard.count; ++i) {
    const std::string part = ShardPart("tokenize", shard, i);
    LASTCOT_ASSIGN_OR_RETURN(Json m, LoadFinishedPart(common, "tokenize", options, {"ingest"}, i));
    const std::string dir = StageDir(common.workspace, part);
    const Json& partials = m.at("statistics_partial");
    LASTCOT_ASSIGN_OR_RETURN(StatsPartial sp,
                             StatsPartial::FromJson(partials.at("state"), schema.sd, dir + "/state.f64"));
    LASTCOT_ASSIGN_OR_RETURN(StatsPartial ap, StatsPartial::FromJson(partials.at("action"),
                                                                     std::max(schema.ad, 1),
                                                                     dir + "/action.f64"));
    state_parts.push_back(std::move(sp));
    action_parts.push_back(std::move(ap));
    s.trajectories += m.at("counts").at("episodes").get<int64_t>();
    s.transitions += m.at("counts").at("steps").get<int64_t>();
  }
  Progress progress("tokenize (merging " + std::to_string(shard.count) + " shards' statistics)",
                    "dims", schema.sd + schema.ad);
  LASTCOT_ASSIGN_OR_RETURN(s.state, MergeStats(schema.state_names, state_parts));
  progress.Add(schema.sd);
  if (schema.ad) {
    LASTCOT_ASSIGN_OR_RETURN(s.action, MergeStats(schema.action_names, action_parts));
    progress.Add(schema.ad);
  }
  progress.Finish(std::to_string(schema.sd + schema.ad) + " dims over " +
                  std::to_string(s.trajectories) + " episodes, " + std::to_string(s.transitions) +
                  " steps");
  return s;
}

// Pass 2 and the outputs, given the statistics: normalise and tokenise every step.
Result<StageOutcome> WriteTokens(const CommonOptions& common, const TokenizeOptions& opts,
                                 const Json& options, const StageStart& start,
                                 const std::string& dataset_name, const Schema& schema,
                                 const Statistics& st);

}  // namespace

Result<StageOutcome> RunTokenize(const CommonOptions& common, const Json& recipe) {
  const std::string stage = "tokenize";
  LASTCOT_ASSIGN_OR_RETURN(TokenizeOptions opts,
                           TokenizeOptions::FromJson(recipe.value(stage, Json::object())));
  const std::string dataset_name = recipe.value("name", std::string("dataset"));
  const Json options = {{"tokenize", opts.ToJson()}, {"name", dataset_name}};
  if (common.shard.sharded()) return RunShard(common, options);
  LASTCOT_ASSIGN_OR_RETURN(StageStart start, BeginStage(common, stage, options, {"ingest"}));
  if (start.skipped) return *start.skipped;

  LASTCOT_ASSIGN_OR_RETURN(IngestedEpisodes first, IngestedEpisodes::Open(common.workspace, true));
  LASTCOT_ASSIGN_OR_RETURN(Schema schema, ReadSchema(first));
  Statistics st;
  if (common.shard.reduce) {
    LASTCOT_ASSIGN_OR_RETURN(st, MergeShardStatistics(common, options, schema));
  } else {
    StatsAccumulator state_acc(schema.sd, schema.state_names, start.dir);
    StatsAccumulator action_acc(std::max(schema.ad, 1), ActionStatNames(schema), start.dir);
    LASTCOT_RETURN_IF_ERROR(
        Accumulate(&first, first.num_episodes(), schema, "tokenize (statistics)", &state_acc,
                   &action_acc, &st));
    LASTCOT_ASSIGN_OR_RETURN(st.state, state_acc.Finish());
    if (schema.ad) {
      LASTCOT_ASSIGN_OR_RETURN(st.action, action_acc.Finish());
    }
  }
  LASTCOT_ASSIGN_OR_RETURN(StageOutcome out,
                           WriteTokens(common, opts, options, start, dataset_name, schema, st));
  if (common.shard.reduce) {
    return ReduceDone(stage, start.dir, common.shard.count, out.processed, 0);
  }
  RemoveShardParts(start.dir);
  return out;
}

namespace {

Result<StageOutcome> WriteTokens(const CommonOptions& common, const TokenizeOptions& opts,
                                 const Json& options, const StageStart& start,
                                 const std::string& dataset_name, const Schema& schema,
                                 const Statistics& st) {
  const std::string stage = "tokenize";
  const std::string& dir = start.dir;
  const std::vector<std::string>& state_names = schema.state_names;
  const std::vector<std::string>& action_names = schema.action_names;
  const int sd = schema.sd, ad = schema.ad;
  const std::vector<DimStats>& state_stats = st.state;
  const std::vector<DimStats>& action_stats = st.action;
  const int64_t transitions = st.transitions, trajectories = st.trajectories;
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
  manifest["state_token_mapping"] = tokenizer.MappingJson();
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

}  // namespace

}  // namespace lastcot
