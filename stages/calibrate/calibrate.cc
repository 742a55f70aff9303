#include "stages/calibrate/calibrate.h"

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "pipeline/files.h"
#include "pipeline/geometry.h"
#include "pipeline/image.h"
#include "stages/calibrate/hand_eye.h"
#include "stages/calibrate/time_offset.h"

namespace lastcot::calibrate {
namespace {

constexpr double kMm = 1000.0;
constexpr double kDeg = 180.0 / M_PI;

Mat3 Invert3(const Mat3& k, bool* ok) {
  Eigen::Matrix3d m;
  for (int i = 0; i < 9; ++i) m(i / 3, i % 3) = k[i];
  Eigen::FullPivLU<Eigen::Matrix3d> lu(m);
  *ok = lu.isInvertible();
  Mat3 r{};
  if (!*ok) return r;
  const Eigen::Matrix3d inv = lu.inverse();
  for (int i = 0; i < 9; ++i) r[i] = inv(i / 3, i % 3);
  return r;
}

// Camera-frame points of one depth image: p = d K^-1 [u, v, 1] (pointcloud/backproject.h's
// convention), on a regular pixel stride so that at most `max_points` are kept.
std::vector<Vec3> DepthPoints(const std::vector<float>& depth, int w, int h, const Mat3& kinv,
                              const Options& o) {
  const double cells = static_cast<double>(w) * h / o.max_points_per_frame;
  const int stride = std::max(1, static_cast<int>(std::ceil(std::sqrt(cells))));
  std::vector<Vec3> pts;
  for (int v = 0; v < h; v += stride) {
    for (int u = 0; u < w; u += stride) {
      const double d = depth[static_cast<size_t>(v) * w + u];
      if (!std::isfinite(d) || d < o.min_depth_m || d > o.max_depth_m) continue;
      pts.push_back({d * (kinv[0] * u + kinv[1] * v + kinv[2]),
                     d * (kinv[3] * u + kinv[4] * v + kinv[5]),
                     d * (kinv[6] * u + kinv[7] * v + kinv[8])});
    }
  }
  return pts;
}

double JointDistance(const std::vector<double>& a, const std::vector<double>& b) {
  double s = 0;
  for (size_t i = 0; i < a.size(); ++i) s += (a[i] - b[i]) * (a[i] - b[i]);
  return std::sqrt(s);
}

// Largest eigenvalue of a 3x3 block of the 6x6 covariance, as a standard deviation.
double BlockStd(const std::array<double, 36>& c, int offset) {
  Eigen::Matrix3d m;
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) m(i, j) = c[(offset + i) * 6 + offset + j];
  }
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(m, Eigen::EigenvaluesOnly);
  return std::sqrt(std::max(0.0, es.eigenvalues().maxCoeff()));
}

bool SamePose(const Mat4& a, const Mat4& b) {
  const auto [dt, dr] = PoseDifference(a, b);
  return dt < 1e-3 && dr < 0.1;
}

// The arm's pixels at each chosen step: valid depth at least `margin` in front of the farthest
// depth any chosen step has at that pixel (the background, where the arm moved away). Returned as
// camera-frame points on the same stride as DepthPoints.
std::vector<std::vector<Vec3>> MovingPoints(const CameraStream& cam,
                                            const std::vector<int64_t>& steps, const Options& o) {
  const int w = cam.depth_width, h = cam.depth_height;
  std::vector<float> far(static_cast<size_t>(w) * h, 0.0f);
  for (int64_t t : steps) {
    const std::vector<float>& d = cam.depth_m[t];
    for (size_t i = 0; i < far.size(); ++i) {
      if (std::isfinite(d[i]) && d[i] >= o.min_depth_m && d[i] <= o.max_depth_m) {
        far[i] = std::max(far[i], d[i]);
      }
    }
  }
  const double cells = static_cast<double>(w) * h / o.max_points_per_frame;
  const int stride = std::max(1, static_cast<int>(std::ceil(std::sqrt(cells))));
  constexpr double kMargin = 0.03;  // metres: well above depth noise at arm distances
  std::vector<std::vector<Vec3>> out;
  for (int64_t t : steps) {
    bool ok = false;
    const Mat3 kinv = Invert3(cam.intrinsics[std::min<size_t>(t, cam.intrinsics.size() - 1)], &ok);
    const std::vector<float>& d = cam.depth_m[t];
    std::vector<Vec3> pts;
    for (int v = 0; v < h; v += stride) {
      for (int u = 0; u < w; u += stride) {
        const size_t i = static_cast<size_t>(v) * w + u;
        const double z = d[i];
        if (!std::isfinite(z) || z < o.min_depth_m || z > o.max_depth_m || z > far[i] - kMargin) {
          continue;
        }
        pts.push_back({z * (kinv[0] * u + kinv[1] * v + kinv[2]),
                       z * (kinv[3] * u + kinv[4] * v + kinv[5]),
                       z * (kinv[6] * u + kinv[7] * v + kinv[8])});
      }
    }
    out.push_back(std::move(pts));
  }
  return out;
}

Vec3 Centroid(const std::vector<Vec3>& pts) {
  Vec3 c = {0, 0, 0};
  for (const Vec3& p : pts) {
    for (int i = 0; i < 3; ++i) c[i] += p[i];
  }
  for (double& x : c) x /= std::max<double>(1, static_cast<double>(pts.size()));
  return c;
}

// The starting pose. The arm is what moves: per chosen step, the centroid of the arm's pixels
// (camera frame) and the centroid of the robot surface samples that move between the steps (base
// frame) are one rough correspondence; a rigid fit of those (Kabsch, >= 3 steps not on a line)
// is one start, and 30 rotations of it (20 degrees, quarter and half turns) are others. The prior, when there is one,
// is another: a 10 degree error of a camera 1.3 m away moves the robot 23 cm in its view, more
// than the registration's first gate. Each start is refined on the moving points with wide gates
// (0.3 -> 0.05 m); the one with the most moving points within 2 cm wins (a prior that puts half
// of them there is taken without trying the others). The centroid of what
// the camera sees of the arm is biased toward the camera (a few cm), which the wide gates absorb.
struct Start {
  Mat4 pose{};
  std::string from;  // "prior" or "motion"
};
Result<Start> FindStart(const CameraStream& cam, const std::vector<RegistrationFrame>& frames,
                        const Options& o, const std::optional<Mat4>& prior) {
  std::vector<int64_t> steps;
  for (const RegistrationFrame& f : frames) steps.push_back(f.step);
  std::vector<std::vector<Vec3>> moving = MovingPoints(cam, steps, o);
  // Samples that move (> 3 cm from their mean position over the steps).
  const size_t n = frames[0].surface->surface().points.size();
  std::vector<char> moves(n, 0);
  for (size_t k = 0; k < n; ++k) {
    Vec3 mean = {0, 0, 0};
    for (const RegistrationFrame& f : frames) {
      for (int i = 0; i < 3; ++i) mean[i] += f.surface->surface().points[k][i] / frames.size();
    }
    for (const RegistrationFrame& f : frames) {
      const Vec3& p = f.surface->surface().points[k];
      if (std::hypot(p[0] - mean[0], p[1] - mean[1], p[2] - mean[2]) > 0.03) moves[k] = 1;
    }
  }
  std::vector<RegistrationFrame> arm;
  Eigen::Matrix3Xd src(3, 0), dst(3, 0);
  for (size_t f = 0; f < frames.size(); ++f) {
    if (moving[f].size() < 50) continue;
    std::vector<Vec3> model;
    for (size_t k = 0; k < n; ++k) {
      if (moves[k]) model.push_back(frames[f].surface->surface().points[k]);
    }
    if (model.empty()) continue;
    const Vec3 a = Centroid(moving[f]), b = Centroid(model);
    src.conservativeResize(3, src.cols() + 1);
    dst.conservativeResize(3, dst.cols() + 1);
    src.col(src.cols() - 1) = Eigen::Vector3d(a[0], a[1], a[2]);
    dst.col(dst.cols() - 1) = Eigen::Vector3d(b[0], b[1], b[2]);
    RegistrationFrame r = frames[f];
    // The search refines ~31 starts: a regular subsample of the arm's points (every k-th, at most
    // kSearchPoints per frame) locates the arm as well as all of them, at a fraction of the cost
    // (the final registration uses every point).
    constexpr size_t kSearchPoints = 1500;
    const size_t keep_every = (moving[f].size() + kSearchPoints - 1) / kSearchPoints;
    r.observed.clear();
    for (size_t k = 0; k < moving[f].size(); k += keep_every) r.observed.push_back(moving[f][k]);
    // And a sparser surface (every kSearchThin-th sample: ~8 mm apart at the default 3 mm
    // spacing), well inside the search's 5 cm last gate; its k-d tree is 8x smaller.
    constexpr size_t kSearchThin = 8;
    PosedSurface thin;
    const PosedSurface& full = frames[f].surface->surface();
    for (size_t k = 0; k < full.points.size(); k += kSearchThin) {
      thin.points.push_back(full.points[k]);
      thin.normals.push_back(full.normals[k]);
    }
    r.surface = std::make_shared<const SurfaceIndex>(std::move(thin));
    arm.push_back(std::move(r));
  }
  std::vector<Start> candidates;
  if (prior) candidates.push_back({*prior, "prior"});
  std::string why_no_motion;
  if (src.cols() < 3) {
    why_no_motion = "the arm's motion is visible in only " + std::to_string(src.cols()) +
                    " of the chosen frames (3 are needed): the robot is not in view or barely "
                    "moves";
  } else {
    // Non-collinear: the second singular value of the centred centroids.
    Eigen::Matrix3Xd c = dst.colwise() - dst.rowwise().mean();
    Eigen::JacobiSVD<Eigen::Matrix3Xd> svd(c);
    if (svd.singularValues()[1] < 0.02) {
      why_no_motion = "the arm's positions in the chosen frames lie nearly on a line";
    }
  }
  if (why_no_motion.empty()) {
    const Eigen::Matrix4d kabsch = Eigen::umeyama(src, dst, /*with_scaling=*/false);
    Mat4 start{};
    for (int i = 0; i < 4; ++i) {
      for (int j = 0; j < 4; ++j) start[4 * i + j] = kabsch(i, j);
    }
    candidates.push_back({start, "motion"});
    // The centroids fix the rotation poorly about the direction they spread least in (a flip
    // about it fits them nearly as well): rotations of 20 degrees, and half and quarter turns,
    // about each axis on both sides.
    for (int axis = 0; axis < 3; ++axis) {
      for (double deg : {-20.0, 20.0, 90.0, 180.0, 270.0}) {
        for (bool camera_side : {false, true}) {
          std::array<double, 3> w = {0, 0, 0};
          w[axis] = deg * M_PI / 180;
          const Mat4 r = PoseFromRotationTranslation(RotationFromAxisAngle(w), {0, 0, 0});
          candidates.push_back({camera_side ? Compose(start, r) : Compose(r, start), "motion"});
        }
      }
    }
  }
  if (candidates.empty()) return InvalidData("no prior, and " + why_no_motion);
  // Without visible motion the prior is taken as it is (the registration's own gates apply).
  if (arm.empty()) return candidates.front();
  RegisterOptions wide;
  wide.gates_m = {0.3, 0.2, 0.1, 0.05};
  wide.rounds_per_gate = 2;
  wide.max_iterations = 15;
  wide.min_correspondences = 30;
  wide.noise_gate_factor = 0;
  RegisterOptions score;
  score.gates_m = {0.02};
  score.rounds_per_gate = 1;
  score.max_iterations = 1;
  score.min_correspondences = 6;
  score.noise_gate_factor = 0;
  int64_t best_points = -1, arm_points = 0;
  for (const RegistrationFrame& f : arm) arm_points += static_cast<int64_t>(f.observed.size());
  Start best = candidates.front();
  for (const Start& c0 : candidates) {
    Result<Registration> r = RegisterCamera(arm, c0.pose, wide);
    if (!r.ok()) continue;
    Result<Registration> s = RegisterCamera(arm, r->base_from_camera, score);
    const int64_t pts = s.ok() ? s->robot_points : 0;
    if (pts > best_points) {  // ties keep the earlier start (the prior first)
      best_points = pts;
      best = {r->base_from_camera, c0.from};
    }
    // A prior that puts most of the moving points within 2 cm needs no search.
    if (c0.from == "prior" && 2 * pts >= arm_points) break;
  }
  if (best_points < 0) {
    if (prior) return Start{*prior, "prior"};
    return InvalidData("no prior, and no start near the motion-based estimate puts the robot's "
                       "surface near the arm's depth points");
  }
  return best;
}

}  // namespace

const char* VerdictName(Verdict v) {
  switch (v) {
    case Verdict::kOk: return "ok";
    case Verdict::kDegenerate: return "degenerate";
    case Verdict::kFailed: return "failed";
  }
  return "?";
}

Result<RobotSurfaceModel> RobotSurfaceModel::Load(const Options& opts) {
  RobotSurfaceModel m;
  LASTCOT_ASSIGN_OR_RETURN(RobotModel robot, RobotModel::FromUrdfFile(opts.urdf, opts.base_link));
  m.robot_ = std::make_shared<const RobotModel>(std::move(robot));
  LASTCOT_ASSIGN_OR_RETURN(m.sha256_, Sha256OfFile(opts.urdf));
  const std::vector<RobotLinkGeometry>& links = m.robot_->links();
  // The meshes as loaded (names, vertices, triangles): a changed mesh file re-runs the stage even
  // when the URDF's bytes did not change.
  Sha256 meshes;
  for (const RobotLinkGeometry& g : links) {
    meshes.Update(g.link);
    meshes.Update(std::string_view(reinterpret_cast<const char*>(g.mesh.vertices.data()),
                                   g.mesh.vertices.size() * sizeof(g.mesh.vertices[0])));
    meshes.Update(std::string_view(reinterpret_cast<const char*>(g.mesh.triangles.data()),
                                   g.mesh.triangles.size() * sizeof(g.mesh.triangles[0])));
  }
  m.meshes_sha256_ = meshes.HexDigest();
  for (const std::string& l : opts.links) {
    if (std::none_of(links.begin(), links.end(),
                     [&](const RobotLinkGeometry& g) { return g.link == l; })) {
      std::string known;
      for (const RobotLinkGeometry& g : links) known += (known.empty() ? "" : ", ") + g.link;
      return InvalidArgument("calibrate.robot.links: '" + l + "' is not a link with visual "
                             "geometry below " + opts.base_link + " in " + opts.urdf +
                             " (those: " + known + ")");
    }
  }
  for (size_t i = 0; i < links.size(); ++i) {
    // Links left out of robot.links take part in the rough start only (FindStart).
    m.selected_.push_back(opts.links.empty() ||
                          std::find(opts.links.begin(), opts.links.end(), links[i].link) !=
                              opts.links.end());
    m.link_samples_.push_back(SampleSurfaceWithNormals(links[i].mesh, opts.surface_spacing_m,
                                                       /*seed=*/i + 1));
    m.samples_ += static_cast<int64_t>(m.link_samples_.back().points.size());
  }
  if (m.samples_ == 0) {
    return InvalidData(opts.urdf + ": the robot has no visual geometry below " + opts.base_link);
  }
  // Every joint needs a source: a mapping entry, or a state column of its name.
  for (const JointSource& j : opts.joints) {
    const auto& names = m.robot_->joint_names();
    if (std::find(names.begin(), names.end(), j.joint) == names.end()) {
      std::string known;
      for (const std::string& n : names) known += (known.empty() ? "" : ", ") + n;
      return InvalidArgument("calibrate.robot.joints: '" + j.joint + "' is not a movable joint of " +
                             opts.urdf + " below " + opts.base_link + " (its joints: " + known +
                             ")");
    }
  }
  for (const WristCamera& c : opts.wrist_cameras) {
    const std::vector<double> zero(m.robot_->joint_names().size(), 0.0);
    if (Result<Mat4> p = m.robot_->LinkPose(zero, c.link); !p.ok()) {
      return InvalidArgument("calibrate.wrist_cameras." + c.camera + ".link: " +
                             p.status().message());
    }
  }
  m.opts_ = opts;
  return m;
}

Result<std::vector<std::vector<double>>> RobotSurfaceModel::JointValues(const Episode& ep) const {
  const std::vector<std::string>& names = robot_->joint_names();
  std::vector<std::vector<double>> q(ep.num_steps(), std::vector<double>(names.size()));
  for (size_t k = 0; k < names.size(); ++k) {
    JointSource src{names[k], names[k], 1.0, 0.0};
    for (const JointSource& j : opts_.joints) {
      if (j.joint == names[k]) src = j;
    }
    const auto it = std::find(ep.state.names.begin(), ep.state.names.end(), src.column);
    if (it == ep.state.names.end()) {
      std::string cols;
      for (const std::string& n : ep.state.names) cols += (cols.empty() ? "" : ", ") + n;
      return InvalidData("joint " + names[k] + " of " + opts_.urdf + " reads state column '" +
                         src.column + "', which the episode does not have (its state columns: " +
                         cols + "; map it in calibrate.robot.joints)");
    }
    const int64_t c = it - ep.state.names.begin();
    for (int64_t t = 0; t < ep.num_steps(); ++t) {
      const double v = src.scale * ep.state.at(t, c) + src.offset;
      if (!std::isfinite(v)) {
        return InvalidData("step " + std::to_string(t) + ": joint " + names[k] + " (column " +
                           src.column + ") is not finite");
      }
      q[t][k] = v;
    }
  }
  return q;
}

Result<PosedSurface> RobotSurfaceModel::Posed(std::span<const double> q, bool all_links) const {
  LASTCOT_ASSIGN_OR_RETURN(std::vector<Mat4> poses, robot_->LinkPoses(q));
  PosedSurface s;
  s.points.reserve(samples_);
  s.normals.reserve(samples_);
  for (size_t i = 0; i < poses.size(); ++i) {
    if (!all_links && !selected_[i]) continue;
    const Mat4& T = poses[i];
    const SurfaceSamples& ls = link_samples_[i];
    for (size_t k = 0; k < ls.points.size(); ++k) {
      s.points.push_back(TransformPoint(T, ls.points[k]));
      const Vec3& n = ls.normals[k];
      s.normals.push_back({T[0] * n[0] + T[1] * n[1] + T[2] * n[2],
                           T[4] * n[0] + T[5] * n[1] + T[6] * n[2],
                           T[8] * n[0] + T[9] * n[1] + T[10] * n[2]});
    }
  }
  return s;
}

std::vector<int64_t> ChooseSteps(const std::vector<std::vector<double>>& q,
                                 const std::vector<int64_t>& candidates, int count,
                                 double min_distance, int* distinct) {
  std::vector<int64_t> chosen;
  *distinct = 0;
  if (candidates.empty()) return chosen;
  std::vector<double> dist(candidates.size(), 1e300);
  size_t next = 0;
  while (static_cast<int>(chosen.size()) < count) {
    const int64_t step = candidates[next];
    if (dist[next] > min_distance) ++*distinct;
    chosen.push_back(step);
    for (size_t i = 0; i < candidates.size(); ++i) {
      dist[i] = std::min(dist[i], JointDistance(q[candidates[i]], q[step]));
    }
    // Farthest remaining; ties go to the earliest step (deterministic).
    size_t best = 0;
    for (size_t i = 1; i < candidates.size(); ++i) {
      if (dist[i] > dist[best]) best = i;
    }
    if (dist[best] <= 0) break;  // every candidate's configuration is already chosen
    next = best;
  }
  std::sort(chosen.begin(), chosen.end());
  return chosen;
}

Json CameraCalibration::ToJson() const {
  Json j = {{"camera", camera}, {"verdict", VerdictName(verdict)}, {"reasons", reasons},
            {"notes", notes},
            {"steps", steps}, {"configurations", configurations},
            {"start", start.empty() ? Json() : Json(start)}, {"anchor", anchor}};
  j["prior"] = prior ? Json(*prior) : Json();
  // The camera-to-state time offset (time_offset.estimate): the frame stamped t shows the robot
  // as the joint states have it at t + offset.
  j["time_offset_s"] = registration.time_offset_s ? Json(*registration.time_offset_s) : Json();
  j["time_offset_std_s"] = registration.time_offset_s ? Json(registration.time_offset_std_s) : Json();
  j["time_offset_xcorr_s"] = time_offset_xcorr_s ? Json(*time_offset_xcorr_s) : Json();
  if (!link.empty()) {
    j["link"] = link;
    j["link_from_camera_prior"] = link_from_camera_prior ? Json(*link_from_camera_prior) : Json();
    j["prior_spread_mm"] = prior_spread ? Json(prior_spread->first * kMm) : Json();
    j["prior_spread_deg"] = prior_spread ? Json(prior_spread->second) : Json();
    j["scene_cameras"] = scene_cameras;
    j["link_from_camera"] = registered ? Json(link_from_camera) : Json();
    j["world_from_camera_per_step"] = registered ? Json(world_from_camera_per_step) : Json();
  }
  if (registered) {
    const Registration& r = registration;
    j["world_from_camera"] = world_from_camera;
    if (prior) {
      const auto [dt, dr] = PoseDifference(*prior, world_from_camera);
      j["change_mm"] = dt * kMm;
      j["change_deg"] = dr;
    } else {
      j["change_mm"] = Json();
      j["change_deg"] = Json();
    }
    j["rms_mm"] = r.rms_m * kMm;
    j["inlier_fraction"] = r.inlier_fraction;
    j["robot_points"] = r.robot_points;
    j["robot_points_per_frame"] = r.robot_points_per_frame;
    j["covariance"] = r.covariance_ok ? Json(r.covariance) : Json();
    j["rotation_std_deg"] = r.covariance_ok ? Json(BlockStd(r.covariance, 0) * kDeg) : Json();
    j["translation_std_mm"] = r.covariance_ok ? Json(BlockStd(r.covariance, 3) * kMm) : Json();
    j["rounds"] = r.rounds;
  } else {
    j["world_from_camera"] = Json();
  }
  return j;
}

// world_from_base from the episode's proprioception (Options::hand_eye_*): per step the flange
// by forward kinematics and the tool's world pose from the state; `report` gets the residuals
// and the flange_from_tool found.
Result<Mat4> HandEyeWorldFromBase(const Episode& ep, const std::vector<std::vector<double>>& q,
                                  const RobotSurfaceModel& robot, const Options& opts,
                                  Json* report) {
  std::array<int64_t, 7> col{};
  for (int i = 0; i < 7; ++i) {
    const auto it = std::find(ep.state.names.begin(), ep.state.names.end(),
                              opts.hand_eye_tool_columns[i]);
    if (it == ep.state.names.end()) {
      return InvalidData("the state has no column '" + opts.hand_eye_tool_columns[i] +
                         "' (calibrate.robot.world_from_base.hand_eye.tool_columns; RLBench: "
                         "input.extra_state: [gripper_pose])");
    }
    col[i] = it - ep.state.names.begin();
  }
  std::vector<Mat4> flange, tool;
  for (int64_t t = 0; t < ep.num_steps(); ++t) {
    LASTCOT_ASSIGN_OR_RETURN(Mat4 f, robot.robot().LinkPose(q[t], opts.hand_eye_flange_link));
    flange.push_back(f);
    const double* r = ep.state.row(t);
    Eigen::Quaterniond qt(r[col[6]], r[col[3]], r[col[4]], r[col[5]]);
    if (!(qt.norm() > 0)) return InvalidData("step " + std::to_string(t) + ": zero tool quaternion");
    const Eigen::Matrix3d R = qt.normalized().toRotationMatrix();
    Mat4 m{};
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) m[4 * i + j] = R(i, j);
      m[4 * i + 3] = r[col[i]];
    }
    m[15] = 1;
    tool.push_back(m);
  }
  LASTCOT_ASSIGN_OR_RETURN(HandEyeResult h, SolveRobotWorldHandEye(flange, tool, HandEyeOptions{}));
  *report = {{"world_from_base", h.world_from_base}, {"flange_from_tool", h.flange_from_tool},
             {"rms_translation_mm", h.rms_translation_m * kMm},
             {"rms_rotation_deg", h.rms_rotation_deg}, {"poses", h.poses_used},
             {"covariance", h.covariance}};
  return h.world_from_base;
}

// Per step, the camera-frame depth points (DepthPoints); `candidates` gets the steps with enough
// of them for a registration. The reason when the camera cannot be registered at all.
std::optional<std::string> StepPoints(const CameraStream& cam, const Options& opts,
                                      std::vector<std::vector<Vec3>>* points,
                                      std::vector<int64_t>* candidates) {
  const int64_t steps = static_cast<int64_t>(cam.depth_m.size());
  points->assign(steps, {});
  const int w = cam.depth_width, h = cam.depth_height;
  for (int64_t t = 0; t < steps; ++t) {
    if (cam.depth_m[t].size() != static_cast<size_t>(w) * h) continue;
    bool ok = false;
    const Mat3 kinv = Invert3(cam.intrinsics[std::min<size_t>(t, cam.intrinsics.size() - 1)], &ok);
    if (!ok) return "its intrinsic matrix is not invertible";
    (*points)[t] = DepthPoints(cam.depth_m[t], w, h, kinv, opts);
    if (static_cast<int64_t>((*points)[t].size()) >= opts.registration.min_correspondences) {
      candidates->push_back(t);
    }
  }
  if (candidates->empty()) {
    return "no step has enough valid depth in [" + DumpLine(opts.min_depth_m) + ", " +
           DumpLine(opts.max_depth_m) + "] m (depth holes?)";
  }
  return std::nullopt;
}

// `s` moved by the rigid `a` (points and normals).
void TransformSurface(const Mat4& a, PosedSurface* s) {
  for (Vec3& p : s->points) p = TransformPoint(a, p);
  for (Vec3& n : s->normals) {
    n = {a[0] * n[0] + a[1] * n[1] + a[2] * n[2], a[4] * n[0] + a[5] * n[1] + a[6] * n[2],
         a[8] * n[0] + a[9] * n[1] + a[10] * n[2]};
  }
}

// A camera's depth at step t as a surface in the frame `frame_from_camera` maps into: points on
// DepthPoints' stride, each with the normal of the plane through its neighbours one stride away
// (the cross product of the horizontal and vertical central differences). Pixels next to a depth
// discontinuity (a neighbour more than 5 % nearer or farther) or a hole get no point: there the
// "plane" would span two surfaces.
PosedSurface DepthSurface(const CameraStream& cam, int64_t t, const Mat4& frame_from_camera,
                          const Options& o) {
  PosedSurface out;
  const int w = cam.depth_width, h = cam.depth_height;
  const std::vector<float>& d = cam.depth_m[t];
  if (d.size() != static_cast<size_t>(w) * h || cam.intrinsics.empty()) return out;
  bool ok = false;
  const Mat3 kinv = Invert3(cam.intrinsics[std::min<size_t>(t, cam.intrinsics.size() - 1)], &ok);
  if (!ok) return out;
  const double cells = static_cast<double>(w) * h / o.max_points_per_frame;
  const int stride = std::max(1, static_cast<int>(std::ceil(std::sqrt(cells))));
  auto point = [&](int u, int v, double z) -> Vec3 {
    return {z * (kinv[0] * u + kinv[1] * v + kinv[2]), z * (kinv[3] * u + kinv[4] * v + kinv[5]),
            z * (kinv[6] * u + kinv[7] * v + kinv[8])};
  };
  auto valid = [&](double z) { return std::isfinite(z) && z >= o.min_depth_m && z <= o.max_depth_m; };
  for (int v = stride; v + stride < h; v += stride) {
    for (int u = stride; u + stride < w; u += stride) {
      const double z = d[static_cast<size_t>(v) * w + u];
      if (!valid(z)) continue;
      const double zl = d[static_cast<size_t>(v) * w + u - stride];
      const double zr = d[static_cast<size_t>(v) * w + u + stride];
      const double zu = d[static_cast<size_t>(v - stride) * w + u];
      const double zd = d[static_cast<size_t>(v + stride) * w + u];
      bool smooth = true;
      for (double n : {zl, zr, zu, zd}) smooth = smooth && valid(n) && std::abs(n - z) < 0.05 * z;
      if (!smooth) continue;
      const Vec3 a = point(u - stride, v, zl), b = point(u + stride, v, zr);
      const Vec3 c = point(u, v - stride, zu), e = point(u, v + stride, zd);
      const Eigen::Vector3d dx(b[0] - a[0], b[1] - a[1], b[2] - a[2]);
      const Eigen::Vector3d dy(e[0] - c[0], e[1] - c[1], e[2] - c[2]);
      Eigen::Vector3d n = dx.cross(dy);
      if (!(n.norm() > 0)) continue;
      n.normalize();
      out.points.push_back(point(u, v, z));
      out.normals.push_back({n.x(), n.y(), n.z()});
    }
  }
  TransformSurface(frame_from_camera, &out);
  return out;
}

// Why a camera cannot be registered at all, before any work.
std::optional<std::string> MissingInput(const CameraStream& cam) {
  if (cam.depth_m.empty()) return "no depth (calibration registers depth to the robot)";
  if (cam.intrinsics.empty()) return "no intrinsics";
  return std::nullopt;
}

// `cc` with verdict `v` and, when given, the reason (each reason names the camera).
CameraCalibration Finished(CameraCalibration cc, Verdict v, const std::string& reason) {
  cc.verdict = v;
  if (!reason.empty()) cc.reasons.push_back("camera " + cc.camera + ": " + reason);
  return cc;
}

// The verdict of a registered camera against the recipe's thresholds (Options: verdict).
void Judge(const Options& opts, CameraCalibration* c) {
  CameraCalibration& cc = *c;
  const Registration* r = &cc.registration;
  const std::string& name = cc.camera;
  std::vector<std::string> failed, degenerate;
  if (r->rms_m * kMm > opts.max_rms_mm) {
    failed.push_back("inlier RMS " + DumpLine(r->rms_m * kMm) + " mm > verdict.max_rms_mm " +
                     DumpLine(opts.max_rms_mm));
  }
  if (r->robot_points < opts.min_robot_points) {
    failed.push_back(std::to_string(r->robot_points) + " robot points < verdict.min_robot_points " +
                     std::to_string(opts.min_robot_points) + " (is the robot in view?)");
  }
  if (r->inlier_fraction < opts.min_inlier_fraction) {
    failed.push_back("inlier fraction " + DumpLine(r->inlier_fraction) +
                     " < verdict.min_inlier_fraction " + DumpLine(opts.min_inlier_fraction));
  }
  if (cc.configurations < opts.min_configurations) {
    degenerate.push_back(std::to_string(cc.configurations) +
                         " distinct arm configurations < min_configurations " +
                         std::to_string(opts.min_configurations) + " (the arm barely moves)");
  }
  if (!r->covariance_ok) {
    degenerate.push_back("the problem is rank deficient (no covariance)");
  } else {
    const double rs = BlockStd(r->covariance, 0) * kDeg, ts = BlockStd(r->covariance, 3) * kMm;
    if (rs > opts.max_rotation_std_deg) {
      degenerate.push_back("rotation 1-sigma " + DumpLine(rs) + " deg > " +
                           DumpLine(opts.max_rotation_std_deg));
    }
    if (ts > opts.max_translation_std_mm) {
      degenerate.push_back("translation 1-sigma " + DumpLine(ts) + " mm > " +
                           DumpLine(opts.max_translation_std_mm));
    }
  }
  cc.verdict = !failed.empty() ? Verdict::kFailed
               : !degenerate.empty() ? Verdict::kDegenerate
                                     : Verdict::kOk;
  for (const auto* list : {&failed, &degenerate}) {
    for (const std::string& s : *list) cc.reasons.push_back("camera " + name + ": " + s);
  }
}

// One camera registered to the robot; world_from_base places the result in the episode's world
// (identity while an anchor camera is registered in the base frame itself).
CameraCalibration CalibrateCamera(const Episode& ep, const CameraStream* cam,
                                  const std::vector<std::vector<double>>& q,
                                  const RobotSurfaceModel& robot, const Options& opts,
                                  const Mat4& world_from_base, bool use_prior) {
  CameraCalibration cc;
  cc.camera = cam->name;
  auto finish = [&](Verdict v, const std::string& reason) { return Finished(cc, v, reason); };
  if (std::optional<std::string> why = MissingInput(*cam)) return finish(Verdict::kFailed, *why);
  if (!cam->world_from_camera.empty()) {
    cc.prior = cam->world_from_camera[0];
    bool moves = false;
    for (const Mat4& m : cam->world_from_camera) moves = moves || !SamePose(m, *cc.prior);
    if (moves) {
      return finish(Verdict::kFailed,
                    "the camera's extrinsic changes during the episode (a wrist camera?): "
                    "name the link it is mounted on in calibrate.wrist_cameras; the source's "
                    "extrinsics are kept");
    }
  }
  std::vector<int64_t> candidates;
  std::vector<std::vector<Vec3>> points;
  if (std::optional<std::string> why = StepPoints(*cam, opts, &points, &candidates)) {
    return finish(Verdict::kFailed, *why);
  }
  cc.steps = ChooseSteps(q, candidates, opts.frames, opts.configuration_distance_rad,
                         &cc.configurations);
  // The registration's frames (robot.links) and, when those leave links out, the whole robot's
  // for the rough start (the motion of every link is what locates the arm in view).
  std::vector<RegistrationFrame> frames, whole;
  Status posed = Status::Ok();
  for (int64_t t : cc.steps) {
    RegistrationFrame f;
    f.step = t;
    f.observed = std::move(points[t]);
    for (bool all : {false, true}) {
      if (all && opts.links.empty()) break;
      Result<PosedSurface> s = robot.Posed(q[t], all);
      if (!s.ok()) {
        posed = s.status();
        break;
      }
      RegistrationFrame g = f;
      g.surface = std::make_shared<const SurfaceIndex>(std::move(s).value());
      (all ? whole : frames).push_back(std::move(g));
    }
  }
  if (!posed.ok()) {
    return finish(Verdict::kFailed, "forward kinematics: " + posed.message());
  }
  std::optional<Mat4> prior_in_base;
  if (cc.prior && use_prior) prior_in_base = Compose(InverseRigid(world_from_base), *cc.prior);
  Result<Start> start = FindStart(*cam, whole.empty() ? frames : whole, opts, prior_in_base);
  if (!start.ok()) {
    return finish(Verdict::kFailed, start.status().message());
  }
  cc.start = start->from;
  // The time offset (time_offset.estimate): a start from cross-correlating the joint speed with
  // the depth's motion energy over the whole episode, then solved with the pose, the robot posed
  // at its joint values linearly interpolated at the frame's time + offset.
  std::optional<TimeOffsetModel> time_model;
  if (opts.estimate_time_offset) {
    const std::vector<double>& ts = ep.timestamps_s;
    if (ts.size() != q.size() || ts.size() < 4) {
      return finish(Verdict::kFailed, "time_offset.estimate needs a timestamp per step");
    }
    std::vector<std::span<const float>> depth;
    for (const std::vector<float>& d : cam->depth_m) depth.emplace_back(d);
    const std::vector<double> speed = JointSpeed(ts, q);
    const std::vector<double> energy = DepthMotionEnergy(depth);
    double median_dt = 0;
    {
      std::vector<double> dts;
      for (size_t i = 1; i < ts.size(); ++i) dts.push_back(ts[i] - ts[i - 1]);
      std::nth_element(dts.begin(), dts.begin() + dts.size() / 2, dts.end());
      median_dt = dts[dts.size() / 2];
    }
    Result<LagEstimate> lag = EstimateLag(ts, speed, energy, opts.max_time_offset_s,
                                          median_dt > 0 ? 4.0 / median_dt : 100.0);
    // delayed(t) ~ reference(t - lag): the image at t shows the motion of t - lag, so the offset
    // (image at t shows the state of t + offset) is -lag.
    TimeOffsetModel m;
    m.bound_s = opts.max_time_offset_s;
    if (lag.ok()) {
      cc.time_offset_xcorr_s = std::clamp(-lag->lag_s, -m.bound_s, m.bound_s);
      m.initial_s = *cc.time_offset_xcorr_s;
    } else {
      cc.notes.push_back("camera " + cam->name + ": time offset: no cross-correlation start (" +
                         lag.status().message() + "); the solve starts at 0");
    }
    m.repose = [&, base = frames](size_t i, double offset) -> Result<RegistrationFrame> {
      const double t = ts[base[i].step] + offset;
      auto at = [&](double time) {
        const size_t hi = std::min<size_t>(
            std::max<size_t>(1, std::upper_bound(ts.begin(), ts.end(), time) - ts.begin()),
            ts.size() - 1);
        const double a = std::clamp((time - ts[hi - 1]) / (ts[hi] - ts[hi - 1]), 0.0, 1.0);
        std::vector<double> v(q[hi].size());
        for (size_t k = 0; k < v.size(); ++k) v[k] = (1 - a) * q[hi - 1][k] + a * q[hi][k];
        return v;
      };
      constexpr double h = 1e-3;  // seconds: the velocity of the interpolated motion
      LASTCOT_ASSIGN_OR_RETURN(PosedSurface s0, robot.Posed(at(t)));
      LASTCOT_ASSIGN_OR_RETURN(PosedSurface sm, robot.Posed(at(t - h)));
      LASTCOT_ASSIGN_OR_RETURN(PosedSurface sp, robot.Posed(at(t + h)));
      RegistrationFrame f;
      f.step = base[i].step;
      f.observed = base[i].observed;
      f.velocity.resize(s0.points.size());
      f.normal_rate.resize(s0.points.size());
      for (size_t k = 0; k < s0.points.size(); ++k) {
        for (int c = 0; c < 3; ++c) {
          f.velocity[k][c] = (sp.points[k][c] - sm.points[k][c]) / (2 * h);
          f.normal_rate[k][c] = (sp.normals[k][c] - sm.normals[k][c]) / (2 * h);
        }
      }
      f.surface = std::make_shared<const SurfaceIndex>(std::move(s0));
      return f;
    };
    time_model = std::move(m);
  }
  Result<Registration> r = RegisterCamera(frames, start->pose, opts.registration,
                                          time_model ? &*time_model : nullptr);
  if (!r.ok()) {
    return finish(Verdict::kFailed, "registration: " + r.status().message());
  }
  cc.registered = true;
  cc.registration = *r;
  cc.world_from_camera = Compose(world_from_base, r->base_from_camera);
  Judge(opts, &cc);
  return cc;
}

// A wrist camera: link_from_camera from its depth at several steps, registered in the link's frame
// to the whole robot posed at that step (the hand and fingers it sees; the arm beyond it) and to
// the scene cameras' depth at the same step (camera-to-camera terms: table, objects and arm as the
// fixed cameras, already calibrated, see them; `scene` is empty with scene: false). The start is
// the recipe's link_from_camera, or the source's extrinsic at the first step in the link's frame.
CameraCalibration CalibrateWristCamera(const CameraStream* cam, const WristCamera& mount,
                                       const std::vector<std::vector<double>>& q,
                                       const RobotSurfaceModel& robot, const Options& opts,
                                       const Mat4& world_from_base,
                                       const std::vector<std::pair<const CameraStream*, Mat4>>& scene) {
  CameraCalibration cc;
  cc.camera = cam->name;
  cc.link = mount.link;
  auto finish = [&](Verdict v, const std::string& reason) { return Finished(cc, v, reason); };
  if (std::optional<std::string> why = MissingInput(*cam)) return finish(Verdict::kFailed, *why);
  // world_from_link per step.
  std::vector<Mat4> world_from_link;
  for (const std::vector<double>& qt : q) {
    Result<Mat4> b = robot.robot().LinkPose(qt, mount.link);
    if (!b.ok()) return finish(Verdict::kFailed, "forward kinematics: " + b.status().message());
    world_from_link.push_back(Compose(world_from_base, *b));
  }
  if (!cam->world_from_camera.empty()) {
    // The source's extrinsics as a mount: link_from_camera per step, and how far they stray from
    // the first (a source whose wrist extrinsics are not one rigid mount on this URDF's link).
    const size_t n = std::min(cam->world_from_camera.size(), world_from_link.size());
    const Mat4 first = Compose(InverseRigid(world_from_link[0]), cam->world_from_camera[0]);
    std::pair<double, double> spread = {0, 0};
    for (size_t t = 1; t < n; ++t) {
      const auto [dt, dr] = PoseDifference(
          first, Compose(InverseRigid(world_from_link[t]), cam->world_from_camera[t]));
      spread = {std::max(spread.first, dt), std::max(spread.second, dr)};
    }
    cc.prior_spread = spread;
    if (opts.use_prior) cc.link_from_camera_prior = first;
  }
  if (mount.link_from_camera) cc.link_from_camera_prior = *mount.link_from_camera;
  if (!cc.link_from_camera_prior) {
    return finish(Verdict::kFailed,
                  std::string("a wrist camera needs a start: the source's extrinsics") +
                      (opts.use_prior ? "" : " (ignored: prior: none)") + " or calibrate." +
                      "wrist_cameras." + cam->name + ".link_from_camera");
  }
  cc.prior = Compose(world_from_link[0], *cc.link_from_camera_prior);
  std::vector<int64_t> candidates;
  std::vector<std::vector<Vec3>> points;
  if (std::optional<std::string> why = StepPoints(*cam, opts, &points, &candidates)) {
    return finish(Verdict::kFailed, *why);
  }
  std::erase_if(candidates, [&](int64_t t) { return t >= static_cast<int64_t>(q.size()); });
  cc.steps = ChooseSteps(q, candidates, opts.frames, opts.configuration_distance_rad,
                         &cc.configurations);
  for (const auto& [c, pose] : scene) cc.scene_cameras.push_back(c->name);
  std::vector<RegistrationFrame> frames;
  for (int64_t t : cc.steps) {
    Result<PosedSurface> s = robot.Posed(q[t], /*all_links=*/true);
    if (!s.ok()) return finish(Verdict::kFailed, "forward kinematics: " + s.status().message());
    const Mat4 link_from_world = InverseRigid(world_from_link[t]);
    TransformSurface(Compose(link_from_world, world_from_base), &*s);
    for (const auto& [c, world_from_c] : scene) {
      if (static_cast<size_t>(t) >= c->depth_m.size()) continue;
      PosedSurface d = DepthSurface(*c, t, Compose(link_from_world, world_from_c), opts);
      s->points.insert(s->points.end(), d.points.begin(), d.points.end());
      s->normals.insert(s->normals.end(), d.normals.begin(), d.normals.end());
    }
    RegistrationFrame f;
    f.step = t;
    f.observed = std::move(points[t]);
    f.surface = std::make_shared<const SurfaceIndex>(std::move(s).value());
    frames.push_back(std::move(f));
  }
  cc.start = mount.link_from_camera ? "recipe" : "prior";
  if (opts.estimate_time_offset) {
    cc.notes.push_back("camera " + cam->name + ": the time offset is not estimated for wrist "
                       "cameras");
  }
  Result<Registration> r = RegisterCamera(frames, *cc.link_from_camera_prior, opts.registration);
  if (!r.ok()) return finish(Verdict::kFailed, "registration: " + r.status().message());
  cc.registered = true;
  cc.registration = *r;
  cc.link_from_camera = r->base_from_camera;
  for (const Mat4& wl : world_from_link) {
    cc.world_from_camera_per_step.push_back(Compose(wl, cc.link_from_camera));
  }
  cc.world_from_camera = cc.world_from_camera_per_step.front();
  Judge(opts, &cc);
  return cc;
}

Result<EpisodeCalibration> CalibrateEpisode(const Episode& ep, const RobotSurfaceModel& robot,
                                            const Options& opts) {
  LASTCOT_ASSIGN_OR_RETURN(std::vector<std::vector<double>> q, robot.JointValues(ep));
  EpisodeCalibration out;
  std::vector<const CameraStream*> cams;
  if (opts.cameras.empty()) {
    for (const CameraStream& c : ep.cameras) {
      if (!c.depth_m.empty()) cams.push_back(&c);
    }
  } else {
    for (const std::string& name : opts.cameras) {
      const CameraStream* found = nullptr;
      for (const CameraStream& c : ep.cameras) {
        if (c.name == name) found = &c;
      }
      if (!found) {
        std::string known;
        for (const CameraStream& c : ep.cameras) known += (known.empty() ? "" : ", ") + c.name;
        return InvalidData("calibrate.cameras names '" + name + "', which the episode does not "
                           "have (its cameras: " + known + ")");
      }
      cams.push_back(found);
    }
  }
  Mat4 world_from_base = opts.world_from_base;
  std::optional<std::string> base_unknown;  // why world_from_base could not be found
  if (!opts.hand_eye_flange_link.empty()) {
    Result<Mat4> w = HandEyeWorldFromBase(ep, q, robot, opts, &out.line_extra);
    if (w.ok()) {
      world_from_base = *w;
    } else {
      base_unknown = "world_from_base by hand-eye: " + w.status().message();
    }
  }
  std::optional<CameraCalibration> anchor;
  if (!opts.anchor_camera.empty()) {
    // The base's pose in the world from a camera whose extrinsic is trusted: register it in the
    // base frame without its prior, then world_from_base = world_from_camera * camera_from_base.
    const CameraStream* a = nullptr;
    for (const CameraStream& c : ep.cameras) {
      if (c.name == opts.anchor_camera) a = &c;
    }
    if (!a) {
      return InvalidData("calibrate.robot.world_from_base.anchor names camera '" +
                         opts.anchor_camera + "', which the episode does not have");
    }
    if (a->world_from_camera.empty()) {
      return InvalidData("the anchor camera " + opts.anchor_camera + " has no extrinsic to trust");
    }
    const Mat4 identity = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
    anchor = CalibrateCamera(ep, a, q, robot, opts, identity, /*use_prior=*/false);
    if (anchor->verdict == Verdict::kOk) {
      world_from_base = Compose(a->world_from_camera[0],
                                InverseRigid(anchor->registration.base_from_camera));
    }
  }
  // A fixed camera's calibration (or why it cannot be done: the base's place is unknown).
  auto FixedCamera = [&](const CameraStream* cam) -> CameraCalibration {
    if (base_unknown) {
      CameraCalibration cc;
      cc.camera = cam->name;
      cc.verdict = Verdict::kFailed;
      if (!cam->world_from_camera.empty()) cc.prior = cam->world_from_camera[0];
      cc.reasons.push_back("camera " + cam->name + ": " + *base_unknown);
      return cc;
    }
    if (anchor && cam->name == opts.anchor_camera) {
      // The anchor keeps its extrinsic (it defines the world): reported, never replaced.
      CameraCalibration cc = *anchor;
      cc.anchor = true;
      if (cc.verdict == Verdict::kOk) cc.world_from_camera = cam->world_from_camera[0];
      return cc;
    }
    if (anchor && anchor->verdict != Verdict::kOk) {
      CameraCalibration cc;
      cc.camera = cam->name;
      cc.verdict = Verdict::kFailed;
      if (!cam->world_from_camera.empty()) cc.prior = cam->world_from_camera[0];
      cc.reasons.push_back("camera " + cam->name + ": the anchor camera " + opts.anchor_camera +
                           " did not register (" + VerdictName(anchor->verdict) +
                           "), so the robot base's place in the world is unknown");
      return cc;
    }
    return CalibrateCamera(ep, cam, q, robot, opts, world_from_base, opts.use_prior);
  };
  auto wrist_of = [&](const CameraStream* cam) -> const WristCamera* {
    for (const WristCamera& w : opts.wrist_cameras) {
      if (w.camera == cam->name) return &w;
    }
    return nullptr;
  };
  for (const WristCamera& w : opts.wrist_cameras) {
    if (std::none_of(ep.cameras.begin(), ep.cameras.end(),
                     [&](const CameraStream& c) { return c.name == w.camera; })) {
      std::string known;
      for (const CameraStream& c : ep.cameras) known += (known.empty() ? "" : ", ") + c.name;
      return InvalidData("calibrate.wrist_cameras names '" + w.camera + "', which the episode "
                         "does not have (its cameras: " + known + ")");
    }
  }
  // Fixed cameras first (in `cams` order), then the wrist cameras against what those saw.
  std::vector<std::optional<CameraCalibration>> results(cams.size());
  std::vector<size_t> wrist_index;
  for (size_t k = 0; k < cams.size(); ++k) {
    const CameraStream* cam = cams[k];
    if (!base_unknown && !(anchor && anchor->verdict != Verdict::kOk) && wrist_of(cam)) {
      wrist_index.push_back(k);
      continue;
    }
    results[k] = FixedCamera(cam);
  }
  // The wrist cameras' camera-to-camera terms (scene: true): the fixed cameras with verdict ok.
  std::vector<std::pair<const CameraStream*, Mat4>> scene;
  for (size_t k = 0; k < cams.size() && opts.scene; ++k) {
    if (results[k] && results[k]->verdict == Verdict::kOk) {
      scene.emplace_back(cams[k], results[k]->world_from_camera);
    }
  }
  if (opts.scene && anchor && anchor->verdict == Verdict::kOk &&
      std::none_of(cams.begin(), cams.end(),
                   [&](const CameraStream* c) { return c->name == opts.anchor_camera; })) {
    for (const CameraStream& c : ep.cameras) {
      if (c.name == opts.anchor_camera) scene.emplace_back(&c, c.world_from_camera[0]);
    }
  }
  for (size_t k : wrist_index) {
    results[k] = CalibrateWristCamera(cams[k], *wrist_of(cams[k]), q, robot, opts,
                                      world_from_base, scene);
  }
  for (std::optional<CameraCalibration>& r : results) out.cameras.push_back(std::move(*r));
  out.world_from_base = world_from_base;
  out.line = {{"id", ep.id}, {"cameras", Json::array()}, {"world_from_base", out.world_from_base}};
  // Commanded vs measured, kept apart from the cameras' offsets: the lag between the action's and
  // the state's motion magnitudes (cross-correlation; the state follows the command by lag > 0).
  out.line["action_to_state_lag_s"] = Json();
  if (!ep.action.empty() && ep.action.rows == ep.state.rows &&
      ep.timestamps_s.size() == static_cast<size_t>(ep.state.rows) && ep.state.rows >= 4) {
    std::vector<std::vector<double>> a(ep.action.rows), st(ep.state.rows);
    for (int64_t t = 0; t < ep.action.rows; ++t) {
      a[t].assign(ep.action.row(t), ep.action.row(t) + ep.action.cols());
      st[t].assign(ep.state.row(t), ep.state.row(t) + ep.state.cols());
    }
    std::vector<double> action_speed = JointSpeed(ep.timestamps_s, a);
    // Delta actions are themselves a speed: their magnitude, not its rate of change.
    bool delta = !ep.action.names.empty() && ep.action.names[0].starts_with("d");
    if (delta) {
      for (int64_t t = 0; t < ep.action.rows; ++t) {
        double n = 0;
        for (double v : a[t]) n += v * v;
        action_speed[t] = std::sqrt(n);
      }
    }
    const double span = ep.timestamps_s.back() - ep.timestamps_s.front();
    const double rate = span > 0 ? 4.0 * (ep.state.rows - 1) / span : 100.0;
    Result<LagEstimate> lag = EstimateLag(ep.timestamps_s, action_speed,
                                          JointSpeed(ep.timestamps_s, st),
                                          std::min(1.0, span / 4), rate);
    if (lag.ok()) {
      out.line["action_to_state_lag_s"] = lag->lag_s;
      out.line["action_to_state_correlation"] = lag->peak_correlation;
    } else {
      out.line["action_to_state_note"] = lag.status().message();
    }
  }
  if (!out.line_extra.is_null()) out.line["hand_eye"] = out.line_extra;
  for (const CameraCalibration& c : out.cameras) out.line["cameras"].push_back(c.ToJson());
  return out;
}

Result<std::string> RenderOverlay(const CameraStream& cam, int64_t step,
                                  const PosedSurface& surface, const Mat4& before,
                                  const Mat4& after) {
  cv::Mat img;
  const Mat3& K = cam.intrinsics[std::min<size_t>(step, cam.intrinsics.size() - 1)];
  const bool colour_registered = !cam.rgb.empty() && cam.color_intrinsics.empty() &&
                                 static_cast<size_t>(step) < cam.rgb.size();
  if (colour_registered) {
    LASTCOT_ASSIGN_OR_RETURN(img, DecodeImage(cam.rgb[step], cv::IMREAD_COLOR));
    if (img.cols != cam.depth_width || img.rows != cam.depth_height) {
      cv::resize(img, img, cv::Size(cam.depth_width, cam.depth_height), 0, 0, cv::INTER_AREA);
    }
  } else {
    const std::vector<float>& d = cam.depth_m[step];
    cv::Mat depth(cam.depth_height, cam.depth_width, CV_32F, const_cast<float*>(d.data()));
    cv::Mat grey;
    double lo = 0, hi = 0;
    cv::minMaxLoc(depth, &lo, &hi);
    depth.convertTo(grey, CV_8U, hi > 0 ? 255.0 / hi : 1.0);
    cv::cvtColor(grey, img, cv::COLOR_GRAY2BGR);
  }
  // Upscale small images so the dots are visible.
  const int scale = std::max(1, 512 / std::max(img.cols, 1));
  if (scale > 1) cv::resize(img, img, cv::Size(), scale, scale, cv::INTER_NEAREST);
  for (const auto& [pose, colour] : {std::pair<Mat4, cv::Scalar>{before, {0, 0, 255}},
                                      std::pair<Mat4, cv::Scalar>{after, {0, 220, 0}}}) {
    const Mat4 camera_from_base = InverseRigid(pose);
    const size_t stride = std::max<size_t>(1, surface.points.size() / 20000);
    for (size_t i = 0; i < surface.points.size(); i += stride) {
      const Vec3 p = TransformPoint(camera_from_base, surface.points[i]);
      const double x = K[0] * p[0] + K[1] * p[1] + K[2] * p[2];
      const double y = K[3] * p[0] + K[4] * p[1] + K[5] * p[2];
      const double z = K[6] * p[0] + K[7] * p[1] + K[8] * p[2];
      if (!(z > 0)) continue;
      const int u = static_cast<int>(std::lround(x / z * scale));
      const int v = static_cast<int>(std::lround(y / z * scale));
      if (u < 0 || v < 0 || u >= img.cols || v >= img.rows) continue;
      img.at<cv::Vec3b>(v, u) = cv::Vec3b(colour[0], colour[1], colour[2]);
    }
  }
  std::vector<uchar> png;
  if (!cv::imencode(".png", img, png)) return Internal("PNG encoding of the overlay failed");
  return std::string(png.begin(), png.end());
}

}  // namespace lastcot::calibrate
