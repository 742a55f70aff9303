// fuzz_rosbag: the ROS1 bag reader path (formats/rosbag: ReadRosbagEpisode = CheckBagFile ->
// rosbag::Bag/View (Debian's rosbag_storage, uninstrumented) -> lastcot's wire-format decoders ->
// episode assembly). The input is written to a scratch .bag file and read with three fixed
// option sets: librealsense defaults (camera only), librealsense topics with JointState state /
// PoseStamped action / Float64MultiArray, and a generic depth-only 32FC1 layout.
#include <cstdint>
#include <cstdlib>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "formats/rosbag/rosbag_reader.h"
#include "fuzz/fuzz_util.h"

namespace {

std::vector<lastcot::RosbagOptions> MakeOptions() {
  std::vector<nlohmann::json> js = {
      {{"state", "timestamp"}},
      nlohmann::json::parse(R"({
        "state": {"topic": "/joint_states", "fields": ["position", "velocity"]},
        "action": {"topic": "/ee_pose"},
        "timestamps": "header"})"),
      nlohmann::json::parse(R"({
        "state": {"topic": "/gripper_cmd", "names": ["g0", "g1"]},
        "depth_topic": "/cam/depth/image_raw", "color_topic": "",
        "timestamps": "bag", "depth_scale": 0.001, "control_rate_hz": 30})"),
  };
  std::vector<lastcot::RosbagOptions> out;
  for (const auto& j : js) {
    auto o = lastcot::RosbagOptions::FromJson(j);
    if (!o.ok()) {
      std::fprintf(stderr, "fuzz_rosbag: bad options %s: %s\n", j.dump().c_str(),
                   o.status().ToString().c_str());
      std::abort();
    }
    out.push_back(*o);
  }
  return out;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const lastcot::fuzz::ScratchFile file(".bag");
  static const std::vector<lastcot::RosbagOptions> options = MakeOptions();
  file.Write(data, size);
  for (const lastcot::RosbagOptions& o : options) {
    lastcot::RosbagStats stats;
    auto ep = lastcot::ReadRosbagEpisode(file.path(), "fuzz/input", "fuzz", o, &stats);
    if (!ep.ok()) {
      if (ep.status().message().empty()) std::abort();
      continue;
    }
    if (stats.steps != static_cast<int64_t>(ep->timestamps_s.size())) std::abort();
  }
  return 0;
}
