// The checks on synthetic episodes with one injected defect each: every finding names the check,
// the step and what it saw; a clean episode gives none.
#include "stages/validate/checks.h"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

namespace lastcot {
namespace {

std::string Png(const cv::Mat& m) {
  std::vector<uchar> out;
  cv::imencode(".png", m, out);
  return std::string(out.begin(), out.end());
}

// A textured frame that changes with t (no check fires on it).
cv::Mat Texture(int t) {
  cv::Mat m(32, 32, CV_8UC3);
  cv::randu(m, cv::Scalar::all(20 + t % 7), cv::Scalar::all(230));
  return m;
}

// 40 steps at 10 Hz: a smooth reach (x, y) with a gripper that closes once, actions = the state
// change to the next step (delta), one camera, an instruction.
Episode Clean() {
  Episode ep;
  ep.id = "synthetic/clean";
  ep.instruction = "pick up the cube";
  ep.control_rate_hz = 10;
  const int n = 40;
  ep.state = NamedMatrix({"x", "y", "gripper_open"}, n);
  ep.action = NamedMatrix({"dx", "dy", "gripper"}, n);
  cv::setRNGSeed(7);
  CameraStream cam;
  cam.name = "front";
  cam.rgb_encoding = "png";
  for (int t = 0; t < n; ++t) {
    ep.timestamps_s.push_back(0.1 * t);
    ep.state.at(t, 0) = 0.3 * std::sin(0.05 * t);
    ep.state.at(t, 1) = 0.2 * std::cos(0.04 * t);
    ep.state.at(t, 2) = t < 20 ? 1 : 0;
    ep.gripper_open.push_back(t < 20 ? 1 : 0);
    cam.rgb.push_back(Png(Texture(t)));
  }
  for (int t = 0; t < n; ++t) {
    const int u = std::min(t + 1, n - 1);
    ep.action.at(t, 0) = ep.state.at(u, 0) - ep.state.at(t, 0);
    ep.action.at(t, 1) = ep.state.at(u, 1) - ep.state.at(t, 1);
    ep.action.at(t, 2) = ep.state.at(u, 2);
  }
  ep.cameras = {cam};
  return ep;
}

ValidateOptions Options() {
  Result<ValidateOptions> o = ValidateOptions::FromJson(
      {{"action_relation", {{"kind", "delta"}, {"state", {"x", "y"}}, {"action", {"dx", "dy"}}}},
       {"limits", {{"state", {{"x", {-1.0, 1.0}}}}}}});
  EXPECT_TRUE(o.ok()) << o.status().ToString();
  return *o;
}

std::vector<Finding> Of(const std::vector<Finding>& all, const std::string& check) {
  std::vector<Finding> out;
  for (const Finding& f : all) {
    if (f.check == check) out.push_back(f);
  }
  return out;
}

std::string Names(const std::vector<Finding>& all) {
  std::string s;
  for (const Finding& f : all) s += f.check + "@" + std::to_string(f.step) + ": " + f.message + "\n";
  return s;
}

TEST(ValidateOptionsTest, DefaultsAreValidAndBadOptionsAreNamed) {
  Result<ValidateOptions> d = ValidateOptions::FromJson(Json::object());
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(d->checks.size(), CheckNames().size());
  Result<ValidateOptions> back = ValidateOptions::FromJson(d->ToJson());
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->ToJson(), d->ToJson());
  auto err = [](const Json& j) {
    Result<ValidateOptions> r = ValidateOptions::FromJson(j);
    return r.ok() ? std::string("ok") : r.status().ToString();
  };
  EXPECT_NE(err({{"checks", {{"blak_frame", false}}}}).find("blak_frame: unknown check"), std::string::npos);
  EXPECT_NE(err({{"checks", {{"black_frame", {{"max_men", 3}}}}}}).find("max_men"), std::string::npos);
  EXPECT_NE(err({{"checks", {{"black_frame", {{"severity", "fatal"}}}}}}).find("fatal"), std::string::npos);
  EXPECT_NE(err({{"action_relation", {{"kind", "delta"}, {"state", {"x"}}, {"action", Json::array()}}}})
                .find("paired"), std::string::npos);
  EXPECT_NE(err({{"limits", {{"state", {{"x", {1, 0}}}}}}}).find("lo <= hi"), std::string::npos);
  EXPECT_NE(err({{"image_every", 0}}).find("image_every"), std::string::npos);
}

TEST(ChecksTest, CleanEpisodeHasNoFindings) {
  const std::vector<Finding> f = CheckEpisode(Clean(), Json(), Options());
  EXPECT_TRUE(f.empty()) << Names(f);
}

TEST(ChecksTest, EachInjectedDefectIsNamedWithItsStep) {
  const ValidateOptions o = Options();
  {  // a timestamp jump (dropped frames) and a step back in time
    Episode ep = Clean();
    for (int t = 15; t < ep.num_steps(); ++t) ep.timestamps_s[t] += 0.5;
    ep.timestamps_s[30] = ep.timestamps_s[29];
    const std::vector<Finding> f = CheckEpisode(ep, Json(), o);
    ASSERT_EQ(Of(f, "timestamp_gap").size(), 1u) << Names(f);
    EXPECT_EQ(Of(f, "timestamp_gap")[0].step, 15);
    EXPECT_NE(Of(f, "timestamp_gap")[0].message.find("~5 frames dropped"), std::string::npos);
    ASSERT_EQ(Of(f, "timestamps_non_monotonic").size(), 1u);
    EXPECT_EQ(Of(f, "timestamps_non_monotonic")[0].step, 30);
    EXPECT_EQ(Of(f, "timestamps_non_monotonic")[0].severity, Severity::kError);
  }
  {  // an action inconsistent with the observed next state, and a state spike
    Episode ep = Clean();
    ep.action.at(12, 0) += 0.05;
    ep.state.at(25, 1) += 0.5;
    const std::vector<Finding> f = CheckEpisode(ep, Json(), o);
    std::vector<Finding> c = Of(f, "action_consistency");
    ASSERT_FALSE(c.empty()) << Names(f);
    EXPECT_EQ(c[0].step, 12);
    EXPECT_NE(c[0].message.find("action dx"), std::string::npos);
    std::vector<Finding> v = Of(f, "velocity_spike");
    ASSERT_FALSE(v.empty()) << Names(f);
    EXPECT_EQ(v[0].step, 25);
    EXPECT_NE(v[0].message.find("state y"), std::string::npos);
  }
  {  // a black frame, a frozen camera, an undecodable frame
    Episode ep = Clean();
    ep.cameras[0].rgb[7] = Png(cv::Mat(32, 32, CV_8UC3, cv::Scalar::all(1)));
    ep.cameras[0].rgb[21] = ep.cameras[0].rgb[20];
    ep.cameras[0].rgb[33] = "not an image";
    const std::vector<Finding> f = CheckEpisode(ep, Json(), o);
    ASSERT_EQ(Of(f, "black_frame").size(), 1u) << Names(f);
    EXPECT_EQ(Of(f, "black_frame")[0].step, 7);
    EXPECT_EQ(Of(f, "black_frame")[0].camera, "front");
    ASSERT_EQ(Of(f, "duplicate_frame").size(), 1u);
    EXPECT_EQ(Of(f, "duplicate_frame")[0].step, 21);
    ASSERT_EQ(Of(f, "decode_failed").size(), 1u);
    EXPECT_EQ(Of(f, "decode_failed")[0].step, 33);
  }
  {  // which frames are decoded. With the default image_every (4), defect frames at unsampled
     // steps are still found: they compress to a fraction of their neighbours' size. A frame of
     // normal size whose compressed data is damaged (header and trailer intact) is found only
     // when its step is decoded: at a sampled step, or at every step with image_every: 1.
    ASSERT_EQ(o.image_every, 4);
    Episode ep = Clean();
    ep.cameras[0].rgb[9] = Png(cv::Mat(32, 32, CV_8UC3, cv::Scalar::all(2)));
    cv::Mat flat(32, 32, CV_8UC3);
    cv::randu(flat, cv::Scalar::all(120), cv::Scalar::all(122));
    ep.cameras[0].rgb[13] = Png(flat);
    std::string& damaged = ep.cameras[0].rgb[17];
    for (size_t i = damaged.size() / 2; i < damaged.size() / 2 + 16; ++i) damaged[i] ^= 0x5a;
    std::vector<Finding> f = CheckEpisode(ep, Json(), o);
    ASSERT_EQ(Of(f, "black_frame").size(), 1u) << Names(f);
    EXPECT_EQ(Of(f, "black_frame")[0].step, 9);
    ASSERT_EQ(Of(f, "low_variance_frame").size(), 1u) << Names(f);
    EXPECT_EQ(Of(f, "low_variance_frame")[0].step, 13);
    EXPECT_TRUE(Of(f, "decode_failed").empty()) << Names(f);
    ValidateOptions every = o;
    every.image_every = 1;
    f = CheckEpisode(ep, Json(), every);
    ASSERT_EQ(Of(f, "decode_failed").size(), 1u) << Names(f);
    EXPECT_EQ(Of(f, "decode_failed")[0].step, 17);
  }
  {  // a static episode without an instruction; a value outside the limits
    Episode ep = Clean();
    for (int t = 0; t < ep.num_steps(); ++t) {
      ep.state.at(t, 0) = 0.1;
      ep.state.at(t, 1) = 0.2;
      ep.action.at(t, 0) = ep.action.at(t, 1) = 0;
    }
    ep.instruction.clear();
    const std::vector<Finding> f = CheckEpisode(ep, Json(), o);
    EXPECT_EQ(Of(f, "static_episode").size(), 1u) << Names(f);
    EXPECT_EQ(Of(f, "missing_language").size(), 1u);
    Episode far = Clean();
    far.state.at(3, 0) = 1.5;
    const std::vector<Finding> g = CheckEpisode(far, Json(), o);
    ASSERT_FALSE(Of(g, "limits").empty()) << Names(g);
    EXPECT_EQ(Of(g, "limits")[0].step, 3);
    EXPECT_EQ(Of(g, "limits")[0].severity, Severity::kError);
  }
  {  // gripper chatter and non-binary values; NaN depth and a mostly empty depth frame
    Episode ep = Clean();
    ep.gripper_open[10] = 0;
    ep.gripper_open[11] = 1;
    ep.gripper_open[30] = 0.5;
    CameraStream& cam = ep.cameras[0];
    cam.depth_width = 4;
    cam.depth_height = 2;
    for (int t = 0; t < ep.num_steps(); ++t) cam.depth_m.push_back(std::vector<float>(8, 1.0f));
    cam.depth_m[5][2] = NAN;
    cam.depth_m[9] = std::vector<float>(8, 0.0f);
    const std::vector<Finding> f = CheckEpisode(ep, Json(), o);
    ASSERT_FALSE(Of(f, "gripper_chatter").empty()) << Names(f);
    EXPECT_EQ(Of(f, "gripper_chatter")[0].step, 11);
    ASSERT_EQ(Of(f, "gripper_not_binary").size(), 1u);
    EXPECT_EQ(Of(f, "gripper_not_binary")[0].step, 30);
    ASSERT_EQ(Of(f, "depth_nonfinite").size(), 1u);
    EXPECT_EQ(Of(f, "depth_nonfinite")[0].step, 5);
    ASSERT_EQ(Of(f, "depth_validity").size(), 1u);
    EXPECT_EQ(Of(f, "depth_validity")[0].step, 9);
  }
  {  // keyframes too close together
    const Json kf = {{"id", "synthetic/clean"},
                     {"keyframes", {{{"index", 10}}, {{"index", 11}}, {{"index", 39}}}}};
    const std::vector<Finding> f = CheckEpisode(Clean(), kf, o);
    ASSERT_EQ(Of(f, "keyframes_spacing").size(), 1u) << Names(f);
    EXPECT_EQ(Of(f, "keyframes_spacing")[0].step, 11);
  }
}

TEST(ChecksTest, WrappedEulerAnglesAreNoSpike) {
  // RLBench / LaST0 wrap Euler angles to [0, 2 pi): a smooth rotation through 0 jumps by 2 pi
  // in the stored values, which is not a spike; a real jump in an angle still is.
  Episode ep = Clean();
  ep.state.names[1] = "euler_z";
  for (int t = 0; t < ep.num_steps(); ++t) {
    ep.state.at(t, 1) = std::fmod(6.2 + 0.01 * t + 0.02 * std::sin(0.3 * t) + 2 * M_PI, 2 * M_PI);
  }
  ValidateOptions o = Options();
  o.relation = ActionRelation();
  std::vector<Finding> f = CheckEpisode(ep, Json(), o);
  EXPECT_TRUE(Of(f, "velocity_spike").empty()) << Names(f);
  EXPECT_TRUE(Of(f, "acceleration_spike").empty()) << Names(f);
  ep.state.at(30, 1) += 1.0;
  f = CheckEpisode(ep, Json(), o);
  ASSERT_FALSE(Of(f, "velocity_spike").empty());
  EXPECT_EQ(Of(f, "velocity_spike")[0].step, 30);
}

TEST(ChecksTest, DisabledChecksAndSeverityOverridesApply) {
  Result<ValidateOptions> o = ValidateOptions::FromJson(
      {{"checks", {{"black_frame", {{"severity", "error"}, {"max_mean", 50}}}, {"duplicate_frame", false}}}});
  ASSERT_TRUE(o.ok());
  Episode ep = Clean();
  ep.cameras[0].rgb[7] = Png(cv::Mat(32, 32, CV_8UC3, cv::Scalar::all(40)));
  ep.cameras[0].rgb[8] = ep.cameras[0].rgb[7];
  const std::vector<Finding> f = CheckEpisode(ep, Json(), *o);
  ASSERT_EQ(Of(f, "black_frame").size(), 2u) << Names(f);
  EXPECT_EQ(Of(f, "black_frame")[0].severity, Severity::kError);
  EXPECT_TRUE(Of(f, "duplicate_frame").empty());
}

TEST(ChecksTest, ContentHashIsEqualForEqualContents) {
  Episode a = Clean(), b = Clean();
  b.id = "other";
  b.cameras.clear();
  EXPECT_EQ(ContentHash(a), ContentHash(b));
  b.state.at(3, 0) += 1e-12;
  EXPECT_NE(ContentHash(a), ContentHash(b));
}

}  // namespace
}  // namespace lastcot
