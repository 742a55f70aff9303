#include "formats/rosbag/rosbag_reader.h"

#include <ros/serialization.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <deque>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <mutex>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <regex>
#include <set>
#include <sstream>

#include "pipeline/geometry.h"
#include "pipeline/image.h"
#include "pipeline/json_util.h"
#include "pipeline/log.h"

// A message's bytes, read with every length checked against the chunk they sit in.
//
// rosbag_storage 1.15 trusts the lengths inside a chunk: Bag::readMessageDataIntoStream and
// readMessageDataSize (behind MessageInstance::size) read the record header at the index entry's
// offset and then memcpy data_size bytes, neither checked against the decompressed chunk, so a
// corrupt length read 32 MB past a 30 KB buffer (found by fuzz/fuzz_rosbag.cc; regression
// fuzz/regressions/fuzz_rosbag/chunk_message_data_overflow.bag). MessageInstance::write(stream)
// calls readMessageDataIntoStream<Stream>; this explicit specialization for lastcot's own stream
// type (a member, so it may use the chunk buffer) walks the records with bounds checks and
// throws rosbag's BagFormatException instead of reading out of bounds. MessageInstance::size()
// is never called: the stream grows its vector to the checked size.
namespace lastcot {
struct CheckedMessageStream {
  std::vector<uint8_t>* out;
};
}  // namespace lastcot

template <>
void rosbag::Bag::readMessageDataIntoStream<lastcot::CheckedMessageStream>(
    IndexEntry const& index_entry, lastcot::CheckedMessageStream& stream) const {
  if (version_ != 200) {
    throw BagFormatException("only ROS bag format 2.0 is read");
  }
  decompressChunk(index_entry.chunk_pos);
  const uint8_t* data = current_buffer_->getData();
  const uint64_t size = current_buffer_->getSize();
  uint64_t at = index_entry.offset;
  auto u32 = [&](uint64_t pos) {
    uint32_t v = 0;
    std::memcpy(&v, data + pos, 4);
    return v;
  };
  // Connection and message-definition records may precede the message data record (rosbag's
  // readMessageDataHeaderFromBuffer skips them the same way: header, then the 4-byte length).
  for (int records = 0;; ++records) {
    if (records > 1024 || at + 4 > size) {
      throw BagFormatException("corrupt chunk: a message record at chunk offset " +
                               std::to_string(at) + " lies past the chunk's " +
                               std::to_string(size) + " bytes");
    }
    const uint64_t header_len = u32(at);
    if (at + 4 + header_len + 4 > size) {
      throw BagFormatException("corrupt chunk: the message header at chunk offset " +
                               std::to_string(at) + " claims " + std::to_string(header_len) +
                               " bytes, past the chunk's " + std::to_string(size));
    }
    ros::Header header;
    std::string error;
    if (!header.parse(const_cast<uint8_t*>(data + at + 4), static_cast<uint32_t>(header_len),
                      error)) {
      throw BagFormatException("corrupt message header at chunk offset " + std::to_string(at) +
                               ": " + error);
    }
    const auto& fields = *header.getValues();
    auto op_it = fields.find(OP_FIELD_NAME);
    if (op_it == fields.end() || op_it->second.size() != 1) {
      throw BagFormatException("corrupt message header at chunk offset " + std::to_string(at) +
                               ": no op field");
    }
    const uint8_t op = static_cast<uint8_t>(op_it->second[0]);
    const uint64_t data_size = u32(at + 4 + header_len);
    at += 4 + header_len + 4;
    if (op == OP_MSG_DEF || op == OP_CONNECTION) continue;
    if (op != OP_MSG_DATA) throw BagFormatException("Expected MSG_DATA op not found");
    if (at + data_size > size) {
      throw BagFormatException("corrupt chunk: a message of " + std::to_string(data_size) +
                               " bytes at chunk offset " + std::to_string(at) +
                               " runs past the chunk's " + std::to_string(size) + " bytes");
    }
    stream.out->assign(data + at, data + at + data_size);
    return;
  }
}

namespace lastcot {
namespace {

namespace fs = std::filesystem;
using Json = nlohmann::json;

static_assert(std::endian::native == std::endian::little, "the ROS1 wire format is little-endian");

const char kWhere[] = "rosbag options";

// md5sums of the message definitions this reader decodes (Debian's sensor_msgs 1.13,
// geometry_msgs 1.13, std_msgs 0.5; realsense_msgs/StreamInfo as librealsense writes it). A
// connection declaring another md5sum has another layout and is refused; "*" is accepted.
constexpr char kImageType[] = "sensor_msgs/Image";
constexpr char kImageMd5[] = "060021388200f6f0f447d0fcd9c64743";
constexpr char kCameraInfoType[] = "sensor_msgs/CameraInfo";
constexpr char kCameraInfoMd5[] = "c9a58c1b0b154e0e6da7578cb991d214";
constexpr char kTransformType[] = "geometry_msgs/Transform";
constexpr char kTransformMd5[] = "ac9eff44abf714214112b05d54a3cf9b";
constexpr char kFloat32Type[] = "std_msgs/Float32";
constexpr char kFloat32Md5[] = "73fcbf46b49191e672908e50842a83d4";
constexpr char kJointStateType[] = "sensor_msgs/JointState";
constexpr char kJointStateMd5[] = "3066dcd76a6cfaef579bd0f34173e9fd";
constexpr char kPoseStampedType[] = "geometry_msgs/PoseStamped";
constexpr char kPoseStampedMd5[] = "d3812c3cbc69362b77dc0b19b345f8f5";
constexpr char kFloat64ArrayType[] = "std_msgs/Float64MultiArray";
constexpr char kFloat64ArrayMd5[] = "4b7d974086d4060e7db4613a7e6c3ba4";
constexpr char kStreamInfoType[] = "realsense_msgs/StreamInfo";
constexpr char kStreamInfoMd5[] = "311d7e24eac31bb87271d041bf70ff7d";

std::string Num(double v) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%.6f", v);
  return buf;
}
std::string Seconds(int64_t ns) { return Num(static_cast<double>(ns) * 1e-9); }

// ---------------------------------------------------------------------------------------------
// ROS1 wire format, bounds-checked. A read past the end sets !ok() and returns zeros.

class Wire {
 public:
  Wire(const uint8_t* p, size_t n) : p_(p), end_(p + n) {}
  bool ok() const { return ok_; }
  size_t remaining() const { return static_cast<size_t>(end_ - p_); }
  const uint8_t* pos() const { return p_; }

  uint8_t U8() {
    if (!Need(1)) return 0;
    return *p_++;
  }
  uint32_t U32() {
    uint32_t v = 0;
    if (Need(4)) std::memcpy(&v, p_, 4), p_ += 4;
    return v;
  }
  float F32() {
    float v = 0;
    if (Need(4)) std::memcpy(&v, p_, 4), p_ += 4;
    return v;
  }
  double F64() {
    double v = 0;
    if (Need(8)) std::memcpy(&v, p_, 8), p_ += 8;
    return v;
  }
  int64_t Time() {  // ros::Time: uint32 sec, uint32 nsec
    const uint32_t sec = U32();
    const uint32_t nsec = U32();
    return static_cast<int64_t>(sec) * 1000000000 + nsec;
  }
  std::string String() {
    const uint32_t n = U32();
    if (!Need(n)) return {};
    std::string s(reinterpret_cast<const char*>(p_), n);
    p_ += n;
    return s;
  }
  // uint8[]: returns the start and sets *n; no copy.
  const uint8_t* Bytes(uint32_t* n) {
    *n = U32();
    if (!Need(*n)) return nullptr;
    const uint8_t* start = p_;
    p_ += *n;
    return start;
  }
  std::vector<double> F64Array() {
    const uint32_t n = U32();
    if (!Need(static_cast<size_t>(n) * 8)) return {};
    std::vector<double> v(n);
    if (n > 0) std::memcpy(v.data(), p_, static_cast<size_t>(n) * 8);  // data() may be null at 0
    p_ += static_cast<size_t>(n) * 8;
    return v;
  }
  void F64Fixed(double* out, size_t n) {
    for (size_t i = 0; i < n; ++i) out[i] = F64();
  }
  std::vector<std::string> StringArray() {
    const uint32_t n = U32();
    if (!Need(static_cast<size_t>(n) * 4)) return {};  // each string takes at least 4 bytes
    std::vector<std::string> v;
    v.reserve(n);
    for (uint32_t i = 0; i < n && ok_; ++i) v.push_back(String());
    return v;
  }

 private:
  bool Need(size_t n) {
    if (!ok_ || remaining() < n) {
      ok_ = false;
      return false;
    }
    return true;
  }
  const uint8_t* p_;
  const uint8_t* end_;
  bool ok_ = true;
};

Status Truncated(const Wire& w, size_t size, const char* type) {
  if (w.ok()) return Status::Ok();
  return DataLoss(std::string("the ") + type + " message (" + std::to_string(size) +
                  " bytes) ends early");
}

struct Header {
  uint32_t seq = 0;
  int64_t stamp_ns = 0;
  std::string frame_id;
};
Header ReadHeader(Wire& w) {
  Header h;
  h.seq = w.U32();
  h.stamp_ns = w.Time();
  h.frame_id = w.String();
  return h;
}

struct ImageMsg {
  Header header;
  uint32_t height = 0, width = 0;
  std::string encoding;
  uint8_t is_bigendian = 0;
  uint32_t step = 0;
  const uint8_t* data = nullptr;  // into the message buffer
  uint32_t data_size = 0;
  // librealsense appends a float32 depth_units to the Image messages it writes (4 bytes after
  // the data, outside the sensor_msgs definition).
  std::optional<float> trailing_float;
};

Result<ImageMsg> ParseImage(const std::vector<uint8_t>& buf) {
  Wire w(buf.data(), buf.size());
  ImageMsg m;
  m.header = ReadHeader(w);
  m.height = w.U32();
  m.width = w.U32();
  m.encoding = w.String();
  m.is_bigendian = w.U8();
  m.step = w.U32();
  m.data = w.Bytes(&m.data_size);
  LASTCOT_RETURN_IF_ERROR(Truncated(w, buf.size(), kImageType));
  if (w.remaining() == 4) {
    float f;
    std::memcpy(&f, w.pos(), 4);
    m.trailing_float = f;
  }
  return m;
}

struct CameraInfoMsg {
  Header header;
  uint32_t height = 0, width = 0;
  std::string distortion_model;
  std::vector<double> d;
  Mat3 k{};
};

Result<CameraInfoMsg> ParseCameraInfo(const std::vector<uint8_t>& buf) {
  Wire w(buf.data(), buf.size());
  CameraInfoMsg m;
  m.header = ReadHeader(w);
  m.height = w.U32();
  m.width = w.U32();
  m.distortion_model = w.String();
  m.d = w.F64Array();
  w.F64Fixed(m.k.data(), 9);
  double rest[9 + 12];  // R, P (not used)
  w.F64Fixed(rest, 21);
  w.U32();                              // binning_x
  w.U32();                              // binning_y
  for (int i = 0; i < 4; ++i) w.U32();  // roi x_offset, y_offset, height, width
  w.U8();                               // roi do_rectify
  LASTCOT_RETURN_IF_ERROR(Truncated(w, buf.size(), kCameraInfoType));
  return m;
}

struct RigidMsg {  // geometry_msgs/Transform or the pose of a PoseStamped
  double t[3] = {0, 0, 0};
  double q[4] = {0, 0, 0, 1};  // x, y, z, w
};

Result<RigidMsg> ParseTransform(const std::vector<uint8_t>& buf) {
  Wire w(buf.data(), buf.size());
  RigidMsg m;
  w.F64Fixed(m.t, 3);
  w.F64Fixed(m.q, 4);
  LASTCOT_RETURN_IF_ERROR(Truncated(w, buf.size(), kTransformType));
  return m;
}

Result<float> ParseFloat32(const std::vector<uint8_t>& buf) {
  Wire w(buf.data(), buf.size());
  const float v = w.F32();
  LASTCOT_RETURN_IF_ERROR(Truncated(w, buf.size(), kFloat32Type));
  return v;
}

Result<uint32_t> ParseStreamInfoFps(const std::vector<uint8_t>& buf) {
  Wire w(buf.data(), buf.size());
  const uint32_t fps = w.U32();
  w.String();  // encoding
  w.U8();      // is_recommended
  LASTCOT_RETURN_IF_ERROR(Truncated(w, buf.size(), kStreamInfoType));
  return fps;
}

struct JointStateMsg {
  Header header;
  std::vector<std::string> name;
  std::vector<double> position, velocity, effort;
};

Result<JointStateMsg> ParseJointState(const std::vector<uint8_t>& buf) {
  Wire w(buf.data(), buf.size());
  JointStateMsg m;
  m.header = ReadHeader(w);
  m.name = w.StringArray();
  m.position = w.F64Array();
  m.velocity = w.F64Array();
  m.effort = w.F64Array();
  LASTCOT_RETURN_IF_ERROR(Truncated(w, buf.size(), kJointStateType));
  return m;
}

Result<std::pair<Header, RigidMsg>> ParsePoseStamped(const std::vector<uint8_t>& buf) {
  Wire w(buf.data(), buf.size());
  std::pair<Header, RigidMsg> m;
  m.first = ReadHeader(w);
  w.F64Fixed(m.second.t, 3);
  w.F64Fixed(m.second.q, 4);
  LASTCOT_RETURN_IF_ERROR(Truncated(w, buf.size(), kPoseStampedType));
  return m;
}

Result<std::vector<double>> ParseFloat64Array(const std::vector<uint8_t>& buf) {
  Wire w(buf.data(), buf.size());
  const uint32_t dims = w.U32();  // MultiArrayLayout: dim[] {label, size, stride}, data_offset
  for (uint32_t i = 0; i < dims && w.ok(); ++i) {
    w.String();
    w.U32();
    w.U32();
  }
  w.U32();
  std::vector<double> data = w.F64Array();
  LASTCOT_RETURN_IF_ERROR(Truncated(w, buf.size(), kFloat64ArrayType));
  return data;
}

// ---------------------------------------------------------------------------------------------
// Rigid transforms (row-major 4x4).

Mat4 Identity4() { return {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1}; }

Mat4 Multiply(const Mat4& a, const Mat4& b) {
  Mat4 c{};
  for (int r = 0; r < 4; ++r)
    for (int k = 0; k < 4; ++k)
      for (int col = 0; col < 4; ++col) c[r * 4 + col] += a[r * 4 + k] * b[k * 4 + col];
  return c;
}

Mat4 InverseRigid(const Mat4& m) {
  Mat4 inv = Identity4();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) inv[r * 4 + c] = m[c * 4 + r];
  for (int r = 0; r < 3; ++r) {
    inv[r * 4 + 3] = -(inv[r * 4 + 0] * m[3] + inv[r * 4 + 1] * m[7] + inv[r * 4 + 2] * m[11]);
  }
  return inv;
}

// p_out = R(q) p_in + t, the quaternion (x, y, z, w) normalised; its norm must be 1 +- 1e-3.
Result<Mat4> FromQuaternion(const RigidMsg& m) {
  for (double v : m.t)
    if (!std::isfinite(v)) return InvalidData("the translation is not finite");
  const double n = std::sqrt(m.q[0] * m.q[0] + m.q[1] * m.q[1] + m.q[2] * m.q[2] + m.q[3] * m.q[3]);
  if (!std::isfinite(n) || std::abs(n - 1.0) > 1e-3) {
    return InvalidData("not a rigid transform: the rotation quaternion has norm " + Num(n));
  }
  const double x = m.q[0] / n, y = m.q[1] / n, z = m.q[2] / n, w = m.q[3] / n;
  return Mat4{1 - 2 * (y * y + z * z),
              2 * (x * y - z * w),
              2 * (x * z + y * w),
              m.t[0],
              2 * (x * y + z * w),
              1 - 2 * (x * x + z * z),
              2 * (y * z - x * w),
              m.t[1],
              2 * (x * z - y * w),
              2 * (y * z + x * w),
              1 - 2 * (x * x + y * y),
              m.t[2],
              0,
              0,
              0,
              1};
}


// ---------------------------------------------------------------------------------------------
// Bag access.

// rosbag::Bag's constructor and destructor load and unload the encryptor plugin through
// pluginlib / class_loader, which keep process-wide registries: serialise them.
std::mutex& BagLifetimeMutex() {
  static std::mutex mu;
  return mu;
}

// Header fields: (uint32 length, "name=value") until the end; every length within the header.
Status CheckHeaderFields(const std::string& h, uint64_t at, const char* what, uint8_t* op,
                         uint32_t* size = nullptr, std::optional<uint64_t>* chunk_pos = nullptr) {
  for (size_t i = 0; i < h.size();) {
    if (h.size() - i < 4) return DataLoss(std::string("corrupt ") + what + " at byte " + std::to_string(at));
    uint32_t n = 0;
    std::memcpy(&n, h.data() + i, 4);
    i += 4;
    if (n > h.size() - i || std::memchr(h.data() + i, '=', n) == nullptr) {
      return DataLoss(std::string("corrupt ") + what + " at byte " + std::to_string(at) +
                      ": a field of " + std::to_string(n) + " bytes in a header of " +
                      std::to_string(h.size()));
    }
    if (op != nullptr && n == 4 && h.compare(i, 3, "op=") == 0) *op = static_cast<uint8_t>(h[i + 3]);
    if (size != nullptr && n == 9 && h.compare(i, 5, "size=") == 0) std::memcpy(size, h.data() + i + 5, 4);
    if (chunk_pos != nullptr && n == 18 && h.compare(i, 10, "chunk_pos=") == 0) {
      uint64_t v = 0;
      std::memcpy(&v, h.data() + i + 10, 8);
      *chunk_pos = v;
    }
    i += n;
  }
  return Status::Ok();
}

// Walks every top-level record (chunks, index data, connections, chunk infos) before rosbag
// opens the file: rosbag trusts their lengths, and a corrupt length made it read past its
// buffer or allocate 4 GB (both found by fuzz/fuzz_rosbag.cc; regressions in fuzz/regressions).
// Connection records' data is itself a header (the connection header) and is checked too.
// rosbag then seeks to positions the file gives (the bag header's index_pos, each chunk info's
// chunk_pos) and reads a record there: each must be where the walk found a record (a chunk, for
// chunk_pos), or rosbag reads a length out of the middle of one (the fuzzer had it allocate
// 2.3 GB: fuzz/regressions/fuzz_rosbag/index_pos_inside_a_record.bag).
Status CheckBagRecords(std::ifstream& in, uint64_t size, uint64_t index_pos) {
  constexpr uint32_t kMaxHeader = 1u << 20;     // record headers are a few hundred bytes
  constexpr uint32_t kMaxConnection = 1u << 24;  // a connection header holds the msg definition
  // rosbag allocates a chunk's uncompressed size before decompressing it; recorders write chunks
  // of ~768 KiB (rosbag record's default) to a few MiB.
  constexpr uint32_t kMaxChunk = 1u << 30;
  constexpr uint8_t kConnection = 0x07, kChunk = 0x05, kChunkInfo = 0x06;
  std::set<uint64_t> records, chunks;
  std::vector<std::pair<uint64_t, uint64_t>> chunk_refs;  // (chunk info's byte, its chunk_pos)
  uint64_t pos = 13;
  while (pos < size) {
    auto read_u32 = [&](uint64_t at, uint32_t* v) {
      in.clear();
      in.seekg(static_cast<std::streamoff>(at));
      in.read(reinterpret_cast<char*>(v), 4);
      return static_cast<bool>(in);
    };
    uint32_t header_len = 0, data_len = 0;
    if (size - pos < 8 || !read_u32(pos, &header_len) || header_len > kMaxHeader ||
        header_len > size - pos - 8) {
      return DataLoss("truncated or corrupt: the record at byte " + std::to_string(pos) +
                      " has a header length of " + std::to_string(header_len) + " (file " +
                      std::to_string(size) + " bytes)");
    }
    std::string header(header_len, '\0');
    in.read(header.data(), header_len);
    if (!in) return DataLoss("truncated: the record header at byte " + std::to_string(pos));
    uint8_t op = 0;
    uint32_t chunk_size = 0;
    std::optional<uint64_t> chunk_pos;
    LASTCOT_RETURN_IF_ERROR(
        CheckHeaderFields(header, pos, "record header", &op, &chunk_size, &chunk_pos));
    records.insert(pos);
    if (op == kChunk) chunks.insert(pos);
    if (op == kChunkInfo && chunk_pos) chunk_refs.emplace_back(pos, *chunk_pos);
    if (op == kChunk && chunk_size > kMaxChunk) {
      return DataLoss("corrupt chunk record at byte " + std::to_string(pos) + ": an uncompressed "
                      "size of " + std::to_string(chunk_size) + " bytes (more than 1 GiB)");
    }
    const uint64_t data_at = pos + 4 + header_len;
    if (!read_u32(data_at, &data_len) || data_len > size - data_at - 4) {
      return DataLoss("truncated or corrupt: the record at byte " + std::to_string(pos) +
                      " has " + std::to_string(data_len) + " bytes of data, beyond the end of "
                      "the file");
    }
    if (op == kConnection) {
      if (data_len > kMaxConnection) {
        return DataLoss("corrupt connection record at byte " + std::to_string(pos) + ": " +
                        std::to_string(data_len) + " bytes");
      }
      std::string data(data_len, '\0');
      in.read(data.data(), data_len);
      if (!in) return DataLoss("truncated: the connection record at byte " + std::to_string(pos));
      LASTCOT_RETURN_IF_ERROR(CheckHeaderFields(data, pos, "connection header", nullptr));
    }
    pos = data_at + 4 + data_len;
  }
  if (!records.contains(index_pos)) {
    return DataLoss("corrupt: the bag's index_pos (byte " + std::to_string(index_pos) +
                    ") is not the start of a record");
  }
  for (const auto& [at, chunk_pos] : chunk_refs) {
    if (!chunks.contains(chunk_pos)) {
      return DataLoss("corrupt chunk info record at byte " + std::to_string(at) +
                      ": its chunk_pos (byte " + std::to_string(chunk_pos) +
                      ") is not the start of a chunk record");
    }
  }
  return Status::Ok();
}

// Reads the version line and the bag header record: catches truncated copies and unindexed bags
// (a recording that was not closed) with a clear message before rosbag throws a terse one.
Status CheckBagFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound("cannot open the file");
  std::error_code ec;
  const uint64_t size = fs::file_size(path, ec);
  if (ec) return IoError("cannot stat the file: " + ec.message());
  char line[13] = {};
  in.read(line, 13);
  if (in.gcount() < 13)
    return DataLoss("not a ROS1 bag: the file is " + std::to_string(size) + " bytes");
  if (std::memcmp(line, "#ROSBAG V1.2\n", 13) == 0) {
    // rosbag_storage's 1.2 path trusts its length fields (the fuzzer had it allocate 2.3 GB from
    // a topic index record), and 1.2 predates ROS Groovy (2012): refused rather than walked.
    return InvalidData("ROS bag format 1.2 is not supported, only 2.0: rewrite it with a ROS1 "
                       "install first, e.g. rosbag filter old.bag new.bag True");
  }
  if (std::memcmp(line, "#ROSBAG V2.0\n", 13) != 0) {
    return DataLoss("not a ROS1 bag (no '#ROSBAG V2.0' line at the start)");
  }
  uint32_t header_len = 0;
  in.read(reinterpret_cast<char*>(&header_len), 4);
  if (!in || header_len > (1u << 20)) return DataLoss("truncated or corrupt: no bag header record");
  std::string header(header_len, '\0');
  in.read(header.data(), header_len);
  if (!in) return DataLoss("truncated: the bag header record is cut off");
  std::optional<uint64_t> index_pos;
  for (size_t i = 0; i + 4 <= header.size();) {
    uint32_t n = 0;
    std::memcpy(&n, header.data() + i, 4);
    i += 4;
    if (n > header.size() - i) return DataLoss("corrupt bag header record");
    const std::string field = header.substr(i, n);
    i += n;
    if (field.size() == 10 + 8 && field.compare(0, 10, "index_pos=") == 0) {
      uint64_t v = 0;
      std::memcpy(&v, field.data() + 10, 8);
      index_pos = v;
    }
  }
  if (!index_pos) return DataLoss("corrupt bag header record (no index_pos)");
  if (*index_pos == 0) {
    return DataLoss(
        "the bag is not indexed: the recording was not closed cleanly (`rosbag "
        "reindex` repairs it)");
  }
  if (*index_pos >= size) {
    return DataLoss("truncated: the bag's index should start at byte " +
                    std::to_string(*index_pos) + " but the file has " + std::to_string(size) +
                    " bytes");
  }
  return CheckBagRecords(in, size, *index_pos);
}

struct TopicInfo {
  std::string datatype;
  std::string md5sum;
};

class BagFile {
 public:
  static Result<std::unique_ptr<BagFile>> Open(const std::string& path) {
    LASTCOT_RETURN_IF_ERROR(CheckBagFile(path));
    auto f = std::unique_ptr<BagFile>(new BagFile());
    std::lock_guard<std::mutex> lock(BagLifetimeMutex());
    try {
      f->bag_ = std::make_unique<rosbag::Bag>();
      f->bag_->open(path, rosbag::bagmode::Read);
      rosbag::View all(*f->bag_);
      for (const rosbag::ConnectionInfo* c : all.getConnections()) {
        TopicInfo& t = f->topics_[c->topic];
        if (!t.datatype.empty() && (t.datatype != c->datatype || t.md5sum != c->md5sum)) {
          return InvalidData("topic " + c->topic + " has connections of different types (" +
                             t.datatype + ", " + c->datatype + ")");
        }
        t.datatype = c->datatype;
        t.md5sum = c->md5sum;
      }
    } catch (const std::exception& e) {
      return DataLoss(std::string("cannot read the bag: ") + e.what());
    }
    return f;
  }
  ~BagFile() {
    std::lock_guard<std::mutex> lock(BagLifetimeMutex());
    try {
      if (bag_) bag_->close();
    } catch (...) {
    }
    bag_.reset();
  }

  const std::map<std::string, TopicInfo>& topics() const { return topics_; }
  const TopicInfo* Find(const std::string& topic) const {
    auto it = topics_.find(topic);
    return it == topics_.end() ? nullptr : &it->second;
  }

  // Checks the topic exists with `type` (and its md5sum); `what` names its role in errors.
  Status Expect(const std::string& topic, const char* type, const char* md5,
                const std::string& what) const {
    const TopicInfo* t = Find(topic);
    if (t == nullptr) return NotFound(what + " topic " + topic + " is not in the bag");
    if (t->datatype != type) {
      return InvalidData(what + " topic " + topic + " is a " + t->datatype + ", expected a " +
                         type);
    }
    if (t->md5sum != md5 && t->md5sum != "*") {
      return InvalidData(what + " topic " + topic + ": " + type + " with md5sum " + t->md5sum +
                         ", expected " + md5 + " (a different message definition)");
    }
    return Status::Ok();
  }

  // Topics of `type`, sorted, for error messages.
  std::string TopicsOfType(const std::vector<std::string>& types) const {
    std::string out;
    for (const auto& [name, t] : topics_) {
      if (std::find(types.begin(), types.end(), t.datatype) != types.end()) {
        out += (out.empty() ? "" : ", ") + name;
      }
    }
    return out.empty() ? "none" : out;
  }

  // Calls fn(message, index on its topic, bytes) for every message of `topic`, in bag time
  // order. Errors from fn and from reading name the message.
  template <typename Fn>
  Status ForEach(const std::string& topic, Fn fn) {
    try {
      rosbag::View view(*bag_, rosbag::TopicQuery(topic));
      int64_t index = 0;
      for (const rosbag::MessageInstance& m : view) {
        Status st = Read(m, &buffer_);
        if (st.ok()) st = fn(m, index, buffer_);
        if (!st.ok()) return st.WithContext("message " + std::to_string(index));
        ++index;
      }
    } catch (const std::exception& e) {
      return DataLoss(std::string("cannot read the bag: ") + e.what());
    }
    return Status::Ok();
  }

  static Status Read(const rosbag::MessageInstance& m, std::vector<uint8_t>* buf) {
    try {
      CheckedMessageStream s{buf};
      m.write(s);
    } catch (const std::exception& e) {
      return DataLoss(std::string("cannot read the message (corrupt bag?): ") + e.what());
    }
    return Status::Ok();
  }

  rosbag::Bag& bag() { return *bag_; }

 private:
  BagFile() = default;
  std::unique_ptr<rosbag::Bag> bag_;
  std::map<std::string, TopicInfo> topics_;
  std::vector<uint8_t> buffer_;
};

// librealsense's topic layout: /device_<d>/sensor_<s>/<Stream>_<i>/...
struct RsStream {
  std::string sensor;  // "/device_0/sensor_0"
  std::string stream;  // "/device_0/sensor_0/Depth_0"
};
std::optional<RsStream> ParseRsImageTopic(const std::string& topic) {
  static const std::regex re(R"(^(/device_\d+/sensor_\d+)/[A-Za-z]+_\d+/image/data$)");
  std::smatch m;
  if (!std::regex_match(topic, m, re)) return std::nullopt;
  return RsStream{m[1].str(), topic.substr(0, topic.size() - std::string("/image/data").size())};
}

Result<std::string> FindRsImageTopic(const BagFile& bag, const std::string& stream_name,
                                     const std::string& option) {
  const std::regex re("^/device_\\d+/sensor_\\d+/" + stream_name + "_\\d+/image/data$");
  std::vector<std::string> found;
  for (const auto& [topic, info] : bag.topics()) {
    if (info.datatype == kImageType && std::regex_match(topic, re)) found.push_back(topic);
  }
  if (found.size() == 1) return found[0];
  const std::string images = bag.TopicsOfType({kImageType});
  if (found.empty()) {
    return NotFound("no librealsense " + stream_name + " image topic (/device_<d>/sensor_<s>/" +
                    stream_name + "_<i>/image/data); image topics: " + images + "; set input." +
                    option);
  }
  return InvalidData("several librealsense " + stream_name + " image topics (" + images +
                     "); choose one with input." + option);
}

// The camera info topic of an image topic: librealsense <stream>/info/camera_info, else the
// sibling "camera_info".
std::string DefaultInfoTopic(const std::string& image_topic) {
  if (auto rs = ParseRsImageTopic(image_topic)) return rs->stream + "/info/camera_info";
  const size_t slash = image_topic.rfind('/');
  return (slash == std::string::npos ? std::string() : image_topic.substr(0, slash)) +
         "/camera_info";
}

// ---------------------------------------------------------------------------------------------
// Frames.

struct Frame {
  int64_t time_ns = 0;  // the time used for matching (header stamp or bag time)
  int64_t bag_ns = 0;
  int64_t index = 0;    // message index on its topic
  size_t instance = 0;  // into the instance store
  uint32_t width = 0, height = 0;
  std::string encoding;
  std::optional<float> trailing_float;
};

struct InfoAt {
  int64_t bag_ns;
  CameraInfoMsg info;
};

// Pixel size of the encodings accepted.
int DepthBytes(const std::string& enc) {
  if (enc == "16UC1" || enc == "mono16") return 2;
  if (enc == "32FC1") return 4;
  return 0;
}
int ColorChannels(const std::string& enc) {
  if (enc == "rgb8" || enc == "bgr8") return 3;
  if (enc == "rgba8" || enc == "bgra8") return 4;
  if (enc == "mono8") return 1;
  return 0;
}

Status CheckImageLayout(const ImageMsg& img, int bytes_per_pixel) {
  if (img.width == 0 || img.height == 0) return InvalidData("the image is empty (0 pixels)");
  const uint64_t row = static_cast<uint64_t>(img.width) * bytes_per_pixel;
  if (img.step < row) {
    return InvalidData("row step " + std::to_string(img.step) + " is less than width * " +
                       std::to_string(bytes_per_pixel) + " = " + std::to_string(row));
  }
  const uint64_t need = static_cast<uint64_t>(img.step) * (img.height - 1) + row;
  if (img.data_size < need) {
    return DataLoss("the image has " + std::to_string(img.data_size) + " data bytes, " +
                    std::to_string(img.width) + "x" + std::to_string(img.height) + " " +
                    img.encoding + " needs " + std::to_string(need));
  }
  return Status::Ok();
}

std::vector<float> DepthMetres(const ImageMsg& img, double scale, int64_t* invalid) {
  std::vector<float> out(static_cast<size_t>(img.width) * img.height);
  const bool big = img.is_bigendian != 0;
  for (uint32_t r = 0; r < img.height; ++r) {
    const uint8_t* p = img.data + static_cast<size_t>(r) * img.step;
    float* o = out.data() + static_cast<size_t>(r) * img.width;
    if (img.encoding == "32FC1") {
      for (uint32_t c = 0; c < img.width; ++c, p += 4) {
        uint32_t bits;
        std::memcpy(&bits, p, 4);
        if (big) bits = __builtin_bswap32(bits);
        float v = std::bit_cast<float>(bits);
        if (!std::isfinite(v) || v < 0) {
          v = 0.f;
          ++*invalid;
        }
        o[c] = v;
      }
    } else {
      for (uint32_t c = 0; c < img.width; ++c, p += 2) {
        const uint16_t v =
            big ? static_cast<uint16_t>(p[0] << 8 | p[1]) : static_cast<uint16_t>(p[0] | p[1] << 8);
        o[c] = v == 0 ? 0.f : static_cast<float>(v * scale);
      }
    }
  }
  return out;
}

Result<std::string> EncodePng(const ImageMsg& img) {
  const int ch = ColorChannels(img.encoding);
  const int type = ch == 1 ? CV_8UC1 : ch == 3 ? CV_8UC3 : CV_8UC4;
  const bool swap = img.encoding == "rgb8" || img.encoding == "rgba8";  // OpenCV wants BGR(A)
  cv::Mat mat(static_cast<int>(img.height), static_cast<int>(img.width), type);
  for (uint32_t r = 0; r < img.height; ++r) {
    const uint8_t* src = img.data + static_cast<size_t>(r) * img.step;
    uint8_t* dst = mat.ptr<uint8_t>(static_cast<int>(r));
    std::memcpy(dst, src, static_cast<size_t>(img.width) * ch);
    if (swap) {
      for (uint32_t c = 0; c < img.width; ++c) std::swap(dst[c * ch], dst[c * ch + 2]);
    }
  }
  return EncodeImage(".png", mat, {cv::IMWRITE_PNG_COMPRESSION, 3});
}

// The camera info for a frame received at bag_ns: the last one received at or before it, else
// the first. `infos` is in bag time order (realsense-ros publishes one per frame).
const CameraInfoMsg& InfoFor(const std::vector<InfoAt>& infos, int64_t bag_ns) {
  auto it = std::upper_bound(infos.begin(), infos.end(), bag_ns,
                             [](int64_t t, const InfoAt& i) { return t < i.bag_ns; });
  return it == infos.begin() ? infos.front().info : std::prev(it)->info;
}

// ---------------------------------------------------------------------------------------------
// State / action topics.

struct Series {
  std::vector<std::string> names;
  std::vector<int64_t> times;
  std::vector<std::vector<double>> values;
};

Result<Series> ReadMappedTopic(BagFile& bag, const RosbagTopicMapping& map, bool header_time) {
  const TopicInfo* info = bag.Find(map.topic);
  if (info == nullptr) {
    return NotFound("topic " + map.topic + " is not in the bag (topics it could map: " +
                    bag.TopicsOfType({kJointStateType, kPoseStampedType, kFloat64ArrayType}) + ")");
  }
  const std::string type = info->datatype;
  const char* md5 = type == kJointStateType     ? kJointStateMd5
                    : type == kPoseStampedType  ? kPoseStampedMd5
                    : type == kFloat64ArrayType ? kFloat64ArrayMd5
                                                : nullptr;
  if (md5 == nullptr) {
    return InvalidData("topic " + map.topic + " is a " + type + "; state and action map " +
                       kJointStateType + ", " + kPoseStampedType + " or " + kFloat64ArrayType);
  }
  LASTCOT_RETURN_IF_ERROR(bag.Expect(map.topic, type.c_str(), md5, "the"));
  if (type != kJointStateType && (!map.fields.empty() || !map.joints.empty())) {
    return InvalidArgument("topic " + map.topic + " is a " + type +
                           ": fields and joints apply to sensor_msgs/JointState only");
  }
  if (type == kFloat64ArrayType && header_time) {
    return InvalidArgument("topic " + map.topic + " is a " + type +
                           ", which has no header stamp: it can only be matched by bag time "
                           "(set input.timestamps: bag)");
  }
  const std::vector<std::string> fields =
      map.fields.empty() ? std::vector<std::string>{"position"} : map.fields;

  Series s;
  std::vector<std::string> full_names;
  std::vector<std::string> joints = map.joints;
  std::vector<std::pair<int64_t, std::vector<double>>> rows;
  Status st = bag.ForEach(
      map.topic,
      [&](const rosbag::MessageInstance& m, int64_t index,
          const std::vector<uint8_t>& buf) -> Status {
        std::vector<double> full;
        int64_t stamp = 0;
        if (type == kJointStateType) {
          LASTCOT_ASSIGN_OR_RETURN(JointStateMsg js, ParseJointState(buf));
          stamp = js.header.stamp_ns;
          if (joints.empty()) {
            if (js.name.empty()) return InvalidData("the first JointState names no joints");
            joints = js.name;
          }
          std::vector<size_t> at;  // joint -> index in this message
          for (const std::string& j : joints) {
            auto it = std::find(js.name.begin(), js.name.end(), j);
            if (it == js.name.end()) return InvalidData("JointState has no joint '" + j + "'");
            at.push_back(static_cast<size_t>(it - js.name.begin()));
          }
          for (const std::string& f : fields) {
            const std::vector<double>& v = f == "position"   ? js.position
                                           : f == "velocity" ? js.velocity
                                                             : js.effort;
            if (v.size() != js.name.size()) {
              return InvalidData("JointState " + f + " has " + std::to_string(v.size()) +
                                 " values for " + std::to_string(js.name.size()) + " names");
            }
            for (size_t a : at) full.push_back(v[a]);
          }
          if (full_names.empty()) {
            for (const std::string& f : fields) {
              for (const std::string& j : joints)
                full_names.push_back(f == "position" ? j : j + "_" + f);
            }
          }
        } else if (type == kPoseStampedType) {
          LASTCOT_ASSIGN_OR_RETURN(auto pose, ParsePoseStamped(buf));
          stamp = pose.first.stamp_ns;
          full = {pose.second.t[0], pose.second.t[1], pose.second.t[2], pose.second.q[0],
                  pose.second.q[1], pose.second.q[2], pose.second.q[3]};
          if (full_names.empty()) full_names = {"x", "y", "z", "qx", "qy", "qz", "qw"};
        } else {
          LASTCOT_ASSIGN_OR_RETURN(full, ParseFloat64Array(buf));
          if (full_names.empty()) {
            const std::string base = map.topic.substr(map.topic.rfind('/') + 1);
            for (size_t i = 0; i < full.size(); ++i)
              full_names.push_back(base + "_" + std::to_string(i));
          }
        }
        if (full.size() != full_names.size()) {
          return InvalidData("has " + std::to_string(full.size()) +
                             " values, the first message had " + std::to_string(full_names.size()));
        }
        if (header_time && stamp == 0) {
          return InvalidData(
              "the header stamp is 0 (set input.timestamps: bag to use the bag time)");
        }
        rows.emplace_back(header_time ? stamp : static_cast<int64_t>(m.getTime().toNSec()),
                          std::move(full));
        (void)index;
        return Status::Ok();
      });
  if (!st.ok()) return st.WithContext("topic " + map.topic);
  if (rows.empty()) return InvalidData("topic " + map.topic + " has no messages");

  std::vector<int64_t> indices = map.indices;
  if (indices.empty()) {
    for (size_t i = 0; i < full_names.size(); ++i) indices.push_back(static_cast<int64_t>(i));
  }
  for (int64_t i : indices) {
    if (i >= static_cast<int64_t>(full_names.size())) {
      return InvalidArgument("topic " + map.topic + ": index " + std::to_string(i) +
                             " is out of range (the messages have " +
                             std::to_string(full_names.size()) + " values)");
    }
  }
  const bool pose = map.pose != PoseLayout::kNone;
  if (pose && static_cast<int>(indices.size()) != PoseLayoutWidth(map.pose)) {
    return InvalidArgument("topic " + map.topic + ": pose " + PoseLayoutName(map.pose) + " needs " +
                           std::to_string(PoseLayoutWidth(map.pose)) + " values, " +
                           std::to_string(indices.size()) + " are selected (indices)");
  }
  const size_t columns = pose ? Last0PoseSuffixes().size() : indices.size();
  if (!map.names.empty()) {
    if (map.names.size() != columns) {
      return InvalidArgument("topic " + map.topic + ": " + std::to_string(map.names.size()) +
                             " names for " + std::to_string(columns) + " values");
    }
    s.names = map.names;
  } else if (pose) {
    s.names = Last0PoseSuffixes();
  } else {
    for (int64_t i : indices) s.names.push_back(full_names[i]);
  }
  std::stable_sort(rows.begin(), rows.end(),
                   [](const auto& a, const auto& b) { return a.first < b.first; });
  for (auto& [t, full] : rows) {
    s.times.push_back(t);
    std::vector<double> v;
    for (int64_t i : indices) v.push_back(full[i]);
    if (pose) {
      Result<std::array<double, 6>> p = PoseToLast0State(v.data(), map.pose);
      if (!p.ok()) {
        return p.status().WithContext("topic " + map.topic + ": message at " + std::to_string(t) +
                                      " ns");
      }
      v.assign(p->begin(), p->end());
    }
    s.values.push_back(std::move(v));
  }
  return s;
}

// ---------------------------------------------------------------------------------------------
// One bag.

class BagDecoder {
 public:
  BagDecoder(const std::string& path, const RosbagOptions& o, RosbagStats* stats)
      : path_(path), o_(o), stats_(*stats) {}

  Result<Episode> Run(const std::string& id, const std::string& dataset) {
    LASTCOT_ASSIGN_OR_RETURN(bag_, BagFile::Open(path_));
    const bool header_time = o_.timestamps == "header";

    // Topics.
    if (o_.depth_topic) {
      depth_topic_ = *o_.depth_topic;
    } else {
      LASTCOT_ASSIGN_OR_RETURN(depth_topic_, FindRsImageTopic(*bag_, "Depth", "depth_topic"));
    }
    if (o_.color_topic) {
      color_topic_ = *o_.color_topic;
    } else {
      Result<std::string> c = FindRsImageTopic(*bag_, "Color", "color_topic");
      if (!c.ok()) {
        return c.status().WithContext("colour (set input.color_topic: \"\" for depth only)");
      }
      color_topic_ = *c;
    }
    stats_.depth_topic = depth_topic_;
    stats_.color_topic = color_topic_;
    LASTCOT_RETURN_IF_ERROR(bag_->Expect(depth_topic_, kImageType, kImageMd5, "depth"));
    if (has_color()) {
      LASTCOT_RETURN_IF_ERROR(bag_->Expect(color_topic_, kImageType, kImageMd5, "colour"));
    }

    // Camera infos.
    LASTCOT_ASSIGN_OR_RETURN(depth_infos_,
                             ReadInfos(o_.depth_info_topic.value_or(DefaultInfoTopic(depth_topic_)),
                                       "depth", "depth_info_topic"));
    if (has_color()) {
      LASTCOT_ASSIGN_OR_RETURN(
          color_infos_, ReadInfos(o_.color_info_topic.value_or(DefaultInfoTopic(color_topic_)),
                                  "colour", "color_info_topic"));
    }

    // Frames (headers only; the pixels are read again for the steps kept).
    LASTCOT_ASSIGN_OR_RETURN(depth_, ReadFrames(depth_topic_, header_time, true));
    if (has_color()) {
      LASTCOT_ASSIGN_OR_RETURN(color_, ReadFrames(color_topic_, header_time, false));
    }
    stats_.depth_frames = static_cast<int64_t>(depth_.size());
    stats_.color_frames = static_cast<int64_t>(color_.size());
    if (depth_.empty()) return InvalidData("depth topic " + depth_topic_ + " has no messages");
    if (has_color() && color_.empty()) {
      return InvalidData("colour topic " + color_topic_ + " has no messages");
    }

    LASTCOT_ASSIGN_OR_RETURN(const std::optional<uint32_t> fps, ReadFps());
    LASTCOT_RETURN_IF_ERROR(ResolveTolerance(fps));
    LASTCOT_RETURN_IF_ERROR(ResolveDepthScale());
    LASTCOT_RETURN_IF_ERROR(ResolveRegistration());

    // Steps: depth frames with a colour frame, then with state and action.
    std::vector<int64_t> depth_times, color_times;
    for (const Frame& f : depth_) depth_times.push_back(f.time_ns);
    for (const Frame& f : color_) color_times.push_back(f.time_ns);
    std::vector<std::pair<size_t, int64_t>> steps;  // (depth, colour or -1)
    if (has_color()) {
      const std::vector<int64_t> match =
          MatchNearest(depth_times, color_times, tolerance_ns_, true);
      for (size_t i = 0; i < match.size(); ++i) {
        if (match[i] >= 0) steps.emplace_back(i, match[i]);
      }
      stats_.depth_without_color = static_cast<int64_t>(depth_.size() - steps.size());
      stats_.color_unused = static_cast<int64_t>(color_.size() - steps.size());
      if (steps.empty()) return NoPairsError(depth_times, color_times);
    } else {
      for (size_t i = 0; i < depth_.size(); ++i) steps.emplace_back(i, -1);
    }

    std::optional<Series> state, action;
    std::vector<int64_t> state_row, action_row;
    if (!o_.state_timestamp) {
      Result<Series> s = ReadMappedTopic(*bag_, o_.state, header_time);
      if (!s.ok()) return s.status().WithContext("state");
      state = std::move(s).value();
      LASTCOT_RETURN_IF_ERROR(
          KeepWith(*state, o_.state, "state", &steps, &state_row, &stats_.dropped_no_state));
    }
    if (o_.action) {
      Result<Series> a = ReadMappedTopic(*bag_, *o_.action, header_time);
      if (!a.ok()) return a.status().WithContext("action");
      action = std::move(a).value();
      // Re-match state rows for the steps that survive the action filter.
      std::vector<std::pair<size_t, int64_t>> before = steps;
      LASTCOT_RETURN_IF_ERROR(
          KeepWith(*action, *o_.action, "action", &steps, &action_row, &stats_.dropped_no_action));
      if (state) {
        std::vector<int64_t> kept;
        size_t k = 0;
        for (size_t i = 0; i < before.size() && k < steps.size(); ++i) {
          if (before[i] == steps[k]) {
            kept.push_back(state_row[i]);
            ++k;
          }
        }
        state_row = std::move(kept);
      }
    }
    const int64_t n = static_cast<int64_t>(steps.size());
    stats_.steps = n;

    Episode ep;
    ep.id = id;
    ep.dataset = dataset;
    ep.instruction = o_.instruction;
    ep.control_rate_hz = o_.control_rate_hz.value_or(fps ? static_cast<double>(*fps) : 0.0);
    ep.timestamps_synthetic = false;
    const int64_t t0 = depth_[steps[0].first].time_ns;
    for (const auto& [d, c] : steps) {
      ep.timestamps_s.push_back(static_cast<double>(depth_[d].time_ns - t0) * 1e-9);
    }
    if (state) {
      ep.state = NamedMatrix(state->names, n);
      for (int64_t i = 0; i < n; ++i) {
        std::copy(state->values[state_row[i]].begin(), state->values[state_row[i]].end(),
                  ep.state.row(i));
      }
    } else {
      ep.state = NamedMatrix({"time_s"}, n);
      for (int64_t i = 0; i < n; ++i) ep.state.at(i, 0) = ep.timestamps_s[i];
    }
    if (action) {
      ep.action = NamedMatrix(action->names, n);
      for (int64_t i = 0; i < n; ++i) {
        std::copy(action->values[action_row[i]].begin(), action->values[action_row[i]].end(),
                  ep.action.row(i));
      }
    }

    CameraStream cam;
    LASTCOT_RETURN_IF_ERROR(ReadCamera(steps, &cam));
    ep.cameras.push_back(std::move(cam));
    ep.provenance = Provenance{"rosbag", path_, 0};
    return ep;
  }

 private:
  bool has_color() const { return !color_topic_.empty(); }

  Result<std::vector<InfoAt>> ReadInfos(const std::string& topic, const std::string& what,
                                        const std::string& option) {
    if (bag_->Find(topic) == nullptr) {
      return NotFound("missing camera info: the " + what + " camera info topic " + topic +
                      " is not in the bag (CameraInfo topics: " +
                      bag_->TopicsOfType({kCameraInfoType}) + "; set input." + option + ")");
    }
    LASTCOT_RETURN_IF_ERROR(
        bag_->Expect(topic, kCameraInfoType, kCameraInfoMd5, what + " camera info"));
    std::vector<InfoAt> infos;
    bool warned = false;
    Status st = bag_->ForEach(
        topic,
        [&](const rosbag::MessageInstance& m, int64_t, const std::vector<uint8_t>& buf) -> Status {
          LASTCOT_ASSIGN_OR_RETURN(CameraInfoMsg info, ParseCameraInfo(buf));
          if (info.k[0] == 0 || info.k[4] == 0 || info.k[8] == 0) {
            return InvalidData("the camera info has no intrinsics (K is zero)");
          }
          for (double v : info.k)
            if (!std::isfinite(v)) return InvalidData("the camera info K is not finite");
          const bool distorted =
              std::any_of(info.d.begin(), info.d.end(), [](double v) { return v != 0.0; });
          if (distorted && !warned) {
            warned = true;
            LogWarn("rosbag: " + path_ + ": " + topic + ": distortion (" + info.distortion_model +
                    ") is not part of the canonical model and is dropped");
          }
          infos.push_back({static_cast<int64_t>(m.getTime().toNSec()), std::move(info)});
          return Status::Ok();
        });
    if (!st.ok()) return st.WithContext("topic " + topic);
    if (infos.empty()) {
      return NotFound("missing camera info: topic " + topic + " has no messages");
    }
    return infos;
  }

  Result<std::vector<Frame>> ReadFrames(const std::string& topic, bool header_time, bool depth) {
    std::vector<Frame> frames;
    Status st = bag_->ForEach(
        topic,
        [&](const rosbag::MessageInstance& m, int64_t index,
            const std::vector<uint8_t>& buf) -> Status {
          LASTCOT_ASSIGN_OR_RETURN(ImageMsg img, ParseImage(buf));
          if (depth ? DepthBytes(img.encoding) == 0 : ColorChannels(img.encoding) == 0) {
            return InvalidData(depth ? "depth encoding '" + img.encoding +
                                           "' is not 16UC1, mono16 or 32FC1"
                                     : "colour encoding '" + img.encoding +
                                           "' is not rgb8, bgr8, rgba8, bgra8 or mono8");
          }
          LASTCOT_RETURN_IF_ERROR(CheckImageLayout(
              img, depth ? DepthBytes(img.encoding) : ColorChannels(img.encoding)));
          if (!frames.empty() && (img.width != frames[0].width || img.height != frames[0].height ||
                                  img.encoding != frames[0].encoding)) {
            return InvalidData(std::to_string(img.width) + "x" + std::to_string(img.height) + " " +
                               img.encoding + ", message 0 is " + std::to_string(frames[0].width) +
                               "x" + std::to_string(frames[0].height) + " " + frames[0].encoding);
          }
          if (header_time && img.header.stamp_ns == 0) {
            return InvalidData(
                "the header stamp is 0 (set input.timestamps: bag to use the bag time)");
          }
          Frame f;
          f.bag_ns = static_cast<int64_t>(m.getTime().toNSec());
          f.time_ns = header_time ? img.header.stamp_ns : f.bag_ns;
          f.index = index;
          f.instance = instances_.size();
          f.width = img.width;
          f.height = img.height;
          f.encoding = img.encoding;
          f.trailing_float = img.trailing_float;
          instances_.push_back(m);
          frames.push_back(std::move(f));
          return Status::Ok();
        });
    if (!st.ok()) return st.WithContext("topic " + topic);
    std::stable_sort(frames.begin(), frames.end(),
                     [](const Frame& a, const Frame& b) { return a.time_ns < b.time_ns; });
    return frames;
  }

  // The depth stream's fps from librealsense's StreamInfo, when the bag has it.
  Result<std::optional<uint32_t>> ReadFps() {
    auto rs = ParseRsImageTopic(depth_topic_);
    if (!rs) return std::optional<uint32_t>();
    const std::string topic = rs->stream + "/info";
    if (bag_->Find(topic) == nullptr) return std::optional<uint32_t>();
    LASTCOT_RETURN_IF_ERROR(bag_->Expect(topic, kStreamInfoType, kStreamInfoMd5, "stream info"));
    std::optional<uint32_t> fps;
    Status st = bag_->ForEach(
        topic,
        [&](const rosbag::MessageInstance&, int64_t, const std::vector<uint8_t>& buf) -> Status {
          LASTCOT_ASSIGN_OR_RETURN(uint32_t v, ParseStreamInfoFps(buf));
          if (!fps && v > 0) fps = v;
          return Status::Ok();
        });
    if (!st.ok()) return st.WithContext("topic " + topic);
    return fps;
  }

  Status ResolveTolerance(std::optional<uint32_t> fps) {
    if (o_.sync_tolerance_s) {
      tolerance_ns_ = std::llround(*o_.sync_tolerance_s * 1e9);
    } else if (fps) {
      tolerance_ns_ = std::llround(1e9 / (2.0 * *fps));
    } else {
      std::vector<int64_t> gaps;
      for (size_t i = 1; i < depth_.size(); ++i) {
        if (depth_[i].time_ns > depth_[i - 1].time_ns) {
          gaps.push_back(depth_[i].time_ns - depth_[i - 1].time_ns);
        }
      }
      if (gaps.empty()) {
        return InvalidArgument(
            "cannot derive the sync tolerance (no frame rate in the bag and "
            "fewer than two depth frames): set input.sync_tolerance_s");
      }
      std::nth_element(gaps.begin(), gaps.begin() + gaps.size() / 2, gaps.end());
      tolerance_ns_ = gaps[gaps.size() / 2] / 2;
    }
    stats_.sync_tolerance_s = static_cast<double>(tolerance_ns_) * 1e-9;
    return Status::Ok();
  }

  Status ResolveDepthScale() {
    if (depth_[0].encoding == "32FC1") {
      scale_ = 1.0;
      stats_.depth_scale = 0.0;
      return Status::Ok();
    }
    std::optional<double> recorded;
    std::string source;
    // librealsense: <sensor>/option/Depth_Units/value (older versions: "Depth Units").
    if (auto rs = ParseRsImageTopic(depth_topic_)) {
      for (const char* name : {"/option/Depth_Units/value", "/option/Depth Units/value"}) {
        const std::string topic = rs->sensor + name;
        if (bag_->Find(topic) == nullptr) continue;
        LASTCOT_RETURN_IF_ERROR(bag_->Expect(topic, kFloat32Type, kFloat32Md5, "depth units"));
        Status st = bag_->ForEach(
            topic,
            [&](const rosbag::MessageInstance&, int64_t,
                const std::vector<uint8_t>& buf) -> Status {
              LASTCOT_ASSIGN_OR_RETURN(float v, ParseFloat32(buf));
              if (!std::isfinite(v) || v <= 0) {
                return InvalidData("depth units " + Num(v) + " is not a positive number");
              }
              if (recorded && *recorded != v) {
                return InvalidData("depth units change during the recording (" + Num(*recorded) +
                                   " -> " + Num(v) + "): not supported");
              }
              recorded = v;
              return Status::Ok();
            });
        if (!st.ok()) return st.WithContext("topic " + topic);
        if (recorded) {
          source = "Depth_Units topic";
          break;
        }
      }
      // librealsense's own Image extension (only in its bags, which carry /file_version).
      if (!recorded && bag_->Find("/file_version") != nullptr && depth_[0].trailing_float) {
        const float v = *depth_[0].trailing_float;
        bool same = std::isfinite(v) && v > 0;
        for (const Frame& f : depth_) same = same && f.trailing_float && *f.trailing_float == v;
        if (same) {
          recorded = v;
          source = "image depth_units";
        }
      }
    }
    if (recorded && o_.depth_scale &&
        std::abs(*recorded - *o_.depth_scale) > 1e-6 * std::abs(*recorded)) {
      return InvalidArgument("input.depth_scale " + Num(*o_.depth_scale) +
                             " contradicts the recording's depth units " + Num(*recorded) + " (" +
                             source + "); leave depth_scale unset");
    }
    if (recorded) {
      scale_ = *recorded;
    } else if (o_.depth_scale) {
      scale_ = *o_.depth_scale;
      source = "recipe";
    } else {
      scale_ = 0.001;
      source = "default";
    }
    stats_.depth_scale = scale_;
    stats_.depth_scale_source = source;
    return Status::Ok();
  }

  // librealsense extrinsics of an image topic's stream: (group, stream_from_reference).
  Result<std::optional<std::pair<int, Mat4>>> RsExtrinsics(const std::string& image_topic) {
    auto rs = ParseRsImageTopic(image_topic);
    if (!rs) return std::optional<std::pair<int, Mat4>>();
    const std::string prefix = rs->stream + "/tf/";
    std::optional<std::pair<int, Mat4>> found;
    for (const auto& [topic, info] : bag_->topics()) {
      if (topic.size() <= prefix.size() || topic.compare(0, prefix.size(), prefix) != 0 ||
          topic.size() - prefix.size() > 6 ||
          !std::all_of(topic.begin() + prefix.size(), topic.end(),
                       [](char ch) { return ch >= '0' && ch <= '9'; })) {
        continue;
      }
      const int group = std::stoi(topic.substr(prefix.size()));
      if (found) {
        return InvalidData("several extrinsics topics for " + rs->stream +
                           "; set input.color_from_depth");
      }
      LASTCOT_RETURN_IF_ERROR(bag_->Expect(topic, kTransformType, kTransformMd5, "extrinsics"));
      std::optional<Mat4> tf;
      Status st = bag_->ForEach(
          topic,
          [&](const rosbag::MessageInstance&, int64_t, const std::vector<uint8_t>& buf) -> Status {
            LASTCOT_ASSIGN_OR_RETURN(RigidMsg msg, ParseTransform(buf));
            LASTCOT_ASSIGN_OR_RETURN(Mat4 t, FromQuaternion(msg));
            if (tf && *tf != t) return InvalidData("the extrinsics change during the recording");
            tf = t;
            return Status::Ok();
          });
      if (!st.ok()) return st.WithContext("topic " + topic);
      if (!tf) return InvalidData("extrinsics topic " + topic + " has no messages");
      found = std::make_pair(group, *tf);
    }
    return found;
  }

  Status ResolveRegistration() {
    if (!has_color()) {
      stats_.registration = "none";
      return Status::Ok();
    }
    const std::string sizes =
        std::to_string(depth_[0].width) + "x" + std::to_string(depth_[0].height) + " depth, " +
        std::to_string(color_[0].width) + "x" + std::to_string(color_[0].height) + " colour";
    if (o_.color_from_depth) {
      color_from_depth_ = *o_.color_from_depth;
      stats_.registration = "recipe";
      return Status::Ok();
    }
    if (o_.aligned) {
      if (depth_[0].width != color_[0].width || depth_[0].height != color_[0].height) {
        return InvalidData(
            "input.aligned says colour is registered to depth, but the sizes "
            "differ (" +
            sizes + ")");
      }
      stats_.registration = "aligned";
      return Status::Ok();
    }
    LASTCOT_ASSIGN_OR_RETURN(auto depth_ext, RsExtrinsics(depth_topic_));
    LASTCOT_ASSIGN_OR_RETURN(auto color_ext, RsExtrinsics(color_topic_));
    if (!depth_ext || !color_ext) {
      return NotFound("no depth-to-colour registration (" + sizes +
                      "): the bag has no librealsense extrinsics (<stream>/tf/<n>) for " +
                      (depth_ext ? color_topic_ : depth_topic_) +
                      "; set input.color_from_depth (4x4) or input.aligned: true");
    }
    if (depth_ext->first != color_ext->first) {
      return InvalidData("the depth and colour extrinsics refer to different reference streams (" +
                         std::to_string(depth_ext->first) + ", " +
                         std::to_string(color_ext->first) + "); set input.color_from_depth");
    }
    color_from_depth_ = Multiply(color_ext->second, InverseRigid(depth_ext->second));
    stats_.registration = "bag extrinsics";
    return Status::Ok();
  }

  // Keeps the steps that have a message of `series` within the mapping's tolerance; rows[i] is
  // the message row for steps[i] afterwards.
  Status KeepWith(const Series& series, const RosbagTopicMapping& map, const std::string& what,
                  std::vector<std::pair<size_t, int64_t>>* steps, std::vector<int64_t>* rows,
                  int64_t* dropped) {
    const int64_t tol = map.tolerance_s ? std::llround(*map.tolerance_s * 1e9) : tolerance_ns_;
    std::vector<int64_t> times;
    for (const auto& [d, c] : *steps) times.push_back(depth_[d].time_ns);
    const std::vector<int64_t> match = MatchNearest(times, series.times, tol, false);
    std::vector<std::pair<size_t, int64_t>> kept;
    rows->clear();
    for (size_t i = 0; i < steps->size(); ++i) {
      if (match[i] < 0) continue;
      kept.push_back((*steps)[i]);
      rows->push_back(match[i]);
    }
    *dropped = static_cast<int64_t>(steps->size() - kept.size());
    if (kept.empty()) {
      return InvalidData(what + ": no step has a " + map.topic + " message within " + Seconds(tol) +
                         " s (" + std::to_string(series.times.size()) + " messages at [" +
                         Seconds(series.times.front()) + ", " + Seconds(series.times.back()) +
                         "] s, steps at [" + Seconds(times.front()) + ", " + Seconds(times.back()) +
                         "] s)");
    }
    *steps = std::move(kept);
    return Status::Ok();
  }

  Status NoPairsError(const std::vector<int64_t>& d, const std::vector<int64_t>& c) const {
    int64_t nearest = INT64_MAX;
    for (int64_t t : d) {
      auto it = std::lower_bound(c.begin(), c.end(), t);
      if (it != c.end()) nearest = std::min(nearest, *it - t);
      if (it != c.begin()) nearest = std::min(nearest, t - *(it - 1));
    }
    return InvalidData("no depth frame has a colour frame within " + Seconds(tolerance_ns_) +
                       " s: " + std::to_string(d.size()) + " depth frames at [" +
                       Seconds(d.front()) + ", " + Seconds(d.back()) + "] s, " +
                       std::to_string(c.size()) + " colour frames at [" + Seconds(c.front()) +
                       ", " + Seconds(c.back()) + "] s, the nearest pair " + Seconds(nearest) +
                       " s apart; raise input.sync_tolerance_s or set input.color_topic: \"\" "
                       "for depth only");
  }

  Status ReadCamera(const std::vector<std::pair<size_t, int64_t>>& steps, CameraStream* cam) {
    cam->name = o_.camera;
    cam->source_key = depth_topic_;
    cam->depth_width = static_cast<int32_t>(depth_[0].width);
    cam->depth_height = static_cast<int32_t>(depth_[0].height);
    if (has_color()) {
      cam->rgb_encoding = "png";
      cam->width = static_cast<int32_t>(color_[0].width);
      cam->height = static_cast<int32_t>(color_[0].height);
    }
    const Mat4 pose = o_.world_from_camera.value_or(Identity4());
    std::vector<uint8_t> buf;
    for (size_t i = 0; i < steps.size(); ++i) {
      Status st = [&]() -> Status {
        const Frame& d = depth_[steps[i].first];
        {
          Status rs = BagFile::Read(instances_[d.instance], &buf);
          if (!rs.ok()) return rs.WithContext("topic " + depth_topic_);
          LASTCOT_ASSIGN_OR_RETURN(ImageMsg img, ParseImage(buf));
          const CameraInfoMsg& info = InfoFor(depth_infos_, d.bag_ns);
          LASTCOT_RETURN_IF_ERROR(CheckInfoSize(info, img, depth_topic_));
          cam->depth_m.push_back(DepthMetres(img, scale_, &stats_.invalid_depth_values));
          cam->intrinsics.push_back(info.k);
          cam->world_from_camera.push_back(pose);
        }
        if (has_color()) {
          const Frame& c = color_[steps[i].second];
          Status rs = BagFile::Read(instances_[c.instance], &buf);
          if (!rs.ok()) return rs.WithContext("topic " + color_topic_);
          LASTCOT_ASSIGN_OR_RETURN(ImageMsg img, ParseImage(buf));
          const CameraInfoMsg& info = InfoFor(color_infos_, c.bag_ns);
          LASTCOT_RETURN_IF_ERROR(CheckInfoSize(info, img, color_topic_));
          Result<std::string> png = EncodePng(img);
          if (!png.ok()) return png.status().WithContext("topic " + color_topic_);
          cam->rgb.push_back(std::move(png).value());
          if (!o_.aligned) {
            cam->color_intrinsics.push_back(info.k);
            cam->color_from_depth.push_back(color_from_depth_);
          }
        }
        return Status::Ok();
      }();
      if (!st.ok()) return st.WithContext("step " + std::to_string(i));
    }
    if (stats_.invalid_depth_values > 0) {
      LogWarn("rosbag: " + path_ + ": " + std::to_string(stats_.invalid_depth_values) +
              " NaN/inf/negative 32FC1 depth values set to 0 (no measurement)");
    }
    return Status::Ok();
  }

  static Status CheckInfoSize(const CameraInfoMsg& info, const ImageMsg& img,
                              const std::string& topic) {
    if (info.width == 0 && info.height == 0) return Status::Ok();
    if (info.width != img.width || info.height != img.height) {
      return InvalidData("topic " + topic + ": the image is " + std::to_string(img.width) + "x" +
                         std::to_string(img.height) + " but its camera info says " +
                         std::to_string(info.width) + "x" + std::to_string(info.height));
    }
    return Status::Ok();
  }

  const std::string path_;
  const RosbagOptions& o_;
  RosbagStats& stats_;
  std::unique_ptr<BagFile> bag_;
  std::string depth_topic_, color_topic_;
  std::vector<InfoAt> depth_infos_, color_infos_;
  std::deque<rosbag::MessageInstance> instances_;
  std::vector<Frame> depth_, color_;
  int64_t tolerance_ns_ = 0;
  double scale_ = 0.001;
  Mat4 color_from_depth_ = Identity4();
};

// ---------------------------------------------------------------------------------------------
// Files, options, the reader.

bool IsBagFile(const fs::path& p) {
  std::error_code ec;
  if (!fs::is_regular_file(p, ec)) return false;
  std::ifstream in(p, std::ios::binary);
  char line[13] = {};
  in.read(line, 13);
  return in.gcount() == 13 && std::memcmp(line, "#ROSBAG V2.0\n", 13) == 0;
}

fs::path Normalised(const std::string& input) {
  fs::path p = fs::absolute(fs::path(input)).lexically_normal();
  if (p.filename().empty()) p = p.parent_path();
  return p;
}

Result<std::vector<fs::path>> ListBags(const std::string& input) {
  const fs::path root = Normalised(input);
  std::error_code ec;
  if (fs::is_regular_file(root, ec)) return std::vector<fs::path>{root};
  if (!fs::is_directory(root, ec)) return NotFound(input + ": no such file or folder");
  std::vector<fs::path> out;
  for (fs::directory_iterator it(root, ec), end; !ec && it != end; it.increment(ec)) {
    if (it->path().extension() == ".bag" && it->is_regular_file(ec)) out.push_back(it->path());
  }
  if (ec) return IoError("cannot list " + root.string() + ": " + ec.message());
  if (out.empty()) return NotFound(input + ": no .bag files in the folder");
  std::sort(out.begin(), out.end());
  return out;
}

bool Sniff(const std::string& input) {
  const fs::path root = Normalised(input);
  std::error_code ec;
  if (fs::is_regular_file(root, ec)) return IsBagFile(root);
  if (!fs::is_directory(root, ec)) return false;
  for (fs::directory_iterator it(root, ec), end; !ec && it != end; it.increment(ec)) {
    if (it->path().extension() == ".bag" && IsBagFile(it->path())) return true;
  }
  return false;
}

std::string DatasetOf(const fs::path& bag, const RosbagOptions& o) {
  if (o.dataset) return *o.dataset;
  const std::string parent = bag.parent_path().filename().string();
  return parent.empty() ? "rosbag" : parent;
}
std::string EpisodeIdOf(const fs::path& bag, const RosbagOptions& o) {
  return DatasetOf(bag, o) + "/" + bag.stem().string();
}

Status ParseMat4(const Json& j, const std::string& where, Mat4* out) {
  std::vector<double> v;
  auto fail = [&]() {
    return InvalidArgument(where +
                           ": expected a 4x4 matrix (16 numbers, row-major, or 4 rows of 4)");
  };
  if (!j.is_array()) return fail();
  if (j.size() == 16) {
    for (const Json& x : j) {
      if (!x.is_number()) return fail();
      v.push_back(x.get<double>());
    }
  } else if (j.size() == 4) {
    for (const Json& row : j) {
      if (!row.is_array() || row.size() != 4) return fail();
      for (const Json& x : row) {
        if (!x.is_number()) return fail();
        v.push_back(x.get<double>());
      }
    }
  } else {
    return fail();
  }
  std::copy(v.begin(), v.end(), out->begin());
  // Recipe-given transforms are typed by hand: 1e-5 tolerates printed-to-6-digits rotations.
  Status rigid = CheckRigid(*out, 1e-5);
  if (!rigid.ok()) return InvalidArgument(where + ": " + rigid.message());
  return Status::Ok();
}

Json Mat4ToJson(const std::optional<Mat4>& m) {
  if (!m) return nullptr;
  Json rows = Json::array();
  for (int r = 0; r < 4; ++r) {
    rows.push_back({(*m)[r * 4], (*m)[r * 4 + 1], (*m)[r * 4 + 2], (*m)[r * 4 + 3]});
  }
  return rows;
}

Status ParseMapping(const Json& j, const std::string& where, RosbagTopicMapping* out) {
  if (!j.is_object()) {
    return InvalidArgument(where + ": expected \"timestamp\" or a mapping with a topic");
  }
  LASTCOT_RETURN_IF_ERROR(
      CheckKnownKeys(j, {"topic", "fields", "joints", "indices", "names", "tolerance_s", "pose"},
                     where));
  if (!j.contains("topic") || j["topic"].is_null())
    return InvalidArgument(where + ".topic: required");
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "topic", &out->topic, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "fields", &out->fields, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "joints", &out->joints, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "indices", &out->indices, where));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "names", &out->names, where));
  if (j.contains("tolerance_s") && !j["tolerance_s"].is_null()) {
    double t = 0;
    LASTCOT_RETURN_IF_ERROR(GetOptional(j, "tolerance_s", &t, where));
    if (!std::isfinite(t) || t < 0) return InvalidArgument(where + ".tolerance_s: must be >= 0");
    out->tolerance_s = t;
  }
  if (j.contains("pose") && !j["pose"].is_null()) {
    std::string pose;
    LASTCOT_RETURN_IF_ERROR(GetOptional(j, "pose", &pose, where));
    LASTCOT_ASSIGN_OR_RETURN(out->pose, ParsePoseLayout(pose, where + ".pose"));
  }
  if (out->topic.empty()) return InvalidArgument(where + ".topic: must not be empty");
  for (const std::string& f : out->fields) {
    if (f != "position" && f != "velocity" && f != "effort") {
      return InvalidArgument(where + ".fields: '" + f + "' is not position, velocity or effort");
    }
  }
  if (std::set<std::string>(out->fields.begin(), out->fields.end()).size() != out->fields.size()) {
    return InvalidArgument(where + ".fields: listed twice");
  }
  if (std::set<std::string>(out->joints.begin(), out->joints.end()).size() != out->joints.size()) {
    return InvalidArgument(where + ".joints: a joint is listed twice");
  }
  for (int64_t i : out->indices) {
    if (i < 0) return InvalidArgument(where + ".indices: negative index " + std::to_string(i));
  }
  if (!out->names.empty() && !out->indices.empty() && out->names.size() != out->indices.size()) {
    return InvalidArgument(where + ": " + std::to_string(out->names.size()) + " names for " +
                           std::to_string(out->indices.size()) + " indices");
  }
  if (std::set<std::string>(out->names.begin(), out->names.end()).size() != out->names.size()) {
    return InvalidArgument(where + ".names: a name is listed twice");
  }
  return Status::Ok();
}

Json MappingToJson(const RosbagTopicMapping& m) {
  return Json{
      {"topic", m.topic},   {"fields", m.fields},
      {"joints", m.joints}, {"indices", m.indices},
      {"names", m.names},   {"tolerance_s", m.tolerance_s ? Json(*m.tolerance_s) : Json(nullptr)},
      {"pose", PoseLayoutName(m.pose)}};
}

class RosbagReader : public EpisodeReader {
 public:
  explicit RosbagReader(RosbagOptions o) : o_(std::move(o)) {}
  std::string name() const override { return "rosbag"; }
  Json EffectiveOptions() const override { return o_.ToJson(); }

  Result<std::vector<std::string>> InputFiles(const std::string& input) const override {
    LASTCOT_ASSIGN_OR_RETURN(std::vector<fs::path> bags, ListBags(input));
    std::vector<std::string> out;
    for (const fs::path& p : bags) out.push_back(p.string());
    return out;
  }

  Result<std::unique_ptr<ItemCursor>> Open(const std::string& input) const override {
    LASTCOT_ASSIGN_OR_RETURN(std::vector<fs::path> bags, ListBags(input));
    return std::unique_ptr<ItemCursor>(new Cursor(std::move(bags), o_));
  }

  Result<Episode> Decode(const RawItem& item) const override {
    if (!item.read_status.ok()) return item.read_status;
    const fs::path bag(item.source_file);
    return ReadRosbagEpisode(item.source_file, EpisodeIdOf(bag, o_), DatasetOf(bag, o_), o_);
  }

 private:
  class Cursor : public ItemCursor {
   public:
    Cursor(std::vector<fs::path> bags, RosbagOptions o)
        : bags_(std::move(bags)), o_(std::move(o)) {}
    Result<std::optional<RawItem>> Next() override {
      if (next_ >= bags_.size()) return std::optional<RawItem>();
      RawItem item;
      item.ordinal = static_cast<int64_t>(next_);
      item.source_file = bags_[next_].string();
      item.record_index = 0;
      item.episode_hint = EpisodeIdOf(bags_[next_], o_);
      ++next_;
      return std::optional<RawItem>(std::move(item));
    }
    int64_t expected_items() const override { return static_cast<int64_t>(bags_.size()); }

   private:
    std::vector<fs::path> bags_;
    RosbagOptions o_;
    size_t next_ = 0;
  };

  RosbagOptions o_;
};

}  // namespace

std::vector<int64_t> MatchNearest(const std::vector<int64_t>& a, const std::vector<int64_t>& b,
                                  int64_t tolerance, bool unique) {
  std::vector<int64_t> out(a.size(), -1);
  if (b.empty()) return out;
  auto dist = [](int64_t x, int64_t y) { return x > y ? x - y : y - x; };
  size_t j = 0;  // last b[j] <= a[i] (or 0)
  for (size_t i = 0; i < a.size(); ++i) {
    while (j + 1 < b.size() && b[j + 1] <= a[i]) ++j;
    size_t best = j;
    if (j + 1 < b.size() && dist(b[j + 1], a[i]) < dist(b[j], a[i])) best = j + 1;
    while (best > 0 && b[best - 1] == b[best]) --best;
    if (dist(b[best], a[i]) <= tolerance) out[i] = static_cast<int64_t>(best);
  }
  if (unique) {
    // The a[i] that picked the same b[j] are contiguous (nearest indices never decrease).
    for (size_t i = 0; i < a.size();) {
      if (out[i] < 0) {
        ++i;
        continue;
      }
      size_t end = i + 1;
      while (end < a.size() && out[end] == out[i]) ++end;
      size_t keep = i;
      const int64_t bj = b[out[i]];
      for (size_t k = i + 1; k < end; ++k) {
        if (dist(a[k], bj) < dist(a[keep], bj)) keep = k;
      }
      for (size_t k = i; k < end; ++k) {
        if (k != keep) out[k] = -1;
      }
      i = end;
    }
  }
  return out;
}

Result<Episode> ReadRosbagEpisode(const std::string& bag_path, const std::string& episode_id,
                                  const std::string& dataset, const RosbagOptions& options,
                                  RosbagStats* stats) {
  RosbagStats local;
  RosbagStats& s = stats ? *stats : local;
  s = RosbagStats();
  BagDecoder decoder(bag_path, options, &s);
  Result<Episode> ep = decoder.Run(episode_id, dataset);
  if (!ep.ok()) return ep.status().WithContext("episode " + episode_id + ": " + bag_path);
  LASTCOT_RETURN_IF_ERROR(ep->ValidateStructure().WithContext(bag_path));
  std::string summary = "rosbag: " + bag_path + ": " + std::to_string(s.steps) + " steps from " +
                        std::to_string(s.depth_frames) + " depth frames";
  if (!s.color_topic.empty()) {
    summary += " and " + std::to_string(s.color_frames) + " colour frames (tolerance " +
               Num(s.sync_tolerance_s) + " s): " + std::to_string(s.depth_without_color) +
               " depth frames without colour, " + std::to_string(s.color_unused) +
               " colour frames unused";
  }
  if (s.dropped_no_state > 0)
    summary += ", " + std::to_string(s.dropped_no_state) + " without state";
  if (s.dropped_no_action > 0) {
    summary += ", " + std::to_string(s.dropped_no_action) + " without action";
  }
  LogInfo(summary);
  return ep;
}

Result<RosbagOptions> RosbagOptions::FromJson(const Json& j) {
  const std::string w = kWhere;
  if (!j.is_null() && !j.is_object()) return InvalidArgument(w + ": expected a mapping");
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(
      j,
      {"dataset", "camera", "depth_topic", "color_topic", "depth_info_topic", "color_info_topic",
       "depth_scale", "sync_tolerance_s", "timestamps", "aligned", "color_from_depth",
       "world_from_camera", "state", "action", "instruction", "control_rate_hz", "format", "path"},
      w));
  RosbagOptions o;
  auto opt_string = [&](const char* key, std::optional<std::string>* out) -> Status {
    if (!j.is_object() || !j.contains(key) || j.at(key).is_null()) return Status::Ok();
    std::string v;
    LASTCOT_RETURN_IF_ERROR(GetOptional(j, key, &v, w));
    *out = v;
    return Status::Ok();
  };
  auto opt_number = [&](const char* key, std::optional<double>* out) -> Status {
    if (!j.is_object() || !j.contains(key) || j.at(key).is_null()) return Status::Ok();
    if (!j.at(key).is_number()) return InvalidArgument(w + "." + key + ": expected a number");
    *out = j.at(key).get<double>();
    return Status::Ok();
  };
  LASTCOT_RETURN_IF_ERROR(opt_string("dataset", &o.dataset));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "camera", &o.camera, w));
  LASTCOT_RETURN_IF_ERROR(opt_string("depth_topic", &o.depth_topic));
  LASTCOT_RETURN_IF_ERROR(opt_string("color_topic", &o.color_topic));
  LASTCOT_RETURN_IF_ERROR(opt_string("depth_info_topic", &o.depth_info_topic));
  LASTCOT_RETURN_IF_ERROR(opt_string("color_info_topic", &o.color_info_topic));
  LASTCOT_RETURN_IF_ERROR(opt_number("depth_scale", &o.depth_scale));
  LASTCOT_RETURN_IF_ERROR(opt_number("sync_tolerance_s", &o.sync_tolerance_s));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "timestamps", &o.timestamps, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "aligned", &o.aligned, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "instruction", &o.instruction, w));
  LASTCOT_RETURN_IF_ERROR(opt_number("control_rate_hz", &o.control_rate_hz));
  for (const char* key : {"color_from_depth", "world_from_camera"}) {
    if (j.is_object() && j.contains(key) && !j.at(key).is_null()) {
      Mat4 m{};
      LASTCOT_RETURN_IF_ERROR(ParseMat4(j.at(key), w + "." + key, &m));
      (std::string(key) == "color_from_depth" ? o.color_from_depth : o.world_from_camera) = m;
    }
  }
  if (!j.is_object() || !j.contains("state") || j["state"].is_null()) {
    return InvalidArgument(w +
                           ".state: required: \"timestamp\" (camera-only recordings: one "
                           "column time_s) or {topic: /joint_states, ...}");
  }
  if (j["state"].is_string()) {
    if (j["state"].get<std::string>() != "timestamp") {
      return InvalidArgument(w + ".state: '" + j["state"].get<std::string>() +
                             "' is not \"timestamp\"; map a topic with {topic: ...}");
    }
    o.state_timestamp = true;
  } else {
    LASTCOT_RETURN_IF_ERROR(ParseMapping(j["state"], w + ".state", &o.state));
  }
  if (j.contains("action") && !j["action"].is_null()) {
    o.action.emplace();
    LASTCOT_RETURN_IF_ERROR(ParseMapping(j["action"], w + ".action", &*o.action));
    if (o.action->pose != PoseLayout::kNone) {
      return InvalidArgument(w + ".action.pose: a pose is for the state only (for actions from "
                             "poses put the pose in the state and set ingest.derive_actions)");
    }
  }

  if (o.dataset && o.dataset->empty()) return InvalidArgument(w + ".dataset: must not be empty");
  if (o.camera.empty()) return InvalidArgument(w + ".camera: must not be empty");
  for (const auto* t : {&o.depth_topic, &o.depth_info_topic, &o.color_info_topic}) {
    if (*t && (*t)->empty()) return InvalidArgument(w + ": topic names must not be empty");
  }
  if (o.depth_scale && (!std::isfinite(*o.depth_scale) || *o.depth_scale <= 0)) {
    return InvalidArgument(w + ".depth_scale: must be > 0 (metres per depth unit)");
  }
  if (o.sync_tolerance_s && (!std::isfinite(*o.sync_tolerance_s) || *o.sync_tolerance_s < 0)) {
    return InvalidArgument(w + ".sync_tolerance_s: must be >= 0");
  }
  if (o.control_rate_hz && (!std::isfinite(*o.control_rate_hz) || *o.control_rate_hz < 0)) {
    return InvalidArgument(w + ".control_rate_hz: must be >= 0 (0 = unknown)");
  }
  if (o.timestamps != "header" && o.timestamps != "bag") {
    return InvalidArgument(w + ".timestamps: '" + o.timestamps + "' is not header or bag");
  }
  if (o.aligned && o.color_from_depth) {
    return InvalidArgument(w + ": aligned and color_from_depth exclude each other");
  }
  const bool no_color = o.color_topic && o.color_topic->empty();
  if (no_color && (o.aligned || o.color_from_depth || o.color_info_topic)) {
    return InvalidArgument(w +
                           ": color_topic is \"\" (no colour) but aligned, color_from_depth "
                           "or color_info_topic is set");
  }
  return o;
}

Json RosbagOptions::ToJson() const {
  auto opt = [](const auto& v) { return v ? Json(*v) : Json(nullptr); };
  Json j;
  j["dataset"] = opt(dataset);
  j["camera"] = camera;
  j["depth_topic"] = opt(depth_topic);
  j["color_topic"] = opt(color_topic);
  j["depth_info_topic"] = opt(depth_info_topic);
  j["color_info_topic"] = opt(color_info_topic);
  j["depth_scale"] = opt(depth_scale);
  j["sync_tolerance_s"] = opt(sync_tolerance_s);
  j["timestamps"] = timestamps;
  j["aligned"] = aligned;
  j["color_from_depth"] = Mat4ToJson(color_from_depth);
  j["world_from_camera"] = Mat4ToJson(world_from_camera);
  j["state"] = state_timestamp ? Json("timestamp") : MappingToJson(state);
  j["action"] = action ? MappingToJson(*action) : Json(nullptr);
  j["instruction"] = instruction;
  j["control_rate_hz"] = opt(control_rate_hz);
  return j;
}

ReaderRegistration RosbagReaderRegistration() {
  return ReaderRegistration{
      "rosbag",
      "ROS1 bags of a RealSense camera (librealsense .bag or rosbag record): depth, colour, "
      "camera info, extrinsics, mapped state/action topics; one bag per episode",
      Sniff, [](const Json& options) -> Result<std::unique_ptr<EpisodeReader>> {
        LASTCOT_ASSIGN_OR_RETURN(RosbagOptions o, RosbagOptions::FromJson(options));
        return std::unique_ptr<EpisodeReader>(new RosbagReader(std::move(o)));
      }};
}

}  // namespace lastcot
