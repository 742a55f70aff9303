#include "pipeline/episode_io.h"

#include <cstring>

namespace lastcot {
namespace {

void MatrixToProto(const NamedMatrix& m, pb::Matrix* p) {
  for (const auto& n : m.names) p->add_names(n);
  p->set_rows(m.rows);
  p->mutable_values()->Assign(m.values.begin(), m.values.end());
}

Result<NamedMatrix> MatrixFromProto(const pb::Matrix& p, const char* what) {
  NamedMatrix m;
  m.names.assign(p.names().begin(), p.names().end());
  m.rows = p.rows();
  m.values.assign(p.values().begin(), p.values().end());
  if (static_cast<int64_t>(m.values.size()) != m.rows * m.cols()) {
    return DataLoss(std::string(what) + ": stored matrix size does not match rows x names");
  }
  return m;
}

template <size_t N>
std::vector<std::array<double, N>> Unflatten(const google::protobuf::RepeatedField<double>& v) {
  std::vector<std::array<double, N>> out(v.size() / N);
  for (size_t i = 0; i < out.size(); ++i) {
    for (size_t j = 0; j < N; ++j) out[i][j] = v.Get(static_cast<int>(i * N + j));
  }
  return out;
}

}  // namespace

pb::Episode EpisodeToProto(const Episode& ep, bool lowdim) {
  pb::Episode p;
  p.set_id(ep.id);
  p.set_dataset(ep.dataset);
  p.set_instruction(ep.instruction);
  p.set_control_rate_hz(ep.control_rate_hz);
  p.mutable_timestamps_s()->Assign(ep.timestamps_s.begin(), ep.timestamps_s.end());
  p.set_timestamps_synthetic(ep.timestamps_synthetic);
  MatrixToProto(ep.state, p.mutable_state());
  MatrixToProto(ep.action, p.mutable_action());
  p.mutable_gripper_open()->Assign(ep.gripper_open.begin(), ep.gripper_open.end());
  MatrixToProto(ep.joint_velocities, p.mutable_joint_velocities());
  for (const CameraStream& c : ep.cameras) {
    pb::Camera* pc = p.add_cameras();
    pc->set_name(c.name);
    pc->set_source_key(c.source_key);
    pc->set_rgb_encoding(c.rgb_encoding);
    pc->set_width(c.width);
    pc->set_height(c.height);
    pc->set_depth_width(c.depth_width);
    pc->set_depth_height(c.depth_height);
    if (!lowdim) {
      for (const std::string& b : c.rgb) pc->add_rgb(b);
      for (const auto& d : c.depth_m) {
        // float32 little endian: the hosts lastcot supports are little endian.
        pc->add_depth_m(std::string(reinterpret_cast<const char*>(d.data()), d.size() * 4));
      }
    }
    for (const Mat3& k : c.intrinsics) pc->mutable_intrinsics()->Add(k.begin(), k.end());
    for (const Mat4& t : c.world_from_camera) {
      pc->mutable_world_from_camera()->Add(t.begin(), t.end());
    }
    pc->mutable_near_m()->Assign(c.near_m.begin(), c.near_m.end());
    pc->mutable_far_m()->Assign(c.far_m.begin(), c.far_m.end());
    for (const Mat3& k : c.color_intrinsics) pc->mutable_color_intrinsics()->Add(k.begin(), k.end());
    for (const Mat4& t : c.color_from_depth) pc->mutable_color_from_depth()->Add(t.begin(), t.end());
  }
  if (ep.success.has_value()) p.set_success(*ep.success);
  p.set_reader(ep.provenance.reader);
  p.set_source_file(ep.provenance.source_file);
  p.set_record_index(ep.provenance.record_index);
  return p;
}

Result<Episode> EpisodeFromProto(const pb::Episode& p) {
  Episode ep;
  ep.id = p.id();
  ep.dataset = p.dataset();
  ep.instruction = p.instruction();
  ep.control_rate_hz = p.control_rate_hz();
  ep.timestamps_s.assign(p.timestamps_s().begin(), p.timestamps_s().end());
  ep.timestamps_synthetic = p.timestamps_synthetic();
  LASTCOT_ASSIGN_OR_RETURN(ep.state, MatrixFromProto(p.state(), "state"));
  LASTCOT_ASSIGN_OR_RETURN(ep.action, MatrixFromProto(p.action(), "action"));
  ep.gripper_open.assign(p.gripper_open().begin(), p.gripper_open().end());
  LASTCOT_ASSIGN_OR_RETURN(ep.joint_velocities,
                           MatrixFromProto(p.joint_velocities(), "joint_velocities"));
  for (const pb::Camera& pc : p.cameras()) {
    CameraStream c;
    c.name = pc.name();
    c.source_key = pc.source_key();
    c.rgb_encoding = pc.rgb_encoding();
    c.rgb.assign(pc.rgb().begin(), pc.rgb().end());
    c.width = pc.width();
    c.height = pc.height();
    c.depth_width = pc.depth_width();
    c.depth_height = pc.depth_height();
    for (const std::string& b : pc.depth_m()) {
      std::vector<float> d(b.size() / 4);
      std::memcpy(d.data(), b.data(), d.size() * 4);
      c.depth_m.push_back(std::move(d));
    }
    if (pc.intrinsics_size() % 9 || pc.world_from_camera_size() % 16 ||
        pc.color_intrinsics_size() % 9 || pc.color_from_depth_size() % 16) {
      return DataLoss("camera " + c.name + ": stored camera parameters have a bad size");
    }
    c.intrinsics = Unflatten<9>(pc.intrinsics());
    c.world_from_camera = Unflatten<16>(pc.world_from_camera());
    c.color_intrinsics = Unflatten<9>(pc.color_intrinsics());
    c.color_from_depth = Unflatten<16>(pc.color_from_depth());
    c.near_m.assign(pc.near_m().begin(), pc.near_m().end());
    c.far_m.assign(pc.far_m().begin(), pc.far_m().end());
    ep.cameras.push_back(std::move(c));
  }
  if (p.has_success()) ep.success = p.success();
  ep.provenance.reader = p.reader();
  ep.provenance.source_file = p.source_file();
  ep.provenance.record_index = p.record_index();
  return ep;
}

Result<Episode> ParseEpisode(const std::string& bytes, const std::string& where) {
  pb::Episode p;
  if (!p.ParseFromString(bytes)) return DataLoss(where + ": stored episode does not parse");
  Result<Episode> ep = EpisodeFromProto(p);
  if (!ep.ok()) return ep.status().WithContext(where + ": episode " + p.id());
  return ep;
}

}  // namespace lastcot
