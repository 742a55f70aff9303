// Benchmark of the pointcloud stage's per-frame work (not a test): depth -> back-projection ->
// clean (non-finite / zero depth, workspace crop) -> FPS to 1,024 points, through
// pointcloud::BuildFrame, on ray-cast depth of the synthetic table scene at 640x480 and 128x128;
// frames/s with one thread and with all threads (frames in parallel, tbb), and peak RSS.
// Also OctoMap fusion of two 128x128 views (pointcloud::FuseViews) for reference.
//
//   build/tools/bench_pointcloud                      # Google Benchmark flags work too
//   build/tools/bench_pointcloud --dump DIR           # writes the frames for bench_pointcloud.py
// tools/bench/bench_pointcloud.py runs this next to its NumPy/Open3D implementation of the same
// steps and prints both side by side.
#include <cstdio>
#include <cstring>
#include <fstream>
#include <map>
#include <string>
#include <thread>
#include <vector>

#include <benchmark/benchmark.h>
#include <nlohmann/json.hpp>
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include "pipeline/episode.h"
#include "stages/pointcloud/backproject.h"
#include "stages/pointcloud/fusion.h"
#include "stages/pointcloud/options.h"
#include "stages/pointcloud/pointcloud.h"
#include "stages/pointcloud/synthetic/scene.h"

namespace pc = lastcot::pointcloud;
namespace syn = lastcot::pointcloud::synthetic;

namespace {

constexpr int kFrames = 8;  // distinct camera poses per resolution, cycled

// The crop both implementations use: the table top and what stands on it (closed bounds).
pc::CropBox BenchCrop() {
  pc::CropBox c;
  c.min = {-0.55, -0.45, 0.70};
  c.max = {0.55, 0.45, 1.20};
  c.bounds = pc::CropBounds::kClosed;
  return c;
}

pc::Options BenchOptions() {
  pc::Options o;
  o.cameras = {"front"};
  o.frames = pc::FrameSelection::kAll;
  o.crop = BenchCrop();
  o.num_points = 1024;
  return o;
}

// One episode per resolution: camera "front", kFrames steps of ray-cast depth (1 mm quantum).
const lastcot::Episode& Scene(int w, int h) {
  static std::map<std::pair<int, int>, lastcot::Episode> cache;
  auto it = cache.find({w, h});
  if (it != cache.end()) return it->second;
  static const syn::MeshIndex index(syn::MakeTableScene());
  lastcot::Episode ep;
  ep.id = "bench/" + std::to_string(w) + "x" + std::to_string(h);
  lastcot::CameraStream cam;
  cam.name = "front";
  cam.depth_width = w;
  cam.depth_height = h;
  const double f = 0.9 * w;  // ~58 deg horizontal field of view
  for (int s = 0; s < kFrames; ++s) {
    const double a = -0.6 + 0.15 * s;
    const syn::Vec3 eye{1.3 * std::cos(a), 1.3 * std::sin(a), 1.6};
    syn::PinholeCamera pc_cam{w, h, syn::MakeK(f, f, (w - 1) / 2.0, (h - 1) / 2.0),
                              syn::LookAt(eye, {0, 0, 0.78})};
    auto r = syn::RenderDepth(index, pc_cam, {.depth_quantum_m = 0.001});
    if (!r.ok()) {
      std::fprintf(stderr, "render failed: %s\n", r.status().ToString().c_str());
      std::exit(1);
    }
    cam.depth_m.push_back(r->depth_m);
    cam.intrinsics.push_back(pc_cam.K);
    cam.world_from_camera.push_back(pc_cam.world_from_camera);
    ep.timestamps_s.push_back(s * 0.1);
  }
  ep.cameras.push_back(std::move(cam));
  return cache.emplace(std::make_pair(w, h), std::move(ep)).first->second;
}

// VmHWM of /proc/self/status: this process image's peak RSS (getrusage's ru_maxrss would also
// count the parent's RSS from before exec, e.g. the Python driver's).
double PeakRssMiB() {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("VmHWM:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;  // kB
  }
  return 0.0;
}

// One iteration = a batch of frames processed in parallel.
void BM_DepthCropFps(benchmark::State& state, int w, int h, int threads) {
  const lastcot::Episode& ep = Scene(w, h);
  const pc::Options opts = BenchOptions();
  auto cams = pc::ResolveCameras(ep, opts);
  if (!cams.ok()) {
    state.SkipWithError(cams.status().ToString().c_str());
    return;
  }
  const int batch = std::max(kFrames, 4 * threads);
  tbb::task_arena arena(threads);
  std::vector<int64_t> cleaned(batch, 0);
  std::vector<int> errors(batch, 0);
  for (auto _ : state) {
    arena.execute([&] {
      tbb::parallel_for(0, batch, [&](int i) {
        auto f = pc::BuildFrame(ep, cams.value(), i % kFrames, opts);
        if (!f.ok() || !f->valid) {
          errors[i] = 1;
          return;
        }
        cleaned[i] = f->counts.cleaned;
        benchmark::DoNotOptimize(f->sample.xyz.data());
      });
    });
  }
  for (int e : errors) {
    if (e) {
      state.SkipWithError("BuildFrame failed or returned an invalid frame");
      return;
    }
  }
  state.SetItemsProcessed(state.iterations() * batch);  // items = frames
  double mean_cleaned = 0;
  for (int64_t c : cleaned) mean_cleaned += static_cast<double>(c) / batch;
  state.counters["cleaned_points"] = mean_cleaned;
  state.counters["threads"] = threads;
  state.counters["peak_rss_mib"] = PeakRssMiB();
}

// Two 128x128 views of the scene fused through OctoMap at 5 mm (OctoMap defaults), single thread.
void BM_FuseTwoViews(benchmark::State& state, int res_mm) {
  const lastcot::Episode& ep = Scene(128, 128);
  const auto& cam = ep.cameras[0];
  std::vector<pc::ViewCloud> views;
  for (int s : {0, kFrames - 1}) {
    auto xyz = pc::BackProjectToWorld(cam.depth_m[s].data(), 128, 128, cam.intrinsics[s],
                                      cam.world_from_camera[s]);
    if (!xyz.ok()) {
      state.SkipWithError(xyz.status().ToString().c_str());
      return;
    }
    pc::ViewCloud v;
    const auto& T = cam.world_from_camera[s];
    v.origin_world = {T[3], T[7], T[11]};
    const pc::CropBox crop = BenchCrop();
    for (size_t i = 0; i < xyz->size(); i += 3) {
      const double* p = &(*xyz)[i];
      if (std::isfinite(p[0]) && crop.Contains(p[0], p[1], p[2])) {
        v.xyz_world.insert(v.xyz_world.end(), {float(p[0]), float(p[1]), float(p[2])});
      }
    }
    views.push_back(std::move(v));
  }
  pc::FusionOptions fo;
  fo.resolution_m = res_mm / 1000.0;
  int64_t voxels = 0;
  for (auto _ : state) {
    auto r = pc::FuseViews(views, fo);
    if (!r.ok()) {
      state.SkipWithError(r.status().ToString().c_str());
      return;
    }
    voxels = r->counts.voxels_out;
  }
  state.SetItemsProcessed(state.iterations());
  state.counters["points_in"] = static_cast<double>((views[0].xyz_world.size() + views[1].xyz_world.size()) / 3);
  state.counters["voxels_out"] = static_cast<double>(voxels);
  state.counters["peak_rss_mib"] = PeakRssMiB();
}

void Register() {
  const int all = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  for (auto [w, h] : {std::pair{640, 480}, std::pair{128, 128}}) {
    for (int t : {1, all}) {
      const std::string name =
          "DepthCropFps/" + std::to_string(w) + "x" + std::to_string(h) + "/threads:" + std::to_string(t);
      benchmark::RegisterBenchmark(name.c_str(), [w, h, t](benchmark::State& s) { BM_DepthCropFps(s, w, h, t); })
          ->UseRealTime()
          ->Unit(benchmark::kMillisecond);
      if (t == all) break;  // one core: the two configurations are the same
    }
  }
  benchmark::RegisterBenchmark("FuseTwoViews/128x128/res_mm:5", [](benchmark::State& s) { BM_FuseTwoViews(s, 5); })
      ->Unit(benchmark::kMillisecond);
}

// --dump DIR: frame_<w>x<h>_<s>.f32 (raw float32 depth, row-major) and frames.json with the
// cameras, the crop, and BuildFrame's sampled xyz of step 0 (for the Python side to compare).
int Dump(const std::string& dir) {
  nlohmann::json j;
  j["crop"] = {{"min", BenchCrop().min}, {"max", BenchCrop().max}, {"bounds", "closed"}};
  j["num_points"] = 1024;
  for (auto [w, h] : {std::pair{640, 480}, std::pair{128, 128}}) {
    const lastcot::Episode& ep = Scene(w, h);
    const auto& cam = ep.cameras[0];
    nlohmann::json res;
    res["width"] = w;
    res["height"] = h;
    for (int s = 0; s < kFrames; ++s) {
      const std::string name = "frame_" + std::to_string(w) + "x" + std::to_string(h) + "_" + std::to_string(s) + ".f32";
      std::ofstream out(dir + "/" + name, std::ios::binary);
      out.write(reinterpret_cast<const char*>(cam.depth_m[s].data()), cam.depth_m[s].size() * sizeof(float));
      if (!out) {
        std::fprintf(stderr, "cannot write %s/%s\n", dir.c_str(), name.c_str());
        return 1;
      }
      res["frames"].push_back({{"depth", name}, {"K", cam.intrinsics[s]}, {"world_from_camera", cam.world_from_camera[s]}});
    }
    const pc::Options opts = BenchOptions();
    auto cams = pc::ResolveCameras(ep, opts);
    auto f = cams.ok() ? pc::BuildFrame(ep, cams.value(), 0, opts) : lastcot::Result<pc::FrameCloud>(cams.status());
    if (!f.ok()) {
      std::fprintf(stderr, "BuildFrame: %s\n", f.status().ToString().c_str());
      return 1;
    }
    res["step0"] = {{"cleaned", f->counts.cleaned}, {"num_valid", f->sample.num_valid}, {"sample_xyz", f->sample.xyz}};
    j["resolutions"].push_back(res);
  }
  std::ofstream out(dir + "/frames.json");
  out << j.dump() << "\n";
  return out ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  for (int i = 1; i + 1 < argc; ++i) {
    if (std::strcmp(argv[i], "--dump") == 0) return Dump(argv[i + 1]);
  }
  Register();
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 2;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
