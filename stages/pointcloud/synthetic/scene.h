// Synthetic scenes for exactness tests of the point-cloud stage (test support, not pipeline code):
// triangle meshes (generated, or loaded with assimp from the small OBJ/PLY files in meshes/),
// depth images ray cast for a pinhole camera, and exact point-to-mesh distances.
//
// Camera convention: the inverse of pointcloud/backproject.h. Pixel (u, v) = (column, row), integer,
// NO +0.5 offset; its ray in the camera frame is r = K^-1 [u, v, 1]^T (K as stored, RLBench's
// negative focal length included) and the rendered depth d is the one for which the surface point is
//   world_from_camera * [d r; 1],
// i.e. the camera-frame z of the hit point when K's last row is 0 0 1 (then r_z = 1). A point whose
// depth is off by e lies e * |r| from the true hit along the ray, |r| = 1 / cos(angle to the axis).
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(Mesh mesh, LoadMesh(MeshPath("table_scene.obj")));
//   MeshIndex index(mesh);
//   PinholeCamera cam{160, 120, MakeK(150, 150, 79.5, 59.5), LookAt({1, 0.5, 1.2}, {0, 0, 0.8})};
//   LASTCOT_ASSIGN_OR_RETURN(RenderedDepth r, RenderDepth(index, cam, {.depth_quantum_m = 1e-3}));
//   double e = index.Distance({x, y, z});  // metres to the nearest point of the surface
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "pipeline/episode.h"
#include "pipeline/status.h"

namespace lastcot::pointcloud::synthetic {

using Vec3 = std::array<double, 3>;

struct Mesh {
  std::vector<Vec3> vertices;
  std::vector<std::array<int32_t, 3>> triangles;  // counter-clockwise seen from outside

  double SurfaceArea() const;
};

// Generators. All closed surfaces have outward, counter-clockwise triangles.
Mesh MakeBox(const Vec3& center, const Vec3& half_extents);  // axis-aligned, 12 triangles
// Icosahedron subdivided `subdivisions` times, vertices on the sphere (20 * 4^s triangles).
Mesh MakeIcosphere(const Vec3& center, double radius, int subdivisions);
// A floor quad (z = 0, 3 m x 3 m, facing +z), a table (top 1.0 x 0.8 x 0.04 m at height 0.75 m on
// four legs), a box (0.2 x 0.15 x 0.1 m) and an icosphere (r = 0.08 m) on the table top.
Mesh MakeTableScene();
void Append(Mesh* dst, const Mesh& src);

// Loads every mesh of an assimp-readable file (OBJ, PLY, ...) into one triangle mesh, node
// transforms applied. Errors: unreadable file, no triangles.
Result<Mesh> LoadMesh(const std::string& path);
// ASCII writers (what meshes/ ships was written with these, see write_meshes.cc).
Status WriteObj(const Mesh& mesh, const std::string& path);
Status WritePly(const Mesh& mesh, const std::string& path);
// Path of a shipped mesh: <source>/stages/pointcloud/synthetic/meshes/<name>.
std::string MeshPath(const std::string& name);

// Bounding-volume hierarchy over a mesh's triangles (keeps a copy of the mesh).
class MeshIndex {
 public:
  explicit MeshIndex(Mesh mesh);

  struct Hit {
    double t = 0;        // origin + t * dir is the hit point
    int32_t triangle = -1;
  };
  // Nearest hit with t in (t_min, t_max) (Möller–Trumbore, double precision, both faces).
  std::optional<Hit> Intersect(const Vec3& origin, const Vec3& dir, double t_min = 0.0,
                               double t_max = 1e300) const;
  // Unsigned distance from p to the surface; `closest` (optional) gets the nearest surface point.
  double Distance(const Vec3& p, Vec3* closest = nullptr) const;

  const Mesh& mesh() const { return mesh_; }

 private:
  struct Node {
    Vec3 lo, hi;
    int32_t left = -1, right = -1;  // children; -1 for a leaf
    int32_t begin = 0, end = 0;     // leaf: range into order_
  };
  int32_t Build(int32_t begin, int32_t end);
  Mesh mesh_;
  std::vector<int32_t> order_;  // triangle indices, leaf ranges
  std::vector<Node> nodes_;
};

// Area-weighted uniform samples on the surface, deterministic for a seed.
std::vector<Vec3> SampleSurface(const Mesh& mesh, int n, uint64_t seed);

struct PinholeCamera {
  int width = 0;
  int height = 0;
  Mat3 K{};
  Mat4 world_from_camera{};
};

Mat3 MakeK(double fx, double fy, double cx, double cy);
// world_from_camera for a camera at `eye` looking at `target`: camera z forward, x right, y down
// (OpenCV); `up` is the world direction that appears up in the image.
Mat4 LookAt(const Vec3& eye, const Vec3& target, const Vec3& up = {0, 0, 1});
// r = K^-1 [u, v, 1] in the camera frame (see header comment), and |r|.
Vec3 PixelRay(const Mat3& K, double u, double v);
double RayLengthPerDepth(const Mat3& K, int u, int v);

struct RenderOptions {
  // Depth is rounded to a multiple of this (1 mm: a 16-bit sensor in millimetres); 0 = exact.
  double depth_quantum_m = 0.001;
  // Hits farther than this depth read 0 ("no measurement"); 0 = no limit.
  double max_depth_m = 0.0;
  // Added to u and v when casting. Always 0 except in tests that check that a +0.5 pixel-centre
  // mismatch would be caught.
  double pixel_offset = 0.0;
};

struct RenderedDepth {
  int width = 0, height = 0;
  std::vector<float> depth_m;          // quantised, float32 metres, 0 = no hit (the episode format)
  std::vector<double> exact_depth_m;   // before quantisation, 0 = no hit
  std::vector<int32_t> triangle;       // hit triangle, -1 = no hit
  int64_t hits = 0;
};

// Errors: width or height <= 0, K not invertible, non-finite matrices, negative options.
Result<RenderedDepth> RenderDepth(const MeshIndex& index, const PinholeCamera& camera,
                                  const RenderOptions& options);

// round(d / quantum) * quantum for d > 0 (0 stays 0); quantum 0 returns d.
float QuantiseDepth(double depth_m, double quantum_m);

}  // namespace lastcot::pointcloud::synthetic
