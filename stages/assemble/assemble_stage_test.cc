// The assemble stage on a workspace prepared by the real ingest/keyframes/tokenize executables.
#include "stages/assemble/assemble_stage.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>

#include "pipeline/files.h"

namespace lastcot {
namespace {
namespace fs = std::filesystem;

const std::string kTools = std::string(LASTCOT_BINARY_DIR) + "/tools/";
const std::string kRecipe = std::string(LASTCOT_SOURCE_DIR) + "/configs/bridge.yaml";
const std::string kBridge = std::string(LASTCOT_SOURCE_DIR) + "/tests/data/bridge_debug/1.0.0";

class AssembleStageTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    ws_ = (fs::temp_directory_path() / ("lastcot_assemble_" + std::to_string(::getpid()))).string();
    fs::remove_all(ws_);
    const std::string q = " --workspace " + ws_ + " --quiet";
    ASSERT_EQ(std::system((kTools + "lastcot-ingest" + q + " --recipe " + kRecipe + " --input " +
                           kBridge).c_str()), 0);
    ASSERT_EQ(std::system((kTools + "lastcot-keyframes" + q).c_str()), 0);
    ASSERT_EQ(std::system((kTools + "lastcot-tokenize" + q).c_str()), 0);
  }
  static void TearDownTestSuite() { fs::remove_all(ws_); }
  void SetUp() override {
    common_.workspace = ws_;
    common_.quiet = true;
    common_.threads = 2;
    recipe_ = LoadJsonFile(ws_ + "/recipe.json").value();
  }
  Json Manifest() { return LoadJsonFile(ws_ + "/assemble/manifest.json").value(); }
  std::vector<Json> EpisodeIndex() {
    std::vector<Json> v;
    std::ifstream in(ws_ + "/assemble/episodes.jsonl");
    std::string line;
    while (std::getline(in, line)) v.push_back(Json::parse(line));
    return v;
  }
  static std::string ws_;
  CommonOptions common_;
  Json recipe_;
};
std::string AssembleStageTest::ws_;

TEST(AssembleOptionsTest, DefaultsAreValid) { EXPECT_TRUE(AssembleOptions().Validate().ok()); }

TEST(AssembleOptionsTest, RejectsWhatItCannotProduce) {
  auto r = AssembleOptions::FromJson({{"modalities", {"visual", "state", "visual"}}});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("twice"), std::string::npos) << r.status().message();
  r = AssembleOptions::FromJson({{"modalities", {"colour", "state"}}});
  ASSERT_FALSE(r.ok());
  r = AssembleOptions::FromJson({{"latent_dtype", "bfloat16"}});
  ASSERT_FALSE(r.ok());
  r = AssembleOptions::FromJson({{"action", {{"mode", "keyframe_delta"}, {"chunk", 2}}}});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("chunk"), std::string::npos);
  r = AssembleOptions::FromJson({{"shard_max_sample", 3}});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("shard_max_sample"), std::string::npos);
  r = AssembleOptions::FromJson({{"split", "../x"}});
  EXPECT_FALSE(r.ok());
}

TEST_F(AssembleStageTest, ShardsRespectTheSampleLimitAndNeverSplitAnEpisode) {
  recipe_["assemble"]["shard_max_samples"] = 25;  // Bridge episodes have 10 samples each
  Result<StageOutcome> r = RunAssemble(common_, recipe_);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  Json m = Manifest();
  ASSERT_EQ(m["shards"].size(), 13u);  // 2 episodes per shard, the last holds one
  for (const Json& s : m["shards"]) {
    EXPECT_GT(s["samples"].get<int>(), 0) << "no empty shard";
    EXPECT_LE(s["samples"].get<int>(), 25);
  }
  EXPECT_EQ(m["shards"][12]["samples"], 10);
  std::map<std::string, int> per_shard;
  for (const Json& e : EpisodeIndex()) per_shard[e["shard"]] += e["samples"].get<int>();
  for (const Json& s : m["shards"]) EXPECT_EQ(per_shard[s["file"]], s["samples"].get<int>());

  // A limit below one episode's sample count still keeps each episode whole.
  recipe_["assemble"]["shard_max_samples"] = 4;
  ASSERT_TRUE(RunAssemble(common_, recipe_).ok());
  m = Manifest();
  EXPECT_EQ(m["shards"].size(), 25u);
  for (const Json& s : m["shards"]) EXPECT_EQ(s["samples"], 10);
  // Back to one shard: the 24 stale shards are removed.
  recipe_["assemble"]["shard_max_samples"] = 1000;
  ASSERT_TRUE(RunAssemble(common_, recipe_).ok());
  int tars = 0;
  for (const auto& e : fs::directory_iterator(ws_ + "/assemble")) {
    tars += e.path().extension() == ".tar";
  }
  EXPECT_EQ(tars, 1);
}

TEST_F(AssembleStageTest, ByteLimitStartsNewShards) {
  recipe_["assemble"]["shard_max_bytes"] = 200000;
  ASSERT_TRUE(RunAssemble(common_, recipe_).ok());
  Json m = Manifest();
  EXPECT_GT(m["shards"].size(), 1u);
  for (size_t i = 0; i + 1 < m["shards"].size(); ++i) {
    EXPECT_LE(m["shards"][i]["bytes"].get<int64_t>(), 200000 + 20480) << i;  // + tar end blocks
  }
}

TEST_F(AssembleStageTest, SchemaDeclaresEveryArray) {
  ASSERT_TRUE(RunAssemble(common_, recipe_).ok());
  Json schema = Manifest()["schema"];
  EXPECT_EQ(schema["modality_order"], Json::array({"state"}));
  EXPECT_EQ(schema["horizon"], 4);
  EXPECT_EQ(schema["arrays"]["action"]["shape"], Json::array({4, 7}));  // chunk 4 in bridge.yaml
  EXPECT_EQ(schema["arrays"]["state"]["names"][0], "x");
  EXPECT_EQ(schema["images"]["primary"]["file"], "primary.jpg");
  EXPECT_FALSE(schema["images"].contains("secondary")) << "bridge.yaml selects the primary camera";
}

int Sh(const std::string& cmd) {
  const int rc = std::system(cmd.c_str());
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

std::map<std::string, std::string> Tree(const std::string& dir) {
  std::map<std::string, std::string> t;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    if (e.is_regular_file()) t[fs::relative(e.path(), dir).string()] = ReadFileToString(e.path()).value();
  }
  return t;
}

// Sharded: the shards build their episodes' samples, the reduce packs them into the tar shards
// (13 here: an episode's tar depends on every episode before it) and the LaST0 export; the stage
// folder is the single run's, byte for byte.
TEST(AssembleShardTest, ShardsThenReduceEqualTheSingleRun) {
  const fs::path root = fs::temp_directory_path() / ("lastcot_asm_shards_" + std::to_string(::getpid()));
  fs::remove_all(root);
  const std::string single = (root / "single").string(), sharded = (root / "sharded").string();
  for (const std::string& ws : {single, sharded}) {
    const std::string q = " -q -w " + ws;
    ASSERT_EQ(Sh(kTools + "lastcot-ingest" + q + " -r " + kRecipe + " -i " + kBridge +
                 " --set assemble.shard_max_samples=25 --set 'assemble.writers=[webdataset, last0]'"),
              0);
    ASSERT_EQ(Sh(kTools + "lastcot-keyframes" + q), 0);
    ASSERT_EQ(Sh(kTools + "lastcot-tokenize" + q), 0);
  }
  ASSERT_EQ(Sh(kTools + "lastcot-assemble -q -w " + single), 0);
  const std::string a = kTools + "lastcot-assemble -q -w " + sharded;
  for (int i : {3, 1, 2, 0}) {
    ASSERT_EQ(Sh(a + " --shard-index " + std::to_string(i) + " --num-shards 4"), 0);
  }
  EXPECT_FALSE(fs::exists(sharded + "/assemble/manifest.json"));
  ASSERT_EQ(Sh(a + " --reduce --num-shards 4"), 0);
  EXPECT_FALSE(fs::exists(sharded + "/assemble/shards"));
  const auto ta = Tree(single + "/assemble"), tb = Tree(sharded + "/assemble");
  EXPECT_GT(ta.size(), 13u + 3u);
  EXPECT_TRUE(ta.count("last0/bridge_train.json")) << "the LaST0 export is there";
  EXPECT_TRUE(ta.count("bridge-train-000012.tar"));
  ASSERT_EQ(ta.size(), tb.size());
  for (const auto& [f, bytes] : ta) {
    ASSERT_TRUE(tb.count(f)) << f;
    EXPECT_TRUE(bytes == tb.at(f)) << f << " differs";
  }
  fs::remove_all(root);
}

}  // namespace
}  // namespace lastcot
