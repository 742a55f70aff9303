// The tokenize stage sharded: each shard writes its statistics partial (exact sums, min, max, its
// values), the reduce merges them exactly and writes the tokens; the result is byte for byte the
// single-process run's tokens, dataset_statistics.json and manifest.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <regex>

#include "pipeline/files.h"
#include "pipeline/json_util.h"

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

std::vector<std::string> FilesUnder(const std::string& dir) {
  std::vector<std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    if (e.is_regular_file()) out.push_back(fs::relative(e.path(), dir).string());
  }
  std::sort(out.begin(), out.end());
  return out;
}

TEST(TokenizeShardTest, ShardsThenReduceEqualTheSingleRun) {
  const fs::path root = fs::temp_directory_path() / ("lastcot_tok_shards_" + std::to_string(::getpid()));
  fs::remove_all(root);
  const std::string single = (root / "single").string(), sharded = (root / "sharded").string();
  const std::string log = (root / "log.txt").string();
  for (const std::string& ws : {single, sharded}) {
    ASSERT_EQ(Sh(kTools + "lastcot-ingest -q -w " + ws + " -r " + kRecipe + " -i " + kBridge), 0);
  }
  ASSERT_EQ(Sh(kTools + "lastcot-tokenize -q -w " + single), 0);
  // More shards than some have episodes for: an empty shard contributes an empty partial.
  const int n = 7;
  const std::string tok = kTools + "lastcot-tokenize -w " + sharded + " ";
  for (int i = n - 1; i >= 1; --i) {
    ASSERT_EQ(Sh(tok + "-q --shard-index " + std::to_string(i) + " --num-shards " +
                 std::to_string(n)), 0);
  }
  const std::string part0 = sharded + "/tokenize/shards/00000-of-00007";
  EXPECT_EQ(Sh(tok + "--reduce --num-shards 7 2>" + log), 2);  // shard 0 missing
  EXPECT_NE(ReadFileToString(log).value().find("shard 00000-of-00007 is missing"), std::string::npos)
      << ReadFileToString(log).value();
  ASSERT_EQ(Sh("SLURM_ARRAY_TASK_ID=0 SLURM_ARRAY_TASK_COUNT=7 " + tok + "-q"), 0);
  EXPECT_TRUE(fs::exists(part0 + "/state.f64"));
  EXPECT_FALSE(fs::exists(sharded + "/tokenize/manifest.json"));  // nothing final before the reduce

  // A damaged partial is refused by the reduce, which names it; the shard is then redone.
  const uintmax_t size = fs::file_size(part0 + "/state.f64");
  ASSERT_GT(size, 8u);
  fs::resize_file(part0 + "/state.f64", size - 8);
  EXPECT_EQ(Sh(tok + "--reduce --num-shards 7 2>" + log), 2);
  EXPECT_NE(ReadFileToString(log).value().find("00000-of-00007"), std::string::npos)
      << ReadFileToString(log).value();
  ASSERT_EQ(Sh(tok + "-q --shard-index 0 --num-shards 7"), 0);

  ASSERT_EQ(Sh(tok + "-q --reduce --num-shards 7"), 0);
  const std::vector<std::string> files = FilesUnder(single + "/tokenize");
  EXPECT_EQ(files, FilesUnder(sharded + "/tokenize"));
  EXPECT_GE(files.size(), 3u);
  for (const std::string& f : files) {
    const std::string a = ReadFileToString(single + "/tokenize/" + f).value();
    EXPECT_FALSE(a.empty()) << f;
    EXPECT_EQ(a, ReadFileToString(sharded + "/tokenize/" + f).value()) << f;
  }
  EXPECT_FALSE(fs::exists(sharded + "/tokenize/shards"));
  // Up to date afterwards, like the single run.
  ASSERT_EQ(Sh(tok + "2>" + log), 0);
  EXPECT_NE(ReadFileToString(log).value().find("up to date"), std::string::npos);
  fs::remove_all(root);
}

// The closing progress lines say what they counted, in the unit of their rate: the statistics
// pass counts episodes (episodes/s) and also reports the steps it accumulated; the reduce's merge
// counts dimensions (dims/s, not a rate of 0 for work never counted).
TEST(TokenizeShardTest, ProgressLinesCountInTheirRateUnit) {
  const fs::path root = fs::temp_directory_path() / ("lastcot_tok_progress_" + std::to_string(::getpid()));
  fs::remove_all(root);
  const std::string single = (root / "single").string(), sharded = (root / "sharded").string();
  const std::string log = (root / "log.txt").string();
  for (const std::string& ws : {single, sharded}) {
    ASSERT_EQ(Sh(kTools + "lastcot-ingest -q -w " + ws + " -r " + kRecipe + " -i " + kBridge), 0);
  }
  ASSERT_EQ(Sh(kTools + "lastcot-tokenize -w " + single + " 2>" + log), 0);
  const Json manifest = LoadJsonFile(single + "/tokenize/manifest.json").value();
  const int64_t episodes = manifest.at("counts").at("episodes").get<int64_t>();
  const int64_t steps = manifest.at("counts").at("steps").get<int64_t>();
  ASSERT_GT(steps, episodes);  // so that a count of steps where episodes belong shows
  std::string text = ReadFileToString(log).value();
  std::smatch m;
  ASSERT_TRUE(std::regex_search(
      text, m, std::regex(R"(tokenize \(statistics\): done: (\d+) episodes, (\d+) steps in )"
                          R"([0-9.]+s \([0-9.]+ episodes/s\))")))
      << text;
  EXPECT_EQ(std::stoll(m[1]), episodes);
  EXPECT_EQ(std::stoll(m[2]), steps);

  const Json ingest = LoadJsonFile(single + "/ingest/manifest.json").value();
  const int64_t dims = static_cast<int64_t>(ingest.at("schema").at("state_names").size() +
                                            ingest.at("schema").at("action_names").size());
  const std::string tok = kTools + "lastcot-tokenize -w " + sharded + " ";
  for (int i = 0; i < 2; ++i) {
    ASSERT_EQ(Sh(tok + "-q --shard-index " + std::to_string(i) + " --num-shards 2"), 0);
  }
  ASSERT_EQ(Sh(tok + "--reduce --num-shards 2 2>" + log), 0);
  text = ReadFileToString(log).value();
  ASSERT_TRUE(std::regex_search(
      text, m, std::regex(R"(tokenize \(merging 2 shards' statistics\): done: (\d+) dims over )"
                          R"((\d+) episodes, (\d+) steps in [0-9.]+s \(([0-9.]+) dims/s\))")))
      << text;
  EXPECT_EQ(std::stoll(m[1]), dims);
  EXPECT_EQ(std::stoll(m[2]), episodes);
  EXPECT_EQ(std::stoll(m[3]), steps);
  EXPECT_GT(std::stod(m[4]), 0.0);
  fs::remove_all(root);
}

}  // namespace
}  // namespace lastcot
