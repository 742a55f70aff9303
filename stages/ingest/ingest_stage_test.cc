#include "stages/ingest/ingest_stage.h"

#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <set>

#include "pipeline/episode_io.h"
#include "pipeline/files.h"
#include "pipeline/reader.h"
#include "pipeline/record_store.h"

namespace lastcot {
namespace {
namespace fs = std::filesystem;

const std::string kBridge = std::string(LASTCOT_SOURCE_DIR) + "/tests/data/bridge_debug/1.0.0";

class IngestStageTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ws_ = (fs::temp_directory_path() / ("lastcot_ingest_" + std::to_string(::getpid()))).string();
    fs::remove_all(ws_);
    common_.workspace = ws_;
    common_.threads = 2;
    common_.quiet = true;
    recipe_ = LoadYamlFile(std::string(LASTCOT_SOURCE_DIR) + "/configs/bridge.yaml").value();
  }
  void TearDown() override { fs::remove_all(ws_); }
  std::string ws_;
  CommonOptions common_;
  Json recipe_;
};

TEST(IngestOptionsTest, DefaultsAreValid) { EXPECT_TRUE(IngestOptions().Validate().ok()); }

TEST(IngestOptionsTest, RejectsUnknownKeysAndBadValues) {
  auto r = IngestOptions::FromJson({{"episodes_per_shrd", 3}});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("episodes_per_shrd"), std::string::npos);
  r = IngestOptions::FromJson({{"episodes_per_shard", 0}});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("episodes_per_shard"), std::string::npos);
}

TEST_F(IngestStageTest, ShardsFullAndLowdimEpisodesInOrder) {
  recipe_["ingest"]["episodes_per_shard"] = 10;
  Result<StageOutcome> r = RunIngest(common_, recipe_, kBridge);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->processed, 25);
  EXPECT_EQ(r->failed, 0);
  Json m = LoadJsonFile(ws_ + "/ingest/manifest.json").value();
  ASSERT_EQ(m["shards"]["episodes"].size(), 3u);  // 10 + 10 + 5, no empty shard
  EXPECT_EQ(m["shards"]["episodes"][2]["records"], 5);
  EXPECT_EQ(m["schema"]["state_names"].size(), 7u);

  std::vector<std::string> full_files, lowdim_files;
  for (const Json& s : m["shards"]["episodes"]) full_files.push_back(s["file"]);
  for (const Json& s : m["shards"]["lowdim"]) lowdim_files.push_back(s["file"]);
  ShardedRecordReader full(ws_ + "/ingest", full_files), lowdim(ws_ + "/ingest", lowdim_files);
  std::ifstream index(ws_ + "/ingest/episodes.jsonl");
  std::string a, b, line;
  int n = 0;
  while (full.Next(&a).value()) {
    ASSERT_TRUE(lowdim.Next(&b).value());
    Episode fe = ParseEpisode(a, "full").value();
    Episode le = ParseEpisode(b, "lowdim").value();
    ASSERT_TRUE(std::getline(index, line));
    Json entry = Json::parse(line);
    EXPECT_EQ(entry["id"], fe.id);
    EXPECT_EQ(entry["shard"], n / 10);
    EXPECT_EQ(entry["index"], n % 10);
    EXPECT_EQ(entry["sha256"], Sha256Hex(a));
    EXPECT_EQ(fe.id, le.id);
    EXPECT_EQ(fe.id, "bridge_dataset/train/00000/" + std::to_string(n));
    EXPECT_EQ(fe.state.values, le.state.values);
    ASSERT_EQ(fe.cameras.size(), 2u);
    EXPECT_EQ(fe.cameras[0].rgb.size(), 10u);
    EXPECT_TRUE(le.cameras[0].rgb.empty()) << "the light copy has no image bytes";
    EXPECT_EQ(fe.provenance.source_file, "bridge_dataset-train.tfrecord-00000-of-00001");
    ++n;
  }
  EXPECT_EQ(n, 25);
}

TEST_F(IngestStageTest, FewerShardsOnRerunRemovesStaleOnes) {
  recipe_["ingest"]["episodes_per_shard"] = 5;
  ASSERT_TRUE(RunIngest(common_, recipe_, kBridge).ok());
  // Files are named by work unit (episodes_per_shard items each) and file within it.
  EXPECT_TRUE(fs::exists(ws_ + "/ingest/episodes-00004-000.tfrecord"));
  recipe_["ingest"]["episodes_per_shard"] = 20;
  ASSERT_TRUE(RunIngest(common_, recipe_, kBridge).ok());
  EXPECT_TRUE(fs::exists(ws_ + "/ingest/episodes-00001-000.tfrecord"));
  EXPECT_FALSE(fs::exists(ws_ + "/ingest/episodes-00002-000.tfrecord"));
  EXPECT_FALSE(fs::exists(ws_ + "/ingest/lowdim-00004-000.tfrecord"));
}

TEST_F(IngestStageTest, UnknownFormatListsTheKnownOnes) {
  recipe_["input"]["format"] = "lerobot";
  Result<StageOutcome> r = RunIngest(common_, recipe_, kBridge);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("rlds"), std::string::npos) << r.status().message();
  EXPECT_NE(r.status().message().find("rlbench"), std::string::npos) << r.status().message();
}

TEST_F(IngestStageTest, MissingInputIsNotFound) {
  Result<StageOutcome> r = RunIngest(common_, recipe_, ws_ + "/nope");
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kNotFound);
}

}  // namespace
}  // namespace lastcot

namespace lastcot {
namespace {

// The Bridge sample split into three TFRecord files (9, 8, 8 episodes, dataset_info's
// shardLengths to match), with one record's payload damaged in the second file: a failed
// episode that a shard seeks over (TfRecordReader::Skip) without reading it.
std::string SplitBridge(const fs::path& root) {
  const fs::path dir = root / "bridge3" / "1.0.0";
  fs::create_directories(dir);
  fs::copy_file(fs::path(kBridge) / "features.json", dir / "features.json");
  Json info = LoadJsonFile(kBridge + "/dataset_info.json").value();
  for (Json& split : info["splits"]) split["shardLengths"] = {"9", "8", "8"};
  EXPECT_TRUE(WriteFileAtomic((dir / "dataset_info.json").string(), DumpJson(info)).ok());
  auto reader = TfRecordReader::Open(kBridge + "/bridge_dataset-train.tfrecord-00000-of-00001").value();
  std::string record, files[3];
  for (int i = 0; reader->Next(&record).value(); ++i) {
    std::string framed = FrameTfRecord(record);
    if (i == 10) framed[12 + record.size() / 2] ^= 0x55;  // after framing: a payload CRC mismatch
    files[i < 9 ? 0 : i < 17 ? 1 : 2] += framed;
  }
  for (int f = 0; f < 3; ++f) {
    const std::string name = "bridge_dataset-train.tfrecord-0000" + std::to_string(f) + "-of-00003";
    EXPECT_TRUE(WriteFileAtomic((dir / name).string(), files[f]).ok());
  }
  return dir.string();
}

TEST_F(IngestStageTest, ShardsThenReduceEqualTheSingleRun) {
  const std::string input = SplitBridge(ws_);
  recipe_["ingest"]["episodes_per_shard"] = 4;  // output files cut across the shards' ranges
  CommonOptions single = common_;
  single.workspace = ws_ + "/single";
  Result<StageOutcome> r = RunIngest(single, recipe_, input);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->processed, 24);
  EXPECT_EQ(r->failed, 1);

  CommonOptions part = common_;
  part.workspace = ws_ + "/sharded";
  part.threads = 1;
  part.shard.count = 4;
  for (int64_t i : {3, 1, 0}) {
    part.shard.index = i;
    r = RunIngest(part, recipe_, input);
    ASSERT_TRUE(r.ok()) << i << ": " << r.status().ToString();
  }
  CommonOptions reduce = common_;
  reduce.workspace = part.workspace;
  reduce.shard = {.count = 4, .reduce = true};
  r = RunIngest(reduce, recipe_, input);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("shard 00002-of-00004 is missing"), std::string::npos)
      << r.status().message();
  part.shard.index = 2;
  ASSERT_TRUE(RunIngest(part, recipe_, input).ok());
  r = RunIngest(part, recipe_, input);  // a finished shard is not redone
  ASSERT_TRUE(r.ok());
  EXPECT_TRUE(r->skipped);
  // The reduce links the parts' files into place rather than copying them.
  struct stat before {};
  ASSERT_EQ(::stat((part.workspace + "/ingest/shards/00001-of-00004/episodes-00002-000.tfrecord").c_str(),
                   &before), 0);
  r = RunIngest(reduce, recipe_, input);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  struct stat after {};
  ASSERT_EQ(::stat((part.workspace + "/ingest/episodes-00002-000.tfrecord").c_str(), &after), 0);
  EXPECT_EQ(before.st_ino, after.st_ino);
  EXPECT_EQ(r->processed, 24);
  EXPECT_EQ(r->failed, 1);

  const fs::path a = single.workspace + "/ingest", b = part.workspace + "/ingest";
  int compared = 0;
  for (const auto& e : fs::directory_iterator(a)) {
    const std::string name = e.path().filename().string();
    EXPECT_EQ(ReadFileToString(e.path().string()).value(),
              ReadFileToString((b / name).string()).value())
        << name;
    ++compared;
  }
  EXPECT_GE(compared, 2 * 6 + 4);  // 7 units of 4 items (one unit has a failed item), index, ...
  EXPECT_TRUE(fs::exists(b / "episodes-00006-000.tfrecord"));  // the last unit: item 24
  EXPECT_FALSE(fs::exists(b / "shards"));
  // Once the stage is complete its shards have nothing to do (a re-submitted job chain).
  part.shard.index = 1;
  r = RunIngest(part, recipe_, input);
  ASSERT_TRUE(r.ok());
  EXPECT_TRUE(r->skipped);
  EXPECT_FALSE(fs::exists(b / "shards"));
  const Json m = LoadJsonFile((b / "manifest.json").string()).value();
  EXPECT_EQ(m["failed_preview"].size(), 1u);
  EXPECT_NE(m["failed_preview"][0]["error"].get<std::string>().find("payload CRC"), std::string::npos);
}

// A RoboHive-like trace: gzip-compressed HDF5 whose every trial logs NaN as its last action
// (robomimic layout, written by h5py); demo_2 also has a NaN in the middle of its state.
std::string WriteNanTrace(const std::string& dir) {
  fs::create_directories(dir);
  const std::string file = dir + "/trace.hdf5";
  std::ofstream(dir + "/write.py") << R"(
import h5py, numpy as np, sys
with h5py.File(sys.argv[1], 'w') as f:
    for n in range(3):
        d = f.create_group('data/demo_%d' % n)
        a = np.arange(12 * 2, dtype=np.float64).reshape(12, 2) / 10 + n
        a[-1] = np.nan
        s = np.arange(12 * 3, dtype=np.float64).reshape(12, 3)
        if n == 2:
            s[5, 1] = np.nan
        d.create_dataset('actions', data=a, compression='gzip')
        d.create_dataset('obs/qp', data=s, compression='gzip')
)";
  const std::string cmd = "/usr/bin/python3 " + dir + "/write.py " + file;
  return std::system(cmd.c_str()) == 0 ? file : std::string();
}

TEST_F(IngestStageTest, TrailingNonFiniteStepsFailNamingTheOptionOrAreDropped) {
  if (std::system("/usr/bin/python3 -c 'import h5py, numpy' >/dev/null 2>&1") != 0) {
    GTEST_SKIP() << "/usr/bin/python3 with h5py and numpy is not installed";
  }
  const std::string input = WriteNanTrace(ws_ + "/in");
  ASSERT_FALSE(input.empty());
  Json recipe = {{"name", "trace"},
                 {"input", {{"format", "robomimic"}, {"state", {"obs/qp"}}}}};
  // Default: every trial fails; the error says what to set; the middle NaN does not offer it.
  CommonOptions off = common_;
  off.workspace = ws_ + "/off";
  Result<StageOutcome> r = RunIngest(off, recipe, input);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->processed, 0);
  EXPECT_EQ(r->failed, 3);
  Json m = LoadJsonFile(off.workspace + "/ingest/manifest.json").value();
  const std::string e0 = m["failed_preview"][0]["error"];
  EXPECT_NE(e0.find("episode trace/demo_0: step 11: action[actions_0] is not finite"),
            std::string::npos) << e0;
  EXPECT_NE(e0.find("set ingest.drop_trailing_nonfinite: true to drop non-finite trailing steps"),
            std::string::npos) << e0;
  const std::string e2 = m["failed_preview"][2]["error"];
  EXPECT_NE(e2.find("step 5: state[qp_1] is not finite"), std::string::npos) << e2;
  EXPECT_EQ(e2.find("drop_trailing_nonfinite"), std::string::npos) << e2;
  EXPECT_FALSE(m["counts"].contains("post_read"));

  // With the option: the last step of each trial is dropped and counted; demo_2 still fails.
  recipe["ingest"]["drop_trailing_nonfinite"] = true;
  CommonOptions on = common_;
  on.workspace = ws_ + "/on";
  r = RunIngest(on, recipe, input);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->processed, 2);
  EXPECT_EQ(r->failed, 1);
  m = LoadJsonFile(on.workspace + "/ingest/manifest.json").value();
  EXPECT_EQ(m["counts"]["steps"], 22);
  EXPECT_EQ(m["counts"]["post_read"]["trailing_nonfinite_steps_dropped"], 2);
  EXPECT_EQ(m["counts"]["post_read"]["episodes_with_trailing_nonfinite_dropped"], 2);
  EXPECT_EQ(m["options"]["ingest"]["drop_trailing_nonfinite"], true);
  std::vector<std::string> files;
  for (const Json& f : m["shards"]["episodes"]) files.push_back(f["file"]);
  ShardedRecordReader full(on.workspace + "/ingest", files);
  std::string bytes;
  int n = 0;
  while (full.Next(&bytes).value()) {
    Episode ep = ParseEpisode(bytes, "full").value();
    EXPECT_EQ(ep.num_steps(), 11) << ep.id;
    EXPECT_EQ(ep.action.rows, 11);
    EXPECT_EQ(ep.action.at(10, 1), 2.1 + n);  // (10 * 2 + 1) / 10 + n: the last kept step
    ++n;
  }
  EXPECT_EQ(n, 2);

  // Sharded (two shards, then the reduce): the same counts.
  CommonOptions part = common_;
  part.workspace = ws_ + "/sharded";
  recipe["ingest"]["episodes_per_shard"] = 1;
  part.shard.count = 2;
  for (int64_t i : {0, 1}) {
    part.shard.index = i;
    ASSERT_TRUE(RunIngest(part, recipe, input).ok());
  }
  CommonOptions reduce = common_;
  reduce.workspace = part.workspace;
  reduce.shard = {.count = 2, .reduce = true};
  r = RunIngest(reduce, recipe, input);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  m = LoadJsonFile(part.workspace + "/ingest/manifest.json").value();
  EXPECT_EQ(m["counts"]["post_read"]["trailing_nonfinite_steps_dropped"], 2);
  EXPECT_EQ(m["counts"]["steps"], 22);
}

TEST(IngestOptionsTest, PostReadOptionsParseAndKeepOldFingerprints) {
  // Unset post-read options leave ToJson() as before they existed (workspaces stay up to date).
  EXPECT_EQ(IngestOptions().ToJson(), Json({{"episodes_per_shard", 256},
                                            {"shard_max_bytes", int64_t{1} << 30}}));
  auto r = IngestOptions::FromJson({{"derive_actions", {{"prefix", "ee"}, {"gripper", "g"}}}});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_TRUE(r->post_read.derive_actions.has_value());
  EXPECT_EQ(r->post_read.derive_actions->position,
            (std::vector<std::string>{"ee_x", "ee_y", "ee_z"}));
  EXPECT_EQ(r->ToJson()["derive_actions"]["rotation"],
            Json({"ee_euler_x", "ee_euler_y", "ee_euler_z"}));
  r = IngestOptions::FromJson({{"derive_actions", {{"delta_frame", "world"}}}});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("ingest.derive_actions.delta_frame"), std::string::npos);
  r = IngestOptions::FromJson({{"drop_trailing_nonfinite", "yes"}});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("drop_trailing_nonfinite"), std::string::npos);
}

}  // namespace
}  // namespace lastcot

namespace lastcot {
namespace {

// A TUM RGB-D sequence written here: `frames` colour frames 30 ms apart, depth 1 ms after each,
// both listed in rgb.txt / depth.txt (one comment line first, so frame i is on line i + 2); the
// frames in `absent` listed but not written, as in a sequence copied in part.
void WriteTum(const fs::path& dir, int frames, const std::set<int>& absent = {}) {
  fs::create_directories(dir / "rgb");
  fs::create_directories(dir / "depth");
  std::ofstream rgb_txt(dir / "rgb.txt"), depth_txt(dir / "depth.txt");
  rgb_txt << "# colour images\n";
  depth_txt << "# depth maps\n";
  for (int i = 0; i < frames; ++i) {
    char rgb_t[32], depth_t[32];
    // Written from integers: the names are exact, whatever double rounding would print.
    std::snprintf(rgb_t, sizeof(rgb_t), "1628069034.%06d", 30000 * i);
    std::snprintf(depth_t, sizeof(depth_t), "1628069034.%06d", 1000 + 30000 * i);
    rgb_txt << rgb_t << " rgb/" << rgb_t << ".png\n";
    depth_txt << depth_t << " depth/" << depth_t << ".png\n";
    if (absent.count(i) > 0) continue;
    ASSERT_TRUE(cv::imwrite((dir / "rgb" / (std::string(rgb_t) + ".png")).string(),
                            cv::Mat(6, 8, CV_8UC3, cv::Scalar(i, 2 * i, 3 * i))));
    ASSERT_TRUE(cv::imwrite((dir / "depth" / (std::string(depth_t) + ".png")).string(),
                            cv::Mat(6, 8, CV_16UC1, cv::Scalar(5000 + i))));
  }
}

std::vector<Json> JsonLines(const std::string& path) {
  std::vector<Json> out;
  std::ifstream in(path);
  for (std::string line; std::getline(in, line);) out.push_back(Json::parse(line));
  return out;
}

class IngestMissingFramesTest : public ::testing::Test {
 protected:
  void SetUp() override {
    root_ = fs::temp_directory_path() / ("lastcot_ingest_mf_" + std::to_string(::getpid()));
    fs::remove_all(root_);
    WriteTum(root_ / "input/a_complete", 5);
    // The other sequence lists 6 frames and holds 3 (a partial copy).
    WriteTum(root_ / "input/b_partial", 6, {1, 2, 4});
    common_.workspace = (root_ / "ws").string();
    common_.threads = 2;
    common_.quiet = true;
    recipe_ = {{"input", {{"format", "tum"}, {"state", "timestamp"}}}};
  }
  void TearDown() override { fs::remove_all(root_); }
  fs::path root_;
  CommonOptions common_;
  Json recipe_;
};

// One incomplete sequence fails that episode only: the error names the list file, its line and
// the absent frame (never "vanished"), the complete sequence converts, the exit code is 1, and
// the stage folder holds only the complete stage's files.
TEST_F(IngestMissingFramesTest, IncompleteSequenceFailsAloneExitOne) {
  Result<StageOutcome> r = RunIngest(common_, recipe_, (root_ / "input").string());
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->processed, 1);
  EXPECT_EQ(r->failed, 1);
  EXPECT_EQ(ExitCodeFor(r), kExitEpisodesFailed);

  const std::string dir = common_.workspace + "/ingest";
  const std::vector<Json> index = JsonLines(dir + "/episodes.jsonl");
  ASSERT_EQ(index.size(), 1u);
  EXPECT_EQ(index[0]["id"], "tum/a_complete");
  EXPECT_EQ(index[0]["steps"], 5);
  const std::vector<Json> failed = JsonLines(dir + "/failed.jsonl");
  ASSERT_EQ(failed.size(), 1u);
  EXPECT_EQ(failed[0]["id"], "tum/b_partial");
  const std::string error = failed[0]["error"].get<std::string>();
  const fs::path absent = root_ / "input/b_partial/rgb/1628069034.030000.png";
  EXPECT_NE(error.find("episode tum/b_partial: step 1: rgb.txt: line 3: "
                       "rgb/1628069034.030000.png is not in the folder (" +
                       absent.string() + ")"),
            std::string::npos)
      << error;
  EXPECT_NE(error.find("3 of the 6 listed steps lack a file"), std::string::npos) << error;
  EXPECT_EQ(error.find("vanished"), std::string::npos) << error;

  // The converted episode is readable; no temporary or partial file is left.
  const Json m = LoadJsonFile(dir + "/manifest.json").value();
  ASSERT_EQ(m["shards"]["episodes"].size(), 1u);
  ShardedRecordReader full(dir, {m["shards"]["episodes"][0]["file"].get<std::string>()});
  std::string record;
  ASSERT_TRUE(full.Next(&record).value());
  Episode ep = ParseEpisode(record, "full").value();
  EXPECT_EQ(ep.id, "tum/a_complete");
  EXPECT_EQ(ep.num_steps(), 5);
  EXPECT_FALSE(full.Next(&record).value());
  EXPECT_EQ(m["counts"]["reader"], Json::object());
  for (const auto& e : fs::directory_iterator(dir)) {
    const std::string name = e.path().filename().string();
    const bool known = name == "manifest.json" || name == ".stamp.json" ||
                       name == "episodes.jsonl" || name == "failed.jsonl" ||
                       ((name.starts_with("episodes-") || name.starts_with("lowdim-")) &&
                        name.ends_with(".tfrecord"));
    EXPECT_TRUE(known) << "unexpected file in the stage folder: " << name;
  }
  // The fingerprint names only files that exist.
  for (const Json& f : m["inputs"]["files"]) {
    EXPECT_TRUE(fs::is_regular_file(root_ / "input" / f["file"].get<std::string>())) << f;
  }
}

// missing_frames: drop converts both, leaving out the pairs with a file missing, and counts them.
TEST_F(IngestMissingFramesTest, DropOptionConvertsBothAndCounts) {
  recipe_["input"]["missing_frames"] = "drop";
  Result<StageOutcome> r = RunIngest(common_, recipe_, (root_ / "input").string());
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->processed, 2);
  EXPECT_EQ(r->failed, 0);
  EXPECT_EQ(ExitCodeFor(r), kExitOk);
  const std::string dir = common_.workspace + "/ingest";
  const std::vector<Json> index = JsonLines(dir + "/episodes.jsonl");
  ASSERT_EQ(index.size(), 2u);
  EXPECT_EQ(index[1]["id"], "tum/b_partial");
  EXPECT_EQ(index[1]["steps"], 3);
  const Json m = LoadJsonFile(dir + "/manifest.json").value();
  EXPECT_EQ(m["counts"]["reader"],
            (Json{{"missing_frames_dropped", 3}, {"episodes_with_missing_frames", 1}}));
  EXPECT_EQ(m["options"]["reader"]["missing_frames"], "drop");
  // The absent frames copied in later re-run ingest (they are now inputs), and all 6 convert.
  WriteTum(root_ / "input/b_partial", 6);
  r = RunIngest(common_, recipe_, (root_ / "input").string());
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_FALSE(r->skipped);
  EXPECT_EQ(JsonLines(dir + "/episodes.jsonl")[1]["steps"], 6);
  EXPECT_EQ(
      LoadJsonFile(dir + "/manifest.json").value()["counts"]["reader"]["missing_frames_dropped"],
      0);
}

// "vanished" is kept for a file that was there when the reader listed the input and is gone when
// ingest takes its fingerprint.
TEST_F(IngestMissingFramesTest, FileGoneAfterTheListingVanished) {
  Result<std::unique_ptr<EpisodeReader>> reader = CreateReader("tum", recipe_["input"]);
  ASSERT_TRUE(reader.ok()) << reader.status().ToString();
  const std::string input = (root_ / "input").string();
  Result<std::vector<std::string>> files = (*reader)->InputFiles(input);
  ASSERT_TRUE(files.ok()) << files.status().ToString();
  Json input_files, stamp;
  ASSERT_TRUE(StatInputFiles(*files, input, &input_files, &stamp).ok());
  EXPECT_EQ(input_files.size(), files->size());
  const std::string gone = (root_ / "input/a_complete/depth/1628069034.061000.png").string();
  ASSERT_NE(std::find(files->begin(), files->end(), gone), files->end());
  fs::remove(gone);
  Status st = StatInputFiles(*files, input, &input_files, &stamp);
  EXPECT_EQ(st.code(), StatusCode::kNotFound);
  EXPECT_NE(st.message().find("input file " + gone + " vanished"), std::string::npos)
      << st.message();
}

}  // namespace
}  // namespace lastcot
