// Test support for the rosbag reader: writes bags with Debian's real message types
// (sensor_msgs, geometry_msgs, std_msgs through rosbag::Bag::write) and reads messages back with
// Debian's own deserializers. The reader decodes the wire format itself, so these give the tests
// an independent encoder and decoder to compare against.
//
// Compiled as C++17 (the generated ROS message headers do not compile as C++20); the interface
// below is plain std types. Errors throw std::runtime_error (tests only).
//
// Usage:
//   testbags::Writer w("/tmp/x.bag");
//   w.CameraInfo("/cam/depth/camera_info", 1, 640, 480, {600, 0, 320, 0, 600, 240, 0, 0, 1});
//   w.Image("/cam/depth/image", 2, 2, 640, 480, "16UC1", pixels);
//   w.Close();
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace lastcot::testbags {

class Writer {
 public:
  // Times are nanoseconds; bag times must be > 0.
  explicit Writer(const std::string& path, bool lz4 = true);
  ~Writer();
  Writer(const Writer&) = delete;
  Writer& operator=(const Writer&) = delete;

  // sensor_msgs/Image. step 0 = width * bytes per pixel. rs_depth_units: write librealsense's
  // variant (a float32 depth_units after the data, same md5sum).
  void Image(const std::string& topic, int64_t bag_ns, int64_t stamp_ns, uint32_t width,
             uint32_t height, const std::string& encoding, const std::vector<uint8_t>& data,
             uint32_t step = 0, bool big_endian = false,
             std::optional<float> rs_depth_units = std::nullopt);
  void CameraInfo(const std::string& topic, int64_t bag_ns, uint32_t width, uint32_t height,
                  const std::array<double, 9>& k, const std::vector<double>& d = {},
                  const std::string& model = "plumb_bob");
  // geometry_msgs/Transform: translation, quaternion x, y, z, w.
  void Transform(const std::string& topic, int64_t bag_ns, const std::array<double, 3>& t,
                 const std::array<double, 4>& q);
  void Float32(const std::string& topic, int64_t bag_ns, float v);
  void UInt32(const std::string& topic, int64_t bag_ns, uint32_t v);
  // realsense_msgs/StreamInfo as librealsense writes it.
  void StreamInfo(const std::string& topic, int64_t bag_ns, uint32_t fps,
                  const std::string& encoding);
  void JointState(const std::string& topic, int64_t bag_ns, int64_t stamp_ns,
                  const std::vector<std::string>& names, const std::vector<double>& position,
                  const std::vector<double>& velocity = {}, const std::vector<double>& effort = {});
  void PoseStamped(const std::string& topic, int64_t bag_ns, int64_t stamp_ns,
                   const std::array<double, 3>& p, const std::array<double, 4>& q);
  void Float64MultiArray(const std::string& topic, int64_t bag_ns, const std::vector<double>& v);
  void Close();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

struct ImageData {
  int64_t bag_ns = 0, stamp_ns = 0;
  uint32_t width = 0, height = 0, step = 0;
  std::string encoding;
  bool big_endian = false;
  std::vector<uint8_t> data;
};
struct CameraInfoData {
  uint32_t width = 0, height = 0;
  std::string distortion_model;
  std::vector<double> d;
  std::array<double, 9> k{};
};

// Messages of one topic in bag order, deserialized by Debian's sensor_msgs / geometry_msgs /
// std_msgs (rosbag::MessageInstance::instantiate).
std::vector<ImageData> ReadImages(const std::string& bag, const std::string& topic);
std::vector<CameraInfoData> ReadCameraInfos(const std::string& bag, const std::string& topic);
// translation x, y, z, quaternion x, y, z, w
std::vector<std::array<double, 7>> ReadTransforms(const std::string& bag, const std::string& topic);
std::vector<float> ReadFloat32s(const std::string& bag, const std::string& topic);
// Every topic with its datatype, "topic type" per entry, sorted.
std::vector<std::string> ListTopics(const std::string& bag);

// md5sum of Debian's definition of `datatype` ("sensor_msgs/Image", ...); "" when not handled.
std::string Md5Of(const std::string& datatype);

}  // namespace lastcot::testbags
