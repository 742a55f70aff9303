// C++17: Debian's generated ROS1 message headers do not compile as C++20.
#include "formats/rosbag/rosbag_test_bags.h"

#include <geometry_msgs/PoseStamped.h>
#include <geometry_msgs/Transform.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <sensor_msgs/JointState.h>
#include <std_msgs/Float32.h>
#include <std_msgs/Float64MultiArray.h>
#include <std_msgs/UInt32.h>

#include <set>
#include <stdexcept>

// realsense_msgs/StreamInfo (librealsense's own message, not packaged by Debian).
namespace realsense_msgs {
struct StreamInfo {
  uint32_t fps = 0;
  std::string encoding;
  uint8_t is_recommended = 0;
};
}  // namespace realsense_msgs

// librealsense's sensor_msgs/Image: the standard fields plus a float32 depth_units after them,
// under the standard md5sum.
namespace lastcot::testbags {
struct RsImage {
  sensor_msgs::Image image;
  float depth_units = 0;
};
}  // namespace lastcot::testbags

namespace ros {
namespace message_traits {
template <>
struct MD5Sum<realsense_msgs::StreamInfo> {
  static const char* value() { return "311d7e24eac31bb87271d041bf70ff7d"; }
  static const char* value(const realsense_msgs::StreamInfo&) { return value(); }
};
template <>
struct DataType<realsense_msgs::StreamInfo> {
  static const char* value() { return "realsense_msgs/StreamInfo"; }
  static const char* value(const realsense_msgs::StreamInfo&) { return value(); }
};
template <>
struct Definition<realsense_msgs::StreamInfo> {
  static const char* value() { return "uint32 fps\nstring encoding\nbool is_recommended\n"; }
  static const char* value(const realsense_msgs::StreamInfo&) { return value(); }
};
template <>
struct MD5Sum<lastcot::testbags::RsImage> {
  static const char* value() { return MD5Sum<sensor_msgs::Image>::value(); }
  static const char* value(const lastcot::testbags::RsImage&) { return value(); }
};
template <>
struct DataType<lastcot::testbags::RsImage> {
  static const char* value() { return "sensor_msgs/Image"; }
  static const char* value(const lastcot::testbags::RsImage&) { return value(); }
};
template <>
struct Definition<lastcot::testbags::RsImage> {
  static const char* value() { return Definition<sensor_msgs::Image>::value(); }
  static const char* value(const lastcot::testbags::RsImage&) { return value(); }
};
}  // namespace message_traits
namespace serialization {
template <>
struct Serializer<realsense_msgs::StreamInfo> {
  template <typename Stream, typename T>
  inline static void allInOne(Stream& stream, T m) {
    stream.next(m.fps);
    stream.next(m.encoding);
    stream.next(m.is_recommended);
  }
  ROS_DECLARE_ALLINONE_SERIALIZER
};
template <>
struct Serializer<lastcot::testbags::RsImage> {
  template <typename Stream, typename T>
  inline static void allInOne(Stream& stream, T m) {
    stream.next(m.image);
    stream.next(m.depth_units);
  }
  ROS_DECLARE_ALLINONE_SERIALIZER
};
}  // namespace serialization
}  // namespace ros

namespace lastcot::testbags {
namespace {

ros::Time At(int64_t ns) {
  ros::Time t;
  t.fromNSec(static_cast<uint64_t>(ns));
  return t;
}

int BytesPerPixel(const std::string& enc) {
  if (enc == "16UC1" || enc == "mono16") return 2;
  if (enc == "32FC1" || enc == "rgba8" || enc == "bgra8") return 4;
  if (enc == "rgb8" || enc == "bgr8") return 3;
  return 1;
}

template <typename Fn>
void ForEach(const std::string& path, const std::string& topic, Fn fn) {
  rosbag::Bag bag(path, rosbag::bagmode::Read);
  rosbag::View view(bag, rosbag::TopicQuery(topic));
  for (const rosbag::MessageInstance& m : view) fn(m);
  bag.close();
}

}  // namespace

struct Writer::Impl {
  rosbag::Bag bag;
};

Writer::Writer(const std::string& path, bool lz4) : impl_(new Impl) {
  impl_->bag.open(path, rosbag::bagmode::Write);
  if (lz4) impl_->bag.setCompression(rosbag::compression::LZ4);
}

Writer::~Writer() {
  try {
    Close();
  } catch (...) {
  }
}

void Writer::Close() {
  if (impl_->bag.isOpen()) impl_->bag.close();
}

void Writer::Image(const std::string& topic, int64_t bag_ns, int64_t stamp_ns, uint32_t width,
                   uint32_t height, const std::string& encoding, const std::vector<uint8_t>& data,
                   uint32_t step, bool big_endian, std::optional<float> rs_depth_units) {
  sensor_msgs::Image img;
  img.header.stamp = At(stamp_ns);
  img.header.frame_id = "camera";
  img.width = width;
  img.height = height;
  img.encoding = encoding;
  img.is_bigendian = big_endian ? 1 : 0;
  img.step = step != 0 ? step : width * BytesPerPixel(encoding);
  img.data = data;
  if (rs_depth_units) {
    RsImage rs;
    rs.image = img;
    rs.depth_units = *rs_depth_units;
    impl_->bag.write(topic, At(bag_ns), rs);
  } else {
    impl_->bag.write(topic, At(bag_ns), img);
  }
}

void Writer::CameraInfo(const std::string& topic, int64_t bag_ns, uint32_t width, uint32_t height,
                        const std::array<double, 9>& k, const std::vector<double>& d,
                        const std::string& model) {
  sensor_msgs::CameraInfo info;
  info.width = width;
  info.height = height;
  info.distortion_model = model;
  info.D = d;
  for (int i = 0; i < 9; ++i) info.K[i] = k[i];
  info.R = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  info.P = {k[0], k[1], k[2], 0, k[3], k[4], k[5], 0, k[6], k[7], k[8], 0};
  impl_->bag.write(topic, At(bag_ns), info);
}

void Writer::Transform(const std::string& topic, int64_t bag_ns, const std::array<double, 3>& t,
                       const std::array<double, 4>& q) {
  geometry_msgs::Transform tf;
  tf.translation.x = t[0];
  tf.translation.y = t[1];
  tf.translation.z = t[2];
  tf.rotation.x = q[0];
  tf.rotation.y = q[1];
  tf.rotation.z = q[2];
  tf.rotation.w = q[3];
  impl_->bag.write(topic, At(bag_ns), tf);
}

void Writer::Float32(const std::string& topic, int64_t bag_ns, float v) {
  std_msgs::Float32 m;
  m.data = v;
  impl_->bag.write(topic, At(bag_ns), m);
}

void Writer::UInt32(const std::string& topic, int64_t bag_ns, uint32_t v) {
  std_msgs::UInt32 m;
  m.data = v;
  impl_->bag.write(topic, At(bag_ns), m);
}

void Writer::StreamInfo(const std::string& topic, int64_t bag_ns, uint32_t fps,
                        const std::string& encoding) {
  realsense_msgs::StreamInfo m;
  m.fps = fps;
  m.encoding = encoding;
  m.is_recommended = 0;
  impl_->bag.write(topic, At(bag_ns), m);
}

void Writer::JointState(const std::string& topic, int64_t bag_ns, int64_t stamp_ns,
                        const std::vector<std::string>& names, const std::vector<double>& position,
                        const std::vector<double>& velocity, const std::vector<double>& effort) {
  sensor_msgs::JointState m;
  m.header.stamp = At(stamp_ns);
  m.name = names;
  m.position = position;
  m.velocity = velocity;
  m.effort = effort;
  impl_->bag.write(topic, At(bag_ns), m);
}

void Writer::PoseStamped(const std::string& topic, int64_t bag_ns, int64_t stamp_ns,
                         const std::array<double, 3>& p, const std::array<double, 4>& q) {
  geometry_msgs::PoseStamped m;
  m.header.stamp = At(stamp_ns);
  m.header.frame_id = "base";
  m.pose.position.x = p[0];
  m.pose.position.y = p[1];
  m.pose.position.z = p[2];
  m.pose.orientation.x = q[0];
  m.pose.orientation.y = q[1];
  m.pose.orientation.z = q[2];
  m.pose.orientation.w = q[3];
  impl_->bag.write(topic, At(bag_ns), m);
}

void Writer::Float64MultiArray(const std::string& topic, int64_t bag_ns,
                               const std::vector<double>& v) {
  std_msgs::Float64MultiArray m;
  std_msgs::MultiArrayDimension dim;
  dim.label = "x";
  dim.size = static_cast<uint32_t>(v.size());
  dim.stride = static_cast<uint32_t>(v.size());
  m.layout.dim.push_back(dim);
  m.data = v;
  impl_->bag.write(topic, At(bag_ns), m);
}

std::vector<ImageData> ReadImages(const std::string& bag, const std::string& topic) {
  std::vector<ImageData> out;
  ForEach(bag, topic, [&](const rosbag::MessageInstance& m) {
    sensor_msgs::Image::ConstPtr img = m.instantiate<sensor_msgs::Image>();
    if (!img) throw std::runtime_error(topic + " is not a sensor_msgs/Image");
    ImageData d;
    d.bag_ns = static_cast<int64_t>(m.getTime().toNSec());
    d.stamp_ns = static_cast<int64_t>(img->header.stamp.toNSec());
    d.width = img->width;
    d.height = img->height;
    d.step = img->step;
    d.encoding = img->encoding;
    d.big_endian = img->is_bigendian != 0;
    d.data = img->data;
    out.push_back(std::move(d));
  });
  return out;
}

std::vector<CameraInfoData> ReadCameraInfos(const std::string& bag, const std::string& topic) {
  std::vector<CameraInfoData> out;
  ForEach(bag, topic, [&](const rosbag::MessageInstance& m) {
    sensor_msgs::CameraInfo::ConstPtr info = m.instantiate<sensor_msgs::CameraInfo>();
    if (!info) throw std::runtime_error(topic + " is not a sensor_msgs/CameraInfo");
    CameraInfoData d;
    d.width = info->width;
    d.height = info->height;
    d.distortion_model = info->distortion_model;
    d.d = info->D;
    for (int i = 0; i < 9; ++i) d.k[i] = info->K[i];
    out.push_back(std::move(d));
  });
  return out;
}

std::vector<std::array<double, 7>> ReadTransforms(const std::string& bag,
                                                  const std::string& topic) {
  std::vector<std::array<double, 7>> out;
  ForEach(bag, topic, [&](const rosbag::MessageInstance& m) {
    geometry_msgs::Transform::ConstPtr tf = m.instantiate<geometry_msgs::Transform>();
    if (!tf) throw std::runtime_error(topic + " is not a geometry_msgs/Transform");
    out.push_back({tf->translation.x, tf->translation.y, tf->translation.z, tf->rotation.x,
                   tf->rotation.y, tf->rotation.z, tf->rotation.w});
  });
  return out;
}

std::vector<float> ReadFloat32s(const std::string& bag, const std::string& topic) {
  std::vector<float> out;
  ForEach(bag, topic, [&](const rosbag::MessageInstance& m) {
    std_msgs::Float32::ConstPtr v = m.instantiate<std_msgs::Float32>();
    if (!v) throw std::runtime_error(topic + " is not a std_msgs/Float32");
    out.push_back(v->data);
  });
  return out;
}

std::vector<std::string> ListTopics(const std::string& path) {
  std::set<std::string> out;
  rosbag::Bag bag(path, rosbag::bagmode::Read);
  rosbag::View view(bag);
  for (const rosbag::ConnectionInfo* c : view.getConnections()) {
    out.insert(c->topic + " " + c->datatype);
  }
  bag.close();
  return std::vector<std::string>(out.begin(), out.end());
}

std::string Md5Of(const std::string& datatype) {
  using namespace ros::message_traits;
  if (datatype == "sensor_msgs/Image") return MD5Sum<sensor_msgs::Image>::value();
  if (datatype == "sensor_msgs/CameraInfo") return MD5Sum<sensor_msgs::CameraInfo>::value();
  if (datatype == "sensor_msgs/JointState") return MD5Sum<sensor_msgs::JointState>::value();
  if (datatype == "geometry_msgs/Transform") return MD5Sum<geometry_msgs::Transform>::value();
  if (datatype == "geometry_msgs/PoseStamped") return MD5Sum<geometry_msgs::PoseStamped>::value();
  if (datatype == "std_msgs/Float32") return MD5Sum<std_msgs::Float32>::value();
  if (datatype == "std_msgs/Float64MultiArray") {
    return MD5Sum<std_msgs::Float64MultiArray>::value();
  }
  return "";
}

}  // namespace lastcot::testbags
