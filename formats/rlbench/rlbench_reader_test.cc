#include "formats/rlbench/rlbench_reader.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <future>
#include <nlohmann/json.hpp>
#include <string>

#include "pipeline/post_read.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

const fs::path kVariation = fs::path(LASTCOT_SHARED_DATA) / "rlbench/reach_target/variation0";
const fs::path kEpisode = kVariation / "episodes/episode0";

std::string ReadFile(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}
void WriteFile(const fs::path& path, const std::string& bytes) {
  std::ofstream(path, std::ios::binary) << bytes;
}

std::unique_ptr<EpisodeReader> MakeReader(const json& options = json::object()) {
  Result<std::unique_ptr<EpisodeReader>> r = RlbenchReaderRegistration().create(options);
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  return r.ok() ? std::move(r).value() : nullptr;
}

std::vector<RawItem> Items(const EpisodeReader& reader, const std::string& input) {
  std::vector<RawItem> items;
  Result<std::unique_ptr<ItemCursor>> cursor = reader.Open(input);
  EXPECT_TRUE(cursor.ok()) << cursor.status().ToString();
  if (!cursor.ok()) return items;
  while (true) {
    Result<std::optional<RawItem>> item = (*cursor)->Next();
    EXPECT_TRUE(item.ok());
    if (!item.ok() || !*item) break;
    items.push_back(**item);
  }
  return items;
}

Result<Episode> DecodeOnly(const EpisodeReader& reader, const std::string& input) {
  std::vector<RawItem> items = Items(reader, input);
  EXPECT_EQ(items.size(), 1u);
  if (items.size() != 1) return Internal("expected one episode");
  return reader.Decode(items[0]);
}

// Angles compared on the circle: [0, 2 pi) wrapping makes -1e-9 and 2 pi - 1e-9 the same angle.
double AngleDiff(double a, double b) { return std::abs(std::remainder(a - b, 2 * M_PI)); }

class TempDir {
 public:
  TempDir() {
    path_ = fs::temp_directory_path() /
            ("lastcot_rlbench_" + std::to_string(getpid()) + "_" + std::to_string(counter_++));
    fs::create_directories(path_);
  }
  ~TempDir() { fs::remove_all(path_); }
  const fs::path& path() const { return path_; }

 private:
  fs::path path_;
  static inline int counter_ = 0;
};

// A writable copy of the real episode at <tmp>/reach_target/variation0/episodes/episode0.
fs::path CopyEpisode(const TempDir& tmp) {
  const fs::path dst = tmp.path() / "reach_target/variation0/episodes/episode0";
  fs::create_directories(dst.parent_path());
  fs::copy(kEpisode, dst, fs::copy_options::recursive);
  return dst;
}

class RealEpisodeTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    if (!fs::exists(kEpisode / "low_dim_obs.pkl")) {
      skip_ = "shared RLBench sample not present: " + kEpisode.string();
      return;
    }
    if (std::system("/usr/bin/python3 -c 'import numpy' >/dev/null 2>&1") != 0) {
      skip_ = "/usr/bin/python3 with numpy (python3-numpy) is not installed";
      return;
    }
    const fs::path out =
        fs::temp_directory_path() / ("lastcot_rlbench_ref_" + std::to_string(getpid()) + ".json");
    const std::string cmd = "/usr/bin/python3 " LASTCOT_SOURCE_DIR
                            "/formats/rlbench/testdata/rlbench_reference.py " +
                            kEpisode.string() + " " + out.string();
    if (std::system(cmd.c_str()) == 0) ref_ = json::parse(ReadFile(out));
    fs::remove(out);
  }
  void SetUp() override {
    if (!skip_.empty()) GTEST_SKIP() << skip_;
    ASSERT_FALSE(ref_.is_null()) << "rlbench_reference.py failed";
  }
  static void ExpectMatrix(const NamedMatrix& m, const json& want,
                           const std::vector<int>& angle_cols = {}) {
    ASSERT_EQ(m.rows, static_cast<int64_t>(want.size()));
    for (int64_t r = 0; r < m.rows; ++r) {
      ASSERT_EQ(m.cols(), static_cast<int64_t>(want[r].size()));
      for (int64_t c = 0; c < m.cols(); ++c) {
        const double w = want[r][c].get<double>();
        const bool angle = std::find(angle_cols.begin(), angle_cols.end(), c) != angle_cols.end();
        EXPECT_LT(angle ? AngleDiff(m.at(r, c), w) : std::abs(m.at(r, c) - w), 1e-9)
            << "row " << r << " column " << m.names[c] << ": " << m.at(r, c) << " vs " << w;
      }
    }
  }
  static inline std::string skip_;
  static inline json ref_;
};

TEST_F(RealEpisodeTest, MatchesPythonReference) {
  auto reader = MakeReader();
  Result<Episode> ep = DecodeOnly(*reader, kVariation.string());
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  const int64_t n = ref_["steps"];
  ASSERT_EQ(n, 70);
  EXPECT_EQ(ep->num_steps(), n);
  EXPECT_EQ(ep->id, "reach_target/variation0/episode0");
  EXPECT_EQ(ep->dataset, "reach_target");
  // The sample's variation_descriptions.pkl holds an Observation, not descriptions: fallback.
  EXPECT_EQ(ep->instruction, "reach target");
  EXPECT_EQ(ep->success, std::optional<bool>(true));
  EXPECT_TRUE(ep->timestamps_synthetic);
  EXPECT_EQ(ep->timestamps_s[69], 69.0);
  EXPECT_EQ(ep->provenance.reader, "rlbench");
  EXPECT_EQ(fs::path(ep->provenance.source_file), kEpisode.lexically_normal());

  EXPECT_EQ(ep->state.names, (std::vector<std::string>{"x", "y", "z", "euler_x", "euler_y",
                                                       "euler_z", "gripper_open"}));
  ExpectMatrix(ep->state, ref_["state_last0"], {3, 4, 5});
  for (int64_t i = 0; i < n; ++i) {
    for (int c = 3; c < 6; ++c) {
      EXPECT_GE(ep->state.at(i, c), 0.0);
      EXPECT_LT(ep->state.at(i, c), 2 * M_PI);
    }
  }
  EXPECT_EQ(ep->action.names[0], "dx");
  ExpectMatrix(ep->action, ref_["action"], {3, 4, 5});
  for (int c = 0; c < 3; ++c) EXPECT_EQ(ep->action.at(n - 1, c), 0.0);
  EXPECT_EQ(ep->joint_velocities.names.back(), "joint_6");
  ExpectMatrix(ep->joint_velocities, ref_["joint_velocities"]);
  ASSERT_EQ(ep->gripper_open.size(), 70u);
  for (double g : ep->gripper_open) EXPECT_EQ(g, 1.0);

  ASSERT_EQ(ep->cameras.size(), 5u);
  const std::vector<std::string> names = {"front", "left_shoulder", "right_shoulder", "overhead",
                                          "wrist"};
  for (size_t k = 0; k < 5; ++k) {
    const CameraStream& cam = ep->cameras[k];
    SCOPED_TRACE(cam.name);
    EXPECT_EQ(cam.name, names[k]);
    EXPECT_EQ(cam.rgb_encoding, "png");
    EXPECT_EQ(cam.width, 128);
    EXPECT_EQ(cam.height, 128);
    EXPECT_EQ(cam.depth_width, 128);
    EXPECT_EQ(cam.rgb[33], ReadFile(kEpisode / (cam.name + "_rgb") / "33.png"));  // bytes as stored
    const json& rc = ref_["cameras"][cam.name];
    for (int64_t i = 0; i < n; ++i) {
      ASSERT_EQ(cam.near_m[i], rc["near"][i].get<double>());
      ASSERT_EQ(cam.far_m[i], rc["far"][i].get<double>());
      for (int j = 0; j < 9; ++j)
        ASSERT_EQ(cam.intrinsics[i][j], rc["intrinsics"][i][j].get<double>());
      for (int j = 0; j < 16; ++j) {
        ASSERT_EQ(cam.world_from_camera[i][j], rc["extrinsics"][i][j].get<double>());
      }
      for (float d : cam.depth_m[i]) {
        ASSERT_GE(d, static_cast<float>(cam.near_m[i]));
        ASSERT_LE(d, static_cast<float>(cam.far_m[i]));
      }
    }
    EXPECT_LT(cam.intrinsics[0][0], 0);  // RLBench's negative focal length, kept as stored
  }
  // Depth at sampled pixels equals the pure-Python PNG decode + RLBench's formula.
  int checked = 0;
  for (const json& s : ref_["depth_samples"]) {
    const CameraStream& cam =
        *std::find_if(ep->cameras.begin(), ep->cameras.end(),
                      [&](const CameraStream& c) { return c.name == s["camera"]; });
    for (const json& p : s["pixels"]) {
      const float got = cam.depth_m[s["step"].get<int>()][p[0].get<int>() * 128 + p[1].get<int>()];
      EXPECT_NEAR(got, p[2].get<double>(), 2e-6) << cam.name << " step " << s["step"];
      ++checked;
    }
  }
  EXPECT_EQ(checked, 5 * 3 * 23);
}

TEST_F(RealEpisodeTest, OtherStateLayoutsAndOptions) {
  auto reader = MakeReader({{"state", "gripper_pose"},
                            {"cameras", {"wrist"}},
                            {"depth", false},
                            {"control_rate_hz", 20.0},
                            {"dataset", "rlbench"},
                            {"instruction", "touch the red ball"},
                            {"format", "rlbench"},
                            {"path", "/ignored"}});
  Result<Episode> ep = DecodeOnly(*reader, kEpisode.string());  // an episode folder as input
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->id, "reach_target/variation0/episode0");
  EXPECT_EQ(ep->dataset, "rlbench");
  EXPECT_EQ(ep->instruction, "touch the red ball");
  EXPECT_EQ(ep->state.names[3], "qx");
  ExpectMatrix(ep->state, ref_["state_gripper_pose"]);
  EXPECT_DOUBLE_EQ(ep->timestamps_s[10], 0.5);
  EXPECT_EQ(ep->control_rate_hz, 20.0);
  ASSERT_EQ(ep->cameras.size(), 1u);
  EXPECT_EQ(ep->cameras[0].name, "wrist");
  EXPECT_TRUE(ep->cameras[0].depth_m.empty());
  EXPECT_EQ(ep->cameras[0].intrinsics.size(), 70u);

  reader = MakeReader({{"state", "joint_positions"}, {"cameras", json::array()}});
  ep = DecodeOnly(*reader, kEpisode.string());
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->state.names.front(), "joint_0");
  EXPECT_EQ(ep->state.names.back(), "gripper_open");
  ExpectMatrix(ep->state, ref_["state_joint_positions"]);
  EXPECT_TRUE(ep->cameras.empty());
}

// extra_state: one episode with both the joint positions and the world gripper pose (the
// hand-eye calibration's input), each column equal to the Python reference's.
TEST_F(RealEpisodeTest, ExtraStateAppendsColumns) {
  const json& joints = ref_["state_joint_positions"];  // joint_0..joint_6, gripper_open
  const json& pose = ref_["state_gripper_pose"];       // x .. qw, gripper_open
  const json& last0 = ref_["state_last0"];
  auto reader = MakeReader({{"state", "joint_positions"},
                            {"extra_state", {"gripper_pose"}},
                            {"cameras", json::array()}});
  Result<Episode> ep = DecodeOnly(*reader, kEpisode.string());
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->state.names,
            (std::vector<std::string>{"joint_0", "joint_1", "joint_2", "joint_3", "joint_4",
                                      "joint_5", "joint_6", "gripper_open", "x", "y", "z", "qx",
                                      "qy", "qz", "qw"}));
  json want = json::array();
  for (size_t i = 0; i < joints.size(); ++i) {
    json row = joints[i];
    for (int c = 0; c < 7; ++c) row.push_back(pose[i][c]);
    want.push_back(row);
  }
  ExpectMatrix(ep->state, want);

  // Both extras after LaST0's state, in list order; the action does not change.
  reader = MakeReader({{"extra_state", {"joint_positions"}}, {"cameras", json::array()}});
  Result<Episode> with_joints = DecodeOnly(*reader, kEpisode.string());
  ASSERT_TRUE(with_joints.ok()) << with_joints.status().ToString();
  EXPECT_EQ(with_joints->state.names.size(), 14u);
  EXPECT_EQ(with_joints->state.names[6], "gripper_open");
  EXPECT_EQ(with_joints->state.names[7], "joint_0");
  want = json::array();
  for (size_t i = 0; i < joints.size(); ++i) {
    json row = last0[i];
    for (int c = 0; c < 7; ++c) row.push_back(joints[i][c]);
    want.push_back(row);
  }
  ExpectMatrix(with_joints->state, want, {3, 4, 5});
  ExpectMatrix(with_joints->action, ref_["action"], {3, 4, 5});
}

TEST(RlbenchEuler, HandComputedRotations) {
  auto expect = [](std::array<double, 4> q, std::array<double, 3> want) {
    std::array<double, 3> got = EulerXyzFromQuaternion(q[0], q[1], q[2], q[3]);
    for (int k = 0; k < 3; ++k) EXPECT_LT(AngleDiff(got[k], want[k]), 1e-12) << k;
  };
  expect({std::sin(0.15), 0, 0, std::cos(0.15)}, {0.3, 0, 0});
  expect({0, std::sin(0.25), 0, std::cos(0.25)}, {0, 0.5, 0});
  expect({0, 0, 2 * std::sin(1.0), 2 * std::cos(1.0)}, {0, 0, 2.0});  // not normalised
  const double t = 166 * M_PI / 180;  // gripper pointing down: (pi, pi - t, pi)
  expect({0, std::sin(t / 2), 0, std::cos(t / 2)}, {M_PI, M_PI - t, M_PI});
  // Gimbal lock: R = Ry(pi/2) Rx(0.5), q = qy * qx as (x, y, z, w); scipy gives z = 0.
  const double c = std::cos(M_PI / 4), s = std::sin(M_PI / 4);
  expect({c * std::sin(0.25), s * std::cos(0.25), -s * std::sin(0.25), c * std::cos(0.25)},
         {0.5, M_PI / 2, 0});
  EXPECT_EQ(WrapToTwoPi(-1e-17), 0.0);
  EXPECT_DOUBLE_EQ(WrapToTwoPi(-M_PI / 2), 1.5 * M_PI);
  EXPECT_DOUBLE_EQ(WrapToTwoPi(7.0), 7.0 - 2 * M_PI);
}

TEST(RlbenchOptions, DefaultsAndValidation) {
  Result<RlbenchOptions> d = RlbenchOptions::FromJson(json::object());
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(d->ToJson(), json::parse(R"({"dataset": null, "cameras": null, "depth": true,
      "state": "last0", "extra_state": [], "control_rate_hz": 0.0, "instruction": null,
      "missing_frames": "error"})"));
  EXPECT_TRUE(RlbenchOptions::FromJson(nullptr).ok());
  Result<RlbenchOptions> back =
      RlbenchOptions::FromJson(d->ToJson());  // effective options round-trip
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->ToJson(), d->ToJson());

  auto error = [](const json& j) {
    Result<RlbenchOptions> r = RlbenchOptions::FromJson(j);
    return r.ok() ? std::string("ok") : r.status().message();
  };
  EXPECT_NE(error({{"camras", {"front"}}}).find("unknown option(s) camras"), std::string::npos);
  EXPECT_NE(error({{"state", "euler"}}).find("state: 'euler' is not one of"), std::string::npos);
  EXPECT_NE(error({{"cameras", {"side"}}}).find("'side' is not an RLBench camera"),
            std::string::npos);
  EXPECT_NE(error({{"cameras", {"front", "front"}}}).find("listed twice"), std::string::npos);
  EXPECT_EQ(error({{"extra_state", {"gripper_matrix"}}}),
            "rlbench options: extra_state: 'gripper_matrix' is not one of gripper_pose, "
            "joint_positions");
  EXPECT_EQ(error({{"state", "joint_positions"}, {"extra_state", {"gripper_pose", "gripper_pose"}}}),
            "rlbench options: extra_state: 'gripper_pose' is listed twice");
  EXPECT_EQ(error({{"extra_state", {"gripper_pose"}}}),
            "rlbench options: extra_state: 'gripper_pose' repeats columns of state: last0 (x, y, "
            "z / the joints would appear twice)");
  EXPECT_NE(error({{"state", "joint_positions"}, {"extra_state", {"joint_positions"}}})
                .find("repeats columns of state: joint_positions"),
            std::string::npos);
  EXPECT_NE(error({{"extra_state", "gripper_pose"}}).find("extra_state"), std::string::npos);
  {
    Result<RlbenchOptions> both = RlbenchOptions::FromJson(
        {{"state", "joint_positions"}, {"extra_state", {"gripper_pose"}}});
    ASSERT_TRUE(both.ok()) << both.status().ToString();
    EXPECT_EQ(both->ToJson()["extra_state"], json({"gripper_pose"}));
    EXPECT_EQ(RlbenchOptions::FromJson(both->ToJson())->ToJson(), both->ToJson());
  }
  EXPECT_NE(error({{"control_rate_hz", -1}}).find("control_rate_hz"), std::string::npos);
  EXPECT_NE(error({{"depth", "yes"}}).find("depth"), std::string::npos);
  EXPECT_NE(
      error({{"missing_frames", "skip"}}).find("missing_frames: 'skip' is not one of error, drop"),
      std::string::npos);
  EXPECT_EQ(RlbenchReaderRegistration().name, "rlbench");
}

TEST(RlbenchLayout, SniffAndMultiVariationOrder) {
  if (!fs::exists(kEpisode / "low_dim_obs.pkl"))
    GTEST_SKIP() << "shared RLBench sample not present";
  const ReaderRegistration reg = RlbenchReaderRegistration();
  EXPECT_TRUE(reg.sniff(kVariation.string()));
  EXPECT_TRUE(reg.sniff(kVariation.parent_path().string()));
  EXPECT_TRUE(reg.sniff(kEpisode.string()));
  EXPECT_FALSE(reg.sniff((kEpisode / "front_rgb").string()));
  EXPECT_FALSE(reg.sniff((kEpisode / "low_dim_obs.pkl").string()));
  EXPECT_FALSE(reg.sniff("/nonexistent/rlbench"));

  // <tmp>/reach_target/{variation0/episodes/{episode0,episode2,episode10}, variation1}: numeric
  // order, not lexicographic.
  TempDir tmp;
  const fs::path task = tmp.path() / "reach_target";
  fs::create_directories(task / "variation0/episodes");
  for (const char* e : {"episode10", "episode0", "episode2"}) {
    fs::create_directory_symlink(kEpisode, task / "variation0/episodes" / e);
  }
  fs::create_directory_symlink(kVariation, task / "variation1");
  fs::create_directories(task / "not_a_variation");
  EXPECT_TRUE(reg.sniff(task.string()));

  auto reader = MakeReader({{"cameras", {"front"}}});
  std::vector<RawItem> items = Items(*reader, task.string() + "/");
  std::vector<std::string> ids;
  for (const RawItem& item : items) ids.push_back(item.episode_hint);
  EXPECT_EQ(ids, (std::vector<std::string>{
                     "reach_target/variation0/episode0", "reach_target/variation0/episode2",
                     "reach_target/variation0/episode10", "reach_target/variation1/episode0"}));
  for (size_t i = 0; i < items.size(); ++i) EXPECT_EQ(items[i].ordinal, static_cast<int64_t>(i));

  // Decode concurrently, as ingest does; every episode equals the serial result.
  std::vector<std::future<Result<Episode>>> futures;
  for (const RawItem& item : items) {
    futures.push_back(std::async(std::launch::async, [&, item] { return reader->Decode(item); }));
  }
  Result<Episode> serial = reader->Decode(items[0]);
  ASSERT_TRUE(serial.ok()) << serial.status().ToString();
  for (size_t i = 0; i < futures.size(); ++i) {
    Result<Episode> ep = futures[i].get();
    ASSERT_TRUE(ep.ok()) << ep.status().ToString();
    EXPECT_EQ(ep->id, ids[i]);
    EXPECT_EQ(ep->state.values, serial->state.values);
    EXPECT_EQ(ep->cameras[0].depth_m, serial->cameras[0].depth_m);
  }

  Result<std::vector<std::string>> files = reader->InputFiles(task.string());
  ASSERT_TRUE(files.ok()) << files.status().ToString();
  EXPECT_TRUE(std::is_sorted(files->begin(), files->end()));
  EXPECT_EQ(std::count_if(
                files->begin(), files->end(),
                [](const std::string& f) { return fs::path(f).filename() == "low_dim_obs.pkl"; }),
            4);

  EXPECT_FALSE(reader->Open((task / "not_a_variation").string()).ok());
  RawItem failed = items[0];
  failed.read_status = DataLoss("framing");
  EXPECT_EQ(reader->Decode(failed).status().message(), "framing");
}

class BrokenEpisodeTest : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!fs::exists(kEpisode / "low_dim_obs.pkl"))
      GTEST_SKIP() << "shared RLBench sample not present";
    dir_ = CopyEpisode(tmp_);
  }
  Status Decode(const json& options = json::object()) {
    auto reader = MakeReader(options);
    Result<Episode> ep = DecodeOnly(*reader, dir_.string());
    return ep.ok() ? Status::Ok() : ep.status();
  }
  TempDir tmp_;
  fs::path dir_;
};

TEST_F(BrokenEpisodeTest, MissingDepthPng) {
  fs::remove(dir_ / "front_depth/12.png");
  Status st = Decode();
  EXPECT_EQ(st.code(), StatusCode::kNotFound);
  EXPECT_EQ(
      st.message(),
      "episode reach_target/variation0/episode0: step 12: low_dim_obs.pkl: front_depth/12.png "
      "is not in the folder (" +
          (dir_ / "front_depth/12.png").string() +
          "); 1 of the 70 "
          "listed steps lack a file (a partial copy?): set input.missing_frames: drop to leave "
          "such steps out");
  EXPECT_TRUE(Decode({{"depth", false}}).ok());  // depth not read: not needed
}

// A partial copy (PNGs of some observations absent): with missing_frames: drop those
// observations are left out; every kept step equals the complete episode's step of the same
// observation, the actions point to the next kept step, and the drop is counted.
TEST_F(BrokenEpisodeTest, PartialCopyDropsObservations) {
  auto full_reader = MakeReader({{"control_rate_hz", 20}});
  Result<Episode> full = DecodeOnly(*full_reader, dir_.string());
  ASSERT_TRUE(full.ok()) << full.status().ToString();
  fs::remove(dir_ / "front_depth/12.png");
  fs::remove(dir_ / "wrist_rgb/30.png");
  fs::remove(dir_ / "front_rgb/30.png");  // two files of one step: one step dropped
  fs::remove(dir_ / "overhead_rgb/69.png");
  auto reader = MakeReader({{"missing_frames", "drop"}, {"control_rate_hz", 20}});
  Result<std::vector<std::string>> files = reader->InputFiles(dir_.string());
  ASSERT_TRUE(files.ok()) << files.status().ToString();
  Result<Episode> ep = DecodeOnly(*reader, dir_.string());
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  std::vector<int64_t> kept;
  for (int64_t i = 0; i < 70; ++i) {
    if (i != 12 && i != 30 && i != 69) kept.push_back(i);
  }
  ASSERT_EQ(ep->num_steps(), static_cast<int64_t>(kept.size()));
  for (size_t k = 0; k < kept.size(); ++k) {
    SCOPED_TRACE("observation " + std::to_string(kept[k]));
    const int64_t i = kept[k];
    EXPECT_DOUBLE_EQ(ep->timestamps_s[k], i / 20.0);
    for (int64_t c = 0; c < ep->state.cols(); ++c)
      EXPECT_EQ(ep->state.at(k, c), full->state.at(i, c));
    const int64_t next = k + 1 < kept.size() ? kept[k + 1] : i;
    for (int c = 0; c < 3; ++c) {
      EXPECT_EQ(ep->action.at(k, c), full->state.at(next, c) - full->state.at(i, c));
    }
    EXPECT_EQ(ep->action.at(k, 6), full->state.at(next, 6));
    for (size_t cam = 0; cam < ep->cameras.size(); ++cam) {
      EXPECT_EQ(ep->cameras[cam].rgb[k], full->cameras[cam].rgb[i]);
      EXPECT_EQ(ep->cameras[cam].depth_m[k], full->cameras[cam].depth_m[i]);
      EXPECT_EQ(ep->cameras[cam].world_from_camera[k], full->cameras[cam].world_from_camera[i]);
    }
  }
  EXPECT_EQ(reader->Counts(),
            (json{{"missing_frames_dropped", 3}, {"episodes_with_missing_frames", 1}}));
  // The default names the first absent file and how many steps lack one.
  EXPECT_NE(Decode().message().find("step 12: low_dim_obs.pkl: front_depth/12.png is not in the "
                                    "folder"),
            std::string::npos);
  EXPECT_NE(Decode().message().find("3 of the 70 listed steps lack a file"), std::string::npos);
  // An extra PNG is still a disagreement, absent files notwithstanding.
  fs::copy_file(dir_ / "overhead_rgb/0.png", dir_ / "overhead_rgb/70.png");
  EXPECT_EQ(Decode({{"missing_frames", "drop"}}).message(),
            "episode reach_target/variation0/episode0: overhead_rgb: 70 PNGs for 70 observations "
            "in low_dim_obs.pkl (1 of them absent)");
}

TEST_F(BrokenEpisodeTest, ForbiddenGlobalInPickle) {
  std::string pkl = ReadFile(dir_ / "low_dim_obs.pkl");
  const std::string demo = "crlbench.demo\nDemo\n";
  ASSERT_EQ(pkl.compare(2, demo.size(), demo), 0);
  pkl.replace(2, demo.size(), "cposix\nsystem\n");
  WriteFile(dir_ / "low_dim_obs.pkl", pkl);
  Status st = Decode();
  EXPECT_EQ(st.code(), StatusCode::kInvalidData);
  EXPECT_EQ(st.message(),
            "episode reach_target/variation0/episode0: low_dim_obs.pkl: pickle byte 2: "
            "forbidden pickle global 'posix.system'");
}

TEST_F(BrokenEpisodeTest, CorruptedAndTruncatedPngs) {
  std::string png = ReadFile(dir_ / "front_depth/5.png");
  for (size_t i = 100; i < 400; ++i) png[i] = static_cast<char>(i * 7);
  WriteFile(dir_ / "front_depth/5.png", png);
  Status st = Decode();
  EXPECT_EQ(st.code(), StatusCode::kDataLoss);
  EXPECT_EQ(
      st.message(),
      "episode reach_target/variation0/episode0: step 5: front_depth/5.png: image decode failed "
      "(not a readable PNG/JPEG/TIFF)");

  fs::copy_file(kEpisode / "front_depth/5.png", dir_ / "front_depth/5.png",
                fs::copy_options::overwrite_existing);
  png = ReadFile(dir_ / "wrist_rgb/7.png");
  WriteFile(dir_ / "wrist_rgb/7.png", png.substr(0, png.size() / 2));
  st = Decode();
  EXPECT_EQ(st.message(),
            "episode reach_target/variation0/episode0: step 7: wrist_rgb/7.png: PNG is "
            "truncated (no IEND)");
  WriteFile(dir_ / "wrist_rgb/7.png", "GIF89a");
  EXPECT_EQ(Decode().message(),
            "episode reach_target/variation0/episode0: step 7: wrist_rgb/7.png: not a PNG file");
}

TEST_F(BrokenEpisodeTest, PngCountDiffersFromObservations) {
  fs::copy_file(dir_ / "overhead_rgb/0.png", dir_ / "overhead_rgb/70.png");
  EXPECT_EQ(Decode().message(),
            "episode reach_target/variation0/episode0: overhead_rgb: 71 PNGs for 70 "
            "observations in low_dim_obs.pkl");
}

TEST_F(BrokenEpisodeTest, MissingMiscKey) {
  // Renaming the key (same length, so the pickle stays well-formed) removes it from every step.
  std::string pkl = ReadFile(dir_ / "low_dim_obs.pkl");
  for (size_t at = pkl.find("left_shoulder_camera_far"); at != std::string::npos;
       at = pkl.find("left_shoulder_camera_far", at)) {
    pkl.replace(at, 24, "left_shoulder_camera_fur");
  }
  WriteFile(dir_ / "low_dim_obs.pkl", pkl);
  EXPECT_EQ(Decode().message(),
            "episode reach_target/variation0/episode0: step 0: low_dim_obs.pkl: misc: "
            "'left_shoulder_camera_far': missing");
  EXPECT_TRUE(Decode({{"cameras", {"front"}}}).ok());
}

// ingest.derive_actions in next_absolute mode (pipeline/post_read.h) from the RLBench state
// reproduces the reader's own LaST0 action, computed independently: both conventions agree.
TEST(RlbenchDerivedActions, NextAbsoluteFromTheStateEqualsTheReadersAction) {
  if (!fs::exists(kEpisode)) GTEST_SKIP() << "RLBench sample not found at " << kEpisode;
  auto reader = MakeReader(json{{"cameras", json::array()}, {"depth", false}});
  Result<Episode> ep = DecodeOnly(*reader, kEpisode.string());
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  Episode derived = *ep;
  derived.action = NamedMatrix();
  Result<DeriveActionsOptions> o = DeriveActionsOptions::FromJson(
      {{"rotation_action", "next_absolute"}, {"gripper", "gripper_open"}}, "derive_actions");
  ASSERT_TRUE(o.ok()) << o.status().ToString();
  ASSERT_TRUE(DeriveActions(*o, &derived).ok());
  EXPECT_EQ(derived.action.names, ep->action.names);
  ASSERT_EQ(derived.action.values.size(), ep->action.values.size());
  for (int64_t t = 0; t < ep->action.rows; ++t) {
    for (int64_t c = 0; c < ep->action.cols(); ++c) {
      EXPECT_NEAR(derived.action.at(t, c), ep->action.at(t, c), 1e-12) << t << "," << c;
    }
  }
}

}  // namespace
}  // namespace lastcot
