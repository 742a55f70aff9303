// End-to-end tests: the real executables on the real Bridge sample (shipped in tests/data) and
// the RLBench sample (../shared/data, skipped with a message when absent).
#include <gtest/gtest.h>
#include <sys/stat.h>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

#include "example.pb.h"
#include "pipeline/episode_io.h"
#include "pipeline/files.h"
#include "pipeline/json_util.h"
#include "pipeline/record_store.h"
#include "pipeline/tfrecord.h"

namespace lastcot {
namespace {
namespace fs = std::filesystem;

const std::string kBin = std::string(LASTCOT_BINARY_DIR) + "/tools/";
const std::string kRepo = LASTCOT_SOURCE_DIR;
const std::string kBridge = kRepo + "/tests/data/bridge_debug/1.0.0";
const std::string kRlbench = std::string(LASTCOT_SHARED_DATA) + "/rlbench/reach_target/variation0";

class E2e : public ::testing::Test {
 protected:
  void SetUp() override {
    tmp_ = fs::temp_directory_path() /
           ("lastcot_e2e_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(tmp_);
    fs::create_directories(tmp_);
  }
  void TearDown() override { fs::remove_all(tmp_); }

  // Runs a command, stderr to a log file; returns the exit status.
  int Run(const std::string& cmd) {
    log_ = (tmp_ / "log.txt").string();
    const int rc = std::system((cmd + " 2> " + log_).c_str());
    return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
  }
  std::string Log() { return ReadFileToString(log_).value(); }
  int RunBridge(const std::string& ws, const std::string& extra = "",
                const std::string& input = kBridge) {
    return Run(kBin + "lastcot-run " + kRepo + "/configs/bridge.yaml --workspace " + ws +
               " --input " + input + " " + extra);
  }
  Json Manifest(const std::string& ws, const std::string& stage) {
    return LoadJsonFile(ws + "/" + stage + "/manifest.json").value();
  }
  // Every file under ws: relative path -> sha256.
  std::map<std::string, std::string> Tree(const std::string& ws) {
    std::map<std::string, std::string> t;
    for (const auto& e : fs::recursive_directory_iterator(ws)) {
      if (e.is_regular_file()) {
        t[fs::relative(e.path(), ws).string()] = Sha256OfFile(e.path().string()).value();
      }
    }
    return t;
  }
  std::map<std::string, fs::file_time_type> Mtimes(const std::string& ws) {
    std::map<std::string, fs::file_time_type> t;
    for (const auto& e : fs::recursive_directory_iterator(ws)) {
      if (e.is_regular_file()) t[fs::relative(e.path(), ws).string()] = e.last_write_time();
    }
    return t;
  }
  void ExpectNoTemporaries(const std::string& dir) {
    for (const auto& e : fs::recursive_directory_iterator(dir)) {
      EXPECT_EQ(e.path().filename().string().find(".tmp"), std::string::npos) << e.path();
    }
  }
  std::string CopyBridge() {
    const std::string dst = (tmp_ / "bridge").string();
    fs::copy(kBridge, dst, fs::copy_options::recursive);
    for (const auto& e : fs::directory_iterator(dst)) {
      fs::permissions(e.path(), fs::perms::owner_write, fs::perm_options::add);
    }
    return dst;
  }
  std::string BridgeShard(const std::string& dir) {
    return dir + "/bridge_dataset-train.tfrecord-00000-of-00001";
  }
  // Byte offsets of the records of a TFRecord file.
  std::vector<uint64_t> RecordOffsets(const std::string& path) {
    std::string d = ReadFileToString(path).value();
    std::vector<uint64_t> off;
    uint64_t p = 0;
    while (p + 12 <= d.size()) {
      uint64_t n = 0;
      std::memcpy(&n, d.data() + p, 8);
      off.push_back(p);
      p += 12 + n + 4;
    }
    return off;
  }

  fs::path tmp_;
  std::string log_;
};

TEST_F(E2e, BridgeConvertsEveryEpisode) {
  const std::string ws = (tmp_ / "ws").string();
  ASSERT_EQ(RunBridge(ws), 0) << Log();
  Json ingest = Manifest(ws, "ingest");
  EXPECT_EQ(ingest["counts"]["episodes"], 25);
  EXPECT_EQ(ingest["counts"]["steps"], 250);
  EXPECT_EQ(ingest["counts"]["failed"], 0);
  Json ds = Manifest(ws, "assemble");
  EXPECT_EQ(ds["counts"]["samples"], 250);  // stride policy: every frame is a slow step
  EXPECT_EQ(ds["schema"]["modality_order"], Json::array({"state"}));
  EXPECT_EQ(ds["schema"]["arrays"]["z_state"]["shape"], Json::array({4, 7}));
  EXPECT_EQ(ds["schema"]["latents"]["state"]["vocab"], "openvla");  // Bridge stays OpenVLA
  EXPECT_EQ(ds["schema"]["latents"]["state"]["mapping"]["openvla"]["vocab_size"], 32000);
  EXPECT_FALSE(ds["shards"].empty());
  for (const Json& s : ds["shards"]) {
    EXPECT_GT(s["samples"].get<int>(), 0);
    EXPECT_EQ(Sha256OfFile(ws + "/assemble/" + s["file"].get<std::string>()).value(), s["sha256"]);
  }
  EXPECT_NE(Log().find("done:"), std::string::npos) << "stages end with a summary line";
  ExpectNoTemporaries(ws);
}

// A VR teleoperation recording: end-effector poses (position + scalar-first quaternion), a
// gripper and a camera, no actions. The pose becomes LaST0's state, ingest derives 7-DoF delta
// actions from it, and assemble (action mode source) works end to end.
TEST_F(E2e, PosesWithoutActionsAssembleWithDerivedActions) {
  if (std::system("/usr/bin/python3 -c 'import h5py, numpy' >/dev/null 2>&1") != 0) {
    GTEST_SKIP() << "/usr/bin/python3 with h5py and numpy is not installed";
  }
  const std::string file = (tmp_ / "vr.hdf5").string();
  std::ofstream(tmp_ / "write.py") << R"(
import h5py, numpy as np, sys
with h5py.File(sys.argv[1], 'w') as f:
    for n in range(2):
        d = f.create_group('data/demo_%d' % n)
        T = 20
        t = np.arange(T)
        pos = np.stack([0.01 * t, 0.02 * t + n, 0.5 - 0.005 * t], 1)
        yaw = 0.05 * t                       # rotation about z only: q = (cos(yaw/2), 0, 0, sin(yaw/2))
        quat = np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], 1)
        grip = (t < 10).astype(np.float64)[:, None]
        d.create_dataset('obs/eef_pos', data=pos, compression='gzip')
        d.create_dataset('obs/eef_quat', data=quat, compression='gzip')
        d.create_dataset('obs/gripper', data=grip, compression='gzip')
        d.create_dataset('obs/cam', data=np.full((T, 8, 8, 3), 40 * n, np.uint8), compression='gzip')
)";
  ASSERT_EQ(Run("/usr/bin/python3 " + (tmp_ / "write.py").string() + " " + file), 0) << Log();
  std::ofstream(tmp_ / "vr.yaml") << R"(name: vr
input:
  format: robomimic
  cameras: {cam: obs/cam}
  image_rotation: none
  state:
    - {key: obs/eef_pos, quaternion: obs/eef_quat, pose: pos_quat_wxyz}
    - {key: obs/gripper, names: [gripper]}
  action: ""
  gripper_open: {key: obs/gripper, index: 0, threshold: 0.5, open_above: true}
  control_rate_hz: 10
ingest:
  derive_actions: {prefix: eef_pos, gripper: gripper}
keyframes: {policy: stride, stride: 4, horizon: 4, padding: repeat_last}
tokenize:
  state: {mode: bounds_q99}
  action: {mode: bounds_q99}
  tokenizer: {n_bins: 256, vocab_size: 32000}
assemble:
  modalities: [state]
  cameras: [cam]
  action: {mode: source, chunk: 4}
  ratios: [1]
)";
  const std::string ws = (tmp_ / "ws").string(), ws7 = (tmp_ / "ws7").string();
  ASSERT_EQ(Run(kBin + "lastcot-run " + (tmp_ / "vr.yaml").string() + " --workspace " + ws +
                " --input " + file + " --threads 1"),
            0)
      << Log();
  ASSERT_EQ(Run(kBin + "lastcot-run " + (tmp_ / "vr.yaml").string() + " --workspace " + ws7 +
                " --input " + file + " --threads 7"),
            0)
      << Log();
  EXPECT_EQ(Tree(ws), Tree(ws7));  // deterministic across thread counts
  Json ingest = Manifest(ws, "ingest");
  EXPECT_EQ(ingest["counts"]["episodes"], 2);
  EXPECT_EQ(ingest["counts"]["failed"], 0);
  EXPECT_EQ(ingest["schema"]["action_names"],
            Json({"dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"}));
  EXPECT_EQ(ingest["schema"]["state_names"],
            Json({"eef_pos_x", "eef_pos_y", "eef_pos_z", "eef_pos_euler_x", "eef_pos_euler_y",
                  "eef_pos_euler_z", "gripper"}));
  // The derived actions by hand: per step (0.01, 0.02, -0.005) and a yaw of 0.05, the gripper
  // of the next step (open before step 10), the last step still.
  std::vector<std::string> files;
  for (const Json& f : ingest["shards"]["episodes"]) files.push_back(f["file"]);
  ShardedRecordReader reader(ws + "/ingest", files);
  std::string bytes;
  ASSERT_TRUE(reader.Next(&bytes).value());
  const Episode ep = ParseEpisode(bytes, "episode 0").value();
  ASSERT_EQ(ep.action.rows, 20);
  const double want[7] = {0.01, 0.02, -0.005, 0, 0, 0.05, 1};
  for (int c = 0; c < 7; ++c) EXPECT_NEAR(ep.action.at(3, c), want[c], 1e-12) << c;
  EXPECT_EQ(ep.action.at(8, 6), 1);  // step 9 still open
  EXPECT_EQ(ep.action.at(9, 6), 0);  // step 10 closed
  for (int c = 0; c < 6; ++c) EXPECT_EQ(ep.action.at(19, c), 0) << c;
  Json ds = Manifest(ws, "assemble");
  EXPECT_EQ(ds["counts"]["samples"], 40);  // stride policy: every step is a slow step
  EXPECT_EQ(ds["schema"]["arrays"]["action"]["shape"], Json::array({4, 7}));
  EXPECT_EQ(ds["schema"]["arrays"]["action"]["names"][5], "dyaw");
  ExpectNoTemporaries(ws);
}

TEST_F(E2e, RerunDoesNoWorkAndRewritesNothing) {
  const std::string ws = (tmp_ / "ws").string();
  ASSERT_EQ(RunBridge(ws), 0) << Log();
  const auto before = Mtimes(ws);
  ASSERT_EQ(RunBridge(ws), 0) << Log();
  const std::string log = Log();
  for (const char* s : {"ingest", "keyframes", "tokenize", "assemble"}) {
    EXPECT_NE(log.find(std::string(s) + ": up to date"), std::string::npos) << s << "\n" << log;
  }
  EXPECT_EQ(Mtimes(ws), before);
}

TEST_F(E2e, ChangingTheStrideRerunsOnlyKeyframesAndAssemble) {
  const std::string ws = (tmp_ / "ws").string();
  ASSERT_EQ(RunBridge(ws), 0) << Log();
  const auto before = Mtimes(ws);
  ASSERT_EQ(RunBridge(ws, "--set keyframes.stride=4"), 0) << Log();
  const std::string log = Log();
  EXPECT_NE(log.find("ingest: up to date"), std::string::npos) << log;
  EXPECT_NE(log.find("tokenize: up to date"), std::string::npos) << log;
  EXPECT_EQ(log.find("keyframes: up to date"), std::string::npos) << log;
  EXPECT_EQ(log.find("assemble: up to date"), std::string::npos) << log;
  const auto after = Mtimes(ws);
  EXPECT_EQ(after.at("ingest/manifest.json"), before.at("ingest/manifest.json"));
  EXPECT_EQ(after.at("tokenize/manifest.json"), before.at("tokenize/manifest.json"));
  EXPECT_NE(after.at("keyframes/manifest.json"), before.at("keyframes/manifest.json"));
  EXPECT_EQ(Manifest(ws, "keyframes")["options"]["stride"], 4);
}

TEST_F(E2e, TouchedInputRechecksIngestButRewritesNothing) {
  const std::string src = CopyBridge();
  const std::string ws = (tmp_ / "ws").string();
  ASSERT_EQ(RunBridge(ws, "", src), 0) << Log();
  auto before = Mtimes(ws);
  fs::last_write_time(BridgeShard(src), fs::file_time_type::clock::now());
  ASSERT_EQ(RunBridge(ws, "", src), 0) << Log();
  const std::string log = Log();
  EXPECT_EQ(log.find("ingest: up to date"), std::string::npos) << "ingest must re-read";
  EXPECT_NE(log.find("keyframes: up to date"), std::string::npos) << log;
  EXPECT_NE(log.find("assemble: up to date"), std::string::npos) << log;
  auto after = Mtimes(ws);
  before.erase("ingest/.stamp.json");
  after.erase("ingest/.stamp.json");
  EXPECT_EQ(after, before) << "identical outputs are not rewritten";
}

TEST_F(E2e, OutputsAreByteIdenticalAcrossRunsAndThreadCounts) {
  const std::string ws1 = (tmp_ / "ws1").string(), ws2 = (tmp_ / "ws2").string(),
                    ws3 = (tmp_ / "ws3").string();
  ASSERT_EQ(RunBridge(ws1, "--threads 1"), 0) << Log();
  ASSERT_EQ(RunBridge(ws2, "--threads 2"), 0) << Log();
  ASSERT_EQ(RunBridge(ws3, "--threads 7 --force"), 0) << Log();
  const auto t1 = Tree(ws1);
  EXPECT_GT(t1.size(), 10u);
  EXPECT_EQ(t1, Tree(ws2));
  EXPECT_EQ(t1, Tree(ws3));
}

TEST_F(E2e, StagesRunAloneOnAWorkspace) {
  const std::string ws = (tmp_ / "ws").string();
  const std::string recipe = kRepo + "/configs/bridge.yaml";
  ASSERT_EQ(Run(kBin + "lastcot-ingest --workspace " + ws + " --recipe " + recipe + " --input " + kBridge), 0) << Log();
  ASSERT_EQ(Run(kBin + "lastcot-keyframes --workspace " + ws), 0) << Log();
  ASSERT_EQ(Run(kBin + "lastcot-tokenize --workspace " + ws), 0) << Log();
  ASSERT_EQ(Run(kBin + "lastcot-assemble --workspace " + ws + " --threads 1"), 0) << Log();
  EXPECT_EQ(Manifest(ws, "assemble")["counts"]["samples"], 250);
  // Assemble before tokenize in a fresh workspace: a clear error, exit 2.
  const std::string ws2 = (tmp_ / "ws2").string();
  ASSERT_EQ(Run(kBin + "lastcot-ingest --workspace " + ws2 + " --recipe " + recipe + " --input " + kBridge), 0);
  EXPECT_EQ(Run(kBin + "lastcot-assemble --workspace " + ws2), 2);
  EXPECT_NE(Log().find("run lastcot-keyframes first"), std::string::npos) << Log();
}

TEST_F(E2e, FlippedCrcByteFailsOneEpisodeOthersConvert) {
  const std::string src = CopyBridge();
  const std::string shard = BridgeShard(src);
  const auto off = RecordOffsets(shard);
  ASSERT_EQ(off.size(), 25u);
  {
    std::fstream f(shard, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(off[3] + 100);  // inside record 3's payload
    char c;
    f.seekg(off[3] + 100);
    f.get(c);
    f.seekp(off[3] + 100);
    f.put(static_cast<char>(c ^ 0x40));
  }
  const std::string ws = (tmp_ / "ws").string();
  EXPECT_EQ(RunBridge(ws, "", src), 1) << Log();
  Json ingest = Manifest(ws, "ingest");
  EXPECT_EQ(ingest["counts"]["episodes"], 24);
  EXPECT_EQ(ingest["counts"]["failed"], 1);
  const std::string err = ingest["failed_preview"][0]["error"].get<std::string>();
  EXPECT_NE(err.find("CRC"), std::string::npos) << err;
  EXPECT_NE(err.find(shard), std::string::npos) << "names the file: " << err;
  EXPECT_NE(ingest["failed_preview"][0]["id"].get<std::string>().find("/3"), std::string::npos)
      << ingest["failed_preview"][0];
  EXPECT_EQ(Manifest(ws, "assemble")["counts"]["samples"], 240);
  ExpectNoTemporaries(ws);
}

TEST_F(E2e, TruncatedTfRecordKeepsTheEpisodesBeforeIt) {
  const std::string src = CopyBridge();
  const std::string shard = BridgeShard(src);
  const auto off = RecordOffsets(shard);
  fs::resize_file(shard, off[20] + 500);  // cut inside record 20
  const std::string ws = (tmp_ / "ws").string();
  EXPECT_EQ(RunBridge(ws, "", src), 1) << Log();
  Json ingest = Manifest(ws, "ingest");
  EXPECT_EQ(ingest["counts"]["episodes"], 20);
  EXPECT_EQ(ingest["counts"]["failed"], 1);
  const std::string err = ingest["failed_preview"][0]["error"].get<std::string>();
  EXPECT_NE(err.find("truncated"), std::string::npos) << err;
  EXPECT_NE(err.find(shard), std::string::npos) << err;
  ExpectNoTemporaries(ws);
}

TEST_F(E2e, MissingFeatureKeyAndWrongFeatureLengthFailThoseEpisodesOnly) {
  // Rewrite the real shard with record 5 missing steps/action and record 7's state one value
  // short (both re-framed with valid CRCs, so only the Example content is wrong).
  const std::string src = CopyBridge();
  const std::string shard = BridgeShard(src);
  std::vector<std::string> records;
  {
    auto reader = TfRecordReader::Open(shard).value();
    std::string payload;
    while (reader->Next(&payload).value()) records.push_back(payload);
  }
  ASSERT_EQ(records.size(), 25u);
  tensorflow::Example ex5, ex7;
  ASSERT_TRUE(ex5.ParseFromString(records[5]));
  ASSERT_EQ(ex5.features().feature().count("steps/action"), 1u);
  ex5.mutable_features()->mutable_feature()->erase("steps/action");
  records[5] = ex5.SerializeAsString();
  ASSERT_TRUE(ex7.ParseFromString(records[7]));
  auto* state = (*ex7.mutable_features()->mutable_feature())["steps/observation/state"]
                    .mutable_float_list()->mutable_value();
  state->RemoveLast();
  records[7] = ex7.SerializeAsString();
  {
    std::string all;
    for (const auto& r : records) all += FrameTfRecord(r);
    std::ofstream(shard, std::ios::binary | std::ios::trunc) << all;
  }
  const std::string ws = (tmp_ / "ws").string();
  EXPECT_EQ(RunBridge(ws, "", src), 1) << Log();
  Json ingest = Manifest(ws, "ingest");
  EXPECT_EQ(ingest["counts"]["episodes"], 23);
  ASSERT_EQ(ingest["counts"]["failed"], 2);
  const std::string e5 = ingest["failed_preview"][0]["error"].get<std::string>();
  const std::string e7 = ingest["failed_preview"][1]["error"].get<std::string>();
  for (const std::string& e : {e5, e7}) EXPECT_NE(e.find(shard), std::string::npos) << e;
  EXPECT_NE(e5.find("steps/action"), std::string::npos) << e5;
  EXPECT_NE(e5.find("/5"), std::string::npos) << "names the episode: " << e5;
  EXPECT_NE(e7.find("steps/observation/state"), std::string::npos) << e7;
  EXPECT_NE(e7.find("/7"), std::string::npos) << "names the episode: " << e7;
  EXPECT_EQ(Manifest(ws, "assemble")["counts"]["samples"], 230);
  ExpectNoTemporaries(ws);
}

// `--set <section>=null` switches an optional stage off (pipeline/stage.h, LoadRecipe): validate
// here, pointcloud and encode in RlbenchE2e.NullSectionsSwitchPointcloudAndEncodeOff.
TEST_F(E2e, NullSectionSwitchesValidateOff) {
  const std::string on = (tmp_ / "on").string(), off = (tmp_ / "off").string();
  ASSERT_EQ(RunBridge(on, "--set validate.gate.max_errors=1000"), 0) << Log();
  EXPECT_TRUE(fs::exists(on + "/validate/manifest.json"));
  ASSERT_EQ(RunBridge(off, "--set validate.gate.max_errors=1000 --set validate=null"), 0) << Log();
  EXPECT_FALSE(fs::exists(off + "/validate")) << Log();
  EXPECT_TRUE(fs::exists(off + "/assemble/manifest.json"));
  EXPECT_FALSE(LoadJsonFile(off + "/recipe.json").value().contains("validate"));
}

TEST_F(E2e, UnknownRecipeOptionIsAFatalErrorNamingIt) {
  const std::string ws = (tmp_ / "ws").string();
  EXPECT_EQ(RunBridge(ws, "--set keyframes.strid=4"), 2);
  EXPECT_NE(Log().find("strid"), std::string::npos) << Log();
}

class RlbenchE2e : public E2e {
 protected:
  void SetUp() override {
    E2e::SetUp();
    if (!fs::exists(kRlbench)) GTEST_SKIP() << "RLBench sample not found at " << kRlbench;
  }
  // The shipped recipe with the random-weight encoder fixtures instead of the real models.
  int RunRlbench(const std::string& ws, const std::string& input, const std::string& extra = "") {
    const std::string models = kRepo + "/tests/data/encoders/";
    return Run(kBin + "lastcot-run " + kRepo + "/configs/rlbench-encode.yaml --workspace " + ws +
               " --input " + input + " --set encode.visual.model=" + models +
               "tiny_random_siglip_aligner.pt --set encode.visual.dim=128"
               " --set encode.geometric.model=" + models +
               "tiny_random_uni3d_xyz.pt --set encode.geometric.dim=96 " + extra);
  }
  // A task folder with variation0 holding copies of episode0 as episode0 and episode1.
  std::string TwoEpisodeTask() {
    const fs::path task = tmp_ / "reach_target";
    const fs::path eps = task / "variation0" / "episodes";
    fs::create_directories(eps);
    for (const char* e : {"episode0", "episode1"}) {
      fs::copy(kRlbench + "/episodes/episode0", eps / e, fs::copy_options::recursive);
    }
    for (const auto& e : fs::recursive_directory_iterator(task)) {
      fs::permissions(e.path(), fs::perms::owner_write, fs::perm_options::add);
    }
    return task.string();
  }
};

TEST_F(RlbenchE2e, ReachTargetKeyframesAndKeyframeActions) {
  const std::string ws = (tmp_ / "ws").string();
  ASSERT_EQ(RunRlbench(ws, kRlbench), 0) << Log();
  // The recipe has encode and pointcloud sections but no validate section: validate does not run
  // (it used to, with any encode section).
  EXPECT_TRUE(fs::exists(ws + "/encode/manifest.json"));
  EXPECT_FALSE(fs::exists(ws + "/validate")) << Log();
  Json ds = Manifest(ws, "assemble");
  // The sample's gripper never toggles and the arm never stops: PerAct keyframes only the last
  // frame, so the single slow step 0 has futures [69, 69, 69, 69], only the first valid.
  EXPECT_EQ(ds["counts"]["samples"], 1);
  std::string kf = ReadFileToString(ws + "/keyframes/keyframes.jsonl").value();
  Json line = Json::parse(kf.substr(0, kf.find('\n')));
  EXPECT_EQ(line["keyframes"].size(), 1u) << line;
  EXPECT_EQ(line["keyframes"][0]["index"], 69);
  EXPECT_EQ(line["samples"][0]["future"], Json::array({69, 69, 69, 69}));
  EXPECT_EQ(line["samples"][0]["valid"], Json::array({true, false, false, false}));
  EXPECT_EQ(ds["schema"]["arrays"]["action"]["shape"], Json::array({1, 7}));
  // configs/rlbench.yaml writes LaST0's state tokens (k of <action_k>, action_token_offset 0).
  EXPECT_EQ(ds["schema"]["latents"]["state"]["vocab"], "last0");
  EXPECT_EQ(ds["schema"]["latents"]["state"]["mapping"]["last0"]["action_token_offset"], 0);
  EXPECT_EQ(ds["tokenizer"]["tokenizer"]["vocab"], "last0");
  ExpectNoTemporaries(ws);
}

// The LaST0 export beside the WebDataset shards, with the precomputed visual and geometric latents
// (for a trainer patched to skip its online encoders) and the encoder identities beside them.
TEST_F(RlbenchE2e, Last0ExportCarriesPrecomputedLatentsAndClouds) {
  const std::string ws = (tmp_ / "ws").string();
  ASSERT_EQ(RunRlbench(ws, kRlbench,
                       "--set 'assemble.writers=[webdataset, last0]' --set assemble.last0.latents=true"),
            0)
      << Log();
  const std::string dir = ws + "/assemble/last0/";
  Json list = LoadJsonFile(dir + "rlbench_train.json").value();
  ASSERT_EQ(list.size(), 3u);  // one sample x ratios 1, 2, 4
  Json manifest = Manifest(ws, "assemble");
  EXPECT_EQ(manifest["format"], "webdataset+last0");
  EXPECT_EQ(manifest["last0"]["counts"]["samples"], 3);
  Json encoders = LoadJsonFile(dir + "latents/encoders.json").value();
  for (const auto& [m, dim] : std::map<std::string, int>{{"visual", 128}, {"geometric", 96}}) {
    const std::string path = list[0]["output_latent_" + m].get<std::string>();
    EXPECT_EQ(list[2]["output_latent_" + m], path);  // the anchor's file, written once
    const std::string npy = ReadFileToString(dir + path).value();
    EXPECT_NE(npy.find("'descr': '<f4', 'fortran_order': False, 'shape': (4, " +
                       std::to_string(dim) + ")"),
              std::string::npos);
    EXPECT_EQ(encoders[m]["key"], manifest["schema"]["latents"][m]["encoder"]["key"]);
    EXPECT_TRUE(encoders[m].contains("model_sha256"));
  }
  const std::string cloud = ReadFileToString(dir + list[0]["input_pointcloud"].get<std::string>()).value();
  EXPECT_NE(cloud.find("'shape': (1024, 3)"), std::string::npos);
  ExpectNoTemporaries(ws);
}

TEST_F(RlbenchE2e, NullSectionsSwitchPointcloudAndEncodeOff) {
  const std::string ws = (tmp_ / "ws").string();
  // encode off: the samples carry only the state latents.
  ASSERT_EQ(RunRlbench(ws, kRlbench, "--set encode=null --set 'assemble.modalities=[state]'"), 0)
      << Log();
  EXPECT_FALSE(fs::exists(ws + "/encode")) << Log();
  EXPECT_TRUE(fs::exists(ws + "/pointcloud/manifest.json"));
  EXPECT_EQ(Manifest(ws, "assemble")["schema"]["modality_order"], Json::array({"state"}));
  // pointcloud off as well.
  const std::string ws2 = (tmp_ / "ws2").string();
  ASSERT_EQ(RunRlbench(ws2, kRlbench,
                       "--set pointcloud=null --set encode=null --set 'assemble.modalities=[state]'"),
            0)
      << Log();
  EXPECT_FALSE(fs::exists(ws2 + "/pointcloud")) << Log();
  EXPECT_FALSE(fs::exists(ws2 + "/encode"));
  EXPECT_TRUE(fs::exists(ws2 + "/assemble/manifest.json"));
  // encode off while assemble still asks for its latents: a fatal error that names the stage.
  const std::string ws3 = (tmp_ / "ws3").string();
  EXPECT_EQ(RunRlbench(ws3, kRlbench, "--set encode=null"), 2);
  EXPECT_NE(Log().find("lastcot-encode"), std::string::npos) << Log();
  EXPECT_FALSE(fs::exists(ws3 + "/assemble/manifest.json"));
}

TEST_F(RlbenchE2e, MissingDepthPngFailsThatEpisodeOnly) {
  const std::string task = TwoEpisodeTask();
  fs::remove(task + "/variation0/episodes/episode1/front_depth/12.png");
  const std::string ws = (tmp_ / "ws").string();
  EXPECT_EQ(RunRlbench(ws, task), 1) << Log();
  Json ingest = Manifest(ws, "ingest");
  EXPECT_EQ(ingest["counts"]["episodes"], 1);
  EXPECT_EQ(ingest["counts"]["failed"], 1);
  const std::string err = ingest["failed_preview"][0]["error"].get<std::string>();
  EXPECT_NE(err.find("episode1"), std::string::npos) << err;
  EXPECT_NE(err.find("step 12"), std::string::npos) << err;
  EXPECT_NE(err.find("front_depth/12.png"), std::string::npos) << err;
  ExpectNoTemporaries(ws);
}

TEST_F(RlbenchE2e, PickleWithForbiddenGlobalIsRejected) {
  const std::string task = TwoEpisodeTask();
  // protocol 2: PROTO 2, GLOBAL 'os system', 'echo pwned' as argument, REDUCE, STOP.
  const std::string evil = std::string("\x80\x02") + "cos\nsystem\n" + "X\x0a\x00\x00\x00" +
                           "echo pwned" + "\x85R.";
  {
    std::ofstream f(task + "/variation0/episodes/episode0/low_dim_obs.pkl", std::ios::binary);
    f << evil;
  }
  const std::string ws = (tmp_ / "ws").string();
  EXPECT_EQ(RunRlbench(ws, task), 1) << Log();
  Json ingest = Manifest(ws, "ingest");
  EXPECT_EQ(ingest["counts"]["episodes"], 1);
  const std::string err = ingest["failed_preview"][0]["error"].get<std::string>();
  EXPECT_NE(err.find("os.system"), std::string::npos) << err;
  EXPECT_NE(err.find("episode0"), std::string::npos) << err;
  EXPECT_NE(err.find("low_dim_obs.pkl"), std::string::npos) << err;
}

}  // namespace
}  // namespace lastcot
