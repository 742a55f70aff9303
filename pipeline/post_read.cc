#include "pipeline/post_read.h"

#include <algorithm>
#include <array>
#include <cmath>

#include "pipeline/geometry.h"

namespace lastcot {
namespace {

bool RowFinite(const NamedMatrix& m, int64_t t) {
  if (m.empty()) return true;
  const double* r = m.row(t);
  return std::all_of(r, r + m.cols(), [](double v) { return std::isfinite(v); });
}

bool StepFinite(const Episode& ep, int64_t t) {
  return RowFinite(ep.state, t) && RowFinite(ep.action, t) && RowFinite(ep.joint_velocities, t) &&
         (ep.gripper_open.empty() || std::isfinite(ep.gripper_open[t]));
}

void TruncateMatrix(NamedMatrix* m, int64_t steps) {
  if (m->rows <= steps) return;
  m->rows = steps;
  m->values.resize(static_cast<size_t>(steps * m->cols()));
}

template <typename V>
void TruncateVector(V* v, int64_t steps) {
  if (static_cast<int64_t>(v->size()) > steps) v->resize(static_cast<size_t>(steps));
}

Result<int64_t> Column(const NamedMatrix& state, const std::string& name, const std::string& what) {
  auto it = std::find(state.names.begin(), state.names.end(), name);
  if (it == state.names.end()) {
    std::string names;
    for (const std::string& n : state.names) names += (names.empty() ? "" : ", ") + n;
    return InvalidArgument("ingest.derive_actions." + what + ": the state has no column '" + name +
                           "' (it has: " + names + ")");
  }
  return static_cast<int64_t>(it - state.names.begin());
}

}  // namespace

Result<DeriveActionsOptions> DeriveActionsOptions::FromJson(const Json& j, const std::string& w) {
  DeriveActionsOptions o;
  if (j.is_boolean() && j.get<bool>()) return FromJson(Json::object(), w);  // all defaults
  if (!j.is_object()) return InvalidArgument(w + ": expected true or a mapping");
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(j, {"prefix", "position", "rotation", "rotation_format",
                                             "gripper", "delta_frame", "rotation_action"}, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "prefix", &o.prefix, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "position", &o.position, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "rotation", &o.rotation, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "rotation_format", &o.rotation_format, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "gripper", &o.gripper, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "delta_frame", &o.delta_frame, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "rotation_action", &o.rotation_action, w));
  if (o.rotation_format != "euler_xyz" && o.rotation_format != "quat_xyzw" &&
      o.rotation_format != "quat_wxyz") {
    return InvalidArgument(w + ".rotation_format: '" + o.rotation_format +
                           "' is not one of euler_xyz, quat_xyzw, quat_wxyz");
  }
  if (o.delta_frame != "base" && o.delta_frame != "tool") {
    return InvalidArgument(w + ".delta_frame: '" + o.delta_frame + "' is not one of base, tool");
  }
  if (o.rotation_action != "relative" && o.rotation_action != "next_absolute") {
    return InvalidArgument(w + ".rotation_action: '" + o.rotation_action +
                           "' is not one of relative, next_absolute");
  }
  const std::string p = o.prefix.empty() ? "" : o.prefix + "_";
  if (o.position.empty()) o.position = {p + "x", p + "y", p + "z"};
  const bool euler = o.rotation_format == "euler_xyz";
  if (o.rotation.empty()) {
    if (!euler) {
      return InvalidArgument(w + ".rotation: required (the 4 quaternion columns) with "
                             "rotation_format " + o.rotation_format);
    }
    o.rotation = {p + "euler_x", p + "euler_y", p + "euler_z"};
  }
  if (o.position.size() != 3) return InvalidArgument(w + ".position: expected 3 column names");
  if (o.rotation.size() != (euler ? 3u : 4u)) {
    return InvalidArgument(w + ".rotation: expected " + std::string(euler ? "3" : "4") +
                           " column names for rotation_format " + o.rotation_format);
  }
  return o;
}

Json DeriveActionsOptions::ToJson() const {
  return {{"prefix", prefix},           {"position", position},
          {"rotation", rotation},       {"rotation_format", rotation_format},
          {"gripper", gripper},         {"delta_frame", delta_frame},
          {"rotation_action", rotation_action}};
}

NonFiniteSteps FindNonFiniteSteps(const Episode& ep) {
  NonFiniteSteps out;
  const int64_t n = ep.num_steps();
  // Only arrays of the right length are looked at; Validate() reports the others.
  auto rows_ok = [n](const NamedMatrix& m) { return m.empty() || m.rows == n; };
  if (!rows_ok(ep.state) || !rows_ok(ep.action) || !rows_ok(ep.joint_velocities) ||
      (!ep.gripper_open.empty() && static_cast<int64_t>(ep.gripper_open.size()) != n)) {
    return out;
  }
  for (int64_t t = 0; t < n; ++t) {
    if (!StepFinite(ep, t)) {
      out.first = t;
      break;
    }
  }
  while (out.trailing < n && !StepFinite(ep, n - 1 - out.trailing)) ++out.trailing;
  return out;
}

void TruncateEpisode(Episode* ep, int64_t steps) {
  TruncateVector(&ep->timestamps_s, steps);
  TruncateMatrix(&ep->state, steps);
  TruncateMatrix(&ep->action, steps);
  TruncateMatrix(&ep->joint_velocities, steps);
  TruncateVector(&ep->gripper_open, steps);
  for (CameraStream& c : ep->cameras) {
    TruncateVector(&c.rgb, steps);
    TruncateVector(&c.depth_m, steps);
    TruncateVector(&c.intrinsics, steps);
    TruncateVector(&c.world_from_camera, steps);
    TruncateVector(&c.near_m, steps);
    TruncateVector(&c.far_m, steps);
    TruncateVector(&c.color_intrinsics, steps);
    TruncateVector(&c.color_from_depth, steps);
  }
}

Status DeriveActions(const DeriveActionsOptions& o, Episode* ep) {
  if (!ep->action.empty()) {
    return InvalidArgument("ingest.derive_actions: the episode already has actions (" +
                           ep->action.names.front() + ", ...): set the reader's action to \"\" "
                           "to derive them from the state instead");
  }
  const NamedMatrix& s = ep->state;
  const int64_t n = s.rows;
  std::array<int64_t, 3> pos{};
  std::vector<int64_t> rot;
  for (int i = 0; i < 3; ++i) {
    LASTCOT_ASSIGN_OR_RETURN(pos[i], Column(s, o.position[i], "position"));
  }
  for (const std::string& name : o.rotation) {
    LASTCOT_ASSIGN_OR_RETURN(int64_t c, Column(s, name, "rotation"));
    rot.push_back(c);
  }
  int64_t grip = -1;
  if (!o.gripper.empty()) {
    LASTCOT_ASSIGN_OR_RETURN(grip, Column(s, o.gripper, "gripper"));
  }
  std::vector<Mat4> pose(n);
  std::vector<std::array<double, 3>> euler(n);  // of the state's rotation, for next_absolute
  for (int64_t t = 0; t < n; ++t) {
    const double* r = s.row(t);
    Mat3 rotation;
    if (o.rotation_format == "euler_xyz") {
      euler[t] = {r[rot[0]], r[rot[1]], r[rot[2]]};
      rotation = RotationFromEulerXyz(euler[t]);
    } else {
      const bool w_first = o.rotation_format == "quat_wxyz";
      const double qw = r[rot[w_first ? 0 : 3]], qx = r[rot[w_first ? 1 : 0]],
                   qy = r[rot[w_first ? 2 : 1]], qz = r[rot[w_first ? 3 : 2]];
      const double norm = std::sqrt(qx * qx + qy * qy + qz * qz + qw * qw);
      if (!(norm > 0)) {
        return InvalidData("step " + std::to_string(t) +
                           ": ingest.derive_actions: the state's quaternion is zero or not finite");
      }
      euler[t] = EulerXyzFromQuaternion(qx, qy, qz, qw);
      rotation = RotationFromEulerXyz(euler[t]);
    }
    pose[t] = PoseFromRotationTranslation(rotation, {r[pos[0]], r[pos[1]], r[pos[2]]});
  }
  const bool relative = o.rotation_action == "relative";
  std::vector<std::string> names = {"dx", "dy", "dz"};
  if (relative) {
    names.insert(names.end(), {"droll", "dpitch", "dyaw"});
  } else {
    names.insert(names.end(), {"euler_x", "euler_y", "euler_z"});
  }
  if (grip >= 0) names.push_back(o.gripper);  // named as the state column (RLBench: gripper_open)
  NamedMatrix action(names, n);
  const DeltaFrame frame = o.delta_frame == "tool" ? DeltaFrame::kTool : DeltaFrame::kBase;
  for (int64_t t = 0; t < n; ++t) {
    const int64_t next = std::min(t + 1, n - 1);
    double* a = action.row(t);
    if (t + 1 < n) {
      const std::array<double, 6> d = ComputeEePoseDelta(pose[t], pose[next], frame).AsArray();
      std::copy(d.begin(), d.begin() + (relative ? 6 : 3), a);
    }
    if (!relative) {
      for (int c = 0; c < 3; ++c) a[3 + c] = WrapToTwoPi(euler[next][c]);
    }
    if (grip >= 0) a[6] = s.at(next, grip);
  }
  ep->action = std::move(action);
  return Status::Ok();
}

Result<int64_t> DropTrailingNonFinite(Episode* ep) {
  const NonFiniteSteps bad = FindNonFiniteSteps(*ep);
  if (bad.trailing > 0 && bad.trailing == ep->num_steps()) {
    return InvalidData("every step has a non-finite value (ingest.drop_trailing_nonfinite "
                       "would leave no steps)");
  }
  TruncateEpisode(ep, ep->num_steps() - bad.trailing);
  return bad.trailing;
}

Result<int64_t> ApplyPostRead(const PostReadOptions& o, Episode* ep) {
  LASTCOT_RETURN_IF_ERROR(ep->ValidateStructure());
  int64_t dropped = 0;
  if (o.drop_trailing_nonfinite) {
    Result<int64_t> r = DropTrailingNonFinite(ep);
    if (!r.ok()) return r.status().WithContext("episode " + ep->id);
    dropped = *r;
  }
  if (Status v = ep->Validate(); !v.ok()) {
    const NonFiniteSteps bad = FindNonFiniteSteps(*ep);
    if (!o.drop_trailing_nonfinite && bad.trailing > 0 &&
        bad.first == ep->num_steps() - bad.trailing) {
      // Only the last steps are non-finite: name the remedy.
      return InvalidData(v.message() + "; the last " + std::to_string(bad.trailing) + " of " +
                         std::to_string(ep->num_steps()) +
                         " steps are non-finite (set ingest.drop_trailing_nonfinite: true to drop "
                         "non-finite trailing steps)");
    }
    return v;
  }
  if (o.derive_actions) {
    LASTCOT_RETURN_IF_ERROR(DeriveActions(*o.derive_actions, ep).WithContext("episode " + ep->id));
    LASTCOT_RETURN_IF_ERROR(ep->Validate());
  }
  return dropped;
}

}  // namespace lastcot
