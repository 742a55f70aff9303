// RegisterCamera on synthetic scenes: depth ray cast from a known camera pose at several
// "configurations" of a rigid two-part object (a box and a sphere that moves relative to it, as a
// link does), the pose perturbed by up to 5 cm and 10 degrees, then recovered.
#include "stages/calibrate/register.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "pipeline/geometry.h"
#include "stages/pointcloud/synthetic/scene.h"

namespace lastcot::calibrate {
namespace {

namespace syn = pointcloud::synthetic;

// Face-normal samples (a test-local sampler: a few per triangle, deterministic).
PosedSurface Sample(const syn::Mesh& mesh, double spacing) {
  PosedSurface s;
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(0, 1);
  for (const auto& t : mesh.triangles) {
    const syn::Vec3 &a = mesh.vertices[t[0]], &b = mesh.vertices[t[1]], &c = mesh.vertices[t[2]];
    const Vec3 e1 = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
    const Vec3 e2 = {c[0] - a[0], c[1] - a[1], c[2] - a[2]};
    Vec3 n = {e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2],
              e1[0] * e2[1] - e1[1] * e2[0]};
    const double len = std::hypot(n[0], n[1], n[2]);
    if (len == 0) continue;
    for (double& x : n) x /= len;
    const int k = std::max(1, static_cast<int>(std::lround(len / 2 / (spacing * spacing))));
    for (int i = 0; i < k; ++i) {
      double r1 = u(rng), r2 = u(rng);
      if (r1 + r2 > 1) {
        r1 = 1 - r1;
        r2 = 1 - r2;
      }
      s.points.push_back({a[0] + r1 * e1[0] + r2 * e2[0], a[1] + r1 * e1[1] + r2 * e2[1],
                          a[2] + r1 * e1[2] + r2 * e2[2]});
      s.normals.push_back(n);
    }
  }
  return s;
}

syn::Mesh Object(double config) {
  syn::Mesh m = syn::MakeBox({0, 0, 0.3}, {0.08, 0.12, 0.3});
  // The "link": a sphere and a bar whose place depends on the configuration.
  syn::Append(&m, syn::MakeIcosphere({0.25 * std::cos(config), 0.25 * std::sin(config), 0.7},
                                     0.07, 3));
  syn::Append(&m, syn::MakeBox({0.12 * std::cos(config), 0.12 * std::sin(config), 0.62},
                               {0.1, 0.03, 0.02}));
  return m;
}

std::vector<RegistrationFrame> Frames(const syn::PinholeCamera& cam,
                                      const std::vector<double>& configs, double noise_m,
                                      uint64_t seed) {
  std::vector<RegistrationFrame> frames;
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> g(0, 1);
  for (size_t i = 0; i < configs.size(); ++i) {
    const syn::Mesh mesh = Object(configs[i]);
    syn::MeshIndex index(mesh);
    Result<syn::RenderedDepth> r = syn::RenderDepth(index, cam, {.depth_quantum_m = 0});
    EXPECT_TRUE(r.ok()) << r.status().message();
    RegistrationFrame f;
    f.step = static_cast<int64_t>(i);
    for (int v = 0; v < cam.height; ++v) {
      for (int u = 0; u < cam.width; ++u) {
        double d = r->exact_depth_m[v * cam.width + u];
        if (d <= 0) continue;
        d += noise_m * g(rng);
        const syn::Vec3 ray = syn::PixelRay(cam.K, u, v);
        f.observed.push_back({d * ray[0], d * ray[1], d * ray[2]});
      }
    }
    f.surface = std::make_shared<const SurfaceIndex>(Sample(mesh, 0.003));
    frames.push_back(std::move(f));
  }
  return frames;
}

Mat4 Perturb(const Mat4& pose, const std::array<double, 3>& axis_angle_deg,
             const std::array<double, 3>& dt) {
  std::array<double, 3> w;
  for (int i = 0; i < 3; ++i) w[i] = axis_angle_deg[i] * M_PI / 180;
  const Mat3 R = RotationFromAxisAngle(w);
  Mat4 d = PoseFromRotationTranslation(R, dt);
  return Compose(d, pose);
}

syn::PinholeCamera Camera() {
  return {160, 120, syn::MakeK(140, 140, 79.5, 59.5), syn::LookAt({1.6, 0.6, 1.1}, {0, 0, 0.45})};
}

TEST(RegisterCamera, RecoversPerturbedPoseExactlyWithoutNoise) {
  const syn::PinholeCamera cam = Camera();
  const std::vector<RegistrationFrame> frames = Frames(cam, {0.0, 1.2, 2.4, -1.0}, 0, 1);
  for (const auto& [rot, dt] :
       std::vector<std::pair<std::array<double, 3>, std::array<double, 3>>>{
           {{6, -5, 5}, {0.03, -0.03, 0.02}}, {{-8, 0, 6}, {-0.02, 0.04, -0.02}}}) {
    const Mat4 init = Perturb(cam.world_from_camera, rot, dt);
    const auto [t0, r0] = PoseDifference(init, cam.world_from_camera);
    ASSERT_GT(t0, 0.03);
    ASSERT_GT(r0, 7.0);
    Result<Registration> r = RegisterCamera(frames, init, {});
    ASSERT_TRUE(r.ok()) << r.status().message();
    const auto [dt_m, dr_deg] = PoseDifference(r->base_from_camera, cam.world_from_camera);
    EXPECT_LT(dt_m, 1e-3) << "start " << t0 << " m, " << r0 << " deg";
    EXPECT_LT(dr_deg, 0.1);
    EXPECT_LT(r->rms_m, 1e-3);
    EXPECT_GT(r->inlier_fraction, 0.9);
    EXPECT_TRUE(r->covariance_ok);
    EXPECT_EQ(r->robot_points_per_frame.size(), frames.size());
  }
}

TEST(RegisterCamera, NoisyDepthWithinStatedBound) {
  // 2 mm Gaussian depth noise (a D435 at ~1.5 m, see docs/calibrate.md).
  const syn::PinholeCamera cam = Camera();
  const std::vector<RegistrationFrame> frames = Frames(cam, {0.0, 1.2, 2.4, -1.0}, 0.002, 3);
  const Mat4 init = Perturb(cam.world_from_camera, {5, 5, -5}, {0.03, 0.02, -0.03});
  Result<Registration> r = RegisterCamera(frames, init, {});
  ASSERT_TRUE(r.ok()) << r.status().message();
  const auto [dt_m, dr_deg] = PoseDifference(r->base_from_camera, cam.world_from_camera);
  EXPECT_LT(dt_m, 2e-3);
  EXPECT_LT(dr_deg, 0.2);
  EXPECT_NEAR(r->rms_m, 0.002, 0.001);
  // The covariance says how well the pose is determined: a 1-sigma below the bound tested.
  EXPECT_TRUE(r->covariance_ok);
  EXPECT_LT(std::sqrt(r->covariance[0]), 0.2 * M_PI / 180);
  EXPECT_LT(std::sqrt(r->covariance[21]), 2e-3);
}

TEST(RegisterCamera, DeterministicAndFailsClearly) {
  const syn::PinholeCamera cam = Camera();
  const std::vector<RegistrationFrame> frames = Frames(cam, {0.0, 1.2}, 0.001, 5);
  const Mat4 init = Perturb(cam.world_from_camera, {3, 0, 0}, {0.01, 0, 0});
  Result<Registration> a = RegisterCamera(frames, init, {});
  Result<Registration> b = RegisterCamera(frames, init, {});
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->base_from_camera, b->base_from_camera);
  EXPECT_EQ(a->covariance, b->covariance);

  // Starting 1 m away: nothing within the first gate.
  Result<Registration> far = RegisterCamera(frames, Perturb(cam.world_from_camera, {0, 0, 0},
                                                            {1.0, 0, 0}), {});
  ASSERT_FALSE(far.ok());
  EXPECT_NE(far.status().message().find("not in view"), std::string::npos);

  RegisterOptions bad;
  bad.gates_m = {0.01, 0.02};
  EXPECT_NE(RegisterCamera(frames, init, bad).status().message().find("gates_m"), std::string::npos);
  EXPECT_FALSE(RegisterCamera({}, init, {}).ok());
}

// A surface that does not fix the pose (a sphere: every rotation about its centre fits) gives a
// rank-deficient problem or a huge rotation covariance, never a confident answer.
TEST(RegisterCamera, SymmetricSurfaceHasNoConfidentRotation) {
  const syn::PinholeCamera cam = Camera();
  RegistrationFrame f;
  const syn::Mesh sphere = syn::MakeIcosphere({0, 0, 0.5}, 0.2, 5);
  std::mt19937_64 rng(4);
  std::normal_distribution<double> g(0, 0.001);  // 1 mm depth noise
  syn::MeshIndex index(sphere);
  Result<syn::RenderedDepth> r = syn::RenderDepth(index, cam, {.depth_quantum_m = 0});
  ASSERT_TRUE(r.ok());
  for (int v = 0; v < cam.height; ++v) {
    for (int u = 0; u < cam.width; ++u) {
      double d = r->exact_depth_m[v * cam.width + u];
      if (d <= 0) continue;
      d += g(rng);
      const syn::Vec3 ray = syn::PixelRay(cam.K, u, v);
      f.observed.push_back({d * ray[0], d * ray[1], d * ray[2]});
    }
  }
  f.surface = std::make_shared<const SurfaceIndex>(Sample(sphere, 0.003));
  std::vector<RegistrationFrame> frames = {f};
  Result<Registration> reg =
      RegisterCamera(frames, Perturb(cam.world_from_camera, {2, 1, 0}, {0.01, 0, 0}), {});
  ASSERT_TRUE(reg.ok()) << reg.status().message();
  if (reg->covariance_ok) {
    // The largest rotation 1-sigma: only the facets of the tessellated sphere constrain it, so it
    // is ~15x that of the Panda under D435 noise (0.03 deg) and above the verdict's default 0.2
    // deg (calibrate.verdict.max_rotation_std_deg), so the stage says degenerate.
    double worst = 0;
    for (int i = 0; i < 3; ++i) worst = std::max(worst, reg->covariance[i * 6 + i]);
    EXPECT_GT(std::sqrt(worst) * 180 / M_PI, 0.2);
  }
}

// The sphere-on-a-bar moves along config(t) = 1.2 sin(2 pi 0.4 t); the camera's frame stamped t
// shows the object at t + lag. Solved with the pose from a zero start, the lag comes back.
TEST(RegisterCamera, SolvesTimeOffset) {
  const syn::PinholeCamera cam = Camera();
  auto config = [](double t) { return 1.2 * std::sin(2 * M_PI * 0.4 * t); };
  const std::vector<double> stamps = {0.1, 0.35, 0.6, 0.85, 1.1, 1.35};
  for (double lag : {0.0, 0.04, 0.12}) {
    std::vector<double> shown;
    for (double t : stamps) shown.push_back(config(t + lag));
    std::vector<RegistrationFrame> frames = Frames(cam, shown, 0, 9);
    TimeOffsetModel model;
    model.bound_s = 0.2;
    model.repose = [&](size_t i, double offset) -> Result<RegistrationFrame> {
      const double h = 1e-3;
      RegistrationFrame f;
      f.step = static_cast<int64_t>(i);
      f.observed = frames[i].observed;
      const PosedSurface s0 = Sample(Object(config(stamps[i] + offset)), 0.003);
      const PosedSurface sm = Sample(Object(config(stamps[i] + offset - h)), 0.003);
      const PosedSurface sp = Sample(Object(config(stamps[i] + offset + h)), 0.003);
      for (size_t k = 0; k < s0.points.size(); ++k) {
        Vec3 v, nv;
        for (int c = 0; c < 3; ++c) {
          v[c] = (sp.points[k][c] - sm.points[k][c]) / (2 * h);
          nv[c] = (sp.normals[k][c] - sm.normals[k][c]) / (2 * h);
        }
        f.velocity.push_back(v);
        f.normal_rate.push_back(nv);
      }
      f.surface = std::make_shared<const SurfaceIndex>(s0);
      return f;
    };
    const Mat4 init = Perturb(cam.world_from_camera, {3, -2, 2}, {0.02, 0.01, -0.01});
    RegisterOptions fast;  // fewer rounds than the default: each re-poses six frames
    fast.gates_m = {0.1, 0.03, 0.01, 0.005};
    fast.rounds_per_gate = 2;
    Result<Registration> r = RegisterCamera(frames, init, fast, &model);
    ASSERT_TRUE(r.ok()) << r.status().message();
    ASSERT_TRUE(r->time_offset_s.has_value());
    std::printf("lag %.3f s: solved %.5f s (1-sigma %.5f s)\n", lag, *r->time_offset_s,
                r->time_offset_std_s);
    // Within 5 % of a 30 Hz frame period (1.7 ms) and the pose as without a lag.
    EXPECT_NEAR(*r->time_offset_s, lag, 0.0017) << "lag " << lag;
    const auto [dt_m, dr_deg] = PoseDifference(r->base_from_camera, cam.world_from_camera);
    EXPECT_LT(dt_m, 1e-3) << "lag " << lag;
    EXPECT_LT(dr_deg, 0.1) << "lag " << lag;
    EXPECT_GT(r->time_offset_std_s, 0);
  }
}

}  // namespace
}  // namespace lastcot::calibrate
