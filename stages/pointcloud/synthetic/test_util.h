// Helpers shared by the synthetic-scene tests (header-only, tests only).
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "stages/pointcloud/backproject.h"
#include "stages/pointcloud/synthetic/scene.h"

namespace lastcot::pointcloud::synthetic::testing {

// Renders (quantum 1 mm unless given) and back-projects with pointcloud::BackProjectToWorld.
struct View {
  PinholeCamera camera;
  RenderedDepth rendered;
  std::vector<double> xyz;  // organised H x W x 3, NaN where depth is 0
};

inline View RenderAndBackProject(const MeshIndex& index, const PinholeCamera& cam,
                                 RenderOptions options = {}) {
  View v;
  v.camera = cam;
  auto r = RenderDepth(index, cam, options);
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  if (!r.ok()) return v;
  v.rendered = std::move(r).value();
  auto xyz = BackProjectToWorld(v.rendered.depth_m.data(), cam.width, cam.height, cam.K,
                                cam.world_from_camera);
  EXPECT_TRUE(xyz.ok()) << xyz.status().ToString();
  if (xyz.ok()) v.xyz = std::move(xyz).value();
  return v;
}

struct SurfaceCheck {
  int64_t points = 0;      // back-projected points (depth > 0)
  int64_t violations = 0;  // farther from the mesh than quantum * |r| (+ 1e-6 m float slack)
  int64_t nan_mismatch = 0;  // NaN where depth > 0 or a number where depth is 0
  double max_distance = 0;   // metres
  double max_ratio = 0;      // distance / (quantum * |r|): <= 0.5 for exact rounding
  std::string first_violation;
};

// Every point of an organised cloud against the mesh: distance <= quantum / cos(angle), where
// 1 / cos(angle) = |K^-1 [u, v, 1]| (the depth error e moves the point e |r| along the ray).
inline SurfaceCheck CheckOnSurface(const MeshIndex& index, const View& v, double quantum,
                                   const std::vector<double>* xyz_override = nullptr) {
  const std::vector<double>& xyz = xyz_override ? *xyz_override : v.xyz;
  SurfaceCheck c;
  const int w = v.camera.width, h = v.camera.height;
  if (xyz.size() != static_cast<size_t>(w) * h * 3) {
    c.nan_mismatch = -1;
    return c;
  }
  for (int row = 0; row < h; ++row) {
    for (int col = 0; col < w; ++col) {
      const size_t i = static_cast<size_t>(row) * w + col;
      const bool valid = v.rendered.depth_m[i] > 0;
      const double* p = &xyz[3 * i];
      const bool finite = std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]);
      if (valid != finite) ++c.nan_mismatch;
      if (!valid || !finite) continue;
      ++c.points;
      const double d = index.Distance({p[0], p[1], p[2]});
      const double allowed = quantum * RayLengthPerDepth(v.camera.K, col, row);
      c.max_distance = std::max(c.max_distance, d);
      c.max_ratio = std::max(c.max_ratio, d / allowed);
      if (d > allowed + 1e-6) {
        if (c.violations == 0) {
          c.first_violation = "pixel (" + std::to_string(col) + ", " + std::to_string(row) +
                              "): " + std::to_string(d) + " m > " + std::to_string(allowed) + " m";
        }
        ++c.violations;
      }
    }
  }
  return c;
}

// Valid points of an organised cloud, packed.
inline std::vector<double> Packed(const std::vector<double>& xyz) {
  std::vector<double> out;
  for (size_t i = 0; i + 2 < xyz.size(); i += 3) {
    if (std::isfinite(xyz[i]) && std::isfinite(xyz[i + 1]) && std::isfinite(xyz[i + 2])) {
      out.insert(out.end(), {xyz[i], xyz[i + 1], xyz[i + 2]});
    }
  }
  return out;
}

inline Vec3 Origin(const Mat4& T) { return {T[3], T[7], T[11]}; }

}  // namespace lastcot::pointcloud::synthetic::testing
