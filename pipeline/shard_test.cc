#include "pipeline/shard.h"

#include <gtest/gtest.h>

#include <map>
#include <string>

namespace lastcot {
namespace {

std::map<std::string, std::string> g_env;
const char* FakeEnv(const char* name) {
  auto it = g_env.find(name);
  return it == g_env.end() ? nullptr : it->second.c_str();
}

TEST(ShardRangeTest, ContiguousBlocksCoverEveryEpisodeOnce) {
  for (int64_t n : {0, 1, 2, 7, 100, 101, 1000003}) {
    for (int64_t count : {1, 2, 3, 4, 7, 64}) {
      int64_t expect_first = 0, smallest = n, largest = 0;
      for (int64_t i = 0; i < count; ++i) {
        const auto [first, last] = ShardRange(n, i, count);
        EXPECT_EQ(first, expect_first) << n << " " << count << " " << i;
        EXPECT_LE(first, last);
        smallest = std::min(smallest, last - first);
        largest = std::max(largest, last - first);
        expect_first = last;
      }
      EXPECT_EQ(expect_first, n);
      EXPECT_LE(largest - smallest, 1) << n << " " << count;
    }
  }
}

TEST(ShardSpecTest, FlagsSlurmArraysAndErrors) {
  g_env.clear();
  ShardSpec s = ResolveShardSpec({}, FakeEnv).value();
  EXPECT_EQ(s.count, 1);
  EXPECT_FALSE(s.sharded());
  s = ResolveShardSpec({.index = 2, .count = 4}, FakeEnv).value();
  EXPECT_EQ(s.index, 2);
  EXPECT_TRUE(s.sharded());
  EXPECT_EQ(s.PartName(), "00002-of-00004");
  // --array=1-4: task ids 1..4 are shards 0..3.
  g_env = {{"SLURM_ARRAY_TASK_ID", "3"}, {"SLURM_ARRAY_TASK_MIN", "1"}, {"SLURM_ARRAY_TASK_COUNT", "4"}};
  s = ResolveShardSpec({}, FakeEnv).value();
  EXPECT_EQ(s.index, 2);
  EXPECT_EQ(s.count, 4);
  // Flags win over the environment.
  s = ResolveShardSpec({.index = 0, .count = 2}, FakeEnv).value();
  EXPECT_EQ(s.index, 0);
  EXPECT_EQ(s.count, 2);
  g_env = {{"SLURM_ARRAY_TASK_ID", "x"}, {"SLURM_ARRAY_TASK_COUNT", "4"}};
  EXPECT_FALSE(ResolveShardSpec({}, FakeEnv).ok());
  g_env.clear();
  EXPECT_FALSE(ResolveShardSpec({.index = 4, .count = 4}, FakeEnv).ok());
  EXPECT_FALSE(ResolveShardSpec({.index = 0, .count = 4, .reduce = true}, FakeEnv).ok());
  s = ResolveShardSpec({.count = 4, .reduce = true}, FakeEnv).value();
  EXPECT_TRUE(s.reduce);
  EXPECT_FALSE(s.sharded());
}

}  // namespace
}  // namespace lastcot
