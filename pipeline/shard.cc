#include "pipeline/shard.h"

#include <CLI/CLI.hpp>

#include <cstdio>
#include <cstdlib>

namespace lastcot {
namespace {

std::string Part(int64_t i, int64_t n) {
  char buf[48];
  std::snprintf(buf, sizeof(buf), "%05lld-of-%05lld", static_cast<long long>(i),
                static_cast<long long>(n));
  return buf;
}

Result<int64_t> EnvInt(EnvLookup env, const char* name) {
  const char* v = env(name);
  if (v == nullptr || *v == '\0') return int64_t{-1};
  char* end = nullptr;
  const long long x = std::strtoll(v, &end, 10);
  if (*end != '\0' || x < 0) return InvalidArgument(std::string(name) + "='" + v + "' is not a count");
  return static_cast<int64_t>(x);
}

}  // namespace

const char* ProcessEnv(const char* name) { return std::getenv(name); }

std::string ShardSpec::PartName() const { return Part(index, count); }
std::string ShardSpec::PartName(int64_t i) const { return Part(i, count); }

void AddShardFlags(CLI::App* app, ShardFlags* flags) {
  app->add_option("--shard-index", flags->index,
                  "process only shard I of --num-shards (default: SLURM_ARRAY_TASK_ID)")
      ->check(CLI::NonNegativeNumber);
  app->add_option("--num-shards", flags->count,
                  "split the episodes into N shards (default: SLURM_ARRAY_TASK_COUNT, else 1)")
      ->check(CLI::PositiveNumber);
  app->add_flag("--reduce", flags->reduce, "merge the outputs of all --num-shards shards");
}

Result<ShardSpec> ResolveShardSpec(const ShardFlags& flags, EnvLookup env) {
  ShardSpec s;
  s.reduce = flags.reduce;
  int64_t index = flags.index, count = flags.count;
  if (count < 0 && !flags.reduce) {
    // A Slurm job array: task ids may start anywhere (--array=1-4), so the index is relative.
    LASTCOT_ASSIGN_OR_RETURN(const int64_t task, EnvInt(env, "SLURM_ARRAY_TASK_ID"));
    LASTCOT_ASSIGN_OR_RETURN(const int64_t n, EnvInt(env, "SLURM_ARRAY_TASK_COUNT"));
    LASTCOT_ASSIGN_OR_RETURN(const int64_t min, EnvInt(env, "SLURM_ARRAY_TASK_MIN"));
    if (task >= 0 && n > 0) {
      count = n;
      if (index < 0) index = task - (min >= 0 ? min : 0);
    }
  }
  if (count < 0) count = 1;
  if (flags.reduce) {
    if (flags.index >= 0) return InvalidArgument("--reduce merges all shards: no --shard-index");
    if (count < 1) return InvalidArgument("--reduce needs --num-shards N");
    s.count = count;
    return s;
  }
  if (index < 0) index = 0;
  if (index >= count) {
    return InvalidArgument("shard index " + std::to_string(index) + " is not below the number of "
                           "shards " + std::to_string(count));
  }
  s.index = index;
  s.count = count;
  return s;
}

void AddCounts(Json* into, const Json& add) {
  if (add.is_object()) {
    if (!into->is_object()) *into = Json::object();
    for (const auto& [k, v] : add.items()) AddCounts(&(*into)[k], v);
  } else if (add.is_number_integer()) {
    *into = (into->is_number_integer() ? into->get<int64_t>() : 0) + add.get<int64_t>();
  } else if (add.is_number()) {
    *into = (into->is_number() ? into->get<double>() : 0.0) + add.get<double>();
  } else if (into->is_null()) {
    *into = add;
  }
}

void AppendPreview(Json* into, const Json& add, size_t max) {
  if (!into->is_array()) *into = Json::array();
  if (!add.is_array()) return;
  for (const Json& e : add) {
    if (into->size() >= max) return;
    into->push_back(e);
  }
}

std::pair<int64_t, int64_t> ShardRange(int64_t n, int64_t index, int64_t count) {
  // __int128: n * index overflows int64 only for absurd n, but costs nothing to rule out.
  const auto at = [&](int64_t i) {
    return static_cast<int64_t>(static_cast<__int128>(n) * i / count);
  };
  return {at(index), at(index + 1)};
}

}  // namespace lastcot
