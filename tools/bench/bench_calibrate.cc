// Benchmark of the calibrate stage's per-camera work (not a test): seconds per camera-episode for
// N frames of 640 x 480 depth of the shared Panda (franka_description's meshes ray cast at known
// poses, D435 noise), on 1 thread and on 2 (two camera-episodes at once, as the stage runs
// episodes in parallel). Writes, with --export DIR, one frame's observed points and posed surface
// (PLY with normals) and the starting pose, for tools/bench/bench_calibrate.py's Open3D ICP run on
// the same data.
//
//   build/tools/bench_calibrate --urdf ../shared/data/robots/panda/panda.urdf --frames 6
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <random>
#include <string>
#include <thread>

#include "pipeline/geometry.h"
#include "stages/calibrate/calibrate.h"
#include "stages/pointcloud/synthetic/scene.h"

using namespace lastcot;
using namespace lastcot::calibrate;
namespace syn = lastcot::pointcloud::synthetic;

namespace {

std::vector<double> Config(int i) {
  const double a = 0.5 * std::sin(1.3 * i + 0.2), b = 0.5 * std::cos(0.7 * i);
  return {0.6 * a, -0.785 + 0.5 * b, 0.4 * b, -2.356 + 0.5 * a, 0.6 * b, 1.571 + 0.4 * a,
          0.785 + a, 0.02 + 0.015 * std::sin(i)};
}

Episode Make(const RobotSurfaceModel& robot, int frames, const Mat4& world_from_camera,
             const Mat4& prior) {
  const std::vector<std::string> joints = robot.robot().joint_names();
  Episode ep;
  ep.id = "bench";
  ep.state = NamedMatrix(joints, frames);
  CameraStream cam;
  cam.name = "front";
  cam.depth_width = 640;
  cam.depth_height = 480;
  const syn::PinholeCamera pc{640, 480, syn::MakeK(385, 385, 319.5, 239.5), world_from_camera};
  std::mt19937_64 rng(1);
  std::normal_distribution<double> g(0, 1);
  for (int i = 0; i < frames; ++i) {
    const std::vector<double> q = Config(i);
    std::copy(q.begin(), q.end(), ep.state.row(i));
    ep.timestamps_s.push_back(0.1 * i);
    Result<std::vector<Mat4>> poses = robot.robot().LinkPoses(q);
    syn::Mesh m;
    for (size_t l = 0; l < robot.robot().links().size(); ++l) {
      syn::Mesh part;
      for (const auto& v : robot.robot().links()[l].mesh.vertices) {
        part.vertices.push_back(TransformPoint((*poses)[l], v));
      }
      part.triangles = robot.robot().links()[l].mesh.triangles;
      syn::Append(&m, part);
    }
    syn::Append(&m, syn::MakeBox({0.3, 0, -0.02}, {0.9, 0.9, 0.02}));
    syn::MeshIndex index(m);
    Result<syn::RenderedDepth> r = syn::RenderDepth(index, pc, {.depth_quantum_m = 0.001});
    std::vector<float> d = r->depth_m;
    for (float& z : d) {
      if (z > 0) z = static_cast<float>(z + z * z * 0.08 / (385 * 0.050) * g(rng));
    }
    cam.depth_m.push_back(std::move(d));
    cam.intrinsics.push_back(pc.K);
    cam.world_from_camera.push_back(prior);
  }
  ep.cameras.push_back(std::move(cam));
  return ep;
}

double Seconds(const std::chrono::steady_clock::time_point& t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace

int main(int argc, char** argv) {
  std::string urdf = "../shared/data/robots/panda/panda.urdf", export_dir;
  int frames = 6, repeats = 3;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--urdf") urdf = argv[i + 1];
    if (a == "--frames") frames = std::stoi(argv[i + 1]);
    if (a == "--repeats") repeats = std::stoi(argv[i + 1]);
    if (a == "--export") export_dir = argv[i + 1];
  }
  Options o;
  o.urdf = urdf;
  o.base_link = "panda_link0";
  o.frames = frames;
  Result<RobotSurfaceModel> robot = RobotSurfaceModel::Load(o);
  if (!robot.ok()) {
    std::fprintf(stderr, "%s\n", robot.status().message().c_str());
    return 2;
  }
  const Mat4 truth = syn::LookAt({1.5, 0.35, 0.75}, {0.25, 0, 0.45});
  // The prior 2 cm and 3 degrees off (a typical stale calibration), so the start search is skipped.
  Mat4 prior = Compose(truth, PoseFromRotationTranslation(RotationFromAxisAngle({0.03, -0.03, 0.03}),
                                                          {0, 0, 0}));
  prior[3] += 0.02;
  const Episode ep = Make(*robot, frames, truth, prior);
  auto run = [&] {
    Result<EpisodeCalibration> c = CalibrateEpisode(ep, *robot, o);
    return c.ok() ? PoseDifference(c->cameras[0].world_from_camera, truth)
                  : std::pair<double, double>{-1, -1};
  };
  double best1 = 1e300;
  std::pair<double, double> err;
  for (int r = 0; r < repeats; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    err = run();
    best1 = std::min(best1, Seconds(t0));
  }
  double best2 = 1e300;
  for (int r = 0; r < repeats; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    std::thread a(run), b(run);
    a.join();
    b.join();
    best2 = std::min(best2, Seconds(t0) / 2);
  }
  std::printf("{\"frames\": %d, \"width\": 640, \"height\": 480, \"surface_samples\": %lld, "
              "\"s_per_camera_episode_1_thread\": %.3f, \"s_per_camera_episode_2_threads\": %.3f, "
              "\"error_mm\": %.3f, \"error_deg\": %.4f}\n",
              frames, static_cast<long long>(robot->samples()), best1, best2, err.first * 1e3,
              err.second);
  if (!export_dir.empty()) {
    // Frame 0 for an Open3D ICP: observed points (camera frame), the posed surface (base frame)
    // with normals, the prior as base_from_camera, the truth.
    const CameraStream& cam = ep.cameras[0];
    std::ofstream obs(export_dir + "/observed.xyz"), srf(export_dir + "/surface.xyzn"),
        poses(export_dir + "/poses.txt");
    const Mat3& K = cam.intrinsics[0];
    for (int v = 0; v < 480; v += 2) {
      for (int u = 0; u < 640; u += 2) {
        const double z = cam.depth_m[0][v * 640 + u];
        if (!(z > 0.05 && z < 5)) continue;
        obs << (u - K[2]) / K[0] * z << " " << (v - K[5]) / K[4] * z << " " << z << "\n";
      }
    }
    Result<PosedSurface> s = robot->Posed(Config(0));
    for (size_t k = 0; k < s->points.size(); ++k) {
      srf << s->points[k][0] << " " << s->points[k][1] << " " << s->points[k][2] << " "
          << s->normals[k][0] << " " << s->normals[k][1] << " " << s->normals[k][2] << "\n";
    }
    for (const Mat4& m : {prior, truth}) {
      for (double x : m) poses << x << " ";
      poses << "\n";
    }
  }
  return 0;
}
