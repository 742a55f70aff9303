// The encode stage end to end: the real executables on the real Bridge sample (shipped in
// tests/data) with the random-weight architecture fixtures of tests/data/encoders, and on the
// RLBench sample (../shared/data; skipped with a message when absent) with point clouds.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>

#include "example.pb.h"
#include "formats/webdataset/npy.h"
#include "pipeline/files.h"
#include "pipeline/json_util.h"
#include "pipeline/latents.pb.h"
#include "pipeline/tfrecord.h"

namespace lastcot {
namespace {
namespace fs = std::filesystem;

const std::string kBin = std::string(LASTCOT_BINARY_DIR) + "/tools/";
const std::string kRepo = LASTCOT_SOURCE_DIR;
const std::string kBridge = kRepo + "/tests/data/bridge_debug/1.0.0";
const std::string kModels = kRepo + "/tests/data/encoders/";
const std::string kRlbench = std::string(LASTCOT_SHARED_DATA) + "/rlbench/reach_target/variation0";

// The tiny visual fixture (random weights): SigLIP-ViT/16 at 384 px, 576 tokens, with Janus'
// aligner MLP to 128 wide.
const std::string kVisualFlags =
    " --set encode.visual.model=" + kModels + "tiny_random_siglip_aligner.pt" +
    " --set encode.visual.dim=128 --set encode.visual.cameras=[primary]"
    " --set assemble.modalities=[visual,state]";

class EncodeE2e : public ::testing::Test {
 protected:
  void SetUp() override {
    tmp_ = fs::temp_directory_path() /
           ("lastcot_encode_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(tmp_);
    fs::create_directories(tmp_);
  }
  void TearDown() override { fs::remove_all(tmp_); }
  void UseSmallBridge() { small_ = SmallBridge(kEpisodes); }
  static constexpr size_t kEpisodes = 5;  // 50 frames
  int Run(const std::string& cmd) {
    log_ = (tmp_ / "log.txt").string();
    const int rc = std::system((cmd + " 2> " + log_).c_str());
    return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
  }
  std::string Log() { return ReadFileToString(log_).value(); }
  // A copy of the Bridge sample with its first `n` episodes (re-framed with valid CRCs), after
  // `edit` changed the Examples: the tiny ViT still costs ~0.1-0.2 s per 384 px image here.
  std::string SmallBridge(size_t n, const std::function<void(std::vector<std::string>*)>& edit =
                                        nullptr) {
    const std::string src = (tmp_ / "bridge").string();
    fs::create_directories(src);
    std::string shard;
    for (const auto& e : fs::directory_iterator(kBridge)) {
      const fs::path dst = fs::path(src) / e.path().filename();
      if (e.path().string().find(".tfrecord") == std::string::npos) {
        fs::copy(e.path(), dst);
        continue;
      }
      auto reader = TfRecordReader::Open(e.path().string()).value();
      std::vector<std::string> records;
      std::string payload;
      while (records.size() < n && reader->Next(&payload).value()) records.push_back(payload);
      if (edit) edit(&records);
      std::string all;
      for (const auto& r : records) all += FrameTfRecord(r);
      std::ofstream(dst, std::ios::binary) << all;
    }
    return src;
  }
  int RunBridge(const std::string& ws, const std::string& extra, const std::string& input = "") {
    return Run(kBin + "lastcot-run " + kRepo + "/configs/bridge.yaml --workspace " + ws +
               " --input " + (input.empty() ? small_ : input) + kVisualFlags + " " + extra);
  }
  std::string small_;
  Json Manifest(const std::string& ws, const std::string& stage) {
    return LoadJsonFile(ws + "/" + stage + "/manifest.json").value();
  }
  std::map<std::string, std::string> Tree(const std::string& dir) {
    std::map<std::string, std::string> t;
    for (const auto& e : fs::recursive_directory_iterator(dir)) {
      if (e.is_regular_file()) {
        t[fs::relative(e.path(), dir).string()] = Sha256OfFile(e.path().string()).value();
      }
    }
    return t;
  }
  // The members of the first tar shard of DIR/assemble.
  std::map<std::string, std::string> FirstShard(const std::string& ws) {
    const Json m = Manifest(ws, "assemble");
    const std::string tar = ws + "/assemble/" + m["shards"][0]["file"].get<std::string>();
    std::map<std::string, std::string> files;
    std::string data = ReadFileToString(tar).value();
    size_t pos = 0;
    while (pos + 512 <= data.size() && data[pos] != '\0') {
      const std::string name(data.c_str() + pos);
      const size_t size = std::stoull(std::string(data.data() + pos + 124, 11), nullptr, 8);
      files[name] = data.substr(pos + 512, size);
      pos += 512 + (size + 511) / 512 * 512;
    }
    return files;
  }
  fs::path tmp_;
  std::string log_;
};

TEST_F(EncodeE2e, BridgeSamplesCarryVisualLatents) {
  UseSmallBridge();
  const std::string ws = (tmp_ / "ws").string();
  ASSERT_EQ(RunBridge(ws, ""), 0) << Log();
  const Json enc = Manifest(ws, "encode");
  EXPECT_EQ(enc["counts"]["episodes"], 5);
  EXPECT_EQ(enc["counts"]["visual"]["computed"], 50);  // every step of the 5 x 10 is a target
  const Json id = enc["encoders"]["visual"]["identity"];
  EXPECT_EQ(id["model_sha256"], Sha256OfFile(kModels + "tiny_random_siglip_aligner.pt").value());
  EXPECT_EQ(id["preprocess"]["mode"], "janus");
  EXPECT_TRUE(fs::exists(ws + "/encode/" + enc["encoders"]["visual"]["cache"].get<std::string>() +
                         "/encoder.json"));
  const Json a = Manifest(ws, "assemble");
  EXPECT_EQ(a["counts"]["samples"], 50);
  EXPECT_EQ(a["schema"]["modality_order"], Json::array({"visual", "state"}));
  EXPECT_EQ(a["schema"]["latents"]["visual"]["shape"], Json::array({4, 128}));
  EXPECT_EQ(a["schema"]["latents"]["visual"]["encoder"]["model_sha256"], id["model_sha256"]);

  const auto files = FirstShard(ws);
  ASSERT_TRUE(files.count("00000000_000000.z_visual.npy"));
  Result<NpyArray> z = DecodeNpy(files.at("00000000_000000.z_visual.npy"));
  ASSERT_TRUE(z.ok()) << z.status().message();
  EXPECT_EQ(z->dtype, "<f2");
  EXPECT_EQ(z->shape, (std::vector<int64_t>{4, 128}));
  const Json meta = Json::parse(files.at("00000000_000000.meta.json"));
  EXPECT_EQ(meta["encoders"]["visual"]["key"], enc["encoders"]["visual"]["key"]);
  EXPECT_EQ(meta["encoders"]["visual"]["camera"], "primary");
  // The latent of a future step is the one of the sample whose slow step it is: stride 8 in a
  // 10-step episode gives futures 8, 9, 9, 9 (repeat_last) for step 0... equal rows for equal steps.
  const std::vector<int64_t> fut = meta["future_steps"].get<std::vector<int64_t>>();
  ASSERT_EQ(fut.size(), 4u);
  const std::string& raw = z->data;
  for (int k = 1; k < 4; ++k) {
    const bool same_step = fut[k] == fut[k - 1];
    EXPECT_EQ(raw.substr(k * 256, 256) == raw.substr((k - 1) * 256, 256), same_step) << k;
  }
  // What a killed run leaves in the cache's sub-folders is removed by the next run.
  const std::string cache = ws + "/encode/" + enc["encoders"]["visual"]["cache"].get<std::string>();
  fs::path stale;
  for (const auto& e : fs::directory_iterator(cache)) {
    if (e.is_directory()) stale = e.path() / "x.pb.tmp.99999";
  }
  std::ofstream(stale) << "partial";
  ASSERT_EQ(Run(kBin + "lastcot-encode --workspace " + ws + " --force"), 0) << Log();
  EXPECT_FALSE(fs::exists(stale));
  EXPECT_EQ(Manifest(ws, "encode")["counts"]["visual"]["reused"], 50);
}

// lastcot-encode loads libtorch only when it has work (encode_plan.h): an up-to-date run checks
// without it, a forced run execs lastcot-encode-torch. LD_DEBUG=files logs every library the
// dynamic loader opens, in this process and in what it execs.
TEST_F(EncodeE2e, UpToDateEncodeNeverLoadsLibtorch) {
  UseSmallBridge();
  const std::string ws = (tmp_ / "ws").string();
  ASSERT_EQ(RunBridge(ws, ""), 0) << Log();
  ASSERT_EQ(Run("LD_DEBUG=files " + kBin + "lastcot-encode --workspace " + ws), 0) << Log();
  EXPECT_NE(Log().find("encode: up to date"), std::string::npos) << Log();
  EXPECT_EQ(Log().find("libtorch"), std::string::npos) << "an up-to-date run loaded libtorch";
  EXPECT_EQ(Log().find("lastcot-encode-torch"), std::string::npos);
  ASSERT_EQ(Run("LD_DEBUG=files " + kBin + "lastcot-encode --workspace " + ws + " --force"), 0)
      << Log();
  EXPECT_NE(Log().find("libtorch"), std::string::npos) << "a forced run did not reach libtorch";
  EXPECT_EQ(Manifest(ws, "encode")["counts"]["visual"]["reused"], 50);
}

TEST_F(EncodeE2e, ZeroPaddedFuturesGetZerosOrTheBlackImageLatent) {
  UseSmallBridge();
  const std::string ws = (tmp_ / "ws").string();
  // Stride 8 in 10-step episodes: step 0's futures are 8, -1, -1, -1 with zero padding.
  ASSERT_EQ(RunBridge(ws, "--set keyframes.padding=zeros --set assemble.latent_dtype=float32"), 0)
      << Log();
  auto z_of = [&](const std::string& key) {
    return DecodeNpy(FirstShard(ws).at(key + ".z_visual.npy")).value().data;
  };
  const std::string zeros = z_of("00000000_000000");
  const size_t row = 128 * 4;
  EXPECT_NE(zeros.substr(0, row), std::string(row, '\0'));
  for (int k = 1; k < 4; ++k) EXPECT_EQ(zeros.substr(k * row, row), std::string(row, '\0')) << k;
  // LaST0 pads with a black image and trains on its latent: padded_latents: encoder.
  ASSERT_EQ(RunBridge(ws, "--set keyframes.padding=zeros --set assemble.latent_dtype=float32"
                          " --set assemble.padded_latents=encoder"),
            0)
      << Log();
  const std::string a = z_of("00000000_000000"), b = z_of("00000001_000005");
  const std::string black = a.substr(row, row);
  EXPECT_NE(black, std::string(row, '\0'));
  for (int k = 1; k < 4; ++k) EXPECT_EQ(a.substr(k * row, row), black) << k;
  EXPECT_EQ(b.substr(3 * row, row), black) << "the same latent in every episode";
  EXPECT_EQ(a.substr(0, row), zeros.substr(0, row)) << "real futures unchanged";
  const Json enc = Manifest(ws, "encode");
  EXPECT_TRUE(fs::exists(ws + "/encode/" +
                         enc["encoders"]["visual"]["padding"]["file"].get<std::string>()));
}

TEST_F(EncodeE2e, OtherStrideReusesTheCacheOtherEncoderNeverMixes) {
  UseSmallBridge();
  const std::string ws = (tmp_ / "ws").string();
  ASSERT_EQ(RunBridge(ws, ""), 0) << Log();
  const Json first = Manifest(ws, "encode");
  ASSERT_EQ(RunBridge(ws, "--set keyframes.stride=4"), 0) << Log();
  const Json second = Manifest(ws, "encode");
  EXPECT_EQ(second["counts"]["visual"]["computed"], 0) << "stride change must reuse latents";
  EXPECT_EQ(second["counts"]["visual"]["reused"], 50);
  EXPECT_EQ(second["encoders"]["visual"]["key"], first["encoders"]["visual"]["key"]);
  // Another encoder (raw SigLIP tokens, no aligner): its own cache, nothing reused.
  ASSERT_EQ(RunBridge(ws, "--set encode.visual.model=" + kModels + "tiny_random_siglip.pt" +
                              " --set encode.visual.dim=64 --set encode.visual.projection=none"),
            0)
      << Log();
  const Json third = Manifest(ws, "encode");
  EXPECT_NE(third["encoders"]["visual"]["key"], first["encoders"]["visual"]["key"]);
  EXPECT_EQ(third["counts"]["visual"]["computed"], 50);
  EXPECT_EQ(third["counts"]["visual"]["reused"], 0);
  EXPECT_EQ(Manifest(ws, "assemble")["schema"]["latents"]["visual"]["shape"],
            Json::array({4, 64}));
}

TEST_F(EncodeE2e, ByteIdenticalAcrossThreadCountsAndBatchSizes) {
  UseSmallBridge();
  const std::string a = (tmp_ / "a").string(), b = (tmp_ / "b").string();
  ASSERT_EQ(RunBridge(a, "--threads 1 --set encode.batch_size=1"), 0) << Log();
  ASSERT_EQ(RunBridge(b, "--threads 2 --set encode.batch_size=7"), 0) << Log();
  // The manifests differ only in the recipe they record (batch_size); everything else is equal.
  auto ta = Tree(a + "/assemble"), tb = Tree(b + "/assemble");
  ta.erase("manifest.json");
  tb.erase("manifest.json");
  EXPECT_EQ(ta, tb);
  EXPECT_EQ(Manifest(a, "assemble")["schema"], Manifest(b, "assemble")["schema"]);
  EXPECT_EQ(Tree(a + "/encode/cache"), Tree(b + "/encode/cache"));
  EXPECT_EQ(ReadFileToString(a + "/encode/latents.jsonl").value(),
            ReadFileToString(b + "/encode/latents.jsonl").value());
}

TEST_F(EncodeE2e, ModelErrorsStopTheStageNamingTheModel) {
  UseSmallBridge();
  const std::string ws = (tmp_ / "ws").string();
  EXPECT_EQ(RunBridge(ws, "--set encode.visual.model=" + (tmp_ / "missing.pt").string()), 2);
  EXPECT_NE(Log().find("missing.pt: no such file"), std::string::npos) << Log();
  const std::string bogus = (tmp_ / "bogus.pt").string();
  std::ofstream(bogus) << "not a torchscript archive";
  EXPECT_EQ(RunBridge(ws, "--set encode.visual.model=" + bogus), 2);
  EXPECT_NE(Log().find("bogus.pt is not a TorchScript file"), std::string::npos) << Log();
  EXPECT_EQ(RunBridge(ws, "--set encode.visual.dim=100"), 2);
  // The first forward (the padding latent of a black image, batch 1) already checks the shape.
  EXPECT_NE(Log().find("returned shape [1, 576, 128]"), std::string::npos) << Log();
  EXPECT_NE(Log().find("expects [1, 576, 100]"), std::string::npos) << Log();
  EXPECT_NE(Log().find("tiny_random_siglip_aligner.pt"), std::string::npos) << Log();
  EXPECT_EQ(RunBridge(ws, "--set encode.visual.sha256=" + std::string(64, 'a')), 2);
  EXPECT_NE(Log().find("but the recipe expects"), std::string::npos) << Log();
  EXPECT_FALSE(fs::exists(ws + "/encode/manifest.json"));
}

TEST_F(EncodeE2e, UndecodableImageFailsItsEpisodeOnly) {
  // Record 4's step-3 primary image replaced by bytes that are no image (the TFRecord is
  // re-framed with valid CRCs: ingest keeps encoded bytes undecoded, encode must catch it).
  const std::string src = SmallBridge(kEpisodes, [](std::vector<std::string>* records) {
    tensorflow::Example ex;
    ASSERT_TRUE(ex.ParseFromString((*records)[4]));
    auto* images = (*ex.mutable_features()->mutable_feature())["steps/observation/image_0"]
                       .mutable_bytes_list()->mutable_value();
    ASSERT_GT(images->size(), 3);
    images->at(3) = "this is not a JPEG";
    (*records)[4] = ex.SerializeAsString();
  });
  const std::string ws = (tmp_ / "ws").string();
  EXPECT_EQ(RunBridge(ws, "", src), 1) << Log();
  const Json enc = Manifest(ws, "encode");
  EXPECT_EQ(enc["counts"]["episodes"], 4);
  ASSERT_EQ(enc["counts"]["failed"], 1);
  const std::string err = enc["failed_preview"][0]["error"].get<std::string>();
  for (const char* part : {"tiny_random_siglip_aligner.pt", "/4", "step 3", "camera primary"}) {
    EXPECT_NE(err.find(part), std::string::npos) << part << " in: " << err;
  }
  EXPECT_EQ(Manifest(ws, "assemble")["counts"]["samples"], 40);
  EXPECT_EQ(Manifest(ws, "assemble")["counts"]["failed"], 1);
  for (const auto& e : fs::recursive_directory_iterator(ws)) {
    EXPECT_EQ(e.path().filename().string().find(".tmp"), std::string::npos) << e.path();
  }
}

TEST_F(EncodeE2e, AssembleWithoutEncoderForAModalityIsFatal) {
  UseSmallBridge();
  const std::string ws = (tmp_ / "ws").string();
  EXPECT_EQ(RunBridge(ws, "--set assemble.modalities=[visual,geometric,state]"), 2);
  EXPECT_NE(Log().find("no geometric encoder"), std::string::npos) << Log();
}

// Sharded: the shards share the cache (each writes its own episodes' files), the reduce merges
// their lines and places the encoder description and padding latent: the stage folder is the single
// run's, byte for byte, from an empty cache and again from a full one (every frame reused).
TEST_F(EncodeE2e, ShardsThenReduceEqualTheSingleRun) {
  UseSmallBridge();
  const std::string a = (tmp_ / "a").string(), b = (tmp_ / "b").string();
  ASSERT_EQ(RunBridge(a, "--set 'stages=[ingest, keyframes, encode]'"), 0) << Log();
  ASSERT_EQ(RunBridge(b, "--set 'stages=[ingest, keyframes]'"), 0) << Log();
  const std::string enc = kBin + "lastcot-encode -q -w " + b;
  for (const std::string force : {"", " --force"}) {
    for (int i : {2, 0, 1}) {
      ASSERT_EQ(Run(enc + force + " --shard-index " + std::to_string(i) + " --num-shards 3"), 0)
          << Log();
    }
    EXPECT_FALSE(fs::exists(b + "/encode/manifest.json"));
    EXPECT_TRUE(fs::exists(b + "/encode/shards/00001-of-00003/visual-padding.pb"));
    ASSERT_EQ(Run(enc + force + " --reduce --num-shards 3"), 0) << Log();
    EXPECT_FALSE(fs::exists(b + "/encode/shards"));
    const auto ta = Tree(a + "/encode");
    EXPECT_EQ(ta, Tree(b + "/encode")) << "force '" << force << "'";
    EXPECT_GT(ta.size(), 6u);
    const Json m = Manifest(b, "encode");
    EXPECT_EQ(m["counts"]["episodes"], 5);
    if (force.empty()) {
      EXPECT_GT(m["counts"]["visual"]["computed"], 0);
      EXPECT_EQ(m["counts"]["visual"]["reused"], 0);
      // The single run again, now from the full cache, for the second round.
      ASSERT_EQ(Run(kBin + "lastcot-encode -q --force -w " + a), 0) << Log();
    } else {
      EXPECT_EQ(m["counts"]["visual"]["computed"], 0);
      EXPECT_GT(m["counts"]["visual"]["reused"], 0);
    }
  }
}

TEST_F(EncodeE2e, RlbenchSamplesCarryVisualGeometricAndStateInLast0Order) {
  if (!fs::exists(kRlbench)) GTEST_SKIP() << "RLBench sample not found at " << kRlbench;
  if (!fs::exists(kBin + "lastcot-pointcloud")) GTEST_SKIP() << "built without PCL (no clouds)";
  const std::string ws = (tmp_ / "ws").string();
  ASSERT_EQ(Run(kBin + "lastcot-run " + kRepo + "/configs/rlbench-encode.yaml --workspace " + ws +
                " --input " + kRlbench + " --set encode.visual.model=" + kModels +
                "tiny_random_siglip_aligner.pt --set encode.visual.dim=128"
                " --set encode.geometric.model=" + kModels +
                "tiny_random_uni3d_xyz.pt --set encode.geometric.dim=96"),
            0)
      << Log();
  const Json enc = Manifest(ws, "encode");
  EXPECT_EQ(enc["counts"]["failed"], 0);
  EXPECT_GT(enc["counts"]["geometric"]["computed"], 0);
  EXPECT_EQ(enc["counts"]["geometric"]["computed"], enc["counts"]["visual"]["computed"]);
  EXPECT_EQ(enc["encoders"]["geometric"]["identity"]["grouping"]["num_group"], 512);
  const Json a = Manifest(ws, "assemble");
  EXPECT_EQ(a["schema"]["modality_order"], Json::array({"visual", "geometric", "state"}));
  EXPECT_EQ(a["schema"]["latents"]["geometric"]["shape"], Json::array({4, 96}));
  EXPECT_EQ(a["schema"]["latents"]["geometric"]["tokens"]["shape"], Json::array({4, 512, 96}));
  const auto files = FirstShard(ws);
  const std::string key = "00000000_000000";
  ASSERT_TRUE(files.count(key + ".z_geometric_tokens.npy")) << "tokens stored (store_tokens)";
  NpyArray pooled = DecodeNpy(files.at(key + ".z_geometric.npy")).value();
  NpyArray tokens = DecodeNpy(files.at(key + ".z_geometric_tokens.npy")).value();
  NpyArray visual = DecodeNpy(files.at(key + ".z_visual.npy")).value();
  EXPECT_EQ(visual.shape, (std::vector<int64_t>{4, 128}));
  ASSERT_EQ(tokens.shape, (std::vector<int64_t>{4, 512, 96}));
  // The pooled latent is the mean of the stored tokens (both float16 here).
  auto half = [](const std::string& d, size_t i) {
    uint16_t h;
    std::memcpy(&h, d.data() + 2 * i, 2);
    return HalfBitsToFloat(h);
  };
  for (int c = 0; c < 96; c += 13) {
    double mean = 0;
    for (int g = 0; g < 512; ++g) mean += half(tokens.data, g * 96 + c);
    mean /= 512;
    EXPECT_NEAR(half(pooled.data, c), mean, 2e-3) << "channel " << c;
  }
}

}  // namespace
}  // namespace lastcot
