#include "pipeline/episode.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <string>

#include "pipeline/json_util.h"

namespace lastcot {
namespace {

Status CheckRows(const NamedMatrix& m, int64_t steps, const char* what, bool values) {
  if (m.empty()) return Status::Ok();
  if (m.rows != steps) {
    return InvalidData(std::string(what) + " has " + std::to_string(m.rows) + " rows, expected " +
                       std::to_string(steps) + " (one per step)");
  }
  if (static_cast<int64_t>(m.values.size()) != m.rows * m.cols()) {
    return Internal(std::string(what) + ": values size does not match rows x names");
  }
  if (!values) return Status::Ok();
  for (int64_t r = 0; r < m.rows; ++r) {
    for (int64_t c = 0; c < m.cols(); ++c) {
      if (!std::isfinite(m.at(r, c))) {
        return InvalidData("step " + std::to_string(r) + ": " + what + "[" + m.names[c] +
                           "] is not finite (" + std::to_string(m.at(r, c)) + ")");
      }
    }
  }
  return Status::Ok();
}

template <typename V>
Status CheckPerStep(const V& v, int64_t steps, const std::string& what) {
  if (v.empty() || static_cast<int64_t>(v.size()) == steps) return Status::Ok();
  return InvalidData(what + " has " + std::to_string(v.size()) + " entries, expected " +
                     std::to_string(steps));
}

}  // namespace

Status Episode::Validate() const { return Check(true); }

Status Episode::ValidateStructure() const { return Check(false); }

Status Episode::Check(bool values) const {
  Status st = [&]() -> Status {
    const int64_t n = num_steps();
    if (n <= 0) return InvalidData("episode has no steps");
    for (int64_t i = 1; i < n; ++i) {
      if (!std::isfinite(timestamps_s[i]) || timestamps_s[i] < timestamps_s[i - 1]) {
        return InvalidData("step " + std::to_string(i) + ": timestamp " +
                           std::to_string(timestamps_s[i]) + " is not finite or goes backwards");
      }
    }
    // Text goes into JSON manifests and sample metadata, which hold UTF-8 only.
    auto utf8 = [](const std::string& text, const std::string& what) -> Status {
      const size_t at = InvalidUtf8At(text);
      if (at == std::string::npos) return Status::Ok();
      return InvalidData(what + " is not valid UTF-8 (byte " + std::to_string(at) + ")");
    };
    LASTCOT_RETURN_IF_ERROR(utf8(id, "the episode id"));
    LASTCOT_RETURN_IF_ERROR(utf8(dataset, "the dataset name"));
    LASTCOT_RETURN_IF_ERROR(utf8(instruction, "the instruction"));
    for (const NamedMatrix* m : {&state, &action, &joint_velocities}) {
      for (const std::string& name : m->names) {
        LASTCOT_RETURN_IF_ERROR(utf8(name, "a dimension name"));
      }
    }
    for (const CameraStream& cam : cameras) {
      LASTCOT_RETURN_IF_ERROR(utf8(cam.name, "a camera name"));
      // Camera names become parts of file names (WebDataset extensions, LaST0's
      // images/<ordinal>/<camera>_<step>.png): plain names only, so no recipe or dataset can make
      // a writer leave its folder.
      const bool plain =
          !cam.name.empty() && cam.name != "." && cam.name != ".." &&
          std::all_of(cam.name.begin(), cam.name.end(), [](char ch) {
            return std::isalnum(static_cast<unsigned char>(ch)) || ch == '_' || ch == '-';
          });
      if (!plain) {
        return InvalidData("camera name '" + cam.name +
                           "' is not a plain name (letters, digits, '_' and '-' only)");
      }
      LASTCOT_RETURN_IF_ERROR(utf8(cam.source_key, "camera " + cam.name + "'s source key"));
    }
    if (state.empty()) return InvalidData("episode has no proprio state");
    LASTCOT_RETURN_IF_ERROR(CheckRows(state, n, "state", values));
    LASTCOT_RETURN_IF_ERROR(CheckRows(action, n, "action", values));
    LASTCOT_RETURN_IF_ERROR(CheckRows(joint_velocities, n, "joint_velocities", values));
    LASTCOT_RETURN_IF_ERROR(CheckPerStep(gripper_open, n, "gripper_open"));
    for (size_t i = 0; values && i < gripper_open.size(); ++i) {
      if (!std::isfinite(gripper_open[i])) {
        return InvalidData("step " + std::to_string(i) + ": gripper_open is not finite");
      }
    }
    for (const CameraStream& cam : cameras) {
      const std::string c = "camera " + cam.name;
      LASTCOT_RETURN_IF_ERROR(CheckPerStep(cam.rgb, n, c + " rgb"));
      LASTCOT_RETURN_IF_ERROR(CheckPerStep(cam.depth_m, n, c + " depth"));
      LASTCOT_RETURN_IF_ERROR(CheckPerStep(cam.intrinsics, n, c + " intrinsics"));
      LASTCOT_RETURN_IF_ERROR(CheckPerStep(cam.world_from_camera, n, c + " world_from_camera"));
      LASTCOT_RETURN_IF_ERROR(CheckPerStep(cam.near_m, n, c + " near_m"));
      LASTCOT_RETURN_IF_ERROR(CheckPerStep(cam.far_m, n, c + " far_m"));
      LASTCOT_RETURN_IF_ERROR(CheckPerStep(cam.color_intrinsics, n, c + " color_intrinsics"));
      LASTCOT_RETURN_IF_ERROR(CheckPerStep(cam.color_from_depth, n, c + " color_from_depth"));
      const size_t pixels = static_cast<size_t>(cam.depth_width) * cam.depth_height;
      for (size_t i = 0; i < cam.depth_m.size(); ++i) {
        if (cam.depth_m[i].size() != pixels) {
          return InvalidData("step " + std::to_string(i) + ": " + c + " depth has " +
                             std::to_string(cam.depth_m[i].size()) + " values, expected " +
                             std::to_string(cam.depth_width) + "x" +
                             std::to_string(cam.depth_height));
        }
      }
      if (!cam.rgb.empty() && cam.rgb_encoding.empty()) {
        return InvalidData(c + " has colour bytes but no encoding");
      }
    }
    return Status::Ok();
  }();
  return st.WithContext("episode " + id);
}

}  // namespace lastcot
