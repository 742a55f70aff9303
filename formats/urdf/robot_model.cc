#include "formats/urdf/robot_model.h"

#include <assimp/config.h>
#include <assimp/postprocess.h>
#include <assimp/scene.h>
#include <urdf_model/model.h>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <assimp/Importer.hpp>
#include <cmath>
#include <filesystem>
#include <functional>
#include <kdl/frames.hpp>
#include <kdl/segment.hpp>
#include <kdl/tree.hpp>
#include <kdl_parser/kdl_parser.hpp>
#include <limits>
#include <map>
#include <numbers>
#include <set>
#include <system_error>

#include "formats/urdf/urdf_parse.h"

namespace lastcot {

namespace fs = std::filesystem;

namespace {

// One link at or below base_link, in depth-first order (a parent comes before its children).
struct Node {
  std::string link;
  int parent = -1;  // index into Impl::nodes; -1 for base_link
  // The KDL segment from the parent link to this link (kdl_parser's). A prototype that is only
  // ever copied, never evaluated: KDL::Joint::pose() caches its last q in `mutable` members, so
  // evaluating one shared segment from several threads would race (see kinematics.cc).
  KDL::Segment segment;
  // Joint value = multiplier * q[q_index] + offset; q_index -1: fixed joint (value 0).
  int q_index = -1;
  double multiplier = 1.0;
  double offset = 0.0;
  bool mimic = false;  // the value follows another joint (q_index is the independent master's)
};

// Everything a RobotModel holds (RobotModel::Impl is this; the helpers below take it by this
// name, which they may use, unlike the private Impl).
struct ModelData {
  std::string source;
  std::string base_link;
  std::vector<Node> nodes;             // nodes[0] is base_link
  std::map<std::string, int> node_of;  // link name -> index into nodes
  std::vector<std::string> joint_names;
  std::vector<std::pair<double, double>> limits;
  std::vector<RobotLinkGeometry> links;
  std::vector<int> link_nodes;  // per links() entry, its index into nodes
};

}  // namespace

struct RobotModel::Impl : ModelData {};

namespace {

using Vec3 = std::array<double, 3>;
using urdf_internal::JointTypeName;
using urdf_internal::SomeLinkNames;

// ---------------------------------------------------------------------------------------------
// Meshes

// Where a <mesh filename> points, relative to the URDF's folder (see robot_model.h).
Result<fs::path> ResolveMeshPath(const std::string& uri, const fs::path& urdf_dir) {
  constexpr std::string_view kFile = "file://";
  constexpr std::string_view kPackage = "package://";
  if (uri.rfind(kPackage, 0) == 0) {
    const std::string rest = uri.substr(kPackage.size());
    if (rest.empty() || rest.find('/') == std::string::npos || rest.front() == '/') {
      return InvalidData("mesh '" + uri + "': expected package://PACKAGE/path");
    }
    std::string tried;
    for (fs::path dir = urdf_dir;; dir = dir.parent_path()) {
      const fs::path candidate = dir / rest;
      std::error_code ec;
      if (fs::is_regular_file(candidate, ec)) return candidate;
      if (!tried.empty()) tried += ", ";
      tried += candidate.string();
      if (dir == dir.parent_path() || dir.empty()) break;
    }
    return NotFound("mesh '" + uri + "': package '" + rest.substr(0, rest.find('/')) +
                    "' not found in the URDF's folder or any folder above it (tried " + tried +
                    "); no ROS package path is consulted: copy or link the package there, or "
                    "write the mesh path relative to the URDF");
  }
  fs::path path;
  if (uri.rfind(kFile, 0) == 0) {
    path = uri.substr(kFile.size());
  } else if (const size_t colon = uri.find("://"); colon != std::string::npos) {
    return InvalidData("mesh '" + uri + "': unsupported URI scheme '" + uri.substr(0, colon) +
                       "://' (relative paths, file:// and package:// are supported)");
  } else {
    path = uri;
  }
  if (path.empty()) return InvalidData("mesh filename is empty");
  if (path.is_relative()) path = urdf_dir / path;
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) {
    return NotFound("mesh '" + uri + "': file not found: " + path.string());
  }
  return path;
}

Eigen::Matrix4d ToEigen(const aiMatrix4x4& m) {
  Eigen::Matrix4d e;
  for (int r = 0; r < 4; ++r) {
    for (int c = 0; c < 4; ++c) e(r, c) = m[r][c];  // aiMatrix4x4 is row-major too
  }
  return e;
}

// Appends `from`, transformed by `t` (an affine 4x4), to `to`. A mirroring transform turns the
// triangles inside out, so their winding is reversed to keep closed meshes outward-facing.
void AppendTransformed(const TriangleMesh& from, const Eigen::Matrix4d& t, TriangleMesh* to) {
  const int32_t base = static_cast<int32_t>(to->vertices.size());
  for (const Vec3& v : from.vertices) {
    const Eigen::Vector4d p = t * Eigen::Vector4d(v[0], v[1], v[2], 1.0);
    to->vertices.push_back({p[0], p[1], p[2]});
  }
  const bool mirrored = t.topLeftCorner<3, 3>().determinant() < 0;
  for (const auto& tri : from.triangles) {
    if (mirrored) {
      to->triangles.push_back({base + tri[0], base + tri[2], base + tri[1]});
    } else {
      to->triangles.push_back({base + tri[0], base + tri[1], base + tri[2]});
    }
  }
}

// Every triangle of an assimp-readable file, in the file's frame: node transforms (and, for
// Collada, the <unit> scale, which assimp puts on the root node) applied in double precision, the
// Collada up-axis not applied. aiProcess_PreTransformVertices would also bake the node
// transforms, but in single precision and without telling us which instances are mirrored;
// walking the nodes here does both. The meshes are visited in node order, so the result is
// deterministic. Errors do not name the file (the caller does).
Result<TriangleMesh> LoadMeshFile(const fs::path& path) {
  // One importer per call: assimp's importers share no state (its logger is not enabled), so
  // meshes could be loaded concurrently.
  Assimp::Importer importer;
  importer.SetPropertyBool(AI_CONFIG_IMPORT_COLLADA_IGNORE_UP_DIRECTION, true);
  const aiScene* scene =
      importer.ReadFile(path.string(), aiProcess_Triangulate | aiProcess_JoinIdenticalVertices);
  if (scene == nullptr || scene->mRootNode == nullptr) {
    return InvalidData(std::string("assimp could not read it: ") + importer.GetErrorString());
  }
  TriangleMesh out;
  std::function<void(const aiNode*, const Eigen::Matrix4d&)> visit =
      [&](const aiNode* node, const Eigen::Matrix4d& parent) {
        const Eigen::Matrix4d t = parent * ToEigen(node->mTransformation);
        for (unsigned k = 0; k < node->mNumMeshes; ++k) {
          const aiMesh* am = scene->mMeshes[node->mMeshes[k]];
          TriangleMesh local;
          local.vertices.reserve(am->mNumVertices);
          for (unsigned i = 0; i < am->mNumVertices; ++i) {
            local.vertices.push_back({am->mVertices[i].x, am->mVertices[i].y, am->mVertices[i].z});
          }
          for (unsigned f = 0; f < am->mNumFaces; ++f) {
            const aiFace& face = am->mFaces[f];
            if (face.mNumIndices != 3) continue;  // points and lines carry no surface
            local.triangles.push_back({static_cast<int32_t>(face.mIndices[0]),
                                       static_cast<int32_t>(face.mIndices[1]),
                                       static_cast<int32_t>(face.mIndices[2])});
          }
          AppendTransformed(local, t, &out);
        }
        for (unsigned c = 0; c < node->mNumChildren; ++c) visit(node->mChildren[c], t);
      };
  visit(scene->mRootNode, Eigen::Matrix4d::Identity());
  if (out.triangles.empty()) return InvalidData("no triangles in it");
  return out;
}

TriangleMesh Box(const Vec3& size) {
  TriangleMesh m;
  for (int i = 0; i < 8; ++i) {
    m.vertices.push_back({(i & 1 ? 0.5 : -0.5) * size[0], (i & 2 ? 0.5 : -0.5) * size[1],
                          (i & 4 ? 0.5 : -0.5) * size[2]});
  }
  // Counter-clockwise seen from outside (vertex i has bit 0 = +x, bit 1 = +y, bit 2 = +z).
  m.triangles = {{0, 2, 3}, {0, 3, 1}, {4, 5, 7}, {4, 7, 6},   // -z, +z
                 {0, 1, 5}, {0, 5, 4}, {2, 6, 7}, {2, 7, 3},   // -y, +y
                 {0, 4, 6}, {0, 6, 2}, {1, 3, 7}, {1, 7, 5}};  // -x, +x
  return m;
}

TriangleMesh Cylinder(double radius, double length) {
  constexpr int n = RobotModel::kCylinderSegments;
  TriangleMesh m;
  for (int i = 0; i < n; ++i) {
    const double a = 2.0 * std::numbers::pi * i / n;
    m.vertices.push_back({radius * std::cos(a), radius * std::sin(a), -0.5 * length});
    m.vertices.push_back({radius * std::cos(a), radius * std::sin(a), 0.5 * length});
  }
  const int32_t bottom = 2 * n, top = 2 * n + 1;
  m.vertices.push_back({0, 0, -0.5 * length});
  m.vertices.push_back({0, 0, 0.5 * length});
  for (int32_t i = 0; i < n; ++i) {
    const int32_t j = (i + 1) % n;
    m.triangles.push_back({2 * i, 2 * j, 2 * j + 1});
    m.triangles.push_back({2 * i, 2 * j + 1, 2 * i + 1});
    m.triangles.push_back({bottom, 2 * j, 2 * i});
    m.triangles.push_back({top, 2 * i + 1, 2 * j + 1});
  }
  return m;
}

TriangleMesh Sphere(double radius) {
  const double t = (1.0 + std::sqrt(5.0)) / 2.0;
  std::vector<Vec3> v = {{-1, t, 0},  {1, t, 0},  {-1, -t, 0}, {1, -t, 0}, {0, -1, t},  {0, 1, t},
                         {0, -1, -t}, {0, 1, -t}, {t, 0, -1},  {t, 0, 1},  {-t, 0, -1}, {-t, 0, 1}};
  std::vector<std::array<int32_t, 3>> f = {
      {0, 11, 5},  {0, 5, 1},  {0, 1, 7},  {0, 7, 10}, {0, 10, 11}, {1, 5, 9}, {5, 11, 4},
      {11, 10, 2}, {10, 7, 6}, {7, 1, 8},  {3, 9, 4},  {3, 4, 2},   {3, 2, 6}, {3, 6, 8},
      {3, 8, 9},   {4, 9, 5},  {2, 4, 11}, {6, 2, 10}, {8, 6, 7},   {9, 8, 1}};
  auto normalise = [](Vec3 p) {
    const double n = std::sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
    return Vec3{p[0] / n, p[1] / n, p[2] / n};
  };
  for (Vec3& p : v) p = normalise(p);
  for (int level = 0; level < RobotModel::kSphereSubdivisions; ++level) {
    std::map<std::pair<int32_t, int32_t>, int32_t> midpoint;
    auto mid = [&](int32_t a, int32_t b) {
      const std::pair<int32_t, int32_t> key = std::minmax(a, b);
      auto [it, inserted] = midpoint.emplace(key, static_cast<int32_t>(v.size()));
      if (inserted) {
        v.push_back(normalise({v[a][0] + v[b][0], v[a][1] + v[b][1], v[a][2] + v[b][2]}));
      }
      return it->second;
    };
    std::vector<std::array<int32_t, 3>> next;
    next.reserve(4 * f.size());
    for (const auto& [a, b, c] : f) {
      const int32_t ab = mid(a, b), bc = mid(b, c), ca = mid(c, a);
      next.push_back({a, ab, ca});
      next.push_back({b, bc, ab});
      next.push_back({c, ca, bc});
      next.push_back({ab, bc, ca});
    }
    f = std::move(next);
  }
  TriangleMesh m;
  for (const Vec3& p : v) m.vertices.push_back({radius * p[0], radius * p[1], radius * p[2]});
  m.triangles = std::move(f);
  return m;
}

bool PositiveFinite(double x) { return std::isfinite(x) && x > 0; }

Eigen::Matrix4d PoseMatrix(const urdf::Pose& pose) {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  const urdf::Rotation& r = pose.rotation;
  // Same construction as kdl_parser's joint origins (KDL::Rotation::Quaternion).
  const KDL::Rotation rot = KDL::Rotation::Quaternion(r.x, r.y, r.z, r.w);
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) m(i, j) = rot(i, j);
  }
  m(0, 3) = pose.position.x;
  m(1, 3) = pose.position.y;
  m(2, 3) = pose.position.z;
  return m;
}

// The link's visuals merged, in the link's frame. Errors name the mesh, not the link or URDF.
Result<TriangleMesh> LinkMesh(const urdf::Link& link, const fs::path& urdf_dir,
                              std::map<fs::path, TriangleMesh>* cache) {
  TriangleMesh out;
  for (size_t vi = 0; vi < link.visual_array.size(); ++vi) {
    const urdf::VisualSharedPtr& visual = link.visual_array[vi];
    if (visual == nullptr || visual->geometry == nullptr) continue;
    const std::string which = "visual " + std::to_string(vi);
    Eigen::Matrix4d t = PoseMatrix(visual->origin);
    const urdf::Geometry& g = *visual->geometry;
    switch (g.type) {
      case urdf::Geometry::MESH: {
        const auto& mesh = static_cast<const urdf::Mesh&>(g);
        const Vec3 s = {mesh.scale.x, mesh.scale.y, mesh.scale.z};
        for (double x : s) {
          if (!std::isfinite(x) || x == 0) {
            return InvalidData(which + ": mesh '" + mesh.filename + "': scale " +
                               std::to_string(s[0]) + " " + std::to_string(s[1]) + " " +
                               std::to_string(s[2]) + " has a zero or non-finite entry");
          }
        }
        Result<fs::path> path = ResolveMeshPath(mesh.filename, urdf_dir);
        if (!path.ok()) return path.status().WithContext(which);
        auto it = cache->find(*path);
        if (it == cache->end()) {
          Result<TriangleMesh> loaded = LoadMeshFile(*path);
          if (!loaded.ok()) {
            return loaded.status().WithContext(which + ": mesh '" + mesh.filename + "' (" +
                                               path->string() + ")");
          }
          it = cache->emplace(*path, std::move(loaded).value()).first;
        }
        t = t * Eigen::Vector4d(s[0], s[1], s[2], 1.0).asDiagonal();
        AppendTransformed(it->second, t, &out);
        break;
      }
      case urdf::Geometry::BOX: {
        const auto& box = static_cast<const urdf::Box&>(g);
        const Vec3 size = {box.dim.x, box.dim.y, box.dim.z};
        if (!PositiveFinite(size[0]) || !PositiveFinite(size[1]) || !PositiveFinite(size[2])) {
          return InvalidData(which + ": box size " + std::to_string(size[0]) + " " +
                             std::to_string(size[1]) + " " + std::to_string(size[2]) +
                             " must be positive");
        }
        AppendTransformed(Box(size), t, &out);
        break;
      }
      case urdf::Geometry::CYLINDER: {
        const auto& cyl = static_cast<const urdf::Cylinder&>(g);
        if (!PositiveFinite(cyl.radius) || !PositiveFinite(cyl.length)) {
          return InvalidData(which + ": cylinder radius " + std::to_string(cyl.radius) +
                             " and length " + std::to_string(cyl.length) + " must be positive");
        }
        AppendTransformed(Cylinder(cyl.radius, cyl.length), t, &out);
        break;
      }
      case urdf::Geometry::SPHERE: {
        const auto& sphere = static_cast<const urdf::Sphere&>(g);
        if (!PositiveFinite(sphere.radius)) {
          return InvalidData(which + ": sphere radius " + std::to_string(sphere.radius) +
                             " must be positive");
        }
        AppendTransformed(Sphere(sphere.radius), t, &out);
        break;
      }
      default:
        return InvalidData(which + ": unknown geometry type " + std::to_string(g.type));
    }
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Kinematics

std::vector<urdf::JointSharedPtr> ChildJointsByName(const urdf::Link& link) {
  std::vector<urdf::JointSharedPtr> joints = link.child_joints;
  std::sort(joints.begin(), joints.end(),
            [](const urdf::JointSharedPtr& a, const urdf::JointSharedPtr& b) {
              return a->name < b->name;
            });
  return joints;
}

bool Movable(const urdf::Joint& j) {
  return j.type == urdf::Joint::REVOLUTE || j.type == urdf::Joint::CONTINUOUS ||
         j.type == urdf::Joint::PRISMATIC;
}

std::string NamesOf(const std::vector<Node>& nodes, size_t max_names) {
  std::vector<std::string> names;
  for (const Node& n : nodes) names.push_back(n.link);
  std::sort(names.begin(), names.end());
  std::string out;
  for (size_t i = 0; i < names.size() && i < max_names; ++i) {
    if (i > 0) out += ", ";
    out += "'" + names[i] + "'";
  }
  if (names.size() > max_names) out += ", ...";
  return out + " (" + std::to_string(names.size()) + " links)";
}

// Builds nodes, joint_names, limits and the mimic links, from the urdfdom model and the KDL tree.
Status BuildKinematics(const urdf::ModelInterface& model, const KDL::Tree& tree, ModelData* impl) {
  const urdf::LinkConstSharedPtr base = model.getLink(impl->base_link);
  if (base == nullptr) {
    return InvalidData("base link '" + impl->base_link +
                       "' not in the URDF; links: " + SomeLinkNames(model));
  }
  constexpr double kInf = std::numeric_limits<double>::infinity();
  std::map<std::string, int> joint_index;    // independent joint name -> index into q
  std::map<std::string, int> node_of_joint;  // every joint below base -> its child node
  std::vector<urdf::JointConstSharedPtr> joint_of_node;
  impl->nodes.push_back(Node{impl->base_link, -1, KDL::Segment(), -1, 1.0, 0.0, false});
  joint_of_node.push_back(nullptr);
  std::function<Status(const urdf::Link&, int)> visit = [&](const urdf::Link& link,
                                                            int parent) -> Status {
    for (const urdf::JointSharedPtr& joint : ChildJointsByName(link)) {
      if (joint->type == urdf::Joint::FLOATING || joint->type == urdf::Joint::PLANAR ||
          joint->type == urdf::Joint::UNKNOWN) {
        return InvalidData("joint '" + joint->name + "' below base link '" + impl->base_link +
                           "' is " + JointTypeName(joint->type) +
                           "; only revolute, continuous, prismatic and fixed joints are supported");
      }
      const auto seg = tree.getSegment(joint->child_link_name);
      if (seg == tree.getSegments().end()) {
        return Internal("link '" + joint->child_link_name + "' is not in kdl_parser's tree");
      }
      Node node;
      node.link = joint->child_link_name;
      node.parent = parent;
      node.segment = GetTreeElementSegment(seg->second);
      if (Movable(*joint) && joint->mimic == nullptr) {
        node.q_index = static_cast<int>(impl->joint_names.size());
        joint_index[joint->name] = node.q_index;
        impl->joint_names.push_back(joint->name);
        if (joint->type != urdf::Joint::CONTINUOUS && joint->limits != nullptr) {
          impl->limits.emplace_back(joint->limits->lower, joint->limits->upper);
        } else {
          impl->limits.emplace_back(-kInf, kInf);
        }
      }
      node.mimic = Movable(*joint) && joint->mimic != nullptr;
      const int index = static_cast<int>(impl->nodes.size());
      node_of_joint[joint->name] = index;
      impl->nodes.push_back(std::move(node));
      joint_of_node.push_back(joint);
      const urdf::LinkConstSharedPtr child = model.getLink(joint->child_link_name);
      if (child == nullptr) return Internal("urdfdom has no link '" + joint->child_link_name + "'");
      LASTCOT_RETURN_IF_ERROR(visit(*child, index));
    }
    return Status::Ok();
  };
  LASTCOT_RETURN_IF_ERROR(visit(*base, 0));

  // Mimic joints: follow the chain of masters to an independent joint, composing the affine maps.
  for (size_t i = 1; i < impl->nodes.size(); ++i) {
    Node& node = impl->nodes[i];
    if (!node.mimic) continue;
    double multiplier = 1.0, offset = 0.0;
    std::set<std::string> seen;
    urdf::JointConstSharedPtr j = joint_of_node[i];
    while (j->mimic != nullptr) {
      const std::string& master = j->mimic->joint_name;
      const std::string what = "mimic joint '" + joint_of_node[i]->name + "'";
      if (!seen.insert(j->name).second) {
        return InvalidData(what + ": the mimic joints form a cycle through '" + j->name + "'");
      }
      // value(j) = k * value(master) + o, and value(j) is already multiplier * value(j) + offset.
      offset += multiplier * j->mimic->offset;
      multiplier *= j->mimic->multiplier;
      const urdf::JointConstSharedPtr m = model.getJoint(master);
      if (m == nullptr)
        return InvalidData(what + " follows joint '" + master + "', which is not in the URDF");
      if (node_of_joint.find(master) == node_of_joint.end()) {
        return InvalidData(what + " follows joint '" + master +
                           "', which is not below base link '" + impl->base_link + "'");
      }
      if (!Movable(*m)) {
        return InvalidData(what + " follows joint '" + master + "', which is " +
                           JointTypeName(m->type));
      }
      j = m;
    }
    node.q_index = joint_index.at(j->name);
    node.multiplier = multiplier;
    node.offset = offset;
    if (!std::isfinite(multiplier) || !std::isfinite(offset)) {
      return InvalidData("mimic joint '" + joint_of_node[i]->name +
                         "': non-finite multiplier or offset");
    }
  }
  for (size_t i = 0; i < impl->nodes.size(); ++i)
    impl->node_of[impl->nodes[i].link] = static_cast<int>(i);
  return Status::Ok();
}

Status CheckQ(const ModelData& impl, std::span<const double> q) {
  if (q.size() != impl.joint_names.size()) {
    return InvalidArgument("robot model " + impl.source + ": got " + std::to_string(q.size()) +
                           " joint values, the model has " +
                           std::to_string(impl.joint_names.size()) + " independent joints");
  }
  for (size_t i = 0; i < q.size(); ++i) {
    if (!std::isfinite(q[i])) {
      return InvalidArgument("robot model " + impl.source + ": joint '" + impl.joint_names[i] +
                             "' (index " + std::to_string(i) + ") is not finite");
    }
  }
  return Status::Ok();
}

// base_from_link of every node whose `needed` flag is set (and of their ancestors). Products are
// taken from the base down, parent * segment, as KDL's ChainFkSolverPos_recursive does, so a
// chain's tip gets the bits KinematicChain::Forward gives it.
std::vector<KDL::Frame> NodeFrames(const ModelData& impl, std::span<const double> q,
                                   std::vector<bool> needed) {
  const size_t n = impl.nodes.size();
  for (size_t i = n; i-- > 1;) {
    if (needed[i]) needed[impl.nodes[i].parent] = true;
  }
  std::vector<KDL::Frame> frames(n, KDL::Frame::Identity());
  for (size_t i = 1; i < n; ++i) {
    if (!needed[i]) continue;
    const Node& node = impl.nodes[i];
    const double value = node.q_index < 0 ? 0.0 : node.multiplier * q[node.q_index] + node.offset;
    const KDL::Segment segment = node.segment;  // a private copy: see Node::segment
    frames[i] = frames[node.parent] * segment.pose(value);
  }
  return frames;
}

Mat4 ToMat4(const KDL::Frame& f) {
  Mat4 m{};
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) m[4 * r + c] = f.M(r, c);
    m[4 * r + 3] = f.p(r);
  }
  m[15] = 1.0;
  return m;
}

}  // namespace

RobotModel::RobotModel(std::shared_ptr<const Impl> impl) : impl_(std::move(impl)) {}

Result<RobotModel> RobotModel::FromUrdfFile(const std::string& path, const std::string& base_link) {
  Result<std::string> xml = urdf_internal::ReadUrdfFile(path);
  if (!xml.ok()) return xml.status().WithContext(path);
  Result<urdf::ModelInterfaceSharedPtr> model = urdf_internal::ParseUrdf(*xml, path);
  if (!model.ok()) return model.status();
  KDL::Tree tree;
  if (!kdl_parser::treeFromUrdfModel(**model, tree)) {
    return InvalidData(path + ": kdl_parser could not build a KDL tree from the URDF");
  }
  auto impl = std::make_shared<Impl>();
  impl->source = path;
  impl->base_link = base_link;
  if (Status s = BuildKinematics(**model, tree, impl.get()); !s.ok()) {
    return std::move(s).WithContext(path);
  }

  const fs::path urdf_dir = fs::absolute(fs::path(path)).parent_path();
  std::map<fs::path, TriangleMesh> cache;  // a mesh file used by several visuals is read once
  std::vector<std::pair<std::string, int>> by_name;
  for (size_t i = 0; i < impl->nodes.size(); ++i) {
    by_name.emplace_back(impl->nodes[i].link, static_cast<int>(i));
  }
  std::sort(by_name.begin(), by_name.end());
  for (const auto& [name, node] : by_name) {
    const urdf::LinkConstSharedPtr link = (*model)->getLink(name);
    Result<TriangleMesh> mesh = LinkMesh(*link, urdf_dir, &cache);
    if (!mesh.ok()) return mesh.status().WithContext(path + ": link '" + name + "'");
    if (mesh->triangles.empty()) continue;  // no <visual>
    impl->links.push_back(RobotLinkGeometry{name, std::move(mesh).value()});
    impl->link_nodes.push_back(node);
  }
  return RobotModel(std::move(impl));
}

const std::vector<std::string>& RobotModel::joint_names() const { return impl_->joint_names; }
const std::vector<std::pair<double, double>>& RobotModel::limits() const { return impl_->limits; }
const std::vector<RobotLinkGeometry>& RobotModel::links() const { return impl_->links; }
const std::string& RobotModel::base_link() const { return impl_->base_link; }
const std::string& RobotModel::source() const { return impl_->source; }

Result<std::vector<Mat4>> RobotModel::LinkPoses(std::span<const double> q) const {
  LASTCOT_RETURN_IF_ERROR(CheckQ(*impl_, q));
  std::vector<bool> needed(impl_->nodes.size(), false);
  for (int node : impl_->link_nodes) needed[node] = true;
  const std::vector<KDL::Frame> frames = NodeFrames(*impl_, q, std::move(needed));
  std::vector<Mat4> poses;
  poses.reserve(impl_->link_nodes.size());
  for (int node : impl_->link_nodes) poses.push_back(ToMat4(frames[node]));
  return poses;
}

Result<Mat4> RobotModel::LinkPose(std::span<const double> q, const std::string& link) const {
  const auto it = impl_->node_of.find(link);
  if (it == impl_->node_of.end()) {
    return NotFound("robot model " + impl_->source + ": no link '" + link +
                    "' at or below base link '" + impl_->base_link +
                    "'; links: " + NamesOf(impl_->nodes, 8));
  }
  LASTCOT_RETURN_IF_ERROR(CheckQ(*impl_, q));
  std::vector<bool> needed(impl_->nodes.size(), false);
  needed[it->second] = true;
  return ToMat4(NodeFrames(*impl_, q, std::move(needed))[it->second]);
}

// ---------------------------------------------------------------------------------------------
// Surface sampling

namespace {

// SplitMix64 (Steele, Lea, Flood 2014): a fixed algorithm, so the samples are the same with every
// compiler and standard library.
class SplitMix64 {
 public:
  explicit SplitMix64(uint64_t seed) : state_(seed) {}
  uint64_t Next() {
    uint64_t z = (state_ += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }
  // Uniform in [0, 1): the top 53 bits.
  double Uniform() { return static_cast<double>(Next() >> 11) * 0x1.0p-53; }

 private:
  uint64_t state_;
};

}  // namespace

SurfaceSamples SampleSurfaceWithNormals(const TriangleMesh& mesh, double spacing_m, uint64_t seed) {
  SurfaceSamples out;
  if (!std::isfinite(spacing_m) || spacing_m <= 0) return out;
  struct Face {
    Vec3 v0, e1, e2, normal;
  };
  std::vector<Face> faces;
  std::vector<double> cumulative;  // area up to and including faces[i]
  double total = 0;
  const int64_t nv = static_cast<int64_t>(mesh.vertices.size());
  for (const auto& t : mesh.triangles) {
    if (t[0] < 0 || t[1] < 0 || t[2] < 0 || t[0] >= nv || t[1] >= nv || t[2] >= nv) continue;
    const Vec3& a = mesh.vertices[t[0]];
    const Vec3& b = mesh.vertices[t[1]];
    const Vec3& c = mesh.vertices[t[2]];
    const Eigen::Vector3d e1(b[0] - a[0], b[1] - a[1], b[2] - a[2]);
    const Eigen::Vector3d e2(c[0] - a[0], c[1] - a[1], c[2] - a[2]);
    const Eigen::Vector3d cross = e1.cross(e2);
    const double twice_area = cross.norm();
    const double longest = std::max({e1.squaredNorm(), e2.squaredNorm(), (e2 - e1).squaredNorm()});
    // A sliver whose sine of angle is below ~1e-12 has a normal made of rounding noise.
    if (!std::isfinite(twice_area) || !(twice_area > 1e-12 * longest)) continue;
    const Eigen::Vector3d n = cross / twice_area;
    faces.push_back(Face{a, {e1[0], e1[1], e1[2]}, {e2[0], e2[1], e2[2]}, {n[0], n[1], n[2]}});
    total += 0.5 * twice_area;
    cumulative.push_back(total);
  }
  if (faces.empty()) return out;
  const double count = std::round(total / (spacing_m * spacing_m));
  if (!(count >= 1)) return out;
  const size_t n = static_cast<size_t>(count);
  out.points.reserve(n);
  out.normals.reserve(n);
  SplitMix64 rng(seed);
  size_t face = 0;
  for (size_t k = 0; k < n; ++k) {
    // Stratum k of the cumulative area; the targets increase with k, so the face index only
    // moves forward.
    const double target = (static_cast<double>(k) + rng.Uniform()) * (total / count);
    while (face + 1 < faces.size() && cumulative[face] <= target) ++face;
    const Face& f = faces[face];
    // Uniform in the triangle: sqrt(r1) picks the distance from v0's opposite edge (Osada et al.).
    const double s = std::sqrt(rng.Uniform());
    const double r2 = rng.Uniform();
    const double u = s * (1.0 - r2), w = s * r2;
    out.points.push_back({f.v0[0] + u * f.e1[0] + w * f.e2[0], f.v0[1] + u * f.e1[1] + w * f.e2[1],
                          f.v0[2] + u * f.e1[2] + w * f.e2[2]});
    out.normals.push_back(f.normal);
  }
  return out;
}

}  // namespace lastcot
