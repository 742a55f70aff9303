// Tests of the teleop HDF5 reader. Real ALOHA and RoboMIND files are not available here: the
// files are synthetic, written with the HDF5 C++ API in exactly those recorders' layouts
// (ALOHA's record_episodes.py, raw and compress=True; RoboMIND's trajectory.hdf5 with vlen JPEG
// and 16-bit PNG depth), and every value is checked to round-trip.
#include "formats/hdf5/teleop_reader.h"

#include <gtest/gtest.h>

#include <H5Cpp.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "formats/hdf5/hdf5_test_writer.h"
#include "pipeline/image.h"
#include "pipeline/json_util.h"
#ifdef LASTCOT_HAVE_KINEMATICS
#include "formats/urdf/kinematics.h"
#endif

namespace lastcot {
namespace {

namespace fs = std::filesystem;
using namespace h5test;

fs::path TempDir(const std::string& name) {
  fs::path p = fs::temp_directory_path() /
               ("lastcot_teleop_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(p);
  fs::create_directories(p);
  return p;
}

uint8_t Pixel(int ep, int cam, int64_t t, int y, int x, int c) {
  return static_cast<uint8_t>((t * 9 + y * 4 + x * 3 + c * 60 + cam * 90 + ep * 13) % 256);
}
double Qpos(int ep, int64_t t, int j) { return 0.01 * t * (j % 3 - 1) + 0.1 * j + ep; }
double Qvel(int ep, int64_t t, int j) { return 0.5 * std::sin(0.1 * t + j) + ep; }
double Act(int ep, int64_t t, int j) { return Qpos(ep, t + 1, j); }

// A JPEG of camera `cam` at step t, encoded from the RGB pattern as a standard JPEG (OpenCV gets
// BGR, so the file decodes to the RGB pattern).
std::string Jpeg(int ep, int cam, int64_t t, int h, int w) {
  cv::Mat bgr(h, w, CV_8UC3);
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      for (int c = 0; c < 3; ++c) bgr.at<cv::Vec3b>(y, x)[2 - c] = Pixel(ep, cam, t, y, x, c);
    }
  }
  std::vector<uchar> out;
  cv::imencode(".jpg", bgr, out, {cv::IMWRITE_JPEG_QUALITY, 90});
  return std::string(out.begin(), out.end());
}

constexpr int kH = 12, kW = 16, kJoints = 14;
const std::vector<std::string> kAlohaCams = {"cam_high", "cam_left_wrist", "cam_right_wrist"};

// ALOHA record_episodes.py layout: root@sim, @compress; observations/{qpos, qvel, effort},
// observations/images/<cam>; action; with compress, (T, padded) JPEG rows and compress_len.
void WriteAloha(const fs::path& path, int ep, int64_t steps, bool compress,
                int64_t qpos_rows = -1) {
  H5::H5File f(path.string(), H5F_ACC_TRUNC);
  WriteBoolAttr(f, "sim", false);
  WriteBoolAttr(f, "compress", compress);
  H5::Group obs = MakeGroups(f, "observations");
  H5::Group images = MakeGroups(f, "observations/images");
  const int64_t qrows = qpos_rows < 0 ? steps : qpos_rows;
  std::vector<double> qpos, qvel, effort, action;
  for (int64_t t = 0; t < steps; ++t) {
    for (int j = 0; j < kJoints; ++j) {
      if (t < qrows) qpos.push_back(Qpos(ep, t, j));
      qvel.push_back(Qvel(ep, t, j));
      effort.push_back(0.0);
      action.push_back(Act(ep, t, j));
    }
  }
  WriteNumbers(obs, "qpos", {static_cast<hsize_t>(qrows), kJoints}, qpos);
  WriteNumbers(obs, "qvel", {static_cast<hsize_t>(steps), kJoints}, qvel);
  WriteNumbers(obs, "effort", {static_cast<hsize_t>(steps), kJoints}, effort);
  WriteNumbers(f, "action", {static_cast<hsize_t>(steps), kJoints}, action);
  if (!compress) {
    for (size_t c = 0; c < kAlohaCams.size(); ++c) {
      std::vector<uint8_t> px;
      for (int64_t t = 0; t < steps; ++t)
        for (int y = 0; y < kH; ++y)
          for (int x = 0; x < kW; ++x)
            for (int ch = 0; ch < 3; ++ch) px.push_back(Pixel(ep, c, t, y, x, ch));
      WriteBytes(images, kAlohaCams[c], {static_cast<hsize_t>(steps), kH, kW, 3}, px);
    }
    return;
  }
  std::vector<double> lens;
  for (size_t c = 0; c < kAlohaCams.size(); ++c) {
    std::vector<std::string> jpgs;
    size_t padded = 0;
    for (int64_t t = 0; t < steps; ++t) {
      jpgs.push_back(Jpeg(ep, c, t, kH, kW));
      padded = std::max(padded, jpgs.back().size());
    }
    padded += 17;  // the recorder pads every row to the longest frame (plus slack)
    std::vector<uint8_t> rows(steps * padded, 0);
    for (int64_t t = 0; t < steps; ++t) {
      std::copy(jpgs[t].begin(), jpgs[t].end(), rows.begin() + t * padded);
      lens.push_back(static_cast<double>(jpgs[t].size()));
    }
    WriteBytes(images, kAlohaCams[c], {static_cast<hsize_t>(steps), padded}, rows);
  }
  // compress_len: (num_cams, T), h5py's default float32.
  WriteNumbers(f, "compress_len", {kAlohaCams.size(), static_cast<hsize_t>(steps)}, lens,
               H5::PredType::IEEE_F32LE);
}

Result<std::vector<Episode>> ReadAll(const std::string& input, const Json& options,
                                     std::vector<Status>* failures = nullptr) {
  LASTCOT_ASSIGN_OR_RETURN(std::unique_ptr<EpisodeReader> reader, CreateReader("teleop", options));
  LASTCOT_ASSIGN_OR_RETURN(std::unique_ptr<ItemCursor> cursor, reader->Open(input));
  std::vector<Episode> out;
  while (true) {
    LASTCOT_ASSIGN_OR_RETURN(std::optional<RawItem> item, cursor->Next());
    if (!item) break;
    Result<Episode> ep = reader->Decode(*item);
    if (ep.ok()) {
      out.push_back(std::move(ep).value());
    } else if (failures != nullptr) {
      failures->push_back(ep.status());
    } else {
      return ep.status();
    }
  }
  return out;
}

TEST(TeleopOptionsTest, DefaultsAreValidAndPresetsFillKeys) {
  Result<TeleopOptions> d = TeleopOptions::FromJson(Json::object());
  ASSERT_TRUE(d.ok()) << d.status().ToString();
  EXPECT_EQ(d->layout, "custom");
  EXPECT_TRUE(d->state.empty());
  Result<TeleopOptions> a =
      TeleopOptions::FromJson({{"layout", "aloha"}, {"cameras", {"cam_high"}}});
  ASSERT_TRUE(a.ok()) << a.status().ToString();
  EXPECT_EQ(a->state.at(0).key, "observations/qpos");
  EXPECT_EQ(a->joint_velocities.key, "observations/qvel");
  EXPECT_EQ(a->action.key, "action");
  EXPECT_EQ(a->control_rate_hz, 50.0);
  EXPECT_EQ(a->cameras.at("cam_high").rgb, "observations/images/cam_high");
  // The effective options parse back to the same options.
  Result<TeleopOptions> back = TeleopOptions::FromJson(a->ToJson());
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->ToJson().dump(), a->ToJson().dump());
  Result<TeleopOptions> r = TeleopOptions::FromJson(
      {{"layout", "robomind"},
       {"cameras", {{"camera_top", {{"depth", true}, {"intrinsics", "@intrinsics"}}}}}});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->cameras.at("camera_top").rgb, "observations/rgb_images/camera_top");
  EXPECT_EQ(r->cameras.at("camera_top").depth, "observations/depth_images/camera_top");
  EXPECT_EQ(r->state.at(0).key, "puppet/joint_position");
}

TEST(TeleopOptionsTest, BadOptionsAreNamed) {
  auto err = [](const Json& j) {
    Result<TeleopOptions> o = TeleopOptions::FromJson(j);
    return o.ok() ? std::string("ok") : o.status().ToString();
  };
  EXPECT_NE(err({{"layuot", "aloha"}}).find("layuot"), std::string::npos);
  EXPECT_NE(err({{"layout", "droid"}}).find("droid"), std::string::npos);
  EXPECT_NE(err({{"cameras", {"cam_high"}}}).find("needs a dataset key"), std::string::npos);
  EXPECT_NE(err({{"cameras", {{"c", {{"depth", "d"}}}}}}).find("intrinsics: required"),
            std::string::npos);
  EXPECT_NE(err({{"cameras", {{"c", {{"rgb", "x"}, {"channel_order", "rbg"}}}}}}).find("rbg"),
            std::string::npos);
  EXPECT_NE(err({{"kinematics", {{"arms", Json::array()}}}}).find("arms"), std::string::npos);
  EXPECT_NE(err({{"kinematics", {{"arms", {{{"base_link", "b"}, {"tip_link", "t"},
                                            {"joints_key", "q"}}}}}}})
                .find("urdf: required"),
            std::string::npos);
  EXPECT_NE(err({{"timestamps", {{"key", "t"}, {"scale_s", 0}}}}).find("scale_s"),
            std::string::npos);
  EXPECT_NE(err({{"action", {{"key", "p"}, {"quaternion", "q"}, {"pose", "pos_quat_xyzw"}}}})
                .find("action: pose and quaternion are for state entries"),
            std::string::npos);
}

TEST(SyntheticAlohaTest, RawImagesEveryValueRoundTrips) {
  const fs::path dir = TempDir("aloha_raw");
  // 40 steps: more than one 32-step block of the block-wise image read.
  WriteAloha(dir / "episode_0.hdf5", 0, 40, false);
  WriteAloha(dir / "episode_1.hdf5", 1, 7, false);
  Result<std::vector<Episode>> eps =
      ReadAll(dir.string(), {{"layout", "aloha"}, {"cameras", kAlohaCams}});
  ASSERT_TRUE(eps.ok()) << eps.status().ToString();
  ASSERT_EQ(eps->size(), 2u);
  for (int e = 0; e < 2; ++e) {
    const Episode& ep = (*eps)[e];
    const int64_t steps = e == 0 ? 40 : 7;
    EXPECT_EQ(ep.id, "episode_" + std::to_string(e));
    EXPECT_EQ(ep.dataset, dir.filename().string());
    EXPECT_EQ(ep.provenance.reader, "teleop");
    ASSERT_EQ(ep.num_steps(), steps);
    ASSERT_EQ(ep.state.cols(), kJoints);
    EXPECT_EQ(ep.state.names[3], "qpos_3");
    ASSERT_EQ(ep.joint_velocities.cols(), kJoints);
    ASSERT_EQ(ep.action.cols(), kJoints);
    for (int64_t t = 0; t < steps; ++t) {
      EXPECT_DOUBLE_EQ(ep.timestamps_s[t], t / 50.0);
      for (int j = 0; j < kJoints; ++j) {
        ASSERT_EQ(ep.state.at(t, j), Qpos(e, t, j));
        ASSERT_EQ(ep.joint_velocities.at(t, j), Qvel(e, t, j));
        ASSERT_EQ(ep.action.at(t, j), Act(e, t, j));
      }
    }
    EXPECT_TRUE(ep.timestamps_synthetic);
    ASSERT_EQ(ep.cameras.size(), kAlohaCams.size());
    for (size_t c = 0; c < kAlohaCams.size(); ++c) {
      const CameraStream& cam = ep.cameras[c];
      EXPECT_EQ(cam.name, kAlohaCams[c]);
      EXPECT_EQ(cam.rgb_encoding, "png");
      EXPECT_EQ(cam.width, kW);
      EXPECT_EQ(cam.height, kH);
      ASSERT_EQ(static_cast<int64_t>(cam.rgb.size()), steps);
      for (int64_t t = 0; t < steps; ++t) {
        Result<cv::Mat> bgr = DecodeImage(cam.rgb[t], cv::IMREAD_COLOR);
        ASSERT_TRUE(bgr.ok());
        for (int y = 0; y < kH; ++y)
          for (int x = 0; x < kW; ++x)
            for (int ch = 0; ch < 3; ++ch)
              ASSERT_EQ(bgr->at<cv::Vec3b>(y, x)[2 - ch], Pixel(e, c, t, y, x, ch))
                  << "episode " << e << " camera " << c << " step " << t;
      }
    }
  }
}

TEST(SyntheticAlohaTest, CompressedJpegRowsAreKeptByteForByte) {
  const fs::path dir = TempDir("aloha_jpeg");
  WriteAloha(dir / "episode_0.hdf5", 0, 9, true);
  // With compress_len (row = camera index in the recorder's camera_names) and without it
  // (trailing zero padding cut): the same bytes, the recorded JPEGs.
  for (bool with_lengths : {true, false}) {
    Json cams = Json::object();
    for (size_t c = 0; c < kAlohaCams.size(); ++c) {
      cams[kAlohaCams[c]] = Json::object();
      if (with_lengths) cams[kAlohaCams[c]]["lengths"] = {{"key", "compress_len"}, {"row", c}};
    }
    Result<std::vector<Episode>> eps = ReadAll(dir.string(), {{"layout", "aloha"}, {"cameras", cams}});
    ASSERT_TRUE(eps.ok()) << eps.status().ToString();
    const Episode& ep = (*eps)[0];
    for (size_t c = 0; c < 2; ++c) {
      EXPECT_EQ(ep.cameras[c].rgb_encoding, "jpeg");
      EXPECT_EQ(ep.cameras[c].width, kW);
      for (int64_t t = 0; t < 9; ++t) ASSERT_EQ(ep.cameras[c].rgb[t], Jpeg(0, c, t, kH, kW));
    }
  }
  // channel_order bgr: frames recorded by cv2.imencode from an RGB array decode swapped; the
  // reader swaps them back and stores PNG.
  Result<std::vector<Episode>> bgr = ReadAll(
      dir.string(),
      {{"layout", "aloha"}, {"cameras", {{"cam_high", {{"channel_order", "bgr"}}}}}});
  ASSERT_TRUE(bgr.ok()) << bgr.status().ToString();
  const CameraStream& cam = (*bgr)[0].cameras[0];
  EXPECT_EQ(cam.rgb_encoding, "png");
  Result<cv::Mat> stored = DecodeImage(cam.rgb[2], cv::IMREAD_COLOR);
  Result<cv::Mat> jpeg = DecodeImage(Jpeg(0, 0, 2, kH, kW), cv::IMREAD_COLOR);
  ASSERT_TRUE(stored.ok() && jpeg.ok());
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x)
      for (int ch = 0; ch < 3; ++ch)
        ASSERT_EQ(stored->at<cv::Vec3b>(y, x)[ch], jpeg->at<cv::Vec3b>(y, x)[2 - ch]);
}

// RoboMIND layout: <task>/success_episodes/<id>/data/trajectory.hdf5 with puppet/master joint
// positions, vlen JPEG colour and vlen 16-bit PNG depth (millimetres).
void WriteRobomind(const fs::path& path, int ep, int64_t steps, bool depth_attr) {
  fs::create_directories(path.parent_path());
  H5::H5File f(path.string(), H5F_ACC_TRUNC);
  H5::Group puppet = MakeGroups(f, "puppet");
  H5::Group master = MakeGroups(f, "master");
  H5::Group rgb = MakeGroups(f, "observations/rgb_images");
  H5::Group depth = MakeGroups(f, "observations/depth_images");
  std::vector<double> q, m, ee;
  for (int64_t t = 0; t < steps; ++t) {
    for (int j = 0; j < 8; ++j) {
      q.push_back(Qpos(ep, t, j));
      m.push_back(Act(ep, t, j));
    }
    for (int j = 0; j < 6; ++j) ee.push_back(0.2 * j - 0.01 * t);
  }
  WriteNumbers(puppet, "joint_position", {static_cast<hsize_t>(steps), 8}, q);
  WriteNumbers(puppet, "end_effector", {static_cast<hsize_t>(steps), 6}, ee);
  WriteNumbers(master, "joint_position", {static_cast<hsize_t>(steps), 8}, m);
  std::vector<std::string> jpgs, pngs;
  for (int64_t t = 0; t < steps; ++t) {
    jpgs.push_back(Jpeg(ep, 0, t, kH, kW));
    cv::Mat d(kH, kW, CV_16UC1);
    for (int y = 0; y < kH; ++y)
      for (int x = 0; x < kW; ++x) d.at<uint16_t>(y, x) = (y + x) % 5 == 0 ? 0 : 500 + 10 * t + y * kW + x;
    std::vector<uchar> png;
    cv::imencode(".png", d, png);
    pngs.emplace_back(png.begin(), png.end());
  }
  WriteVlenBytes(rgb, "camera_top", jpgs);
  WriteVlenBytes(depth, "camera_top", pngs);
  if (depth_attr) {
    H5::DataSet ds = depth.openDataSet("camera_top");
    WriteNumbersAttr(ds, "intrinsics", {600.0, 0, 8.0, 0, 601.0, 6.0, 0, 0, 1});
  }
}

TEST(SyntheticRobomindTest, NestedEpisodesVlenJpegAndPngDepth) {
  const fs::path dir = TempDir("robomind");
  WriteRobomind(dir / "pour/success_episodes/1017_163121/data/trajectory.hdf5", 0, 6, true);
  WriteRobomind(dir / "pour/success_episodes/1017_170002/data/trajectory.hdf5", 1, 4, true);
  Result<std::vector<Episode>> eps = ReadAll(
      dir.string(),
      {{"layout", "robomind"},
       {"dataset", "robomind_franka"},
       {"instruction", "pour the water"},
       {"state", {"puppet/joint_position", "puppet/end_effector"}},
       {"cameras", {{"camera_top", {{"depth", true}, {"intrinsics", "@intrinsics"}}}}}});
  ASSERT_TRUE(eps.ok()) << eps.status().ToString();
  ASSERT_EQ(eps->size(), 2u);
  EXPECT_EQ((*eps)[0].id, "pour/success_episodes/1017_163121/data/trajectory");
  EXPECT_EQ((*eps)[1].id, "pour/success_episodes/1017_170002/data/trajectory");
  for (int e = 0; e < 2; ++e) {
    const Episode& ep = (*eps)[e];
    const int64_t steps = e == 0 ? 6 : 4;
    EXPECT_EQ(ep.dataset, "robomind_franka");
    EXPECT_EQ(ep.instruction, "pour the water");
    ASSERT_EQ(ep.state.cols(), 14);
    ASSERT_EQ(ep.action.cols(), 8);
    EXPECT_EQ(ep.state.names[8], "end_effector_0");
    for (int64_t t = 0; t < steps; ++t) {
      for (int j = 0; j < 8; ++j) {
        ASSERT_EQ(ep.state.at(t, j), Qpos(e, t, j));
        ASSERT_EQ(ep.action.at(t, j), Act(e, t, j));
      }
      ASSERT_EQ(ep.state.at(t, 8 + 5), 0.2 * 5 - 0.01 * t);
    }
    const CameraStream& cam = ep.cameras.at(0);
    EXPECT_EQ(cam.rgb_encoding, "jpeg");
    ASSERT_EQ(static_cast<int64_t>(cam.rgb.size()), steps);
    EXPECT_EQ(cam.rgb[1], Jpeg(e, 0, 1, kH, kW));
    ASSERT_EQ(static_cast<int64_t>(cam.depth_m.size()), steps);
    EXPECT_EQ(cam.depth_width, kW);
    EXPECT_EQ(cam.depth_height, kH);
    for (int64_t t = 0; t < steps; ++t) {
      for (int y = 0; y < kH; ++y)
        for (int x = 0; x < kW; ++x) {
          const float want = (y + x) % 5 == 0 ? 0.0f
                                              : static_cast<float>((500 + 10 * t + y * kW + x) * 0.001);
          ASSERT_FLOAT_EQ(cam.depth_m[t][y * kW + x], want);
        }
      const Mat3 k = {600.0, 0, 8.0, 0, 601.0, 6.0, 0, 0, 1};
      EXPECT_EQ(cam.intrinsics[t], k);
    }
  }
}

TEST(SyntheticTeleopTest, RawDepthArraysWithRecipeIntrinsicsAndTimestamps) {
  const fs::path file = TempDir("raw_depth") / "ep.h5";
  {
    H5::H5File f(file.string(), H5F_ACC_TRUNC);
    std::vector<double> d16, df, ts, q;
    for (int t = 0; t < 3; ++t) {
      ts.push_back(1.7e18 + t * 33'333'333.0);
      q.push_back(t);
      for (int i = 0; i < 6; ++i) {
        d16.push_back(1000 + 100 * t + i);
        df.push_back(0.5 + 0.25 * t + 0.125 * i);
      }
    }
    WriteNumbers(f, "depth_mm", {3, 2, 3}, d16, H5::PredType::STD_U16LE);
    WriteNumbers(f, "depth_f", {3, 2, 3, 1}, df, H5::PredType::IEEE_F32LE);
    WriteNumbers(f, "stamp_ns", {3}, ts, H5::PredType::STD_U64LE);
    WriteNumbers(f, "q", {3}, q);
  }
  Result<std::vector<Episode>> eps = ReadAll(
      file.string(),
      {{"state", {"q"}},
       {"timestamps", {{"key", "stamp_ns"}, {"scale_s", 1e-9}}},
       {"cameras",
        {{"a", {{"depth", "depth_mm"}, {"intrinsics", {300, 301, 1.5, 1.0}}}},
         {"b",
          {{"depth", "depth_f"},
           {"depth_scale_m", 1.0},
           {"intrinsics", {1, 0, 2, 0, 3, 4, 0, 0, 1}},
           {"world_from_camera", {1, 0, 0, 0.5, 0, 1, 0, 0, 0, 0, 1, 1.2, 0, 0, 0, 1}}}}}}});
  ASSERT_TRUE(eps.ok()) << eps.status().ToString();
  const Episode& ep = (*eps)[0];
  EXPECT_EQ(ep.id, "ep");
  EXPECT_FALSE(ep.timestamps_synthetic);
  EXPECT_NEAR(ep.timestamps_s[2] - ep.timestamps_s[0], 0.0666667, 1e-6);
  const CameraStream& a = ep.cameras[0];
  EXPECT_TRUE(a.rgb.empty());
  EXPECT_FLOAT_EQ(a.depth_m[2][5], static_cast<float>(1205 * 0.001));
  const Mat3 ka = {300, 0, 1.5, 0, 301, 1.0, 0, 0, 1};
  EXPECT_EQ(a.intrinsics[1], ka);
  EXPECT_TRUE(a.world_from_camera.empty());
  const CameraStream& b = ep.cameras[1];
  EXPECT_FLOAT_EQ(b.depth_m[1][3], 0.5f + 0.25f + 0.375f);
  ASSERT_EQ(b.world_from_camera.size(), 3u);
  EXPECT_EQ(b.world_from_camera[0][11], 1.2);
}

TEST(SyntheticBadTeleopTest, BadEpisodesFailNamingFileEpisodeAndDatasetOthersConvert) {
  const fs::path dir = TempDir("bad");
  WriteAloha(dir / "episode_0.hdf5", 0, 5, false);
  WriteAloha(dir / "episode_1.hdf5", 1, 5, false, /*qpos_rows=*/4);  // wrong length
  WriteAloha(dir / "episode_2.hdf5", 2, 5, false);
  {
    H5::H5File f((dir / "episode_2.hdf5").string(), H5F_ACC_RDWR);
    f.unlink("observations/qvel");  // missing key
  }
  {
    std::ofstream((dir / "episode_3.hdf5").string()) << "not an HDF5 file";
  }
  WriteAloha(dir / "episode_4.hdf5", 4, 5, false);
  {  // truncated copy
    const auto size = fs::file_size(dir / "episode_4.hdf5");
    fs::copy_file(dir / "episode_4.hdf5", dir / "episode_5.hdf5");
    fs::resize_file(dir / "episode_5.hdf5", size / 2);
  }
  std::vector<Status> failures;
  Result<std::vector<Episode>> eps =
      ReadAll(dir.string(), {{"layout", "aloha"}, {"cameras", {"cam_high"}}}, &failures);
  ASSERT_TRUE(eps.ok()) << eps.status().ToString();
  ASSERT_EQ(eps->size(), 2u);
  EXPECT_EQ((*eps)[0].id, "episode_0");
  EXPECT_EQ((*eps)[1].id, "episode_4");
  ASSERT_EQ(failures.size(), 4u);
  const std::string m1 = failures[0].ToString(), m2 = failures[1].ToString(),
                    m3 = failures[2].ToString(), m5 = failures[3].ToString();
  EXPECT_NE(m1.find("episode_1.hdf5: episode episode_1: observations/qpos: has 4 steps"),
            std::string::npos) << m1;
  EXPECT_NE(m2.find("episode_2.hdf5: episode episode_2: observations/qvel: missing"),
            std::string::npos) << m2;
  EXPECT_NE(m3.find("episode_3.hdf5: not an HDF5 file"), std::string::npos) << m3;
  EXPECT_NE(m5.find("episode_5.hdf5"), std::string::npos) << m5;
}

TEST(SyntheticBadTeleopTest, UnknownEnumValueIsAnErrorNamingTheDataset) {
  const fs::path file = TempDir("bad_enum") / "e.hdf5";
  {
    H5::H5File f(file.string(), H5F_ACC_TRUNC);
    WriteNumbers(f, "q", {3}, {0, 1, 2});
    WriteBools(f, "grip", {3}, {1, 2, 0});  // 2 is no member of h5py's bool enum
  }
  Result<std::vector<Episode>> eps = ReadAll(
      file.string(), {{"state", {"q"}}, {"gripper_open", {{"key", "grip"}, {"threshold", 0.5},
                                                          {"open_above", true}}}});
  ASSERT_FALSE(eps.ok());
  EXPECT_NE(eps.status().ToString().find(
                "e.hdf5: episode e: grip: element 1 has the unknown enum value 2 (members: "
                "FALSE = 0, TRUE = 1)"),
            std::string::npos)
      << eps.status().ToString();
}

// A VR rig's end-effector pose (T, 4, 4) as a state entry with `pose: matrix`: LaST0's x, y, z
// and Euler xyz wrapped to [0, 2 pi); hand computation: a turn of -pi/2 about z reads 3 pi / 2.
TEST(SyntheticTeleopTest, PoseMatrixStateBecomesLast0XyzEuler) {
  const fs::path file = TempDir("pose") / "vr.hdf5";
  {
    H5::H5File f(file.string(), H5F_ACC_TRUNC);
    // Step 0: identity at (1, 2, 3); step 1: Rz(-pi/2) = [0 1 0; -1 0 0; 0 0 1] at (0, 0, 0.5).
    WriteNumbers(f, "ee_pose", {2, 4, 4},
                 {1, 0, 0, 1, 0, 1, 0, 2, 0, 0, 1, 3, 0, 0, 0, 1,
                  0, 1, 0, 0, -1, 0, 0, 0, 0, 0, 1, 0.5, 0, 0, 0, 1});
  }
  Result<std::vector<Episode>> eps =
      ReadAll(file.string(), {{"state", {{{"key", "ee_pose"}, {"pose", "matrix"}}}}});
  ASSERT_TRUE(eps.ok()) << eps.status().ToString();
  const Episode& ep = (*eps)[0];
  EXPECT_EQ(ep.state.names, (std::vector<std::string>{"ee_pose_x", "ee_pose_y", "ee_pose_z",
                                                      "ee_pose_euler_x", "ee_pose_euler_y",
                                                      "ee_pose_euler_z"}));
  const double want[2][6] = {{1, 2, 3, 0, 0, 0}, {0, 0, 0.5, 0, 0, 1.5 * M_PI}};
  for (int t = 0; t < 2; ++t) {
    for (int c = 0; c < 6; ++c) EXPECT_NEAR(ep.state.at(t, c), want[t][c], 1e-12) << t << "," << c;
  }
}

TEST(SyntheticBadTeleopTest, UndecodableEncodedFrameNamesStep) {
  const fs::path file = TempDir("bad_jpeg") / "e.hdf5";
  {
    H5::H5File f(file.string(), H5F_ACC_TRUNC);
    std::string good = Jpeg(0, 0, 0, kH, kW);
    std::string cut = good.substr(0, good.size() / 2);
    WriteVlenBytes(f, "rgb", {good, cut, good});
    WriteNumbers(f, "q", {3}, {0, 1, 2});
  }
  Result<std::vector<Episode>> eps = ReadAll(file.string(), {{"state", {"q"}}, {"cameras", {{"c", "rgb"}}}});
  ASSERT_FALSE(eps.ok());
  EXPECT_NE(eps.status().ToString().find("e.hdf5: episode e: rgb: step 1"), std::string::npos)
      << eps.status().ToString();
}

#ifdef LASTCOT_HAVE_KINEMATICS
// ---- forward kinematics: joint-space recordings to EE state and 7-DoF delta actions ----

const std::string kPlanarUrdf =
    std::string(LASTCOT_SOURCE_DIR) + "/formats/urdf/testdata/planar_3link.urdf";
const std::string kPandaUrdf = std::string(LASTCOT_SOURCE_DIR) + "/formats/urdf/testdata/panda_dh.urdf";

double Joint(int arm, int64_t t, int j) { return 0.3 * std::sin(0.2 * t + j + arm) + 0.1 * j; }
double Grip(int arm, int64_t t) { return t % 5 < 2 ? 0.04 + arm * 0.001 : 0.001; }

// Planar arm (the URDF's closed form): tool at z = 0.05, x/y = sum of 0.3, 0.25, 0.15 links.
std::array<double, 3> PlanarTool(double a, double b, double c) {
  return {0.3 * std::cos(a) + 0.25 * std::cos(a + b) + 0.15 * std::cos(a + b + c),
          0.3 * std::sin(a) + 0.25 * std::sin(a + b) + 0.15 * std::sin(a + b + c), 0.05};
}
double Wrap(double a) { return std::atan2(std::sin(a), std::cos(a)); }

TEST(SyntheticTeleopKinematicsTest, PlanarArmStateAndDeltaActionsMatchClosedForm) {
  const fs::path file = TempDir("fk_planar") / "episode_0.hdf5";
  constexpr int64_t kSteps = 12;
  {
    H5::H5File f(file.string(), H5F_ACC_TRUNC);
    std::vector<double> q;
    for (int64_t t = 0; t < kSteps; ++t) {
      for (int j = 0; j < 3; ++j) q.push_back(Joint(0, t, j));
      q.push_back(Grip(0, t));
    }
    H5::Group obs = MakeGroups(f, "observations");
    WriteNumbers(obs, "qpos", {kSteps, 4}, q);
  }
  for (const std::string frame : {"base", "tool"}) {
    Result<std::vector<Episode>> eps = ReadAll(
        file.string(),
        {{"state", {"observations/qpos"}},
         {"control_rate_hz", 10},
         {"kinematics",
          {{"urdf", kPlanarUrdf},
           {"delta_frame", frame},
           {"arms",
            {{{"base_link", "base_link"},
              {"tip_link", "tool"},
              {"joints_key", "observations/qpos"},
              {"gripper_column", 3},
              {"gripper_threshold", 0.02}}}}}}});
    ASSERT_TRUE(eps.ok()) << eps.status().ToString();
    const Episode& ep = (*eps)[0];
    ASSERT_EQ(ep.state.names,
              (std::vector<std::string>{"ee_x", "ee_y", "ee_z", "ee_roll", "ee_pitch", "ee_yaw",
                                        "ee_gripper"}));
    ASSERT_EQ(ep.action.names,
              (std::vector<std::string>{"ee_dx", "ee_dy", "ee_dz", "ee_droll", "ee_dpitch",
                                        "ee_dyaw", "ee_gripper"}));
    for (int64_t t = 0; t < kSteps; ++t) {
      const double a = Joint(0, t, 0), b = Joint(0, t, 1), c = Joint(0, t, 2);
      const std::array<double, 3> p = PlanarTool(a, b, c);
      for (int i = 0; i < 3; ++i) EXPECT_NEAR(ep.state.at(t, i), p[i], 1e-12) << t;
      EXPECT_NEAR(ep.state.at(t, 3), 0.0, 1e-12);
      EXPECT_NEAR(ep.state.at(t, 4), 0.0, 1e-12);
      EXPECT_NEAR(ep.state.at(t, 5), Wrap(a + b + c), 1e-12);
      EXPECT_EQ(ep.state.at(t, 6), Grip(0, t) > 0.02 ? 1.0 : 0.0);
      // Action: to the next step's pose; the last step holds still.
      const int64_t n = std::min(t + 1, kSteps - 1);
      const std::array<double, 3> pn =
          PlanarTool(Joint(0, n, 0), Joint(0, n, 1), Joint(0, n, 2));
      const double yaw0 = a + b + c;
      double dx = pn[0] - p[0], dy = pn[1] - p[1];
      if (frame == "tool") {  // R0^T (p1 - p0)
        const double rx = std::cos(yaw0) * dx + std::sin(yaw0) * dy;
        const double ry = -std::sin(yaw0) * dx + std::cos(yaw0) * dy;
        dx = rx;
        dy = ry;
      }
      EXPECT_NEAR(ep.action.at(t, 0), dx, 1e-12) << frame << " " << t;
      EXPECT_NEAR(ep.action.at(t, 1), dy, 1e-12);
      EXPECT_NEAR(ep.action.at(t, 2), 0.0, 1e-12);
      const double dyaw = Wrap(Joint(0, n, 0) + Joint(0, n, 1) + Joint(0, n, 2) - yaw0);
      EXPECT_NEAR(ep.action.at(t, 5), dyaw, 1e-12);
      EXPECT_EQ(ep.action.at(t, 6), Grip(0, n) > 0.02 ? 1.0 : 0.0);
    }
    EXPECT_EQ(ep.action.at(kSteps - 1, 0), 0.0);
  }
}

TEST(SyntheticTeleopKinematicsTest, TwoFrankaArmsGive14DofFromCommandedJoints) {
  // Two Panda-like arms in one ALOHA-style (T, 16) qpos / action pair: 7 joints + gripper per
  // arm. action_from: commanded -> the delta from the observed pose to the commanded one.
  const fs::path file = TempDir("fk_dual") / "episode_0.hdf5";
  constexpr int64_t kSteps = 6;
  auto row = [](int64_t t, double offset) {
    std::vector<double> r;
    for (int arm = 0; arm < 2; ++arm) {
      for (int j = 0; j < 7; ++j) r.push_back(Joint(arm, t, j) + offset);
      r.push_back(Grip(arm, t));
    }
    return r;
  };
  {
    H5::H5File f(file.string(), H5F_ACC_TRUNC);
    std::vector<double> q, a;
    for (int64_t t = 0; t < kSteps; ++t) {
      for (double v : row(t, 0.0)) q.push_back(v);
      for (double v : row(t, 0.05)) a.push_back(v);
    }
    H5::Group obs = MakeGroups(f, "observations");
    WriteNumbers(obs, "qpos", {kSteps, 16}, q);
    WriteNumbers(f, "action", {kSteps, 16}, a);
  }
  Json arms = Json::array();
  for (int arm = 0; arm < 2; ++arm) {
    std::vector<int64_t> cols;
    for (int j = 0; j < 7; ++j) cols.push_back(arm * 8 + j);
    arms.push_back({{"name", arm == 0 ? "left" : "right"},
                    {"base_link", "panda_link0"},
                    {"tip_link", "panda_link8"},
                    {"joints_key", "observations/qpos"},
                    {"joint_columns", cols},
                    {"gripper_column", arm * 8 + 7}});
  }
  Result<std::vector<Episode>> eps = ReadAll(
      file.string(), {{"layout", "aloha"},
                      {"joint_velocities", ""},
                      {"kinematics",
                       {{"urdf", kPandaUrdf},
                        {"action_from", "commanded"},
                        {"commanded_key", "action"},
                        {"arms", arms}}}});
  ASSERT_TRUE(eps.ok()) << eps.status().ToString();
  const Episode& ep = (*eps)[0];
  ASSERT_EQ(ep.state.cols(), 14);
  ASSERT_EQ(ep.action.cols(), 14);
  EXPECT_EQ(ep.action.names[7], "right_dx");
  Result<KinematicChain> chain = KinematicChain::FromUrdfFile(kPandaUrdf, "panda_link0", "panda_link8");
  ASSERT_TRUE(chain.ok());
  for (int64_t t = 0; t < kSteps; ++t) {
    for (int arm = 0; arm < 2; ++arm) {
      std::vector<double> q(7), c(7);
      for (int j = 0; j < 7; ++j) {
        q[j] = Joint(arm, t, j);
        c[j] = q[j] + 0.05;
      }
      Result<Mat4> p0 = chain->Forward(q), p1 = chain->Forward(c);
      ASSERT_TRUE(p0.ok() && p1.ok());
      const std::array<double, 6> d = ComputeEePoseDelta(*p0, *p1, DeltaFrame::kBase).AsArray();
      const std::array<double, 3> e = EulerXyzFromRotation(RotationOfPose(*p0));
      for (int i = 0; i < 6; ++i) EXPECT_NEAR(ep.action.at(t, arm * 7 + i), d[i], 1e-12);
      EXPECT_NEAR(ep.state.at(t, arm * 7 + 0), (*p0)[3], 1e-12);
      EXPECT_NEAR(ep.state.at(t, arm * 7 + 2), (*p0)[11], 1e-12);
      EXPECT_NEAR(ep.state.at(t, arm * 7 + 5), e[2], 1e-12);
      EXPECT_EQ(ep.state.at(t, arm * 7 + 6), Grip(arm, t));   // raw value: no threshold given
      EXPECT_EQ(ep.action.at(t, arm * 7 + 6), Grip(arm, t));  // the commanded gripper column
    }
  }
}

TEST(SyntheticTeleopKinematicsTest, BadKinematicsAreNamed) {
  const fs::path file = TempDir("fk_bad") / "e.hdf5";
  {
    H5::H5File f(file.string(), H5F_ACC_TRUNC);
    std::vector<double> q = {0, 0, std::nan(""), 0, 0, 0};
    WriteNumbers(f, "q", {2, 3}, q);
  }
  auto options = [&](const Json& arm) {
    return Json{{"state", {"q"}}, {"kinematics", {{"urdf", kPlanarUrdf}, {"arms", {arm}}}}};
  };
  const Json good = {{"base_link", "base_link"}, {"tip_link", "tool"}, {"joints_key", "q"}};
  // A tip the URDF lacks: the reader is not created.
  Json no_tip = good;
  no_tip["tip_link"] = "gripper";
  Result<std::unique_ptr<EpisodeReader>> r = CreateReader("teleop", options(no_tip));
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().ToString().find("tip link 'gripper'"), std::string::npos);
  // NaN joint value: the episode fails naming the dataset and step.
  Result<std::vector<Episode>> eps = ReadAll(file.string(), options(good));
  ASSERT_FALSE(eps.ok());
  EXPECT_NE(eps.status().ToString().find("e.hdf5: episode e: q: step 0: forward kinematics base_link -> tool: joint 'joint3'"), std::string::npos)
      << eps.status().ToString();
  // A joint column past the dataset's width.
  Json wide = good;
  wide["joint_columns"] = {0, 1, 5};
  eps = ReadAll(file.string(), options(wide));
  ASSERT_FALSE(eps.ok());
  EXPECT_NE(eps.status().ToString().find("reads column 5"), std::string::npos);
}
// configs/aloha.yaml end to end on synthetic ALOHA episodes (compress=True JPEG rows), with the
// 6-joint test URDF instead of the real vx300s.urdf and the random-weight visual fixture instead
// of Janus-Pro-1B: 14-DoF FK state and actions, [z^v, z^s] samples.
TEST(SyntheticTeleopKinematicsTest, AlohaRecipeEndToEnd) {
  const std::string bin = std::string(LASTCOT_BINARY_DIR) + "/tools/";
  if (!fs::exists(bin + "lastcot-run") || !fs::exists(bin + "lastcot-encode")) {
    GTEST_SKIP() << "lastcot-run / lastcot-encode not built";
  }
  const fs::path dir = TempDir("aloha_recipe");
  fs::create_directories(dir / "in");
  WriteAloha(dir / "in/episode_0.hdf5", 0, 20, true);
  WriteAloha(dir / "in/episode_1.hdf5", 1, 15, true);
  const std::string src = LASTCOT_SOURCE_DIR;
  const std::string ws = (dir / "ws").string(), log = (dir / "log.txt").string();
  const std::string cmd =
      bin + "lastcot-run " + src + "/configs/aloha.yaml --workspace " + ws + " --input " +
      (dir / "in").string() + " --set input.kinematics.urdf=" + src +
      "/formats/urdf/testdata/sixdof_test_arm.urdf --set encode.visual.model=" + src +
      "/tests/data/encoders/tiny_random_siglip_aligner.pt --set encode.visual.dim=128"
      " --set assemble.action.chunk=4 2> " + log;
  const int rc = std::system(cmd.c_str());
  std::ifstream in(log);
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  ASSERT_EQ(rc, 0) << text;
  Result<Json> ingest = LoadJsonFile(ws + "/ingest/manifest.json");
  ASSERT_TRUE(ingest.ok());
  EXPECT_EQ((*ingest)["counts"]["episodes"], 2);
  EXPECT_EQ((*ingest)["counts"]["steps"], 35);
  EXPECT_EQ((*ingest)["options"]["reader"]["kinematics"]["arms"].size(), 2u);
  Result<Json> a = LoadJsonFile(ws + "/assemble/manifest.json");
  ASSERT_TRUE(a.ok());
  EXPECT_EQ((*a)["schema"]["modality_order"], Json::array({"visual", "state"}));
  EXPECT_EQ((*a)["counts"]["samples"], 35);
  Result<Json> stats = LoadJsonFile(ws + "/tokenize/dataset_statistics.json");
  ASSERT_TRUE(stats.ok());
  const Json& d = stats->begin().value();
  ASSERT_EQ(d["action"]["names"].size(), 14u);
  EXPECT_EQ(d["action"]["names"][0], "left_dx");
  EXPECT_EQ(d["action"]["names"][13], "right_gripper");
  EXPECT_EQ(d["proprio"]["mask"][6], false);
  EXPECT_EQ(d["proprio"]["mask"][5], true);
}
#endif  // LASTCOT_HAVE_KINEMATICS

// A folder copied in part whose episode files are symbolic links (git-annex, a link farm), one of
// them to nothing: that episode fails naming the link and its target, the others convert; the
// link is no input file (ingest would call it "vanished") and is never silently left out.
TEST(SyntheticBadTeleopTest, LinkToAMissingEpisodeFileIsThatEpisodesError) {
  const fs::path dir = TempDir("dangling");
  fs::create_directories(dir / "store");
  fs::create_directories(dir / "in");
  WriteAloha(dir / "store/a.hdf5", 0, 5, false);
  fs::create_symlink(dir / "store/a.hdf5", dir / "in/episode_0.hdf5");
  fs::create_symlink(dir / "store/not_fetched.hdf5", dir / "in/episode_1.hdf5");
  WriteAloha(dir / "in/episode_2.hdf5", 2, 5, false);
  const Json options = {{"layout", "aloha"}, {"cameras", {"cam_high"}}};
  std::vector<Status> failures;
  Result<std::vector<Episode>> eps = ReadAll((dir / "in").string(), options, &failures);
  ASSERT_TRUE(eps.ok()) << eps.status().ToString();
  ASSERT_EQ(eps->size(), 2u);
  EXPECT_EQ((*eps)[0].id, "episode_0");
  EXPECT_EQ((*eps)[1].id, "episode_2");
  ASSERT_EQ(failures.size(), 1u);
  EXPECT_EQ(failures[0].code(), StatusCode::kNotFound);
  EXPECT_EQ(failures[0].message(),
            "episode_1.hdf5: episode episode_1: " + (dir / "in/episode_1.hdf5").string() +
                " is a symbolic link to " + (dir / "store/not_fetched.hdf5").string() +
                ", which does not exist (a partial copy, or git-annex content not fetched?)");
  Result<std::unique_ptr<EpisodeReader>> reader = CreateReader("teleop", options);
  ASSERT_TRUE(reader.ok());
  Result<std::vector<std::string>> files = (*reader)->InputFiles((dir / "in").string());
  ASSERT_TRUE(files.ok()) << files.status().ToString();
  EXPECT_EQ(*files, (std::vector<std::string>{(dir / "in/episode_0.hdf5").string(),
                                              (dir / "in/episode_2.hdf5").string()}));
  fs::remove_all(dir);
}

}  // namespace
}  // namespace lastcot
