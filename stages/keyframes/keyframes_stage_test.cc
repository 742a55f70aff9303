// The keyframes stage sharded: shards in any order (by flags or a Slurm array's environment),
// then --reduce, give byte for byte the single-process run's keyframes.jsonl and manifest.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>

#include "pipeline/files.h"

namespace lastcot {
namespace {
namespace fs = std::filesystem;

const std::string kTools = std::string(LASTCOT_BINARY_DIR) + "/tools/";
const std::string kRecipe = std::string(LASTCOT_SOURCE_DIR) + "/configs/bridge.yaml";
const std::string kBridge = std::string(LASTCOT_SOURCE_DIR) + "/tests/data/bridge_debug/1.0.0";

int Sh(const std::string& cmd) {
  const int rc = std::system(cmd.c_str());
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

TEST(KeyframesShardTest, ShardsThenReduceEqualTheSingleRun) {
  const fs::path root = fs::temp_directory_path() / ("lastcot_kf_shards_" + std::to_string(::getpid()));
  fs::remove_all(root);
  const std::string single = (root / "single").string(), sharded = (root / "sharded").string();
  const std::string log = (root / "log.txt").string();
  for (const std::string& ws : {single, sharded}) {
    ASSERT_EQ(Sh(kTools + "lastcot-ingest -q -w " + ws + " -r " + kRecipe + " -i " + kBridge), 0);
  }
  ASSERT_EQ(Sh(kTools + "lastcot-keyframes -q -w " + single), 0);
  const std::string kf = kTools + "lastcot-keyframes -w " + sharded + " ";
  ASSERT_EQ(Sh(kf + "--shard-index 2 --num-shards 3 -j 1 2>>" + log), 0);
  // A Slurm array task --array=1-3: task 1 is shard 0.
  ASSERT_EQ(Sh("SLURM_ARRAY_TASK_ID=1 SLURM_ARRAY_TASK_MIN=1 SLURM_ARRAY_TASK_COUNT=3 " + kf +
                "2>>" + log), 0);
  EXPECT_TRUE(fs::exists(sharded + "/keyframes/shards/00000-of-00003/manifest.json"));
  // A missing shard: the reduce refuses and names it.
  fs::remove(log);
  EXPECT_EQ(Sh(kf + "--reduce --num-shards 3 2>>" + log), 2);
  EXPECT_NE(ReadFileToString(log).value().find("shard 00001-of-00003 is missing"), std::string::npos)
      << ReadFileToString(log).value();
  EXPECT_FALSE(fs::exists(sharded + "/keyframes/manifest.json"));
  ASSERT_EQ(Sh(kf + "--shard-index 1 --num-shards 3 -q"), 0);
  // A finished shard is not redone.
  fs::remove(log);
  ASSERT_EQ(Sh(kf + "--shard-index 1 --num-shards 3 2>>" + log), 0);
  EXPECT_NE(ReadFileToString(log).value().find("up to date"), std::string::npos);
  ASSERT_EQ(Sh(kf + "--reduce --num-shards 3 -q"), 0);
  for (const std::string f : {"keyframes/keyframes.jsonl", "keyframes/manifest.json"}) {
    const std::string a = ReadFileToString(single + "/" + f).value();
    EXPECT_FALSE(a.empty());
    EXPECT_EQ(a, ReadFileToString(sharded + "/" + f).value()) << f;
  }
  EXPECT_FALSE(fs::exists(sharded + "/keyframes/shards"));
  // A reduce killed after writing the manifest leaves its parts: the next (up-to-date) run
  // removes them.
  fs::create_directories(sharded + "/keyframes/shards/00000-of-00003");
  ASSERT_EQ(Sh(kf + "--reduce --num-shards 3 -q"), 0);
  EXPECT_FALSE(fs::exists(sharded + "/keyframes/shards"));
  // Once the stage is complete, its shards have nothing to do (a re-submitted job chain).
  fs::remove(log);
  ASSERT_EQ(Sh(kf + "--shard-index 1 --num-shards 3 2>>" + log), 0);
  EXPECT_NE(ReadFileToString(log).value().find("up to date, nothing to do (keyframes is complete)"),
            std::string::npos) << ReadFileToString(log).value();
  EXPECT_FALSE(fs::exists(sharded + "/keyframes/shards"));
  // The next stage takes the merged output as up to date input.
  EXPECT_EQ(Sh(kTools + "lastcot-tokenize -q -w " + sharded), 0);
  fs::remove_all(root);
}

}  // namespace
}  // namespace lastcot
