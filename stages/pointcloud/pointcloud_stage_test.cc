// End to end: the real executables (lastcot-ingest, lastcot-keyframes, lastcot-pointcloud) on the
// RLBench sample (../shared/data; skipped with a message when absent), outputs checked against the
// source files themselves (the front camera's PNGs) and the recipe's crop box.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <set>
#include <sstream>

#include "pipeline/episode_io.h"
#include "pipeline/files.h"
#include "pipeline/ingested.h"
#include "pipeline/json_util.h"
#include "pipeline/cloud.pb.h"
#include "pipeline/tfrecord.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;

const std::string kBin = std::string(LASTCOT_BINARY_DIR) + "/tools/";
const std::string kRepo = LASTCOT_SOURCE_DIR;
const std::string kTask = std::string(LASTCOT_SHARED_DATA) + "/rlbench/reach_target";
const std::string kEpisode = kTask + "/variation0/episodes/episode0";

class PointcloudStage : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!fs::exists(kEpisode)) GTEST_SKIP() << "no RLBench sample at " << kTask << " (../shared/data)";
    tmp_ = fs::temp_directory_path() /
           ("lastcot_pc_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(tmp_);
    fs::create_directories(tmp_);
    ws_ = (tmp_ / "ws").string();
  }
  void TearDown() override {
    if (!tmp_.empty()) fs::remove_all(tmp_);
  }

  int Run(const std::string& cmd) {
    log_ = (tmp_ / "log.txt").string();
    const int rc = std::system((cmd + " 2> " + log_).c_str());
    return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
  }
  std::string Log() {
    auto r = ReadFileToString(log_);
    return r.ok() ? *r : std::string();
  }
  // ingest + keyframes with the shipped RLBench recipe.
  void Upstream() {
    ASSERT_EQ(Run(kBin + "lastcot-ingest --workspace " + ws_ + " --recipe " + kRepo +
                  "/configs/rlbench.yaml --input " + kTask + " --threads 2"),
              0)
        << Log();
    ASSERT_EQ(Run(kBin + "lastcot-keyframes --workspace " + ws_), 0) << Log();
  }
  int Pointcloud(const std::string& extra = "") {
    return Run(kBin + "lastcot-pointcloud --workspace " + ws_ + " --threads 2 " + extra);
  }
  Json Manifest(const std::string& stage) {
    return LoadJsonFile(ws_ + "/" + stage + "/manifest.json").value();
  }
  std::vector<pb::pointcloud::EpisodeClouds> Records() {
    std::vector<pb::pointcloud::EpisodeClouds> out;
    const Json manifest = Manifest("pointcloud");  // kept alive: the loop walks into it
    for (const Json& s : manifest["shards"]) {
      auto r = TfRecordReader::Open(ws_ + "/pointcloud/" + s["file"].get<std::string>());
      EXPECT_TRUE(r.ok());
      if (!r.ok()) return out;
      std::string payload;
      while (true) {
        auto more = (*r)->Next(&payload);
        EXPECT_TRUE(more.ok());
        if (!more.ok() || !*more) break;
        out.emplace_back();
        EXPECT_TRUE(out.back().ParseFromString(payload));
      }
    }
    return out;
  }
  std::vector<Episode> Ingested() {
    std::vector<Episode> eps;
    auto in = IngestedEpisodes::Open(ws_, false);
    EXPECT_TRUE(in.ok());
    std::string record;
    while (in.ok() && in->NextRecord(&record).value()) eps.push_back(ParseEpisode(record, "").value());
    return eps;
  }
  // Frames the keyframes stage references for episode line `i`: slow steps and futures >= 0.
  std::set<int64_t> KeyframeSteps(size_t i) {
    std::istringstream in(ReadFileToString(ws_ + "/keyframes/keyframes.jsonl").value());
    std::string line;
    for (size_t k = 0; k <= i; ++k) std::getline(in, line);
    std::set<int64_t> steps;
    const Json parsed = Json::parse(line);
    for (const Json& s : parsed["samples"]) {
      steps.insert(s["slow_step"].get<int64_t>());
      for (const Json& f : s["future"]) {
        if (f.get<int64_t>() >= 0) steps.insert(f.get<int64_t>());
      }
    }
    return steps;
  }

  fs::path tmp_;
  std::string ws_, log_;
};

// configs/rlbench.yaml crops as LaST0 does; these tests check PerAct's default scene bounds.
const std::string kPerActCrop =
    "--set 'pointcloud.crop={min: [-0.3, -0.5, 0.6], max: [0.7, 0.5, 1.6]}' "
    "--set pointcloud.padding=repeat";

template <typename T>
std::vector<T> Unpack(const std::string& bytes) {
  std::vector<T> v(bytes.size() / sizeof(T));
  std::memcpy(v.data(), bytes.data(), v.size() * sizeof(T));
  return v;
}

TEST_F(PointcloudStage, RlbenchFrontCameraCloudsMatchTheSource) {
  Upstream();
  ASSERT_EQ(Pointcloud(kPerActCrop + " --set pointcloud.inspect.cloud=ply "
                       "--set pointcloud.inspect.preview=true --set pointcloud.inspect.max_frames=2"),
            0)
      << Log();
  const Json m = Manifest("pointcloud");
  EXPECT_EQ(m["options"]["num_points"], 1024);
  EXPECT_EQ(m["counts"]["failed"], 0);
  const std::vector<Episode> eps = Ingested();
  const auto recs = Records();
  ASSERT_EQ(recs.size(), eps.size());
  ASSERT_FALSE(eps.empty());
  int64_t frames = 0;
  for (size_t e = 0; e < eps.size(); ++e) {
    const Episode& ep = eps[e];
    const pb::pointcloud::EpisodeClouds& rec = recs[e];
    EXPECT_EQ(rec.id(), ep.id);
    EXPECT_TRUE(rec.error().empty()) << rec.error();
    const std::set<int64_t> want = KeyframeSteps(e);
    std::set<int64_t> got;
    const CameraStream& cam = ep.cameras.at(0);
    ASSERT_EQ(cam.name, "front");
    for (const pb::pointcloud::Frame& f : rec.frames()) {
      got.insert(f.step());
      SCOPED_TRACE("step " + std::to_string(f.step()));
      ASSERT_TRUE(f.valid()) << f.reason();
      ASSERT_EQ(f.num_points(), 1024);
      const auto xyz = Unpack<float>(f.xyz());
      const auto rgb = Unpack<uint8_t>(f.rgb());
      const auto mask = Unpack<uint8_t>(f.mask());
      ASSERT_EQ(xyz.size(), 1024u * 3);
      ASSERT_EQ(rgb.size(), 1024u * 3);
      ASSERT_EQ(mask.size(), 1024u);
      EXPECT_EQ(f.num_valid(), 1024) << "RLBench's front view has far more than 1024 points in "
                                        "the scene bounds";
      EXPECT_EQ(std::count(mask.begin(), mask.end(), 1), f.num_valid());
      EXPECT_EQ(f.counts().pixels(), 128 * 128);
      EXPECT_EQ(f.counts().nonfinite() + f.counts().no_depth() + f.counts().near_far() +
                    f.counts().crop() + f.counts().cleaned(),
                f.counts().pixels());
      // The colour of every point is the pixel of the source PNG it projects to.
      char png[32];
      std::snprintf(png, sizeof(png), "/front_rgb/%lld.png", static_cast<long long>(f.step()));
      cv::Mat bgr = cv::imread(kEpisode + png, cv::IMREAD_COLOR);
      ASSERT_FALSE(bgr.empty());
      const Mat3& K = cam.intrinsics[f.step()];
      const Mat4& T = cam.world_from_camera[f.step()];
      int64_t colour_ok = 0;
      std::set<std::tuple<float, float, float>> distinct;
      for (int i = 0; i < 1024; ++i) {
        const float* p = &xyz[3 * i];
        // Inside PerAct's scene bounds (the default crop, closed).
        EXPECT_TRUE(p[0] >= -0.3f && p[0] <= 0.7f && p[1] >= -0.5f && p[1] <= 0.5f &&
                    p[2] >= 0.6f && p[2] <= 1.6f)
            << p[0] << " " << p[1] << " " << p[2];
        distinct.insert({p[0], p[1], p[2]});
        double c[3];  // camera frame: R^T (p - C)
        for (int r = 0; r < 3; ++r) {
          c[r] = 0;
          for (int k = 0; k < 3; ++k) c[r] += T[k * 4 + r] * (p[k] - T[k * 4 + 3]);
        }
        const double q0 = K[0] * c[0] + K[1] * c[1] + K[2] * c[2];
        const double q1 = K[3] * c[0] + K[4] * c[1] + K[5] * c[2];
        const double q2 = K[6] * c[0] + K[7] * c[1] + K[8] * c[2];
        const int u = static_cast<int>(std::lround(q0 / q2)), v = static_cast<int>(std::lround(q1 / q2));
        ASSERT_TRUE(u >= 0 && u < 128 && v >= 0 && v < 128) << u << " " << v;
        const cv::Vec3b s = bgr.at<cv::Vec3b>(v, u);
        colour_ok += rgb[3 * i] == s[2] && rgb[3 * i + 1] == s[1] && rgb[3 * i + 2] == s[0];
      }
      EXPECT_EQ(colour_ok, 1024);
      EXPECT_EQ(distinct.size(), 1024u) << "FPS picks distinct points";
      ++frames;
    }
    EXPECT_EQ(got, want);
  }
  EXPECT_EQ(m["counts"]["frames"], frames);
  EXPECT_EQ(m["counts"]["frames_valid"], frames);
  // Inspection: two frames per episode, a PLY and a PNG each, listed as outputs.
  EXPECT_EQ(m["counts"]["inspect_files"], 4 * static_cast<int64_t>(eps.size()));
  int ply = 0, pngs = 0;
  for (const auto& e : fs::recursive_directory_iterator(ws_ + "/pointcloud/inspect")) {
    if (!e.is_regular_file()) continue;
    const std::string bytes = ReadFileToString(e.path().string()).value();
    if (e.path().extension() == ".ply") {
      ++ply;
      EXPECT_EQ(bytes.rfind("ply\n", 0), 0u);
      EXPECT_NE(bytes.find("binary_little_endian"), std::string::npos);
    } else if (e.path().extension() == ".png") {
      ++pngs;
      cv::Mat img = cv::imread(e.path().string(), cv::IMREAD_COLOR);
      EXPECT_FALSE(img.empty());
    }
    EXPECT_EQ(e.path().parent_path().filename().string(),
              "00000_reach_target_variation0_episode0");
  }
  EXPECT_EQ(ply, 2);
  EXPECT_EQ(pngs, 2);

  // Nothing changed: up to date, manifest untouched.
  const std::string before = ReadFileToString(ws_ + "/pointcloud/manifest.json").value();
  ASSERT_EQ(Pointcloud(kPerActCrop + " --set pointcloud.inspect.cloud=ply "
                       "--set pointcloud.inspect.preview=true --set pointcloud.inspect.max_frames=2"),
            0);
  EXPECT_EQ(ReadFileToString(ws_ + "/pointcloud/manifest.json").value(), before);
  // Inspection off: the old inspection files are removed.
  ASSERT_EQ(Pointcloud(kPerActCrop), 0) << Log();
  EXPECT_FALSE(fs::exists(ws_ + "/pointcloud/inspect"));
}

TEST_F(PointcloudStage, Last0RecipeAllFramesAndZeroPadding) {
  Upstream();
  // LaST0's settings (strict bounds, zero padding, 1024 points) with a crop narrowed to the robot
  // base, which keeps a few hundred of the 16384 pixels so that padding shows; every frame.
  ASSERT_EQ(Pointcloud("--set 'pointcloud.crop={min: [-0.3, -0.05, 0.76], max: [-0.2, 0.05, 3.0], "
                       "bounds: open}' --set pointcloud.padding=zeros --set pointcloud.frames=all "
                       "--set pointcloud.normalize=true"),
            0)
      << Log();
  const auto recs = Records();
  const std::vector<Episode> eps = Ingested();
  ASSERT_EQ(recs.size(), eps.size());
  int64_t padded = 0;
  for (size_t e = 0; e < eps.size(); ++e) {
    ASSERT_EQ(recs[e].frames_size(), eps[e].num_steps());
    for (const auto& f : recs[e].frames()) {
      if (!f.valid()) {
        EXPECT_FALSE(f.reason().empty());
        EXPECT_TRUE(f.xyz().empty());
        continue;
      }
      const auto xyz = Unpack<float>(f.xyz());
      const auto mask = Unpack<uint8_t>(f.mask());
      ASSERT_EQ(xyz.size(), 1024u * 3);
      EXPECT_EQ(f.center_size(), 3);
      EXPECT_GT(f.scale(), 0);
      EXPECT_EQ(Unpack<float>(f.xyz_normalized()).size(), 1024u * 3);
      for (int i = 0; i < 1024; ++i) {
        const float* p = &xyz[3 * i];
        if (i < f.num_valid()) {
          EXPECT_EQ(mask[i], 1);
          EXPECT_TRUE(p[0] > -0.3f && p[0] < -0.2f && p[1] > -0.05f && p[1] < 0.05f &&
                      p[2] > 0.76f && p[2] < 3.0f);
        } else {
          EXPECT_EQ(mask[i], 0);
          EXPECT_TRUE(p[0] == 0 && p[1] == 0 && p[2] == 0);
        }
      }
      padded += f.num_valid() < 1024;
    }
  }
  EXPECT_GT(padded, 0);
  EXPECT_EQ(Manifest("pointcloud")["counts"]["frames_padded"], padded);
  // frames: all does not read the keyframes stage.
  EXPECT_EQ(Manifest("pointcloud")["options"]["frames"], "all");

  // LaST0's recipe exactly (options.h): every point strictly inside its bounds.
  ASSERT_EQ(Pointcloud("--set 'pointcloud.crop={min: [-1.5, -1.5, 0.76], max: [1.5, 1.5, 3.0], "
                       "bounds: open}' --set pointcloud.padding=zeros"),
            0)
      << Log();
  for (const auto& rec : Records()) {
    ASSERT_GT(rec.frames_size(), 0);
    for (const auto& f : rec.frames()) {
      ASSERT_TRUE(f.valid()) << f.reason();
      EXPECT_EQ(f.num_valid(), 1024);
      const auto xyz = Unpack<float>(f.xyz());
      for (size_t i = 0; i < xyz.size(); i += 3) {
        EXPECT_TRUE(xyz[i] > -1.5f && xyz[i] < 1.5f && xyz[i + 1] > -1.5f && xyz[i + 1] < 1.5f &&
                    xyz[i + 2] > 0.76f && xyz[i + 2] < 3.0f);
      }
    }
  }
}

TEST_F(PointcloudStage, BadInputIsReported) {
  Upstream();
  // Unknown option: fatal (2), named.
  EXPECT_EQ(Pointcloud("--set pointcloud.bogus=1"), 2);
  EXPECT_NE(Log().find("bogus"), std::string::npos) << Log();
  // A camera the episodes lack: every episode fails (1), named with the episode, in the manifest,
  // failed.jsonl and the record.
  EXPECT_EQ(Pointcloud("--set 'pointcloud.cameras=[wrist]'"), 1) << Log();
  const Json m = Manifest("pointcloud");
  EXPECT_EQ(m["counts"]["episodes"], 0);
  EXPECT_GE(m["counts"]["failed"], 1);
  const std::string err = m["failed_preview"][0]["error"].get<std::string>();
  EXPECT_NE(err.find("episode reach_target/variation0/episode0"), std::string::npos) << err;
  EXPECT_NE(err.find("camera 'wrist' is not in the episode"), std::string::npos) << err;
  const auto recs = Records();
  ASSERT_FALSE(recs.empty());
  EXPECT_EQ(recs[0].error(), err);
  EXPECT_EQ(recs[0].frames_size(), 0);
  EXPECT_NE(ReadFileToString(ws_ + "/pointcloud/failed.jsonl").value().find("wrist"),
            std::string::npos);
  // A crop that leaves nothing: every frame invalid with its reason, counted; not an error.
  EXPECT_EQ(Pointcloud("--set 'pointcloud.crop={min: [5, 5, 5], max: [6, 6, 6]}'"), 0) << Log();
  const Json c = Manifest("pointcloud")["counts"];
  EXPECT_EQ(c["frames_valid"], 0);
  EXPECT_EQ(c["frames_invalid"], c["frames"]);
  EXPECT_EQ(c["invalid_by_reason"]["crop removed every point"], c["frames"]);
  EXPECT_EQ(c["points"]["crop"], c["points"]["pixels"]);
}

}  // namespace
}  // namespace lastcot

namespace lastcot {
namespace {

std::string ReadFile(const std::string& path) {
  Result<std::string> r = ReadFileToString(path);
  return r.ok() ? *r : "(missing: " + path + ")";
}

// Sharded: three shards over four episodes (the sample's episode copied three times, so the
// shards' records must come back in order) and --reduce give the single run's clouds, failed
// list, inspection files and manifest, byte for byte.
TEST_F(PointcloudStage, ShardsThenReduceEqualTheSingleRun) {
  const fs::path task = tmp_ / "task";
  fs::create_directories(task / "variation0" / "episodes");
  fs::copy_file(kTask + "/variation0/variation_descriptions.pkl",
                task / "variation0" / "variation_descriptions.pkl");
  for (int e = 0; e < 4; ++e) {
    fs::copy(kEpisode, task / "variation0" / "episodes" / ("episode" + std::to_string(e)),
             fs::copy_options::recursive);
  }
  ASSERT_EQ(Run(kBin + "lastcot-ingest --workspace " + ws_ + " --recipe " + kRepo +
                "/configs/rlbench.yaml --input " + task.string() + " --threads 2"),
            0)
      << Log();
  ASSERT_EQ(Run(kBin + "lastcot-keyframes --workspace " + ws_), 0) << Log();
  const std::string opts = kPerActCrop + " --set pointcloud.inspect.cloud=ply --set pointcloud.inspect.max_frames=1";
  ASSERT_EQ(Pointcloud(opts), 0) << Log();
  const fs::path single = tmp_ / "single";
  fs::rename(ws_ + "/pointcloud", single);
  for (int i : {2, 0, 1}) {
    ASSERT_EQ(Pointcloud(opts + " --shard-index " + std::to_string(i) + " --num-shards 3"), 0) << Log();
  }
  ASSERT_EQ(Pointcloud(opts + " --num-shards 3 --reduce"), 0) << Log();
  EXPECT_FALSE(fs::exists(ws_ + "/pointcloud/shards"));
  int files = 0;
  for (const auto& e : fs::recursive_directory_iterator(single)) {
    if (!e.is_regular_file()) continue;
    const fs::path rel = fs::relative(e.path(), single);
    EXPECT_EQ(ReadFile(e.path().string()),
              ReadFile(ws_ + "/pointcloud/" + rel.string()))
        << rel;
    ++files;
  }
  int merged = 0;
  for (const auto& e : fs::recursive_directory_iterator(ws_ + "/pointcloud")) merged += e.is_regular_file();
  EXPECT_EQ(merged, files);
  EXPECT_GE(files, 4);  // clouds, failed.jsonl, manifest, inspection files
}

}  // namespace
}  // namespace lastcot
