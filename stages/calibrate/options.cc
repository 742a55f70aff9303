#include "stages/calibrate/options.h"

#include <algorithm>
#include <cmath>
#include <set>

#include "pipeline/geometry.h"

namespace lastcot::calibrate {
namespace {

const std::string kW = "calibrate";

Status Range(const std::string& name, double v, double lo, double hi, bool lo_open = false) {
  if (!std::isfinite(v) || v > hi || (lo_open ? v <= lo : v < lo)) {
    return InvalidArgument(kW + "." + name + ": " + DumpLine(v) + " (" +
                           (lo_open ? "(" : "[") + DumpLine(lo) + ", " + DumpLine(hi) + "])");
  }
  return Status::Ok();
}

}  // namespace

Status Options::Validate() const {
  if (urdf.empty()) return InvalidArgument("calibrate.robot.urdf: the robot's URDF is required");
  if (base_link.empty()) {
    return InvalidArgument("calibrate.robot.base_link: the base link's name is required");
  }
  std::set<std::string> seen;
  for (const JointSource& j : joints) {
    if (j.joint.empty() || !seen.insert(j.joint).second) {
      return InvalidArgument("calibrate.robot.joints: empty or repeated joint '" + j.joint + "'");
    }
    if (j.column.empty()) {
      return InvalidArgument("calibrate.robot.joints." + j.joint + ": no column");
    }
    if (!std::isfinite(j.scale) || !std::isfinite(j.offset)) {
      return InvalidArgument("calibrate.robot.joints." + j.joint + ": scale and offset must be "
                             "finite");
    }
  }
  if (Status s = CheckRigid(world_from_base, 1e-6); !s.ok()) {
    return InvalidArgument("calibrate.robot.world_from_base: " + s.message());
  }
  seen.clear();
  for (const std::string& c : cameras) {
    if (c.empty() || !seen.insert(c).second) {
      return InvalidArgument("calibrate.cameras: empty or repeated camera '" + c + "'");
    }
  }
  seen.clear();
  for (const WristCamera& c : wrist_cameras) {
    if (c.camera.empty() || !seen.insert(c.camera).second) {
      return InvalidArgument("calibrate.wrist_cameras: empty or repeated camera '" + c.camera +
                             "'");
    }
    if (c.link.empty()) {
      return InvalidArgument("calibrate.wrist_cameras." + c.camera + ".link: the link the "
                             "camera is mounted on is required");
    }
    if (c.link_from_camera) {
      if (Status s = CheckRigid(*c.link_from_camera, 1e-6); !s.ok()) {
        return InvalidArgument("calibrate.wrist_cameras." + c.camera + ".link_from_camera: " +
                               s.message());
      }
    }
  }
  LASTCOT_RETURN_IF_ERROR(Range("frames", frames, 2, 64));
  LASTCOT_RETURN_IF_ERROR(Range("configuration_distance_rad", configuration_distance_rad, 0, 10, true));
  LASTCOT_RETURN_IF_ERROR(Range("min_configurations", min_configurations, 1, 64));
  LASTCOT_RETURN_IF_ERROR(Range("max_points_per_frame", max_points_per_frame, 100, 1e7));
  LASTCOT_RETURN_IF_ERROR(Range("min_depth_m", min_depth_m, 0, 100));
  LASTCOT_RETURN_IF_ERROR(Range("max_depth_m", max_depth_m, min_depth_m, 1000, true));
  LASTCOT_RETURN_IF_ERROR(Range("surface_spacing_m", surface_spacing_m, 0.0005, 0.05, true));
  if (Status s = ValidateRegisterOptions(registration); !s.ok()) {
    return InvalidArgument("calibrate.registration." + s.message());
  }
  LASTCOT_RETURN_IF_ERROR(Range("verdict.max_rms_mm", max_rms_mm, 0, 1000, true));
  LASTCOT_RETURN_IF_ERROR(Range("verdict.min_robot_points", static_cast<double>(min_robot_points), 1, 1e9));
  LASTCOT_RETURN_IF_ERROR(Range("verdict.min_inlier_fraction", min_inlier_fraction, 0, 1));
  LASTCOT_RETURN_IF_ERROR(Range("verdict.max_rotation_std_deg", max_rotation_std_deg, 0, 180, true));
  LASTCOT_RETURN_IF_ERROR(Range("verdict.max_translation_std_mm", max_translation_std_mm, 0, 1e4, true));
  LASTCOT_RETURN_IF_ERROR(Range("previews", previews, 0, 1000));
  LASTCOT_RETURN_IF_ERROR(Range("time_offset.max_s", max_time_offset_s, 0, 1, true));
  return Status::Ok();
}

Json Options::ToJson() const {
  Json joints_json = Json::object();
  for (const JointSource& j : joints) {
    joints_json[j.joint] = {{"column", j.column}, {"scale", j.scale}, {"offset", j.offset}};
  }
  const RegisterOptions& r = registration;
  Json wrist_json = Json::object();
  for (const WristCamera& c : wrist_cameras) {
    wrist_json[c.camera] = {{"link", c.link},
                            {"link_from_camera",
                             c.link_from_camera ? Json(*c.link_from_camera) : Json()}};
  }
  return {{"robot",
           {{"urdf", urdf},
            {"base_link", base_link},
            {"links", links},
            {"joints", joints_json},
            {"world_from_base",
             !anchor_camera.empty() ? Json({{"anchor", anchor_camera}})
             : !hand_eye_flange_link.empty()
                 ? Json({{"hand_eye", {{"flange_link", hand_eye_flange_link},
                                       {"tool_columns", hand_eye_tool_columns}}}})
                 : Json(world_from_base)}}},
          {"cameras", cameras},
          {"wrist_cameras", wrist_json},
          {"scene", scene},
          {"prior", use_prior ? "auto" : "none"},
          {"frames", frames},
          {"configuration_distance_rad", configuration_distance_rad},
          {"min_configurations", min_configurations},
          {"max_points_per_frame", max_points_per_frame},
          {"min_depth_m", min_depth_m},
          {"max_depth_m", max_depth_m},
          {"surface_spacing_m", surface_spacing_m},
          {"registration",
           {{"gates_m", r.gates_m},
            {"rounds_per_gate", r.rounds_per_gate},
            {"max_iterations", r.max_iterations},
            {"huber_k", r.huber_k},
            {"min_loss_scale_m", r.min_loss_scale_m},
            {"min_correspondences", r.min_correspondences},
            {"noise_gate_factor", r.noise_gate_factor}}},
          {"time_offset", {{"estimate", estimate_time_offset}, {"max_s", max_time_offset_s}}},
          {"verdict",
           {{"max_rms_mm", max_rms_mm},
            {"min_robot_points", min_robot_points},
            {"min_inlier_fraction", min_inlier_fraction},
            {"max_rotation_std_deg", max_rotation_std_deg},
            {"max_translation_std_mm", max_translation_std_mm}}},
          {"previews", previews}};
}

Result<Options> Options::FromJson(const Json& j) {
  Options o;
  if (!j.is_object()) {
    return InvalidArgument("calibrate: expected a mapping with at least robot.urdf and "
                           "robot.base_link (docs/calibrate.md)");
  }
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(
      j,
      {"robot", "cameras", "wrist_cameras", "scene", "prior", "frames", "configuration_distance_rad", "min_configurations",
       "max_points_per_frame", "min_depth_m", "max_depth_m", "surface_spacing_m", "registration",
       "time_offset",
       "verdict", "previews"},
      kW));
  const Json robot = j.value("robot", Json::object());
  if (!robot.is_object()) return InvalidArgument("calibrate.robot: expected a mapping");
  LASTCOT_RETURN_IF_ERROR(
      CheckKnownKeys(robot, {"urdf", "base_link", "links", "joints", "world_from_base"},
                     kW + ".robot"));
  LASTCOT_RETURN_IF_ERROR(GetOptional(robot, "links", &o.links, kW + ".robot"));
  LASTCOT_RETURN_IF_ERROR(GetOptional(robot, "urdf", &o.urdf, kW + ".robot"));
  LASTCOT_RETURN_IF_ERROR(GetOptional(robot, "base_link", &o.base_link, kW + ".robot"));
  if (robot.contains("joints") && !robot.at("joints").is_null()) {
    const Json& js = robot.at("joints");
    if (!js.is_object()) {
      return InvalidArgument("calibrate.robot.joints: expected a mapping URDF joint -> column");
    }
    for (const auto& [name, v] : js.items()) {
      JointSource s;
      s.joint = name;
      const std::string where = kW + ".robot.joints." + name;
      if (v.is_string()) {
        s.column = v.get<std::string>();
      } else if (v.is_object()) {
        LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(v, {"column", "scale", "offset"}, where));
        LASTCOT_RETURN_IF_ERROR(GetOptional(v, "column", &s.column, where));
        LASTCOT_RETURN_IF_ERROR(GetOptional(v, "scale", &s.scale, where));
        LASTCOT_RETURN_IF_ERROR(GetOptional(v, "offset", &s.offset, where));
      } else {
        return InvalidArgument(where + ": expected a column name or {column, scale, offset}");
      }
      o.joints.push_back(s);
    }
  }
  if (robot.contains("world_from_base") && !robot.at("world_from_base").is_null()) {
    const Json& w = robot.at("world_from_base");
    if (w.is_string() && w.get<std::string>() == "identity") {
      // the default
    } else if (w.is_object() && w.size() == 1 && w.contains("anchor") && w["anchor"].is_string() &&
               !w["anchor"].get<std::string>().empty()) {
      o.anchor_camera = w["anchor"].get<std::string>();
    } else if (w.is_object() && w.size() == 1 && w.contains("hand_eye") &&
               w["hand_eye"].is_object()) {
      const Json& h = w["hand_eye"];
      const std::string where = kW + ".robot.world_from_base.hand_eye";
      LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(h, {"flange_link", "tool_columns"}, where));
      LASTCOT_RETURN_IF_ERROR(GetOptional(h, "flange_link", &o.hand_eye_flange_link, where));
      LASTCOT_RETURN_IF_ERROR(GetOptional(h, "tool_columns", &o.hand_eye_tool_columns, where));
      if (o.hand_eye_flange_link.empty() || o.hand_eye_tool_columns.size() != 7) {
        return InvalidArgument(where + ": needs flange_link and 7 tool_columns (x, y, z, qx, qy, "
                               "qz, qw of the tool's world pose)");
      }
    } else if (w.is_array() && w.size() == 16 &&
               std::all_of(w.begin(), w.end(), [](const Json& x) { return x.is_number(); })) {
      for (int i = 0; i < 16; ++i) o.world_from_base[i] = w[i].get<double>();
    } else {
      return InvalidArgument("calibrate.robot.world_from_base: expected identity, 16 numbers "
                             "(row-major 4x4), {anchor: CAMERA} or {hand_eye: {flange_link, "
                             "tool_columns}}, got " + DumpLine(w));
    }
  }
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "cameras", &o.cameras, kW));
  if (j.contains("wrist_cameras") && !j.at("wrist_cameras").is_null()) {
    const Json& wc = j.at("wrist_cameras");
    if (!wc.is_object()) {
      return InvalidArgument("calibrate.wrist_cameras: expected a mapping CAMERA -> {link, "
                             "link_from_camera}");
    }
    for (const auto& [name, v] : wc.items()) {
      const std::string where = kW + ".wrist_cameras." + name;
      if (!v.is_object()) return InvalidArgument(where + ": expected {link, link_from_camera}");
      LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(v, {"link", "link_from_camera"}, where));
      WristCamera c;
      c.camera = name;
      LASTCOT_RETURN_IF_ERROR(GetOptional(v, "link", &c.link, where));
      if (v.contains("link_from_camera") && !v.at("link_from_camera").is_null()) {
        const Json& m = v.at("link_from_camera");
        if (!m.is_array() || m.size() != 16 ||
            !std::all_of(m.begin(), m.end(), [](const Json& x) { return x.is_number(); })) {
          return InvalidArgument(where + ".link_from_camera: expected 16 numbers (row-major "
                                 "4x4), got " + DumpLine(m));
        }
        Mat4 pose{};
        for (int i = 0; i < 16; ++i) pose[i] = m[i].get<double>();
        c.link_from_camera = pose;
      }
      o.wrist_cameras.push_back(c);
    }
  }
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "scene", &o.scene, kW));
  std::string prior = "auto";
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "prior", &prior, kW));
  if (prior != "auto" && prior != "none") {
    return InvalidArgument("calibrate.prior: '" + prior + "' (auto | none)");
  }
  o.use_prior = prior == "auto";
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "frames", &o.frames, kW));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "configuration_distance_rad", &o.configuration_distance_rad, kW));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "min_configurations", &o.min_configurations, kW));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "max_points_per_frame", &o.max_points_per_frame, kW));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "min_depth_m", &o.min_depth_m, kW));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "max_depth_m", &o.max_depth_m, kW));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "surface_spacing_m", &o.surface_spacing_m, kW));
  if (j.contains("registration") && !j.at("registration").is_null()) {
    const Json& r = j.at("registration");
    const std::string where = kW + ".registration";
    LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(r,
                                           {"gates_m", "rounds_per_gate", "max_iterations",
                                            "huber_k", "min_loss_scale_m", "min_correspondences",
                                            "noise_gate_factor"},
                                           where));
    RegisterOptions& ro = o.registration;
    LASTCOT_RETURN_IF_ERROR(GetOptional(r, "gates_m", &ro.gates_m, where));
    LASTCOT_RETURN_IF_ERROR(GetOptional(r, "rounds_per_gate", &ro.rounds_per_gate, where));
    LASTCOT_RETURN_IF_ERROR(GetOptional(r, "max_iterations", &ro.max_iterations, where));
    LASTCOT_RETURN_IF_ERROR(GetOptional(r, "huber_k", &ro.huber_k, where));
    LASTCOT_RETURN_IF_ERROR(GetOptional(r, "min_loss_scale_m", &ro.min_loss_scale_m, where));
    LASTCOT_RETURN_IF_ERROR(GetOptional(r, "min_correspondences", &ro.min_correspondences, where));
    LASTCOT_RETURN_IF_ERROR(GetOptional(r, "noise_gate_factor", &ro.noise_gate_factor, where));
  }
  if (j.contains("time_offset") && !j.at("time_offset").is_null()) {
    const Json& t = j.at("time_offset");
    LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(t, {"estimate", "max_s"}, kW + ".time_offset"));
    LASTCOT_RETURN_IF_ERROR(GetOptional(t, "estimate", &o.estimate_time_offset, kW + ".time_offset"));
    LASTCOT_RETURN_IF_ERROR(GetOptional(t, "max_s", &o.max_time_offset_s, kW + ".time_offset"));
  }
  if (j.contains("verdict") && !j.at("verdict").is_null()) {
    const Json& v = j.at("verdict");
    const std::string where = kW + ".verdict";
    LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(v,
                                           {"max_rms_mm", "min_robot_points", "min_inlier_fraction",
                                            "max_rotation_std_deg", "max_translation_std_mm"},
                                           where));
    LASTCOT_RETURN_IF_ERROR(GetOptional(v, "max_rms_mm", &o.max_rms_mm, where));
    LASTCOT_RETURN_IF_ERROR(GetOptional(v, "min_robot_points", &o.min_robot_points, where));
    LASTCOT_RETURN_IF_ERROR(GetOptional(v, "min_inlier_fraction", &o.min_inlier_fraction, where));
    LASTCOT_RETURN_IF_ERROR(GetOptional(v, "max_rotation_std_deg", &o.max_rotation_std_deg, where));
    LASTCOT_RETURN_IF_ERROR(GetOptional(v, "max_translation_std_mm", &o.max_translation_std_mm, where));
  }
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "previews", &o.previews, kW));
  LASTCOT_RETURN_IF_ERROR(o.Validate());
  return o;
}

}  // namespace lastcot::calibrate
