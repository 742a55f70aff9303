#include "stages/pointcloud/synthetic/scene.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <map>
#include <random>
#include <utility>

#include <assimp/Importer.hpp>
#include <assimp/postprocess.h>
#include <assimp/scene.h>

namespace lastcot::pointcloud::synthetic {
namespace {

Vec3 Sub(const Vec3& a, const Vec3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
Vec3 Add(const Vec3& a, const Vec3& b) { return {a[0] + b[0], a[1] + b[1], a[2] + b[2]}; }
Vec3 Scale(const Vec3& a, double s) { return {a[0] * s, a[1] * s, a[2] * s}; }
double Dot(const Vec3& a, const Vec3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
Vec3 Cross(const Vec3& a, const Vec3& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
double Norm(const Vec3& a) { return std::sqrt(Dot(a, a)); }
Vec3 Normalized(const Vec3& a) { return Scale(a, 1.0 / Norm(a)); }

// Closest point on triangle abc to p (Ericson, Real-Time Collision Detection, 5.1.5).
Vec3 ClosestOnTriangle(const Vec3& p, const Vec3& a, const Vec3& b, const Vec3& c) {
  const Vec3 ab = Sub(b, a), ac = Sub(c, a), ap = Sub(p, a);
  const double d1 = Dot(ab, ap), d2 = Dot(ac, ap);
  if (d1 <= 0 && d2 <= 0) return a;
  const Vec3 bp = Sub(p, b);
  const double d3 = Dot(ab, bp), d4 = Dot(ac, bp);
  if (d3 >= 0 && d4 <= d3) return b;
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) return Add(a, Scale(ab, d1 / (d1 - d3)));
  const Vec3 cp = Sub(p, c);
  const double d5 = Dot(ab, cp), d6 = Dot(ac, cp);
  if (d6 >= 0 && d5 <= d6) return c;
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) return Add(a, Scale(ac, d2 / (d2 - d6)));
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) {
    return Add(b, Scale(Sub(c, b), (d4 - d3) / ((d4 - d3) + (d5 - d6))));
  }
  const double denom = 1.0 / (va + vb + vc);
  return Add(a, Add(Scale(ab, vb * denom), Scale(ac, vc * denom)));
}

double BoxDistance2(const Vec3& p, const Vec3& lo, const Vec3& hi) {
  double d2 = 0;
  for (int i = 0; i < 3; ++i) {
    const double d = p[i] < lo[i] ? lo[i] - p[i] : (p[i] > hi[i] ? p[i] - hi[i] : 0.0);
    d2 += d * d;
  }
  return d2;
}

// Slab test: does the ray hit the box with t in [t0, t1]?
bool RayBox(const Vec3& o, const Vec3& dir, const Vec3& lo, const Vec3& hi, double t0, double t1) {
  for (int i = 0; i < 3; ++i) {
    if (dir[i] == 0.0) {
      if (o[i] < lo[i] || o[i] > hi[i]) return false;
      continue;
    }
    const double inv = 1.0 / dir[i];
    double a = (lo[i] - o[i]) * inv, b = (hi[i] - o[i]) * inv;
    if (a > b) std::swap(a, b);
    t0 = std::max(t0, a);
    t1 = std::min(t1, b);
    if (t0 > t1) return false;
  }
  return true;
}

bool Invert3(const Mat3& m, Mat3* out) {
  const double a = m[0], b = m[1], c = m[2], d = m[3], e = m[4], f = m[5], g = m[6], h = m[7],
               i = m[8];
  const double A = e * i - f * h, B = -(d * i - f * g), C = d * h - e * g;
  const double det = a * A + b * B + c * C;
  double scale = 0;
  for (double x : m) scale = std::max(scale, std::abs(x));
  if (!std::isfinite(det) || std::abs(det) <= 1e-12 * scale * scale * scale) return false;
  const double r = 1.0 / det;
  *out = {A * r, -(b * i - c * h) * r, (b * f - c * e) * r,
          B * r, (a * i - c * g) * r,  -(a * f - c * d) * r,
          C * r, -(a * h - b * g) * r, (a * e - b * d) * r};
  return true;
}

}  // namespace

double Mesh::SurfaceArea() const {
  double area = 0;
  for (const auto& t : triangles) {
    area += 0.5 * Norm(Cross(Sub(vertices[t[1]], vertices[t[0]]), Sub(vertices[t[2]], vertices[t[0]])));
  }
  return area;
}

Mesh MakeBox(const Vec3& c, const Vec3& h) {
  Mesh m;
  for (int i = 0; i < 8; ++i) {
    m.vertices.push_back({c[0] + ((i & 1) ? h[0] : -h[0]), c[1] + ((i & 2) ? h[1] : -h[1]),
                          c[2] + ((i & 4) ? h[2] : -h[2])});
  }
  // Vertex i has x = bit 0, y = bit 1, z = bit 2. Quads counter-clockwise from outside.
  const int quads[6][4] = {{0, 2, 3, 1},   // z-
                           {4, 5, 7, 6},   // z+
                           {0, 1, 5, 4},   // y-
                           {2, 6, 7, 3},   // y+
                           {0, 4, 6, 2},   // x-
                           {1, 3, 7, 5}};  // x+
  for (const auto& q : quads) {
    m.triangles.push_back({q[0], q[1], q[2]});
    m.triangles.push_back({q[0], q[2], q[3]});
  }
  return m;
}

Mesh MakeIcosphere(const Vec3& center, double radius, int subdivisions) {
  const double t = (1.0 + std::sqrt(5.0)) / 2.0;
  std::vector<Vec3> v = {{-1, t, 0}, {1, t, 0}, {-1, -t, 0}, {1, -t, 0}, {0, -1, t}, {0, 1, t},
                         {0, -1, -t}, {0, 1, -t}, {t, 0, -1}, {t, 0, 1}, {-t, 0, -1}, {-t, 0, 1}};
  for (auto& p : v) p = Normalized(p);
  std::vector<std::array<int32_t, 3>> f = {
      {0, 11, 5}, {0, 5, 1},  {0, 1, 7},   {0, 7, 10}, {0, 10, 11}, {1, 5, 9}, {5, 11, 4},
      {11, 10, 2}, {10, 7, 6}, {7, 1, 8},  {3, 9, 4},  {3, 4, 2},   {3, 2, 6}, {3, 6, 8},
      {3, 8, 9},  {4, 9, 5},  {2, 4, 11}, {6, 2, 10}, {8, 6, 7},   {9, 8, 1}};
  for (int s = 0; s < subdivisions; ++s) {
    std::map<std::pair<int32_t, int32_t>, int32_t> mid;
    auto midpoint = [&](int32_t a, int32_t b) {
      auto key = std::minmax(a, b);
      auto it = mid.find(key);
      if (it != mid.end()) return it->second;
      v.push_back(Normalized(Scale(Add(v[a], v[b]), 0.5)));
      const int32_t idx = static_cast<int32_t>(v.size() - 1);
      mid.emplace(key, idx);
      return idx;
    };
    std::vector<std::array<int32_t, 3>> g;
    for (const auto& tri : f) {
      const int32_t a = midpoint(tri[0], tri[1]), b = midpoint(tri[1], tri[2]),
                    c = midpoint(tri[2], tri[0]);
      g.push_back({tri[0], a, c});
      g.push_back({tri[1], b, a});
      g.push_back({tri[2], c, b});
      g.push_back({a, b, c});
    }
    f = std::move(g);
  }
  Mesh m;
  for (const auto& p : v) m.vertices.push_back(Add(center, Scale(p, radius)));
  m.triangles = std::move(f);
  return m;
}

void Append(Mesh* dst, const Mesh& src) {
  const int32_t base = static_cast<int32_t>(dst->vertices.size());
  dst->vertices.insert(dst->vertices.end(), src.vertices.begin(), src.vertices.end());
  for (const auto& t : src.triangles) dst->triangles.push_back({t[0] + base, t[1] + base, t[2] + base});
}

Mesh MakeTableScene() {
  Mesh m;
  // Floor, facing +z.
  m.vertices = {{-1.5, -1.5, 0}, {1.5, -1.5, 0}, {1.5, 1.5, 0}, {-1.5, 1.5, 0}};
  m.triangles = {{0, 1, 2}, {0, 2, 3}};
  Append(&m, MakeBox({0, 0, 0.73}, {0.5, 0.4, 0.02}));  // top surface at z = 0.75
  for (double sx : {-1.0, 1.0}) {
    for (double sy : {-1.0, 1.0}) Append(&m, MakeBox({sx * 0.45, sy * 0.35, 0.355}, {0.02, 0.02, 0.355}));
  }
  Append(&m, MakeBox({-0.2, 0.05, 0.80}, {0.1, 0.075, 0.05}));
  Append(&m, MakeIcosphere({0.2, -0.1, 0.83}, 0.08, 2));
  return m;
}

Result<Mesh> LoadMesh(const std::string& path) {
  Assimp::Importer importer;
  const aiScene* scene =
      importer.ReadFile(path, aiProcess_Triangulate | aiProcess_PreTransformVertices);
  if (scene == nullptr) return NotFound("mesh " + path + ": " + importer.GetErrorString());
  Mesh m;
  for (unsigned mi = 0; mi < scene->mNumMeshes; ++mi) {
    const aiMesh* am = scene->mMeshes[mi];
    const int32_t base = static_cast<int32_t>(m.vertices.size());
    for (unsigned i = 0; i < am->mNumVertices; ++i) {
      m.vertices.push_back({am->mVertices[i].x, am->mVertices[i].y, am->mVertices[i].z});
    }
    for (unsigned fi = 0; fi < am->mNumFaces; ++fi) {
      const aiFace& face = am->mFaces[fi];
      if (face.mNumIndices != 3) continue;  // points and lines
      m.triangles.push_back({base + static_cast<int32_t>(face.mIndices[0]),
                             base + static_cast<int32_t>(face.mIndices[1]),
                             base + static_cast<int32_t>(face.mIndices[2])});
    }
  }
  if (m.triangles.empty()) return InvalidData("mesh " + path + ": no triangles");
  return m;
}

Status WriteObj(const Mesh& mesh, const std::string& path) {
  std::ofstream out(path);
  if (!out) return IoError("cannot write " + path);
  out << "# lastcot synthetic mesh: " << mesh.vertices.size() << " vertices, "
      << mesh.triangles.size() << " triangles\n";
  char buf[128];
  for (const auto& v : mesh.vertices) {
    std::snprintf(buf, sizeof(buf), "v %.9g %.9g %.9g\n", v[0], v[1], v[2]);
    out << buf;
  }
  for (const auto& t : mesh.triangles) out << "f " << t[0] + 1 << ' ' << t[1] + 1 << ' ' << t[2] + 1 << '\n';
  if (!out) return IoError("write failed: " + path);
  return Status::Ok();
}

Status WritePly(const Mesh& mesh, const std::string& path) {
  std::ofstream out(path);
  if (!out) return IoError("cannot write " + path);
  out << "ply\nformat ascii 1.0\ncomment lastcot synthetic mesh\nelement vertex "
      << mesh.vertices.size() << "\nproperty float x\nproperty float y\nproperty float z\n"
      << "element face " << mesh.triangles.size() << "\nproperty list uchar int vertex_indices\n"
      << "end_header\n";
  char buf[128];
  for (const auto& v : mesh.vertices) {
    std::snprintf(buf, sizeof(buf), "%.9g %.9g %.9g\n", v[0], v[1], v[2]);
    out << buf;
  }
  for (const auto& t : mesh.triangles) out << "3 " << t[0] << ' ' << t[1] << ' ' << t[2] << '\n';
  if (!out) return IoError("write failed: " + path);
  return Status::Ok();
}

std::string MeshPath(const std::string& name) {
  return std::string(LASTCOT_SYNTHETIC_MESH_DIR) + "/" + name;
}

MeshIndex::MeshIndex(Mesh mesh) : mesh_(std::move(mesh)) {
  order_.resize(mesh_.triangles.size());
  for (size_t i = 0; i < order_.size(); ++i) order_[i] = static_cast<int32_t>(i);
  nodes_.reserve(2 * order_.size() + 1);
  if (!order_.empty()) Build(0, static_cast<int32_t>(order_.size()));
}

int32_t MeshIndex::Build(int32_t begin, int32_t end) {
  const double inf = std::numeric_limits<double>::infinity();
  Node node;
  node.lo = {inf, inf, inf};
  node.hi = {-inf, -inf, -inf};
  Vec3 clo = node.lo, chi = node.hi;
  auto centroid = [&](int32_t t) {
    const auto& tri = mesh_.triangles[t];
    return Scale(Add(Add(mesh_.vertices[tri[0]], mesh_.vertices[tri[1]]), mesh_.vertices[tri[2]]),
                 1.0 / 3.0);
  };
  for (int32_t i = begin; i < end; ++i) {
    for (int k = 0; k < 3; ++k) {
      const Vec3& p = mesh_.vertices[mesh_.triangles[order_[i]][k]];
      for (int a = 0; a < 3; ++a) {
        node.lo[a] = std::min(node.lo[a], p[a]);
        node.hi[a] = std::max(node.hi[a], p[a]);
      }
    }
    const Vec3 c = centroid(order_[i]);
    for (int a = 0; a < 3; ++a) {
      clo[a] = std::min(clo[a], c[a]);
      chi[a] = std::max(chi[a], c[a]);
    }
  }
  const int32_t id = static_cast<int32_t>(nodes_.size());
  nodes_.push_back(node);
  if (end - begin <= 4) {
    nodes_[id].begin = begin;
    nodes_[id].end = end;
    return id;
  }
  int axis = 0;
  for (int a = 1; a < 3; ++a) {
    if (chi[a] - clo[a] > chi[axis] - clo[axis]) axis = a;
  }
  const int32_t mid = begin + (end - begin) / 2;
  std::nth_element(order_.begin() + begin, order_.begin() + mid, order_.begin() + end,
                   [&](int32_t x, int32_t y) { return centroid(x)[axis] < centroid(y)[axis]; });
  const int32_t left = Build(begin, mid);
  const int32_t right = Build(mid, end);
  nodes_[id].left = left;
  nodes_[id].right = right;
  return id;
}

std::optional<MeshIndex::Hit> MeshIndex::Intersect(const Vec3& o, const Vec3& dir, double t_min,
                                                   double t_max) const {
  if (nodes_.empty()) return std::nullopt;
  constexpr double kEps = 1e-12;  // barycentric slack: no cracks between neighbouring triangles
  std::optional<Hit> best;
  double best_t = t_max;
  int32_t stack[128];
  int top = 0;
  stack[top++] = 0;
  while (top > 0) {
    const Node& n = nodes_[stack[--top]];
    if (!RayBox(o, dir, n.lo, n.hi, t_min, best_t)) continue;
    if (n.left >= 0) {
      stack[top++] = n.left;
      stack[top++] = n.right;
      continue;
    }
    for (int32_t i = n.begin; i < n.end; ++i) {
      const auto& tri = mesh_.triangles[order_[i]];
      const Vec3& v0 = mesh_.vertices[tri[0]];
      const Vec3 e1 = Sub(mesh_.vertices[tri[1]], v0), e2 = Sub(mesh_.vertices[tri[2]], v0);
      const Vec3 p = Cross(dir, e2);
      const double det = Dot(e1, p);
      if (det == 0.0 || !std::isfinite(det)) continue;
      const double inv = 1.0 / det;
      const Vec3 s = Sub(o, v0);
      const double u = Dot(s, p) * inv;
      if (u < -kEps || u > 1.0 + kEps) continue;
      const Vec3 q = Cross(s, e1);
      const double v = Dot(dir, q) * inv;
      if (v < -kEps || u + v > 1.0 + kEps) continue;
      const double t = Dot(e2, q) * inv;
      if (t > t_min && t < best_t) {
        best_t = t;
        best = Hit{t, order_[i]};
      }
    }
  }
  return best;
}

double MeshIndex::Distance(const Vec3& p, Vec3* closest) const {
  double best2 = std::numeric_limits<double>::infinity();
  Vec3 best_point{0, 0, 0};
  if (nodes_.empty()) return best2;
  int32_t stack[128];
  int top = 0;
  stack[top++] = 0;
  while (top > 0) {
    const Node& n = nodes_[stack[--top]];
    if (BoxDistance2(p, n.lo, n.hi) >= best2) continue;
    if (n.left >= 0) {
      const double dl = BoxDistance2(p, nodes_[n.left].lo, nodes_[n.left].hi);
      const double dr = BoxDistance2(p, nodes_[n.right].lo, nodes_[n.right].hi);
      // Push the farther child first so the nearer one is searched first.
      if (dl < dr) {
        stack[top++] = n.right;
        stack[top++] = n.left;
      } else {
        stack[top++] = n.left;
        stack[top++] = n.right;
      }
      continue;
    }
    for (int32_t i = n.begin; i < n.end; ++i) {
      const auto& tri = mesh_.triangles[order_[i]];
      const Vec3 c = ClosestOnTriangle(p, mesh_.vertices[tri[0]], mesh_.vertices[tri[1]],
                                       mesh_.vertices[tri[2]]);
      const Vec3 d = Sub(p, c);
      const double d2 = Dot(d, d);
      if (d2 < best2) {
        best2 = d2;
        best_point = c;
      }
    }
  }
  if (closest != nullptr) *closest = best_point;
  return std::sqrt(best2);
}

std::vector<Vec3> SampleSurface(const Mesh& mesh, int n, uint64_t seed) {
  std::vector<double> cumulative;
  double total = 0;
  for (const auto& t : mesh.triangles) {
    total += 0.5 * Norm(Cross(Sub(mesh.vertices[t[1]], mesh.vertices[t[0]]),
                              Sub(mesh.vertices[t[2]], mesh.vertices[t[0]])));
    cumulative.push_back(total);
  }
  std::mt19937_64 rng(seed);
  auto uniform = [&] { return static_cast<double>(rng() >> 11) * 0x1.0p-53; };
  std::vector<Vec3> out;
  if (mesh.triangles.empty() || total <= 0) return out;
  out.reserve(n);
  for (int i = 0; i < n; ++i) {
    size_t ti = std::upper_bound(cumulative.begin(), cumulative.end(), uniform() * total) -
                cumulative.begin();
    ti = std::min(ti, cumulative.size() - 1);
    const auto& t = mesh.triangles[ti];
    const double r1 = std::sqrt(uniform()), r2 = uniform();
    const Vec3& a = mesh.vertices[t[0]];
    const Vec3& b = mesh.vertices[t[1]];
    const Vec3& c = mesh.vertices[t[2]];
    out.push_back(Add(Add(Scale(a, 1 - r1), Scale(b, r1 * (1 - r2))), Scale(c, r1 * r2)));
  }
  return out;
}

Mat3 MakeK(double fx, double fy, double cx, double cy) { return {fx, 0, cx, 0, fy, cy, 0, 0, 1}; }

Mat4 LookAt(const Vec3& eye, const Vec3& target, const Vec3& up) {
  const Vec3 z = Normalized(Sub(target, eye));
  Vec3 x = Cross(z, up);
  if (Norm(x) < 1e-9) x = Cross(z, std::abs(z[0]) < 0.9 ? Vec3{1, 0, 0} : Vec3{0, 1, 0});
  x = Normalized(x);
  const Vec3 y = Cross(z, x);
  return {x[0], y[0], z[0], eye[0],  //
          x[1], y[1], z[1], eye[1],  //
          x[2], y[2], z[2], eye[2],  //
          0,    0,    0,    1};
}

Vec3 PixelRay(const Mat3& K, double u, double v) {
  Mat3 ki{};
  if (!Invert3(K, &ki)) {
    const double nan = std::numeric_limits<double>::quiet_NaN();
    return {nan, nan, nan};
  }
  return {ki[0] * u + ki[1] * v + ki[2], ki[3] * u + ki[4] * v + ki[5], ki[6] * u + ki[7] * v + ki[8]};
}

double RayLengthPerDepth(const Mat3& K, int u, int v) { return Norm(PixelRay(K, u, v)); }

float QuantiseDepth(double depth_m, double quantum_m) {
  if (!(depth_m > 0)) return 0.0f;
  if (quantum_m <= 0) return static_cast<float>(depth_m);
  return static_cast<float>(std::round(depth_m / quantum_m) * quantum_m);
}

Result<RenderedDepth> RenderDepth(const MeshIndex& index, const PinholeCamera& cam,
                                  const RenderOptions& options) {
  if (cam.width <= 0 || cam.height <= 0) {
    return InvalidArgument("render: image size must be positive, got " +
                           std::to_string(cam.width) + "x" + std::to_string(cam.height));
  }
  for (double x : cam.K) {
    if (!std::isfinite(x)) return InvalidArgument("render: K has a non-finite entry");
  }
  for (double x : cam.world_from_camera) {
    if (!std::isfinite(x)) return InvalidArgument("render: world_from_camera has a non-finite entry");
  }
  if (!(options.depth_quantum_m >= 0) || !(options.max_depth_m >= 0)) {
    return InvalidArgument("render: depth_quantum_m and max_depth_m must be >= 0");
  }
  Mat3 ki{};
  if (!Invert3(cam.K, &ki)) return InvalidArgument("render: K is not invertible");
  const Mat4& T = cam.world_from_camera;
  const Vec3 origin{T[3], T[7], T[11]};
  RenderedDepth out;
  out.width = cam.width;
  out.height = cam.height;
  const size_t n = static_cast<size_t>(cam.width) * cam.height;
  out.depth_m.assign(n, 0.0f);
  out.exact_depth_m.assign(n, 0.0);
  out.triangle.assign(n, -1);
  for (int v = 0; v < cam.height; ++v) {
    for (int u = 0; u < cam.width; ++u) {
      const double uu = u + options.pixel_offset, vv = v + options.pixel_offset;
      const Vec3 r{ki[0] * uu + ki[1] * vv + ki[2], ki[3] * uu + ki[4] * vv + ki[5],
                   ki[6] * uu + ki[7] * vv + ki[8]};
      const Vec3 dir{T[0] * r[0] + T[1] * r[1] + T[2] * r[2], T[4] * r[0] + T[5] * r[1] + T[6] * r[2],
                     T[8] * r[0] + T[9] * r[1] + T[10] * r[2]};
      const auto hit = index.Intersect(origin, dir, 0.0);
      if (!hit) continue;
      if (options.max_depth_m > 0 && hit->t > options.max_depth_m) continue;
      const size_t i = static_cast<size_t>(v) * cam.width + u;
      out.exact_depth_m[i] = hit->t;
      out.depth_m[i] = QuantiseDepth(hit->t, options.depth_quantum_m);
      out.triangle[i] = hit->triangle;
      ++out.hits;
    }
  }
  return out;
}

}  // namespace lastcot::pointcloud::synthetic
