// Tests of the LaST0 export: sample lines and anchors per ratio, files written once, padding,
// clouds, the folder swap, and (with the executables) byte-identical exports for any thread
// count. The Python conformance test (tests/python/last0_export_conformance_test.py) checks the
// result against what LaST0's loader reads.
#include "formats/last0/last0_export.h"

#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "pipeline/files.h"
#include "pipeline/image.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;

fs::path TempDir(const std::string& name) {
  fs::path p = fs::temp_directory_path() / ("lastcot_last0_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(p);
  fs::create_directories(p);
  return p;
}

std::string Encode(const std::string& ext, int step, int channels) {
  cv::Mat m(6, 8, CV_8UC(channels));
  for (int y = 0; y < 6; ++y)
    for (int x = 0; x < 8; ++x)
      for (int c = 0; c < channels; ++c) m.ptr<uint8_t>(y)[x * channels + c] = (step * 20 + y * 8 + x + c * 40) % 256;
  std::vector<uchar> out;
  cv::imencode(ext, m, out);
  return std::string(out.begin(), out.end());
}

// 10 steps, camera "front" as 3-channel PNG, "wrist" as JPEG, 2-d state, 1-d action.
Episode MakeEpisode() {
  Episode ep;
  ep.id = "task/episode0";
  ep.instruction = "open the drawer";
  ep.state = NamedMatrix({"x", "gripper_open"}, 10);
  ep.action = NamedMatrix({"dx"}, 10);
  for (int t = 0; t < 10; ++t) {
    ep.timestamps_s.push_back(t);
    ep.state.at(t, 0) = 0.5 * t;
    ep.state.at(t, 1) = t < 5 ? 1.0 : 0.0;
    ep.action.at(t, 0) = 0.25 * t;
  }
  CameraStream front, wrist;
  front.name = "front";
  front.rgb_encoding = "png";
  wrist.name = "wrist";
  wrist.rgb_encoding = "jpeg";
  for (int t = 0; t < 10; ++t) {
    front.rgb.push_back(Encode(".png", t, 3));
    wrist.rgb.push_back(Encode(".jpg", t, 3));
  }
  ep.cameras = {front, wrist};
  return ep;
}

// Keyframe-like samples at steps 0, 3, 6, 9 with H = 2 futures (the next keyframes).
Last0EpisodeIn MakeInput(const Episode& ep, int chunk) {
  Last0EpisodeIn in;
  in.episode = &ep;
  in.ordinal = 7;
  in.horizon = 2;
  in.action_dims = 1;
  in.chunk = chunk;
  const std::vector<int64_t> steps = {0, 3, 6, 9};
  for (size_t i = 0; i < steps.size(); ++i) {
    Last0SampleIn s;
    s.key = "00000007_" + std::to_string(steps[i]);
    s.step = steps[i];
    s.future = {i + 1 < steps.size() ? steps[i + 1] : -1, i + 2 < steps.size() ? steps[i + 2] : -1};
    for (int c = 0; c < chunk; ++c) s.action.push_back(0.25 * std::min<int64_t>(steps[i] + c, 9));
    in.samples.push_back(s);
  }
  return in;
}

TEST(Last0OptionsTest, DefaultsAreValidAndBadOptionsAreNamed) {
  Last0ExportOptions o;
  EXPECT_TRUE(o.Validate().ok());
  Result<Last0ExportOptions> back = Last0ExportOptions::FromJson(o.ToJson());
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->ToJson(), o.ToJson());
  auto err = [](const Json& j) {
    Result<Last0ExportOptions> r = Last0ExportOptions::FromJson(j);
    return r.ok() ? std::string("ok") : r.status().ToString();
  };
  EXPECT_NE(err({{"ratio", {1}}}).find("ratio"), std::string::npos);
  EXPECT_NE(err({{"ratios", {1, 0}}}).find(">= 1"), std::string::npos);
  EXPECT_NE(err({{"ratios", {2, 2}}}).find("twice"), std::string::npos);
  EXPECT_NE(err({{"pointclouds", "maybe"}}).find("pointclouds"), std::string::npos);
  EXPECT_NE(err({{"png_compression", 10}}).find("0-9"), std::string::npos);
}

TEST(Last0BuildTest, SamplesPerRatioAnchorTheSlowStepAndPadLikeLast0) {
  const Episode ep = MakeEpisode();
  Last0ExportOptions o;
  o.slow_camera = "front";
  o.fast_camera = "wrist";
  o.prompt = "In: {instruction}?";
  Result<Last0EpisodeOut> out = BuildLast0Episode(MakeInput(ep, 1), o);
  ASSERT_TRUE(out.ok()) << out.status().ToString();
  ASSERT_EQ(out->lines.size(), 3u);  // ratios 1, 2, 4
  for (size_t ri = 0; ri < 3; ++ri) {
    const int r = o.ratios[ri];
    ASSERT_EQ(out->lines[ri].size(), 4u);
    for (int i = 0; i < 4; ++i) {
      const Json j = Json::parse(out->lines[ri][i]);
      const int a = (i / r) * r;
      EXPECT_EQ(j["ratio"], r);
      EXPECT_EQ(j["fast_step"], 3 * i);
      EXPECT_EQ(j["slow_step"], 3 * a);
      EXPECT_EQ(j["slow_sample_index"], a);
      EXPECT_EQ(j["input_prompt"], "In: open the drawer?");
      EXPECT_EQ(j["input_image_fast"][0], "images/00000007/wrist_" + std::string(i == 0 ? "000000" : i == 1 ? "000003" : i == 2 ? "000006" : "000009") + ".png");
      EXPECT_EQ(j["input_image_slow"].size(), 1u);
      // Futures of the anchor; past the end: LaST0's black image and zero state.
      for (int k = 0; k < 2; ++k) {
        const int f = a + 1 + k < 4 ? 3 * (a + 1 + k) : -1;
        EXPECT_EQ(j["future_steps"][k], f);
        if (f < 0) {
          EXPECT_EQ(j["output_image"][k], "images/black_8x6.png");
          EXPECT_EQ(j["output_state"][k], Json::array({0.0, 0.0}));
        } else {
          EXPECT_EQ(j["output_state"][k][0].get<double>(), 0.5 * f);
        }
      }
      EXPECT_EQ(j["action"], Json::array({0.25 * 3 * i}));  // chunk 1: a flat D_a list
      EXPECT_EQ(j["state"][0].get<double>(), 1.5 * i);
      EXPECT_EQ(j["state_slow"][0].get<double>(), 1.5 * a);
      EXPECT_FALSE(j.contains("output_pointcloud"));  // no clouds given
    }
  }
  // Each frame once: slow frames at 0, 3, 6, 9 and fast frames at the same steps.
  EXPECT_EQ(out->files.size(), 8u);
  ASSERT_EQ(out->shared_files.size(), 1u);
  Result<cv::Mat> black = DecodeImage(out->shared_files[0].second, cv::IMREAD_UNCHANGED);
  ASSERT_TRUE(black.ok());
  EXPECT_EQ(black->channels(), 3);
  EXPECT_EQ(cv::countNonZero(black->reshape(1)), 0);
  // An 8-bit RGB PNG source is copied unchanged; a JPEG becomes a 3-channel PNG.
  for (const auto& [path, bytes] : out->files) {
    if (path.find("front_000003") != std::string::npos) {
      EXPECT_EQ(bytes, ep.cameras[0].rgb[3]);
    }
    if (path.find("wrist_") != std::string::npos) {
      Result<EncodedImageInfo> info = InspectEncodedImage(bytes);
      ASSERT_TRUE(info.ok());
      EXPECT_EQ(info->encoding, "png");
      EXPECT_EQ(static_cast<uint8_t>(bytes[24]), 8);
      EXPECT_EQ(static_cast<uint8_t>(bytes[25]), 2);
    }
  }
  // Statistics rows: every sample of every ratio.
  EXPECT_EQ(out->action_rows.size(), 12u);
  EXPECT_EQ(out->state_rows.size(), 24u);
}

TEST(Last0BuildTest, ChunkedActionsCloudsAndErrors) {
  const Episode ep = MakeEpisode();
  Last0EpisodeIn in = MakeInput(ep, 3);
  in.action_dims = 1;
  pb::pointcloud::EpisodeClouds clouds;
  clouds.set_id(ep.id);
  clouds.set_num_points(4);
  for (int step : {0, 3, 6, 9}) {
    pb::pointcloud::Frame* f = clouds.add_frames();
    f->set_step(step);
    f->set_valid(true);
    f->set_num_points(4);
    std::vector<float> xyz(12);
    for (int i = 0; i < 12; ++i) xyz[i] = step + 0.1f * i;
    f->set_xyz(std::string(reinterpret_cast<const char*>(xyz.data()), 48));
  }
  in.clouds = &clouds;
  Last0ExportOptions o;
  o.ratios = {1};
  Result<Last0EpisodeOut> out = BuildLast0Episode(in, o);
  ASSERT_TRUE(out.ok()) << out.status().ToString();
  const Json j = Json::parse(out->lines[0][3]);
  EXPECT_EQ(j["action"], Json::parse("[[2.25], [2.25], [2.25]]"));  // chunk x D_a
  EXPECT_EQ(j["input_pointcloud"], "clouds/00000007/000009.npy");
  EXPECT_EQ(j["output_pointcloud"], Json::array({"clouds/zero_4.npy", "clouds/zero_4.npy"}));
  bool found = false;
  for (const auto& [path, bytes] : out->files) {
    if (path != "clouds/00000007/000003.npy") continue;
    found = true;
    EXPECT_NE(bytes.find("'descr': '<f4'"), std::string::npos);
    EXPECT_NE(bytes.find("'shape': (4, 3)"), std::string::npos);
    float v;
    std::memcpy(&v, bytes.data() + bytes.size() - 4, 4);
    EXPECT_FLOAT_EQ(v, 3 + 1.1f);
  }
  EXPECT_TRUE(found);
  // An invalid cloud or a missing camera fails the episode with a message.
  clouds.mutable_frames(1)->set_valid(false);
  clouds.mutable_frames(1)->set_reason("crop removed every point");
  out = BuildLast0Episode(in, o);
  ASSERT_FALSE(out.ok());
  EXPECT_NE(out.status().ToString().find("step 3: cloud is invalid: crop removed every point"),
            std::string::npos);
  in.clouds = nullptr;
  o.fast_camera = "left";
  out = BuildLast0Episode(in, o);
  ASSERT_FALSE(out.ok());
  EXPECT_NE(out.status().ToString().find("fast_camera 'left'"), std::string::npos);
}

TEST(Last0WriterTest, FolderIsSwappedInOnlyWhenComplete) {
  const fs::path dir = TempDir("writer");
  const std::string final_dir = (dir / "last0").string();
  fs::create_directories(final_dir);
  { std::ofstream(final_dir + "/old_export.json") << "[]"; }
  fs::create_directories(dir / "last0.tmp.999999");  // a killed run's folder
  const Episode ep = MakeEpisode();
  Last0ExportOptions o;
  auto make = [&]() {
    return Last0ExportWriter::Create(final_dir, "demo", "demo", o, {"x", "gripper_open"},
                                     {true, false}, {"dx"}, {true});
  };
  {
    // Abandoned without Finish (an error mid-run): nothing of it stays, the old export stays.
    Result<std::unique_ptr<Last0ExportWriter>> w = make();
    ASSERT_TRUE(w.ok()) << w.status().ToString();
    EXPECT_FALSE(fs::exists(dir / "last0.tmp.999999"));
    Result<Last0EpisodeOut> part = BuildLast0Episode(MakeInput(ep, 1), o);
    ASSERT_TRUE(part.ok());
    ASSERT_TRUE((*w)->Add(std::move(part).value()).ok());
  }
  EXPECT_TRUE(fs::exists(final_dir + "/old_export.json"));
  for (const auto& e : fs::directory_iterator(dir)) {
    EXPECT_EQ(e.path().filename().string().find(".tmp."), std::string::npos) << e.path();
  }
  Result<std::unique_ptr<Last0ExportWriter>> w = make();
  ASSERT_TRUE(w.ok());
  Result<Last0EpisodeOut> part = BuildLast0Episode(MakeInput(ep, 1), o);
  ASSERT_TRUE(part.ok());
  ASSERT_TRUE((*w)->Add(std::move(part).value()).ok());
  Result<Json> m = (*w)->Finish(Json::object());
  ASSERT_TRUE(m.ok()) << m.status().ToString();
  EXPECT_FALSE(fs::exists(final_dir + "/old_export.json"));
  EXPECT_EQ((*m)["counts"]["samples"], 12);
  Result<Json> list = LoadJsonFile(final_dir + "/demo_train.json");
  ASSERT_TRUE(list.ok());
  ASSERT_EQ(list->size(), 12u);
  EXPECT_EQ((*list)[0]["ratio"], 1);   // ratio 1's samples first
  EXPECT_EQ((*list)[4]["ratio"], 2);
  EXPECT_EQ((*list)[11]["ratio"], 4);
  Result<std::string> jsonl = ReadFileToString(final_dir + "/demo_train.jsonl");
  ASSERT_TRUE(jsonl.ok());
  EXPECT_EQ(std::count(jsonl->begin(), jsonl->end(), '\n'), 12);
  Result<Json> stats = LoadJsonFile(final_dir + "/demo_train_statistics.json");
  ASSERT_TRUE(stats.ok());
  const Json& s = (*stats)["demo"];
  EXPECT_EQ(s["num_transitions"], 12);
  EXPECT_EQ(s["num_trajectories"], 1);
  EXPECT_EQ(s["state"]["mask"], Json::array({true, false}));
  EXPECT_EQ(s["action"]["max"][0].get<double>(), 2.25);
  for (const char* k : {"mean", "std", "min", "q01", "q99"}) EXPECT_TRUE(s["action"].contains(k));
  EXPECT_TRUE(fs::exists(final_dir + "/images/black_8x6.png"));
  EXPECT_FALSE(fs::exists(final_dir + "/.ratio_1.jsonl"));
  fs::remove_all(dir);
}

// The Bridge sample through lastcot-run on 1 and 2 threads: the same export, byte for byte.
TEST(Last0ExportEndToEndTest, ByteIdenticalForAnyThreadCount) {
  const std::string bin = std::string(LASTCOT_BINARY_DIR) + "/tools/lastcot-run";
  if (!fs::exists(bin)) GTEST_SKIP() << "lastcot-run not built";
  const fs::path dir = TempDir("e2e");
  std::map<std::string, std::string> first;
  for (int threads : {1, 2}) {
    const std::string ws = (dir / ("ws" + std::to_string(threads))).string();
    const std::string cmd = "cd " + std::string(LASTCOT_SOURCE_DIR) + " && " + bin +
                            " configs/bridge.yaml -q --threads " + std::to_string(threads) +
                            " --workspace " + ws +
                            " --set 'assemble.writers=[webdataset, last0]'"
                            " --set assemble.last0.slow_camera=primary"
                            " --set assemble.last0.fast_camera=secondary > " +
                            (dir / "log.txt").string() + " 2>&1";
    ASSERT_EQ(std::system(cmd.c_str()), 0) << *ReadFileToString((dir / "log.txt").string());
    std::map<std::string, std::string> files;
    for (const auto& e : fs::recursive_directory_iterator(ws + "/assemble/last0")) {
      if (!e.is_regular_file()) continue;
      Result<std::string> bytes = ReadFileToString(e.path().string());
      ASSERT_TRUE(bytes.ok());
      files[fs::relative(e.path(), ws + "/assemble/last0").string()] = Sha256Hex(*bytes);
    }
    ASSERT_GT(files.size(), 100u);
    if (threads == 1) {
      first = files;
    } else {
      EXPECT_EQ(files, first);
    }
  }
  fs::remove_all(dir);
}

}  // namespace
}  // namespace lastcot
