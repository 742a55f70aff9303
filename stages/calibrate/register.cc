#include "stages/calibrate/register.h"

#include <ceres/ceres.h>
#include <pcl/kdtree/kdtree_flann.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <string>

#include "pipeline/geometry.h"

namespace lastcot::calibrate {

namespace {
constexpr double kCell = 0.05;  // occupancy grid cell, metres
int64_t CellKey(int64_t x, int64_t y, int64_t z) {
  // 21 bits per axis (+-52 km at 5 cm): ample for a robot's workspace.
  return ((x & 0x1FFFFF) << 42) | ((y & 0x1FFFFF) << 21) | (z & 0x1FFFFF);
}
int64_t CellOf(double v) { return static_cast<int64_t>(std::floor(v / kCell)); }
}  // namespace

struct SurfaceIndex::Tree {
  pcl::KdTreeFLANN<pcl::PointXYZ> kd;
  std::vector<int64_t> cells;  // sorted keys of occupied cells
  bool empty = true;
};

SurfaceIndex::SurfaceIndex(PosedSurface surface)
    : surface_(std::move(surface)), tree_(std::make_unique<Tree>()) {
  auto cloud = std::make_shared<pcl::PointCloud<pcl::PointXYZ>>();
  cloud->reserve(surface_.points.size());
  for (const Vec3& p : surface_.points) {
    cloud->push_back(pcl::PointXYZ(static_cast<float>(p[0]), static_cast<float>(p[1]),
                                   static_cast<float>(p[2])));
  }
  if (!cloud->empty()) {
    // Sorted results are irrelevant for k = 1; exact search (no approximation), so the answer does
    // not depend on anything but the points.
    tree_->kd.setSortedResults(false);
    tree_->kd.setInputCloud(cloud);
    tree_->empty = false;
    for (const Vec3& p : surface_.points) {
      tree_->cells.push_back(CellKey(CellOf(p[0]), CellOf(p[1]), CellOf(p[2])));
    }
    std::sort(tree_->cells.begin(), tree_->cells.end());
    tree_->cells.erase(std::unique(tree_->cells.begin(), tree_->cells.end()), tree_->cells.end());
  }
}

bool SurfaceIndex::Occupied(const Vec3& p, double max_distance) const {
  // Wide gates (the first rounds) look at up to 5^3 cells; wider ones go straight to the tree.
  if (max_distance > 2 * kCell) return true;
  const int64_t r = static_cast<int64_t>(std::ceil(max_distance / kCell));
  const int64_t cx = CellOf(p[0]), cy = CellOf(p[1]), cz = CellOf(p[2]);
  for (int64_t dx = -r; dx <= r; ++dx) {
    for (int64_t dy = -r; dy <= r; ++dy) {
      for (int64_t dz = -r; dz <= r; ++dz) {
        if (std::binary_search(tree_->cells.begin(), tree_->cells.end(),
                               CellKey(cx + dx, cy + dy, cz + dz))) {
          return true;
        }
      }
    }
  }
  return false;
}
SurfaceIndex::~SurfaceIndex() = default;
SurfaceIndex::SurfaceIndex(SurfaceIndex&&) noexcept = default;
SurfaceIndex& SurfaceIndex::operator=(SurfaceIndex&&) noexcept = default;

int64_t SurfaceIndex::Nearest(const Vec3& p, double max_distance,
                              double* squared_distance) const {
  if (tree_->empty || !Occupied(p, max_distance)) return -1;
  pcl::Indices idx(1);
  std::vector<float> d2(1);
  const pcl::PointXYZ q(static_cast<float>(p[0]), static_cast<float>(p[1]),
                        static_cast<float>(p[2]));
  // FLANN's radius search with at most one neighbour keeps the nearest within the radius (its
  // KNNRadiusResultSet), and prunes with the radius from the start: far points cost little.
  if (tree_->kd.radiusSearch(q, static_cast<float>(max_distance) * (1 + 1e-6f), idx, d2, 1) < 1) {
    return -1;
  }
  // The k-d tree works in float; the distance that gates is recomputed in double.
  const Vec3& s = surface_.points[idx[0]];
  *squared_distance = (p[0] - s[0]) * (p[0] - s[0]) + (p[1] - s[1]) * (p[1] - s[1]) +
                      (p[2] - s[2]) * (p[2] - s[2]);
  if (*squared_distance > max_distance * max_distance) return -1;
  return idx[0];
}

Mat4 Compose(const Mat4& a, const Mat4& b) {
  Mat4 c{};
  for (int i = 0; i < 4; ++i) {
    for (int j = 0; j < 4; ++j) {
      double s = 0;
      for (int k = 0; k < 4; ++k) s += a[4 * i + k] * b[4 * k + j];
      c[4 * i + j] = s;
    }
  }
  return c;
}

Mat4 InverseRigid(const Mat4& a) {
  Mat4 r{};
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) r[4 * i + j] = a[4 * j + i];
  }
  for (int i = 0; i < 3; ++i) {
    r[4 * i + 3] = -(r[4 * i] * a[3] + r[4 * i + 1] * a[7] + r[4 * i + 2] * a[11]);
  }
  r[15] = 1;
  return r;
}

Vec3 TransformPoint(const Mat4& a, const Vec3& p) {
  return {a[0] * p[0] + a[1] * p[1] + a[2] * p[2] + a[3],
          a[4] * p[0] + a[5] * p[1] + a[6] * p[2] + a[7],
          a[8] * p[0] + a[9] * p[1] + a[10] * p[2] + a[11]};
}

std::pair<double, double> PoseDifference(const Mat4& a, const Mat4& b) {
  const Mat4 d = Compose(InverseRigid(a), b);
  const double tr = std::clamp((d[0] + d[5] + d[10] - 1) / 2, -1.0, 1.0);
  const double dt = std::hypot(a[3] - b[3], a[7] - b[7], a[11] - b[11]);
  return {dt, std::acos(tr) * 180.0 / M_PI};
}

Status ValidateRegisterOptions(const RegisterOptions& o) {
  if (o.gates_m.empty()) return InvalidArgument("gates_m: at least one gate is needed");
  for (size_t i = 0; i < o.gates_m.size(); ++i) {
    if (!(o.gates_m[i] > 0) || !std::isfinite(o.gates_m[i]) ||
        (i > 0 && !(o.gates_m[i] < o.gates_m[i - 1]))) {
      return InvalidArgument("gates_m: gates must be positive, finite and decreasing (metres)");
    }
  }
  if (o.rounds_per_gate < 1 || o.rounds_per_gate > 20) {
    return InvalidArgument("rounds_per_gate must be in 1..20");
  }
  if (o.max_iterations < 1 || o.max_iterations > 200) {
    return InvalidArgument("max_iterations must be in 1..200");
  }
  if (!(o.huber_k > 0) || o.huber_k > 10) return InvalidArgument("huber_k must be in (0, 10]");
  if (!(o.min_loss_scale_m > 0) || !std::isfinite(o.min_loss_scale_m)) {
    return InvalidArgument("min_loss_scale_m must be a positive number of metres");
  }
  if (o.min_correspondences < 6) return InvalidArgument("min_correspondences must be >= 6");
  if (!(o.noise_gate_factor >= 0 && o.noise_gate_factor <= 10)) {
    return InvalidArgument("noise_gate_factor must be in [0, 10]");
  }
  return Status::Ok();
}

namespace {

struct Pair {
  Vec3 p;  // camera frame
  Vec3 s;  // surface sample, base frame
  Vec3 n;  // its unit normal
  Vec3 sv = {0, 0, 0};  // the sample's velocity (time offset model)
  Vec3 nv = {0, 0, 0};  // its normal's rate
};

// n . (R(q) p + t - s); q in Eigen's (x, y, z, w) storage.
struct PointToPlane {
  explicit PointToPlane(const Pair& c) : c_(c) {}
  template <typename T>
  bool operator()(const T* q, const T* t, T* r) const {
    const Eigen::Quaternion<T> rot(q[3], q[0], q[1], q[2]);
    const Eigen::Matrix<T, 3, 1> p(T(c_.p[0]), T(c_.p[1]), T(c_.p[2]));
    const Eigen::Matrix<T, 3, 1> x = rot * p;
    r[0] = T(c_.n[0]) * (x[0] + t[0] - T(c_.s[0])) + T(c_.n[1]) * (x[1] + t[1] - T(c_.s[1])) +
           T(c_.n[2]) * (x[2] + t[2] - T(c_.s[2]));
    return true;
  }
  Pair c_;
};

// With a time offset: the sample and normal moved to first order by (offset - posed_offset):
// (n + d nv) . (R(q) p + t - (s + d sv)), d = offset[0] - posed.
struct PointToPlaneTimed {
  PointToPlaneTimed(const Pair& c, double posed) : c_(c), posed_(posed) {}
  template <typename T>
  bool operator()(const T* q, const T* t, const T* offset, T* r) const {
    const Eigen::Quaternion<T> rot(q[3], q[0], q[1], q[2]);
    const Eigen::Matrix<T, 3, 1> p(T(c_.p[0]), T(c_.p[1]), T(c_.p[2]));
    const Eigen::Matrix<T, 3, 1> x = rot * p;
    const T d = offset[0] - T(posed_);
    r[0] = T(0);
    for (int i = 0; i < 3; ++i) {
      r[0] += (T(c_.n[i]) + d * T(c_.nv[i])) * (x[i] + t[i] - (T(c_.s[i]) + d * T(c_.sv[i])));
    }
    return true;
  }
  Pair c_;
  double posed_;
};

struct Pose {
  double q[4];  // x, y, z, w
  double t[3];

  static Pose FromMat(const Mat4& m) {
    Eigen::Matrix3d r;
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) r(i, j) = m[4 * i + j];
    }
    Eigen::Quaterniond e(r);
    e.normalize();
    return Pose{{e.x(), e.y(), e.z(), e.w()}, {m[3], m[7], m[11]}};
  }
  Mat4 ToMat() const {
    const Eigen::Matrix3d r = Eigen::Quaterniond(q[3], q[0], q[1], q[2]).normalized().toRotationMatrix();
    Mat4 m{};
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) m[4 * i + j] = r(i, j);
      m[4 * i + 3] = t[i];
    }
    m[15] = 1;
    return m;
  }
};

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  const size_t m = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + m, v.end());
  const double hi = v[m];
  if (v.size() % 2) return hi;
  return (*std::max_element(v.begin(), v.begin() + m) + hi) / 2;
}

// Pairs within `gate` of the surface at `pose`, frame by frame in input order (deterministic).
// `per_frame` (optional) gets the count of each frame.
std::vector<Pair> Correspondences(std::span<const RegistrationFrame> frames, const Mat4& pose,
                                  double gate, std::vector<int64_t>* per_frame) {
  std::vector<Pair> pairs;
  const double g2 = gate * gate;
  if (per_frame) per_frame->assign(frames.size(), 0);
  for (size_t f = 0; f < frames.size(); ++f) {
    const SurfaceIndex& index = *frames[f].surface;
    for (const Vec3& p : frames[f].observed) {
      const Vec3 x = TransformPoint(pose, p);
      double d2 = 0;
      const int64_t k = index.Nearest(x, gate, &d2);
      if (k < 0 || d2 > g2) continue;
      Pair c{p, index.surface().points[k], index.surface().normals[k]};
      if (!frames[f].velocity.empty()) {
        c.sv = frames[f].velocity[k];
        c.nv = frames[f].normal_rate[k];
      }
      pairs.push_back(c);
      if (per_frame) ++(*per_frame)[f];
    }
  }
  return pairs;
}

// The residual at `pose`, the sample moved by d (seconds past the offset it was posed for).
double PlaneResidual(const Pair& c, const Mat4& pose, double d = 0) {
  const Vec3 x = TransformPoint(pose, c.p);
  double r = 0;
  for (int i = 0; i < 3; ++i) r += (c.n[i] + d * c.nv[i]) * (x[i] - (c.s[i] + d * c.sv[i]));
  return r;
}

}  // namespace

Result<Registration> RegisterCamera(std::span<const RegistrationFrame> input_frames,
                                    const Mat4& base_from_camera_init,
                                    const RegisterOptions& opts, const TimeOffsetModel* time) {
  LASTCOT_RETURN_IF_ERROR(ValidateRegisterOptions(opts));
  if (input_frames.empty()) return InvalidArgument("no frames to register");
  if (time && (!(time->bound_s > 0) || !time->repose || !(std::abs(time->initial_s) <= time->bound_s))) {
    return InvalidArgument("time offset: bound_s must be > 0, |initial_s| <= bound_s, and a "
                           "repose function is needed");
  }
  std::vector<RegistrationFrame> timed;  // the frames re-posed at the current offset
  std::span<const RegistrationFrame> frames = input_frames;
  double offset = time ? time->initial_s : 0.0;
  auto repose = [&]() -> Status {
    timed.clear();
    for (size_t i = 0; i < input_frames.size(); ++i) {
      LASTCOT_ASSIGN_OR_RETURN(RegistrationFrame f, time->repose(i, offset));
      if (f.velocity.size() != f.surface->surface().points.size() ||
          f.normal_rate.size() != f.velocity.size()) {
        return Internal("time offset: repose gave no velocity per surface sample");
      }
      timed.push_back(std::move(f));
    }
    frames = timed;
    return Status::Ok();
  };
  if (time) LASTCOT_RETURN_IF_ERROR(repose());
  for (const RegistrationFrame& f : frames) {
    if (!f.surface) {
      return InvalidArgument("frame at step " + std::to_string(f.step) + " has no robot surface");
    }
  }
  LASTCOT_RETURN_IF_ERROR(CheckRigid(base_from_camera_init, 1e-6));

  Pose pose = Pose::FromMat(base_from_camera_init);
  Registration out;
  std::unique_ptr<ceres::Problem> last_problem;
  double noise_sigma = 0;  // robust sigma of the last round's residuals
  for (double given_gate : opts.gates_m) {
    for (int round = 0; round < opts.rounds_per_gate; ++round) {
      // Never wider than the first gate: the noise term keeps a narrow gate from cutting the
      // noise, it does not reopen the search.
      const double gate = std::min(opts.gates_m.front(),
                                   std::max(given_gate, opts.noise_gate_factor * noise_sigma));
      if (time && out.rounds > 0) LASTCOT_RETURN_IF_ERROR(repose());
      const double posed_offset = offset;
      const std::vector<Pair> pairs = Correspondences(frames, pose.ToMat(), gate, nullptr);
      if (static_cast<int64_t>(pairs.size()) < opts.min_correspondences) {
        return InvalidData(
            "only " + std::to_string(pairs.size()) + " depth points lie within " +
            std::to_string(gate) + " m of the posed robot (at least " +
            std::to_string(opts.min_correspondences) +
            " are needed): the robot is not in view, or the starting pose is far off");
      }
      std::vector<double> abs_r(pairs.size());
      for (size_t i = 0; i < pairs.size(); ++i) abs_r[i] = std::abs(PlaneResidual(pairs[i], pose.ToMat()));
      const double sigma = 1.4826 * Median(abs_r);
      const double scale = std::max(opts.min_loss_scale_m, opts.huber_k * sigma);

      ceres::Problem::Options po;
      po.loss_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
      auto problem = std::make_unique<ceres::Problem>(po);
      auto loss = std::make_shared<ceres::HuberLoss>(scale);
      for (const Pair& c : pairs) {
        if (time) {
          problem->AddResidualBlock(
              new ceres::AutoDiffCostFunction<PointToPlaneTimed, 1, 4, 3, 1>(
                  new PointToPlaneTimed(c, posed_offset)),
              loss.get(), pose.q, pose.t, &offset);
        } else {
          problem->AddResidualBlock(
              new ceres::AutoDiffCostFunction<PointToPlane, 1, 4, 3>(new PointToPlane(c)),
              loss.get(), pose.q, pose.t);
        }
      }
      problem->SetManifold(pose.q, new ceres::EigenQuaternionManifold);
      if (time) {
        problem->SetParameterLowerBound(&offset, 0, -time->bound_s);
        problem->SetParameterUpperBound(&offset, 0, time->bound_s);
      }
      ceres::Solver::Options so;
      so.linear_solver_type = ceres::DENSE_QR;
      so.max_num_iterations = opts.max_iterations;
      so.num_threads = 1;  // the stage runs cameras in parallel; one thread keeps it deterministic
      so.logging_type = ceres::SILENT;
      ceres::Solver::Summary summary;
      ceres::Solve(so, problem.get(), &summary);
      ++out.rounds;
      noise_sigma = sigma;
      const bool last = given_gate == opts.gates_m.back() && round + 1 == opts.rounds_per_gate;
      if (last) out.final_gate_m = gate;
      if (last) {
        // The covariance of the final solve; the problem keeps pointers to `loss` and pose.
        ceres::Covariance::Options co;
        co.num_threads = 1;
        co.algorithm_type = ceres::DENSE_SVD;
        co.null_space_rank = -1;  // report rank deficiency via huge values rather than failing
        ceres::Covariance cov(co);
        std::vector<std::pair<const double*, const double*>> blocks = {
            {pose.q, pose.q}, {pose.q, pose.t}, {pose.t, pose.t}};
        if (time) blocks.push_back({&offset, &offset});
        double rss = 0;
        for (const Pair& c : pairs) rss += std::pow(PlaneResidual(c, pose.ToMat(), offset - posed_offset), 2);
        const double sigma2 = pairs.size() > 6 ? rss / static_cast<double>(pairs.size() - 6) : 0;
        if (cov.Compute(blocks, problem.get())) {
          std::array<double, 36> c6{};
          if (cov.GetCovarianceMatrixInTangentSpace({pose.q, pose.t}, c6.data())) {
            for (double& v : c6) v *= sigma2;
            out.covariance = c6;
            out.covariance_ok = std::all_of(c6.begin(), c6.end(),
                                            [](double v) { return std::isfinite(v); });
          }
          double v = 0;
          if (time && cov.GetCovarianceBlock(&offset, &offset, &v)) {
            out.time_offset_std_s = std::sqrt(std::max(0.0, v * sigma2));
          }
        }
      }
    }
  }
  out.base_from_camera = pose.ToMat();
  if (time) {
    out.time_offset_s = offset;
    LASTCOT_RETURN_IF_ERROR(repose());  // the report's residuals at the final offset
  }
  const std::vector<Pair> inliers =
      Correspondences(frames, out.base_from_camera, out.final_gate_m, &out.robot_points_per_frame);
  const std::vector<Pair> near = Correspondences(frames, out.base_from_camera, opts.gates_m.front(),
                                                 nullptr);
  double rss = 0;
  for (const Pair& c : inliers) rss += std::pow(PlaneResidual(c, out.base_from_camera), 2);
  out.robot_points = static_cast<int64_t>(inliers.size());
  out.rms_m = inliers.empty() ? 0 : std::sqrt(rss / static_cast<double>(inliers.size()));
  out.inlier_fraction =
      near.empty() ? 0 : static_cast<double>(inliers.size()) / static_cast<double>(near.size());
  return out;
}

}  // namespace lastcot::calibrate
