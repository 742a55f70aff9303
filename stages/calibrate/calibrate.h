// One episode's cameras registered to its robot (no workspace I/O; calibrate_stage.h runs it).
//
// Per camera: steps are chosen for different arm configurations (farthest point in joint space),
// the robot's surface samples are posed by forward kinematics at each, the depth pixels are
// back-projected into the camera frame, and register.h finds base_from_camera, starting from the
// episode's extrinsic (the prior) or, without one, from a coarse search over poses facing the
// robot. The result is judged against the recipe's thresholds: ok, degenerate or failed. Only ok
// replaces the prior downstream.
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(RobotSurfaceModel robot, RobotSurfaceModel::Load(opts));
//   LASTCOT_ASSIGN_OR_RETURN(EpisodeCalibration c, CalibrateEpisode(episode, robot, opts));
//   c.line  // the episode's calibrate.jsonl line
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "formats/urdf/robot_model.h"
#include "pipeline/episode.h"
#include "pipeline/json_util.h"
#include "stages/calibrate/options.h"
#include "stages/calibrate/register.h"

namespace lastcot::calibrate {

// The robot model and its surface samples (link frames), loaded once per run, shared by threads.
class RobotSurfaceModel {
 public:
  static Result<RobotSurfaceModel> Load(const Options& opts);
  const RobotModel& robot() const { return *robot_; }
  // Joint values per step (robot().joint_names() order) from the episode's state columns.
  // Errors name the joint and the columns the state has.
  Result<std::vector<std::vector<double>>> JointValues(const Episode& ep) const;
  // The surface at joint values q, in the base frame: of robot.links, or of every link.
  Result<PosedSurface> Posed(std::span<const double> q, bool all_links = false) const;
  int64_t samples() const { return samples_; }
  const std::string& sha256() const { return sha256_; }  // of the URDF file
  const std::string& meshes_sha256() const { return meshes_sha256_; }  // of the loaded meshes

 private:
  std::shared_ptr<const RobotModel> robot_;
  std::vector<SurfaceSamples> link_samples_;  // per robot().links() entry
  std::vector<bool> selected_;                // per entry: in robot.links (or robot.links empty)
  Options opts_;
  int64_t samples_ = 0;
  std::string sha256_, meshes_sha256_;
};

enum class Verdict { kOk, kDegenerate, kFailed };
const char* VerdictName(Verdict v);

struct CameraCalibration {
  std::string camera;
  Verdict verdict = Verdict::kFailed;
  std::vector<std::string> reasons;  // why degenerate / failed (empty for ok)
  std::vector<std::string> notes;    // informational (e.g. no cross-correlation start)
  std::optional<Mat4> prior;         // the episode's world_from_camera (first step), if any
  Mat4 world_from_camera{};          // refined (valid unless the registration itself failed)
  bool registered = false;
  Registration registration;
  std::vector<int64_t> steps;        // the chosen frames
  int configurations = 0;            // distinct ones among them
  std::string start;                 // where the registration started: "prior" or "motion"
  bool anchor = false;               // the anchor camera (robot.world_from_base.anchor)
  std::optional<double> time_offset_xcorr_s;  // the cross-correlation's start (time_offset)
  // A wrist camera (Options::wrist_cameras): the link it is mounted on, its refined pose in that
  // link's frame (registration.base_from_camera holds the same: the solve's frame is the link's),
  // the start (the recipe's, or the source's first step), how far the source's own per-step
  // extrinsics stray from one rigid mount (mm, degrees), and world_from_camera per step.
  std::string link;
  Mat4 link_from_camera{};
  std::optional<Mat4> link_from_camera_prior;
  std::optional<std::pair<double, double>> prior_spread;
  std::vector<Mat4> world_from_camera_per_step;
  std::vector<std::string> scene_cameras;  // whose depth gave camera-to-camera terms
  Json ToJson() const;
};

struct EpisodeCalibration {
  std::vector<CameraCalibration> cameras;
  Mat4 world_from_base{};  // as used (the recipe's, or from the anchor camera or the hand-eye)
  Json line_extra;         // the hand-eye's report (world_from_base: hand_eye)
  Json line;  // {"id", "cameras": [...]} (calibrate.jsonl)
};

// Errors (the episode fails): the robot's joints cannot be read from the state. Per-camera
// problems (no depth, no robot in view, ...) are the camera's verdict, not an error.
Result<EpisodeCalibration> CalibrateEpisode(const Episode& ep, const RobotSurfaceModel& robot,
                                            const Options& opts);

// Steps chosen for different configurations among `candidates`: greedy farthest point in joint
// space starting from the first candidate, up to `count`; `distinct` gets how many of them are
// further than `min_distance` from every earlier one.
std::vector<int64_t> ChooseSteps(const std::vector<std::vector<double>>& q,
                                 const std::vector<int64_t>& candidates, int count,
                                 double min_distance, int* distinct);

// Overlay preview: the posed surface samples projected into the camera's image (colour when the
// episode has colour registered to depth, else the depth as grey), before (red) and after (green).
// PNG bytes; empty when the camera has no image at that step.
Result<std::string> RenderOverlay(const CameraStream& cam, int64_t step,
                                  const PosedSurface& surface, const Mat4& base_from_camera_before,
                                  const Mat4& base_from_camera_after);

}  // namespace lastcot::calibrate
