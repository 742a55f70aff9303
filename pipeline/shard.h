// Sharded execution of a stage across processes or cluster jobs.
//
//   lastcot-keyframes -w DIR --shard-index 0 --num-shards 4   (and 1, 2, 3: any order, anywhere)
//   lastcot-keyframes -w DIR --reduce --num-shards 4
//
// A shard processes one contiguous block of the episodes in ingest's manifest order
// (ShardRange) and writes only under DIR/<stage>/shards/IIIII-of-NNNNN/, with its own part
// manifest; a finished shard is up to date like a stage (re-running it does nothing). The reduce
// checks that all N part manifests are complete and current, merges their outputs in shard order
// into exactly the files a single-process run writes (the same bytes), writes the stage manifest
// and removes the parts. Without --shard-index/--num-shards, a Slurm array task takes its shard
// from SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN and SLURM_ARRAY_TASK_COUNT.
#pragma once

#include <cstdint>
#include <string>
#include <utility>

#include "pipeline/json_util.h"
#include "pipeline/status.h"

namespace CLI {
class App;
}

namespace lastcot {

struct ShardSpec {
  int64_t index = 0;    // --shard-index I, 0 <= I < count
  int64_t count = 1;    // --num-shards N; 1 = the whole stage in this process
  bool reduce = false;  // --reduce: merge the N shards' outputs (count > 1)
  bool sharded() const { return count > 1 && !reduce; }
  // "00002-of-00004": the part's folder under DIR/<stage>/shards/.
  std::string PartName() const;
  std::string PartName(int64_t i) const;
};

// The flags as given (-1 = absent); Resolve applies the Slurm environment and checks them.
struct ShardFlags {
  int64_t index = -1;
  int64_t count = -1;
  bool reduce = false;
};
void AddShardFlags(CLI::App* app, ShardFlags* flags);

// `env` looks up an environment variable (nullptr when unset); tests pass their own.
using EnvLookup = const char* (*)(const char*);
const char* ProcessEnv(const char* name);  // std::getenv
Result<ShardSpec> ResolveShardSpec(const ShardFlags& flags, EnvLookup env);

// Reduce helpers. Stage counts are sums, so the parts' add up to the single run's: integers
// add, nested objects merge key by key.
void AddCounts(Json* into, const Json& add);
// Appends add's entries to *into until it holds `max` (the single run keeps the first `max`).
void AppendPreview(Json* into, const Json& add, size_t max);

// Episodes [first, last) of shard `index` out of `count` over n episodes: contiguous blocks that
// differ in size by at most one, so the shards in order are the episodes in order.
std::pair<int64_t, int64_t> ShardRange(int64_t n, int64_t index, int64_t count);

}  // namespace lastcot
