#include "formats/hdf5/robomimic_reader.h"

#include <gtest/gtest.h>
#include <hdf5.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <future>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>

#include "formats/hdf5/hdf5_test_writer.h"
#include "pipeline/files.h"
#include "pipeline/image.h"
#include "pipeline/json_util.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

const fs::path kIsaac = fs::path(LASTCOT_SHARED_DATA) / "hdf5/isaaclab_indy7_reach/dataset.hdf5";
const fs::path kRobosuite = fs::path(LASTCOT_SHARED_DATA) / "hdf5/robosuite_v0_sawyer_lift/demo.hdf5";

fs::path TempDir() {
  fs::path d = fs::temp_directory_path() /
               ("lastcot_hdf5_test_" + std::to_string(getpid()) + "_" +
                ::testing::UnitTest::GetInstance()->current_test_info()->name());
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

// LIBERO as configs/libero.yaml reads it.
json LiberoOptions() {
  return json::parse(R"({
    "cameras": {"agentview": "obs/agentview_rgb", "wrist": "obs/eye_in_hand_rgb"},
    "state": [{"key": "obs/ee_pos", "names": ["x", "y", "z"]},
              {"key": "obs/ee_ori", "names": ["ax", "ay", "az"]},
              {"key": "obs/gripper_states", "names": ["finger_0", "finger_1"]}],
    "action": {"key": "actions", "names": ["dx", "dy", "dz", "dax", "day", "daz", "gripper"]},
    "gripper_open": {"key": "actions", "index": 6, "threshold": 0.0, "open_above": false},
    "control_rate_hz": 20
  })");
}

std::unique_ptr<EpisodeReader> MakeReader(const json& options) {
  Result<std::unique_ptr<EpisodeReader>> r = RobomimicReaderRegistration().create(options);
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

// Independent read of a whole dataset with the HDF5 C API, as doubles.
std::vector<double> ReadWithCApi(const fs::path& file, const std::string& path,
                                 std::vector<hsize_t>* dims = nullptr) {
  hid_t f = H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  EXPECT_GE(f, 0);
  hid_t d = H5Dopen2(f, path.c_str(), H5P_DEFAULT);
  EXPECT_GE(d, 0) << path;
  hid_t s = H5Dget_space(d);
  std::vector<hsize_t> dd(H5Sget_simple_extent_ndims(s));
  H5Sget_simple_extent_dims(s, dd.data(), nullptr);
  std::vector<double> v(H5Sget_simple_extent_npoints(s));
  if (!v.empty()) H5Dread(d, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, v.data());
  H5Sclose(s);
  H5Dclose(d);
  H5Fclose(f);
  if (dims) *dims = dd;
  return v;
}

void ExpectMatrix(const NamedMatrix& m, int64_t col0, const std::vector<double>& expected,
                  int64_t width, const std::string& what) {
  ASSERT_EQ(static_cast<int64_t>(expected.size()), m.rows * width) << what;
  for (int64_t t = 0; t < m.rows; ++t) {
    for (int64_t i = 0; i < width; ++i) {
      ASSERT_EQ(m.at(t, col0 + i), expected[t * width + i]) << what << " step " << t << " dim " << i;
    }
  }
}

// ---- options ----

TEST(RobomimicOptionsTest, DefaultsAndRoundTrip) {
  Result<RobomimicOptions> o = RobomimicOptions::FromJson(json::object());
  ASSERT_TRUE(o.ok());
  EXPECT_EQ(o->image_rotation, "rot180");
  EXPECT_EQ(o->action.key, "actions");
  EXPECT_FALSE(o->noop_filter);
  Result<RobomimicOptions> l = RobomimicOptions::FromJson(LiberoOptions());
  ASSERT_TRUE(l.ok()) << l.status().ToString();
  Result<RobomimicOptions> again = RobomimicOptions::FromJson(l->ToJson());
  ASSERT_TRUE(again.ok()) << again.status().ToString();
  EXPECT_EQ(again->ToJson(), l->ToJson());
}

TEST(RobomimicOptionsTest, BadOptionsAreNamed) {
  auto err = [](const json& j) { return RobomimicOptions::FromJson(j).status().message(); };
  EXPECT_NE(err({{"camera", json::object()}}).find("camera"), std::string::npos);
  EXPECT_NE(err({{"image_rotation", "rot90"}}).find("image_rotation"), std::string::npos);
  EXPECT_NE(err({{"state", "obs/ee_pos"}}).find("state"), std::string::npos);
  EXPECT_NE(err({{"gripper_open", {{"index", 6}}}}).find("gripper_open.key"), std::string::npos);
  EXPECT_NE(err({{"noop_filter", true}, {"action", ""}}).find("noop_filter"), std::string::npos);
  // A pose is a state entry's: on an action or joint-velocity entry it is an error naming the
  // option (its quaternion dataset used to be read for state entries only: an abort).
  const json pose = {{"key", "obs/eef_pos"}, {"quaternion", "obs/eef_quat"}, {"pose", "pos_quat_wxyz"}};
  EXPECT_NE(err({{"action", pose}}).find("action: pose and quaternion are for state entries"),
            std::string::npos);
  EXPECT_NE(err({{"joint_velocities", {{"key", "obs/m"}, {"pose", "matrix"}}}})
                .find("joint_velocities: pose and quaternion are for state entries"),
            std::string::npos);
}

// ---- synthetic LIBERO-layout files ----

class SyntheticLiberoTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = TempDir();
    file_ = h5test::MakeSyntheticLibero(2, 12);
    path_ = (dir_ / "synthetic_libero_demo.hdf5").string();
    ASSERT_TRUE(h5test::WriteLiberoFile(path_, file_).ok());
  }
  void TearDown() override { fs::remove_all(dir_); }

  fs::path dir_;
  h5test::LiberoFile file_;
  std::string path_;
};

TEST_F(SyntheticLiberoTest, SniffAcceptsOnlyRobomimicLayout) {
  ReaderRegistration reg = RobomimicReaderRegistration();
  EXPECT_TRUE(reg.sniff(path_));
  EXPECT_TRUE(reg.sniff(dir_.string()));  // a folder of such files
  std::ofstream(dir_ / "not.hdf5") << "plain text";
  EXPECT_TRUE(reg.sniff(path_));
  EXPECT_FALSE(reg.sniff((dir_ / "not.hdf5").string()));
  EXPECT_FALSE(reg.sniff((dir_ / "missing.hdf5").string()));
}

TEST_F(SyntheticLiberoTest, EveryValueRoundTrips) {
  auto reader = MakeReader(LiberoOptions());
  ASSERT_TRUE(reader);
  std::vector<RawItem> items = Items(*reader, path_);
  ASSERT_EQ(items.size(), 2u);
  for (int d = 0; d < 2; ++d) {
    const h5test::LiberoDemo& src = file_.demos.at(d);
    EXPECT_EQ(items[d].episode_hint, "synthetic_libero_demo/demo_" + std::to_string(d));
    Result<Episode> ep = reader->Decode(items[d]);
    ASSERT_TRUE(ep.ok()) << ep.status().ToString();
    EXPECT_EQ(ep->id, "synthetic_libero_demo/demo_" + std::to_string(d));
    EXPECT_EQ(ep->dataset, "synthetic_libero_demo");
    EXPECT_EQ(ep->instruction, file_.language);
    EXPECT_EQ(ep->provenance.reader, "robomimic");
    EXPECT_EQ(ep->provenance.record_index, d);
    EXPECT_FALSE(ep->success.has_value());
    ASSERT_EQ(ep->num_steps(), 12);
    EXPECT_DOUBLE_EQ(ep->control_rate_hz, 20.0);
    EXPECT_TRUE(ep->timestamps_synthetic);
    for (int t = 0; t < 12; ++t) EXPECT_DOUBLE_EQ(ep->timestamps_s[t], t / 20.0);
    EXPECT_EQ(ep->state.names, (std::vector<std::string>{"x", "y", "z", "ax", "ay", "az",
                                                          "finger_0", "finger_1"}));
    ExpectMatrix(ep->state, 0, src.ee_pos, 3, "ee_pos");
    ExpectMatrix(ep->state, 3, src.ee_ori, 3, "ee_ori");
    ExpectMatrix(ep->state, 6, src.gripper_states, 2, "gripper_states");
    EXPECT_EQ(ep->action.names.back(), "gripper");
    ExpectMatrix(ep->action, 0, src.actions, 7, "actions");
    ASSERT_EQ(ep->gripper_open.size(), 12u);
    for (int t = 0; t < 12; ++t) EXPECT_EQ(ep->gripper_open[t], t < 6 ? 1.0 : 0.0) << t;
    ASSERT_EQ(ep->cameras.size(), 2u);
    // std::map order: agentview, wrist.
    for (int cam = 0; cam < 2; ++cam) {
      const CameraStream& s = ep->cameras[cam];
      EXPECT_EQ(s.name, cam == 0 ? "agentview" : "wrist");
      EXPECT_EQ(s.source_key, cam == 0 ? "obs/agentview_rgb" : "obs/eye_in_hand_rgb");
      EXPECT_EQ(s.rgb_encoding, "png");
      EXPECT_EQ(s.width, 32);
      EXPECT_EQ(s.height, 32);
      ASSERT_EQ(s.rgb.size(), 12u);
      for (int t = 0; t < 12; ++t) {
        Result<cv::Mat> bgr = DecodeImage(s.rgb[t], cv::IMREAD_COLOR);
        ASSERT_TRUE(bgr.ok());
        ASSERT_EQ(bgr->cols, 32);
        ASSERT_EQ(bgr->rows, 32);
        for (int y = 0; y < 32; ++y) {
          for (int x = 0; x < 32; ++x) {
            const cv::Vec3b p = bgr->at<cv::Vec3b>(y, x);
            for (int c = 0; c < 3; ++c) {
              // Decoded (x, y) == stored (W-1-x, H-1-y); OpenCV gives BGR.
              ASSERT_EQ(p[2 - c], h5test::SyntheticPixel(d, cam, t, 31 - y, 31 - x, c))
                  << "demo " << d << " cam " << cam << " step " << t << " (" << x << ", " << y
                  << ") channel " << c;
            }
          }
        }
      }
    }
  }
}

TEST_F(SyntheticLiberoTest, FlipVerticalAndNoRotation) {
  for (const std::string mode : {"flip_vertical", "none"}) {
    json o = LiberoOptions();
    o["image_rotation"] = mode;
    auto reader = MakeReader(o);
    ASSERT_TRUE(reader);
    EXPECT_EQ(reader->EffectiveOptions()["image_rotation"], mode);
    std::vector<RawItem> items = Items(*reader, path_);
    Result<Episode> ep = reader->Decode(items[1]);
    ASSERT_TRUE(ep.ok()) << ep.status().ToString();
    Result<cv::Mat> bgr = DecodeImage(ep->cameras[1].rgb[5], cv::IMREAD_COLOR);
    ASSERT_TRUE(bgr.ok());
    for (int y = 0; y < 32; ++y)
      for (int x = 0; x < 32; ++x)
        for (int c = 0; c < 3; ++c) {
          const int sy = mode == "none" ? y : 31 - y;
          ASSERT_EQ(bgr->at<cv::Vec3b>(y, x)[2 - c], h5test::SyntheticPixel(1, 1, 5, sy, x, c))
              << mode;
        }
  }
}

TEST_F(SyntheticLiberoTest, MacrosImageConventionOpencvIsNeverFlipped) {
  // A file that says its images are stored upright ("opencv"): auto keeps them, an explicit
  // rot180 (the default) is an error naming the attribute, never a silently flipped image.
  h5test::LiberoFile upright = file_;
  upright.image_convention = "opencv";
  const std::string path = (dir_ / "upright.hdf5").string();
  ASSERT_TRUE(h5test::WriteLiberoFile(path, upright).ok());
  json o = LiberoOptions();
  auto rot = MakeReader(o);
  ASSERT_TRUE(rot);
  Result<Episode> bad = rot->Decode(Items(*rot, path)[0]);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().ToString().find("upright.hdf5: demo_0"), std::string::npos)
      << bad.status().ToString();
  EXPECT_NE(bad.status().ToString().find("macros_image_convention is \"opencv\""),
            std::string::npos);
  o["image_rotation"] = "auto";
  auto reader = MakeReader(o);
  ASSERT_TRUE(reader);
  for (const std::string& p : {path, path_}) {
    Result<Episode> ep = reader->Decode(Items(*reader, p)[1]);
    ASSERT_TRUE(ep.ok()) << ep.status().ToString();
    Result<cv::Mat> bgr = DecodeImage(ep->cameras[0].rgb[2], cv::IMREAD_COLOR);
    ASSERT_TRUE(bgr.ok());
    const bool opengl = p == path_;  // auto rotates only the "opengl" file
    for (int y = 0; y < 32; ++y)
      for (int x = 0; x < 32; ++x)
        ASSERT_EQ(bgr->at<cv::Vec3b>(y, x)[2],
                  h5test::SyntheticPixel(1, 0, 2, opengl ? 31 - y : y, opengl ? 31 - x : x, 0))
            << p;
  }
}

TEST_F(SyntheticLiberoTest, NoopFilterDropsOpenVlaNoops) {
  json o = LiberoOptions();
  o["noop_filter"] = true;
  auto reader = MakeReader(o);
  ASSERT_TRUE(reader);
  std::vector<RawItem> items = Items(*reader, path_);
  // Demo 0: steps 3, 4 are no-ops; step 6 has zero motion but changes the gripper: kept.
  Result<Episode> ep0 = reader->Decode(items[0]);
  ASSERT_TRUE(ep0.ok()) << ep0.status().ToString();
  const std::vector<int> kept0 = {0, 1, 2, 5, 6, 7, 8, 9, 10, 11};
  ASSERT_EQ(ep0->num_steps(), 10);
  for (size_t i = 0; i < kept0.size(); ++i) {
    const int t = kept0[i];
    EXPECT_DOUBLE_EQ(ep0->timestamps_s[i], t / 20.0);
    EXPECT_EQ(ep0->state.at(i, 0), file_.demos.at(0).ee_pos[t * 3]);
    EXPECT_EQ(ep0->action.at(i, 0), file_.demos.at(0).actions[t * 7]);
    EXPECT_EQ(ep0->gripper_open[i], t < 6 ? 1.0 : 0.0);
    Result<cv::Mat> bgr = DecodeImage(ep0->cameras[0].rgb[i], cv::IMREAD_COLOR);
    ASSERT_TRUE(bgr.ok());
    EXPECT_EQ(bgr->at<cv::Vec3b>(0, 0)[2], h5test::SyntheticPixel(0, 0, t, 31, 31, 0));
  }
  // Demo 1: the first step (no previous kept action) is a no-op by its motion alone.
  Result<Episode> ep1 = reader->Decode(items[1]);
  ASSERT_TRUE(ep1.ok());
  ASSERT_EQ(ep1->num_steps(), 11);
  EXPECT_DOUBLE_EQ(ep1->timestamps_s[0], 1 / 20.0);
  EXPECT_EQ(reader->EffectiveOptions()["noop_filter"]["threshold"], 1e-4);
  // The drop counts the ingest manifest records (demo 0: 2 steps, demo 1: 1 step).
  EXPECT_EQ(reader->Counts()["noop_steps_dropped"], 3);
  EXPECT_EQ(reader->Counts()["demos_with_noops_dropped"], 2);
}

TEST_F(SyntheticLiberoTest, DemosInNumericOrderAcrossFilesOfAFolder) {
  h5test::LiberoFile f = h5test::MakeSyntheticLibero(1, 4);
  f.demos[10] = f.demos[0];
  f.demos[2] = f.demos[0];
  ASSERT_TRUE(h5test::WriteLiberoFile((dir_ / "b_synthetic.hdf5").string(), f).ok());
  auto reader = MakeReader(LiberoOptions());
  std::vector<RawItem> items = Items(*reader, (dir_ / "b_synthetic.hdf5").string());
  ASSERT_EQ(items.size(), 3u);
  EXPECT_EQ(items[0].episode_hint, "b_synthetic/demo_0");
  EXPECT_EQ(items[1].episode_hint, "b_synthetic/demo_2");
  EXPECT_EQ(items[2].episode_hint, "b_synthetic/demo_10");
  // The folder: b_synthetic.hdf5 then synthetic_libero_demo.hdf5.
  std::vector<RawItem> all = Items(*reader, dir_.string());
  ASSERT_EQ(all.size(), 5u);
  EXPECT_EQ(all[3].episode_hint, "synthetic_libero_demo/demo_0");
  for (size_t i = 0; i < all.size(); ++i) EXPECT_EQ(all[i].ordinal, static_cast<int64_t>(i));
  Result<std::vector<std::string>> files = reader->InputFiles(dir_.string());
  ASSERT_TRUE(files.ok());
  EXPECT_EQ(files->size(), 2u);
}

TEST_F(SyntheticLiberoTest, ConcurrentDecodeMatchesSerial) {
  h5test::LiberoFile f = h5test::MakeSyntheticLibero(2, 12);
  for (int n = 2; n < 8; ++n) f.demos[n] = f.demos[n % 2];
  const std::string p = (dir_ / "many_synthetic.hdf5").string();
  ASSERT_TRUE(h5test::WriteLiberoFile(p, f).ok());
  auto reader = MakeReader(LiberoOptions());
  std::vector<RawItem> items = Items(*reader, p);
  ASSERT_EQ(items.size(), 8u);
  std::vector<std::future<Result<Episode>>> futures;
  for (const RawItem& item : items) {
    futures.push_back(std::async(std::launch::async, [&, item] { return reader->Decode(item); }));
  }
  for (size_t i = 0; i < items.size(); ++i) {
    Result<Episode> par = futures[i].get();
    Result<Episode> ser = reader->Decode(items[i]);
    ASSERT_TRUE(par.ok() && ser.ok());
    EXPECT_EQ(par->state.values, ser->state.values);
    EXPECT_EQ(par->cameras[0].rgb, ser->cameras[0].rgb);
    EXPECT_EQ(par->cameras[1].rgb, ser->cameras[1].rgb);
  }
}

// configs/libero.yaml's input mapping is accepted and reads the synthetic file (no-op filter on).
TEST_F(SyntheticLiberoTest, LiberoRecipeInputOptions) {
  Result<Json> recipe = LoadYamlFile(std::string(LASTCOT_SOURCE_DIR) + "/configs/libero.yaml");
  ASSERT_TRUE(recipe.ok()) << recipe.status().ToString();
  EXPECT_EQ((*recipe)["input"]["format"], "robomimic");
  auto reader = MakeReader((*recipe)["input"]);
  ASSERT_TRUE(reader);
  const Json eff = reader->EffectiveOptions();
  EXPECT_EQ(eff["image_rotation"], "rot180");
  EXPECT_EQ(eff["noop_filter"]["threshold"], 1e-4);
  std::vector<RawItem> items = Items(*reader, path_);
  ASSERT_EQ(items.size(), 2u);
  Result<Episode> ep = reader->Decode(items[0]);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->num_steps(), 10);
  EXPECT_EQ(ep->state.cols(), 8);
  EXPECT_EQ(ep->action.cols(), 7);
  EXPECT_EQ(ep->cameras.size(), 2u);
  EXPECT_EQ(ep->instruction, file_.language);
}

// The whole LIBERO recipe end to end on the synthetic file, with the random-weight visual
// fixture instead of Janus-Pro-1B: [z^v, z^s] samples, LaST0's black-image padding latents.
TEST_F(SyntheticLiberoTest, LiberoRecipeEndToEndWithVisualLatents) {
  const std::string bin = std::string(LASTCOT_BINARY_DIR) + "/tools/";
  if (!fs::exists(bin + "lastcot-run") || !fs::exists(bin + "lastcot-encode")) {
    GTEST_SKIP() << "lastcot-run / lastcot-encode not built";
  }
  const std::string ws = (dir_ / "ws").string(), log = (dir_ / "log.txt").string();
  const std::string cmd = bin + "lastcot-run " + LASTCOT_SOURCE_DIR + "/configs/libero.yaml" +
                          " --workspace " + ws + " --input " + path_ +
                          " --set encode.visual.model=" + LASTCOT_SOURCE_DIR +
                          "/tests/data/encoders/tiny_random_siglip_aligner.pt"
                          " --set encode.visual.dim=128 --set assemble.action.chunk=4 2> " + log;
  const int rc = std::system(cmd.c_str());
  Result<std::string> text = ReadFileToString(log);
  ASSERT_EQ(rc, 0) << (text.ok() ? *text : std::string());
  Result<Json> a = LoadJsonFile(ws + "/assemble/manifest.json");
  ASSERT_TRUE(a.ok());
  EXPECT_EQ((*a)["schema"]["modality_order"], Json::array({"visual", "state"}));
  EXPECT_EQ((*a)["schema"]["latents"]["visual"]["shape"], Json::array({4, 128}));
  EXPECT_EQ((*a)["schema"]["latents"]["visual"]["camera"], "agentview");
  // Stride policy: every step kept by the no-op filter is a sample and a visual target.
  Result<Json> in = LoadJsonFile(ws + "/ingest/manifest.json");
  ASSERT_TRUE(in.ok());
  const int64_t steps = (*in)["counts"]["steps"].get<int64_t>();
  EXPECT_LT(steps, 24) << "the synthetic file has no-op steps to drop";
  EXPECT_EQ((*a)["counts"]["samples"], steps);
  Result<Json> e = LoadJsonFile(ws + "/encode/manifest.json");
  ASSERT_TRUE(e.ok());
  EXPECT_EQ((*e)["counts"]["visual"]["computed"], steps);
}

// Datasets of every type the reader accepts: float16/32/64, ints, bool enums, zero-width.
TEST(SyntheticHdf5TypesTest, Float16IntsBoolsZeroWidthAndSuccess) {
  const fs::path dir = TempDir();
  const std::string p = (dir / "types_synthetic.h5").string();
  {
    H5::H5File h(p, H5F_ACC_TRUNC);
    H5::Group data = h.createGroup("data");
    H5::Group g = data.createGroup("demo_0");
    h5test::WriteBoolAttr(g, "success", true);
    H5::Group obs = g.createGroup("obs");
    h5test::WriteNumbers(g, "actions", {3, 2}, {0.5, -1.25, 2, 3, 4.5, 1024}, h5test::Float16Type());
    h5test::WriteNumbers(obs, "f32", {3}, {0.1, 0.2, 0.3}, H5::PredType::IEEE_F32LE);
    h5test::WriteNumbers(obs, "i32", {3, 1}, {-7, 0, 100000}, H5::PredType::STD_I32BE);
    h5test::WriteNumbers(obs, "u16", {3, 2}, {1, 2, 3, 4, 5, 65535}, H5::PredType::STD_U16LE);
    h5test::WriteBools(obs, "flag", {3}, {1, 0, 1});
    h5test::WriteNumbers(obs, "empty", {3, 0}, {});
  }
  auto reader = MakeReader(json::parse(R"({
    "state": ["obs/f32", "obs/i32", "obs/empty", "obs/u16", "obs/flag"],
    "gripper_open": {"key": "obs/flag", "index": 0, "threshold": 0.5, "open_above": true}})"));
  std::vector<RawItem> items = Items(*reader, p);
  ASSERT_EQ(items.size(), 1u);
  Result<Episode> ep = reader->Decode(items[0]);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->id, "types_synthetic/demo_0");
  EXPECT_EQ(ep->success, std::optional<bool>(true));
  EXPECT_EQ(ep->instruction, "");
  EXPECT_EQ(ep->action.values, (std::vector<double>{0.5, -1.25, 2, 3, 4.5, 1024}));
  EXPECT_EQ(ep->state.names, (std::vector<std::string>{"f32_0", "i32_0", "u16_0", "u16_1",
                                                       "flag_0"}));
  EXPECT_EQ(ep->state.at(1, 0), static_cast<double>(0.2f));
  EXPECT_EQ(ep->state.at(0, 1), -7);
  EXPECT_EQ(ep->state.at(2, 1), 100000);
  EXPECT_EQ(ep->state.at(2, 3), 65535);
  EXPECT_EQ(ep->state.at(1, 4), 0);
  EXPECT_EQ(ep->state.at(2, 4), 1);
  EXPECT_EQ(ep->gripper_open, (std::vector<double>{1, 0, 1}));
  fs::remove_all(dir);
}

// ---- bad input ----

TEST(SyntheticBadInputTest, MissingWrongRankWrongLengthFailOnlyThatDemo) {
  const fs::path dir = TempDir();
  const std::string p = (dir / "bad_synthetic.hdf5").string();
  ASSERT_TRUE(h5test::WriteLiberoFile(p, h5test::MakeSyntheticLibero(4, 5)).ok());
  {
    H5::H5File h(p, H5F_ACC_RDWR);
    H5::Group d1 = h.openGroup("data/demo_1");
    d1.unlink("obs/ee_pos");
    H5::Group d2 = h.openGroup("data/demo_2");
    d2.unlink("obs/ee_ori");
    H5::Group o2 = d2.openGroup("obs");
    // (T, 2, 3) flattens to 6 values per step; the recipe names 3.
    h5test::WriteNumbers(o2, "ee_ori", {5, 2, 3}, std::vector<double>(30, 0.0));
    H5::Group d3 = h.openGroup("data/demo_3");
    d3.unlink("actions");
    h5test::WriteNumbers(d3, "actions", {4, 7}, std::vector<double>(28, 0.0));
  }
  auto reader = MakeReader(LiberoOptions());
  std::vector<RawItem> items = Items(*reader, p);
  ASSERT_EQ(items.size(), 4u);
  EXPECT_TRUE(reader->Decode(items[0]).ok());
  auto message = [&](int i) {
    Result<Episode> ep = reader->Decode(items[i]);
    EXPECT_FALSE(ep.ok()) << i;
    return ep.ok() ? std::string() : ep.status().message();
  };
  const std::string m1 = message(1), m2 = message(2), m3 = message(3);
  for (const std::string* m : {&m1, &m2, &m3}) {
    EXPECT_NE(m->find("bad_synthetic.hdf5"), std::string::npos) << *m;
  }
  EXPECT_NE(m1.find("demo_1: obs/ee_pos: missing"), std::string::npos) << m1;
  EXPECT_NE(m2.find("demo_2: obs/ee_ori: has 6 values per step, the recipe names 3"),
            std::string::npos) << m2;
  EXPECT_NE(m3.find("demo_3: actions: has 4 steps"), std::string::npos) << m3;
  // A camera with the wrong rank.
  json o = LiberoOptions();
  o["cameras"]["agentview"] = "obs/ee_pos";
  auto cam_reader = MakeReader(o);
  Result<Episode> bad_cam = cam_reader->Decode(items[0]);
  ASSERT_FALSE(bad_cam.ok());
  EXPECT_NE(bad_cam.status().message().find("demo_0: obs/ee_pos: rank 2"), std::string::npos)
      << bad_cam.status().message();
  fs::remove_all(dir);
}

TEST(SyntheticBadInputTest, TruncatedAndNonHdf5FilesAreFatalNamingTheFile) {
  const fs::path dir = TempDir();
  const std::string good = (dir / "good_synthetic.hdf5").string();
  ASSERT_TRUE(h5test::WriteLiberoFile(good, h5test::MakeSyntheticLibero(2, 12)).ok());
  std::string bytes;
  {
    std::ifstream in(good, std::ios::binary);
    bytes.assign(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  }
  const std::string truncated = (dir / "truncated.hdf5").string();
  std::ofstream(truncated, std::ios::binary) << bytes.substr(0, bytes.size() / 3);
  const std::string text = (dir / "text.hdf5").string();
  std::ofstream(text) << "not hdf5 at all";
  auto reader = MakeReader(LiberoOptions());
  for (const std::string& p : {truncated, text}) {
    Result<std::unique_ptr<ItemCursor>> c = reader->Open(p);
    ASSERT_FALSE(c.ok()) << p;
    EXPECT_NE(c.status().message().find(p), std::string::npos) << c.status().message();
  }
  EXPECT_FALSE(reader->Open((dir / "absent.hdf5").string()).ok());
  fs::remove_all(dir);
}

// ---- real files from ../shared/data ----

TEST(RealHdf5Test, IsaacLabIndy7Reach) {
  if (!fs::exists(kIsaac)) GTEST_SKIP() << kIsaac << " absent";
  auto reader = MakeReader(json::parse(R"({
    "state": ["obs/eef_pos", "obs/eef_quat", "obs/joint_pos"],
    "joint_velocities": "obs/joint_vel", "control_rate_hz": 30})"));
  std::vector<RawItem> items = Items(*reader, kIsaac.string());
  ASSERT_EQ(items.size(), 100u);
  for (int i = 0; i < 100; ++i) EXPECT_EQ(items[i].episode_hint, "dataset/demo_" + std::to_string(i));
  Result<Episode> ep = reader->Decode(items[10]);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->num_steps(), 86);  // demo_10@num_samples
  EXPECT_EQ(ep->success, std::optional<bool>(true));
  EXPECT_EQ(ep->state.cols(), 13);
  EXPECT_EQ(ep->state.names[3], "eef_quat_0");
  EXPECT_EQ(ep->state.at(0, 0), 0.20069511234760284);
  EXPECT_EQ(ep->state.at(5, 5), -0.9999973177909851);
  EXPECT_EQ(ep->action.at(3, 1), 0.026166439056396484);
  for (int n : {0, 10, 57, 99}) {
    Result<Episode> e = reader->Decode(items[n]);
    ASSERT_TRUE(e.ok()) << e.status().ToString();
    const std::string demo = "/data/demo_" + std::to_string(n);
    ExpectMatrix(e->state, 0, ReadWithCApi(kIsaac, demo + "/obs/eef_pos"), 3, "eef_pos");
    ExpectMatrix(e->state, 3, ReadWithCApi(kIsaac, demo + "/obs/eef_quat"), 4, "eef_quat");
    ExpectMatrix(e->state, 7, ReadWithCApi(kIsaac, demo + "/obs/joint_pos"), 6, "joint_pos");
    ExpectMatrix(e->action, 0, ReadWithCApi(kIsaac, demo + "/actions"), 6, "actions");
    ExpectMatrix(e->joint_velocities, 0, ReadWithCApi(kIsaac, demo + "/obs/joint_vel"), 6, "jv");
  }
}

TEST(RealHdf5Test, RobosuiteV0SawyerLiftWithZeroWidthDatasets) {
  if (!fs::exists(kRobosuite)) GTEST_SKIP() << kRobosuite << " absent";
  auto reader = MakeReader(json::parse(R"({
    "state": ["states", "left_dpos", "right_dpos", "left_dquat", "right_dquat"],
    "action": "", "joint_velocities": "joint_velocities",
    "gripper_open": {"key": "gripper_actuations", "index": 0, "threshold": -0.5}})"));
  std::vector<RawItem> items = Items(*reader, kRobosuite.string());
  ASSERT_EQ(items.size(), 2u);
  EXPECT_EQ(items[0].episode_hint, "demo/demo_1");
  EXPECT_EQ(items[1].episode_hint, "demo/demo_2");
  for (int i = 0; i < 2; ++i) {
    Result<Episode> ep = reader->Decode(items[i]);
    ASSERT_TRUE(ep.ok()) << ep.status().ToString();
    const std::string demo = "/data/demo_" + std::to_string(i + 1);
    std::vector<hsize_t> dims;
    std::vector<double> states = ReadWithCApi(kRobosuite, demo + "/states", &dims);
    ASSERT_EQ(ep->num_steps(), static_cast<int64_t>(dims[0]));  // no @num_samples: from data
    EXPECT_EQ(ep->state.cols(), 34 + 0 + 3 + 0 + 4);
    EXPECT_TRUE(ep->action.empty());
    ExpectMatrix(ep->state, 0, states, 34, "states");
    ExpectMatrix(ep->state, 34, ReadWithCApi(kRobosuite, demo + "/right_dpos"), 3, "right_dpos");
    ExpectMatrix(ep->state, 37, ReadWithCApi(kRobosuite, demo + "/right_dquat"), 4, "right_dq");
    ExpectMatrix(ep->joint_velocities, 0, ReadWithCApi(kRobosuite, demo + "/joint_velocities"),
                 7, "jv");
    std::vector<double> g = ReadWithCApi(kRobosuite, demo + "/gripper_actuations");
    for (size_t t = 0; t < g.size(); ++t) ASSERT_EQ(ep->gripper_open[t], g[t] < -0.5 ? 1.0 : 0.0);
  }
  Result<Episode> ep2 = reader->Decode(items[1]);
  EXPECT_EQ(ep2->num_steps(), 837);
  EXPECT_EQ(ep2->state.at(0, 0), 0.01);
  EXPECT_EQ(ep2->joint_velocities.at(7, 6), 0.32149975406640596);
}


// ---- files written by h5py (gzip-compressed, as RoboHive and Isaac Lab write them) ----

// Runs /usr/bin/python3 with `script`; the tests skip when h5py is not installed.
bool HaveH5py() {
  return std::system("/usr/bin/python3 -c 'import h5py, numpy' >/dev/null 2>&1") == 0;
}
void RunPython(const fs::path& dir, const std::string& script) {
  const fs::path py = dir / "write.py";
  std::ofstream(py) << script;
  const std::string cmd = "/usr/bin/python3 " + py.string();
  ASSERT_EQ(std::system(cmd.c_str()), 0) << script;
}

// Rotation helpers for the hand computations below (R = Rz(yaw) Ry(pitch) Rx(roll), written out).
constexpr char kPyRotations[] = R"(
import h5py, numpy as np
def rot(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.array([[cy*cp, cy*sp*sr - sy*cr, cy*sp*cr + sy*sr],
                     [sy*cp, sy*sp*sr + cy*cr, sy*sp*cr - cy*sr],
                     [-sp, cp*sr, cp*cr]])
def quat_wxyz(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = [f(a / 2) for a in (roll, pitch, yaw) for f in (np.cos, np.sin)]
    return [cy*cp*cr + sy*sp*sr, cy*cp*sr - sy*sp*cr, cy*sp*cr + sy*cp*sr, sy*cp*cr - cy*sp*sr]
)";

// (roll, pitch, yaw) per step: in range, a negative pitch and yaw (wrapped to [0, 2 pi)).
const double kAngles[3][3] = {{0.1, 0.2, 0.3}, {-0.5, -0.25, 1.0}, {2.0, 0.4, -2.5}};

TEST(H5pyFilesTest, IsaacLabMimicEefPoseMatrixBecomesLast0State) {
  if (!HaveH5py()) GTEST_SKIP() << "/usr/bin/python3 with h5py and numpy is not installed";
  const fs::path dir = TempDir();
  const fs::path file = dir / "mimic.hdf5";
  RunPython(dir, std::string(kPyRotations) + R"(
angles = [(0.1, 0.2, 0.3), (-0.5, -0.25, 1.0), (2.0, 0.4, -2.5)]
T = np.zeros((3, 4, 4), np.float32)
for t, (r, p, y) in enumerate(angles):
    T[t, :3, :3] = rot(r, p, y)
    T[t, :3, 3] = [0.1 * t, 0.2, -0.3 * t]
    T[t, 3, 3] = 1
with h5py.File(')" + file.string() + R"(', 'w') as f:
    d = f.create_group('data/demo_0')
    d.attrs['num_samples'] = 3
    d.create_dataset('obs/datagen_info/eef_pose/franka', data=T, compression='gzip')
    d.create_dataset('actions', data=np.zeros((3, 7), np.float32), compression='gzip')
)");
  auto reader = MakeReader(json::parse(
      R"({"state": [{"key": "obs/datagen_info/eef_pose/franka", "pose": "matrix"}]})"));
  std::vector<RawItem> items = Items(*reader, file.string());
  ASSERT_EQ(items.size(), 1u);
  Result<Episode> ep = reader->Decode(items[0]);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->state.names,
            (std::vector<std::string>{"franka_x", "franka_y", "franka_z", "franka_euler_x",
                                      "franka_euler_y", "franka_euler_z"}));
  for (int t = 0; t < 3; ++t) {
    EXPECT_NEAR(ep->state.at(t, 0), 0.1 * t, 1e-6);
    EXPECT_NEAR(ep->state.at(t, 1), 0.2, 1e-6);
    EXPECT_NEAR(ep->state.at(t, 2), -0.3 * t, 1e-6);
    for (int c = 0; c < 3; ++c) {
      const double want = kAngles[t][c] < 0 ? kAngles[t][c] + 2 * M_PI : kAngles[t][c];
      EXPECT_NEAR(ep->state.at(t, 3 + c), want, 1e-6) << "step " << t << " angle " << c;
    }
  }
  // Without `pose:` the (T, 4, 4) dataset is flattened to 16 columns, as documented.
  auto flat = MakeReader(json::parse(R"({"state": ["obs/datagen_info/eef_pose/franka"]})"));
  ep = flat->Decode(items[0]);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  ASSERT_EQ(ep->state.cols(), 16);
  EXPECT_EQ(ep->state.names[15], "franka_15");
  EXPECT_EQ(ep->state.at(1, 15), 1.0);
  // A pose layout that does not fit the dataset fails the demo, naming both.
  auto wrong = MakeReader(json::parse(
      R"({"state": [{"key": "obs/datagen_info/eef_pose/franka", "pose": "pos_quat_wxyz"}]})"));
  Result<Episode> bad = wrong->Decode(items[0]);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("has 16 values per step (3x4x4), pose pos_quat_wxyz needs 7"),
            std::string::npos) << bad.status().message();
  fs::remove_all(dir);
}

TEST(H5pyFilesTest, PositionAndQuaternionInBothOrders) {
  if (!HaveH5py()) GTEST_SKIP() << "/usr/bin/python3 with h5py and numpy is not installed";
  const fs::path dir = TempDir();
  const fs::path file = dir / "quat.hdf5";
  RunPython(dir, std::string(kPyRotations) + R"(
angles = [(0.1, 0.2, 0.3), (-0.5, -0.25, 1.0), (2.0, 0.4, -2.5)]
pos = np.array([[0.1 * t, 0.2, -0.3 * t] for t in range(3)])
wxyz = np.array([quat_wxyz(*a) for a in angles])
xyzw = wxyz[:, [1, 2, 3, 0]]
with h5py.File(')" + file.string() + R"(', 'w') as f:
    d = f.create_group('data/demo_0')
    d.create_dataset('obs/eef_pos', data=pos, compression='gzip')
    d.create_dataset('obs/eef_quat', data=wxyz, compression='gzip')     # Isaac Lab: w first
    d.create_dataset('obs/pose_xyzw', data=np.hstack([pos, xyzw]), compression='gzip')
    d.create_dataset('actions', data=np.zeros((3, 7)), compression='gzip')
)");
  auto reader = MakeReader(json::parse(R"({"state": [
      {"key": "obs/eef_pos", "quaternion": "obs/eef_quat", "pose": "pos_quat_wxyz"},
      {"key": "obs/pose_xyzw", "pose": "pos_quat_xyzw",
       "names": ["x", "y", "z", "euler_x", "euler_y", "euler_z"]}]})"));
  std::vector<RawItem> items = Items(*reader, file.string());
  ASSERT_EQ(items.size(), 1u);
  Result<Episode> ep = reader->Decode(items[0]);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  ASSERT_EQ(ep->state.cols(), 12);
  EXPECT_EQ(ep->state.names[3], "eef_pos_euler_x");
  EXPECT_EQ(ep->state.names[9], "euler_x");
  for (int t = 0; t < 3; ++t) {
    for (int half : {0, 6}) {
      EXPECT_NEAR(ep->state.at(t, half + 0), 0.1 * t, 1e-12);
      EXPECT_NEAR(ep->state.at(t, half + 2), -0.3 * t, 1e-12);
      for (int c = 0; c < 3; ++c) {
        const double want = kAngles[t][c] < 0 ? kAngles[t][c] + 2 * M_PI : kAngles[t][c];
        EXPECT_NEAR(ep->state.at(t, half + 3 + c), want, 1e-12) << "step " << t << " col " << half;
      }
    }
  }
  // The effective options keep the pose fields, so feeding them back reads the same.
  Result<RobomimicOptions> again = RobomimicOptions::FromJson(reader->EffectiveOptions());
  ASSERT_TRUE(again.ok()) << again.status().ToString();
  EXPECT_EQ(again->ToJson(), reader->EffectiveOptions());
  fs::remove_all(dir);
}

TEST(H5pyFilesTest, GzipRoboHiveStyleNanLastActionReachesIngestUnrejected) {
  // The reader only checks structure: the NaN is left for ingest, which drops it when
  // ingest.drop_trailing_nonfinite is set (stages/ingest/ingest_stage_test.cc).
  if (!HaveH5py()) GTEST_SKIP() << "/usr/bin/python3 with h5py and numpy is not installed";
  const fs::path dir = TempDir();
  const fs::path file = dir / "trace.hdf5";
  RunPython(dir, R"(
import h5py, numpy as np
a = np.arange(50 * 4, dtype=np.float64).reshape(50, 4) / 100
a[-1] = np.nan
with h5py.File(')" + file.string() + R"(', 'w') as f:
    d = f.create_group('data/demo_0')
    d.create_dataset('actions', data=a, compression='gzip', compression_opts=9, chunks=(8, 4))
    d.create_dataset('obs/qp', data=np.ones((50, 3)), compression='gzip')
)");
  auto reader = MakeReader(json::parse(R"({"state": ["obs/qp"]})"));
  std::vector<RawItem> items = Items(*reader, file.string());
  Result<Episode> ep = reader->Decode(items[0]);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->num_steps(), 50);
  EXPECT_EQ(ep->action.at(48, 3), 1.95);  // gzip-filtered chunks read back exactly
  EXPECT_TRUE(std::isnan(ep->action.at(49, 0)));
  Status v = ep->Validate();
  ASSERT_FALSE(v.ok());
  EXPECT_NE(v.message().find("step 49: action[actions_0] is not finite"), std::string::npos)
      << v.message();
  fs::remove_all(dir);
}

}  // namespace
}  // namespace lastcot
