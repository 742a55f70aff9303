// A robot's visual geometry and its forward kinematics, read from a URDF: the model that camera
// calibration registers depth against (stages/calibrate). Every link's visual meshes are loaded
// once, in the link's own frame; LinkPoses() then places them for a joint configuration.
//
// Pieces: urdfdom parses the URDF, kdl_parser turns it into a KDL::Tree, and each link's pose is
// the product of KDL segment poses from base_link down (the same KDL arithmetic as
// KinematicChain::Forward in kinematics.h, so the two agree to the last bit on a chain). assimp
// reads the mesh files (Collada, STL, OBJ, PLY, ... anything assimp reads).
//
// Conventions:
// - Poses are `base_from_link` (row-major Mat4, pipeline/episode.h): they map a point in the link's
//   frame to base_link's frame. Lengths are metres, joint values radians or metres.
// - Joint order (joint_names()): depth-first from base_link; a link's child joints are visited in
//   the order of their joint names (std::string <). For the Panda that is panda_joint1..7,
//   panda_finger_joint1; for the wx250s waist, shoulder, elbow, forearm_roll, wrist_angle,
//   wrist_rotate, gripper, left_finger.
// - Mimic joints (<mimic joint="m" multiplier="k" offset="o"/>) are not in joint_names(); their
//   value is k * value(m) + o, following mimic chains.
// - Mesh files: a relative filename is relative to the URDF's folder; `file:///abs/path` is that
//   absolute path (a relative `file://rel` is again relative to the URDF's folder); for
//   `package://NAME/rest` the URDF's folder and each of its parents D is tried in turn and the
//   first existing D/NAME/rest is used (a ROS workspace's src/NAME/..., or NAME/ beside the URDF's
//   package). No ROS installation is consulted. Other URI schemes are errors.
// - Collada: assimp's node transforms and the <unit meter=...> scale are applied; the <up_axis> is
//   NOT (AI_CONFIG_IMPORT_COLLADA_IGNORE_UP_DIRECTION), as rviz, MoveIt and the franka/interbotix
//   meshes expect: the mesh's coordinates are the link's. The URDF <mesh scale> is applied, and a
//   mirroring scale (negative determinant) reverses the triangles' winding so that a closed mesh
//   stays outward-facing.
// - Primitives are tessellated: <box> exactly (12 triangles), <cylinder> (along z, centred) with
//   kCylinderSegments sides, <sphere> as an icosphere of kSphereSubdivisions levels.
// - Only links at or below base_link are modelled; the URDF above it is ignored.
//
// Usage:
//   LASTCOT_ASSIGN_OR_RETURN(RobotModel panda,
//                            RobotModel::FromUrdfFile("robots/panda/panda.urdf", "panda_link0"));
//   std::vector<double> q(panda.joint_names().size(), 0.0);
//   LASTCOT_ASSIGN_OR_RETURN(std::vector<Mat4> poses, panda.LinkPoses(q));
//   for (size_t i = 0; i < panda.links().size(); ++i) {
//     SurfaceSamples s = SampleSurfaceWithNormals(panda.links()[i].mesh, 0.005, /*seed=*/1);
//     // s.points / s.normals are in panda.links()[i].link's frame; poses[i] maps them to the base.
//   }
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "pipeline/episode.h"  // Mat4
#include "pipeline/status.h"

namespace lastcot {

struct TriangleMesh {
  std::vector<std::array<double, 3>> vertices;    // metres
  std::vector<std::array<int32_t, 3>> triangles;  // indices into vertices
};

struct RobotLinkGeometry {
  std::string link;   // URDF link name
  TriangleMesh mesh;  // in the LINK frame: every <visual> of the link merged, its <origin> and mesh
                      // <scale> applied; assimp node transforms applied, Collada up-axis NOT
                      // applied (AI_CONFIG_IMPORT_COLLADA_IGNORE_UP_DIRECTION, as ROS tools do)
};

// An immutable robot model. Cheap to copy (copies share the meshes and the KDL segments); every
// const method, LinkPoses() and LinkPose() included, is safe to call concurrently on one object.
class RobotModel {
 public:
  // Sides of a tessellated <cylinder>: the polygon's largest distance from the true surface is
  // r * (1 - cos(pi / 64)) = 0.0012 r (0.06 mm for r = 5 cm).
  static constexpr int kCylinderSegments = 64;
  // Subdivisions of the icosahedron for a <sphere>: 20 * 4^4 = 5120 triangles, whose largest
  // distance from the true sphere (at the triangles' centroids) is 0.00114 r.
  static constexpr int kSphereSubdivisions = 4;

  // Parses the URDF with urdfdom, builds the KDL tree (kdl_parser, as formats/urdf/kinematics.cc),
  // loads every visual mesh with assimp (paths relative to the URDF's folder; package:// and
  // file:// handled: file:// absolute; package://X/rest -> search the URDF folder and its parents
  // for X/rest, else a clear error), plus box/cylinder/sphere primitives tessellated.
  // Only links at or below base_link. Errors name the URDF file and the link / mesh file:
  // NotFound if the URDF or a mesh file is missing (the message gives the filename as written,
  // the path(s) tried and the link); InvalidData if the URDF is not XML / not a URDF / rejected by
  // urdfdom, base_link is not in it (some link names are listed), a joint at or below base_link is
  // floating or planar, a mimic joint's master is missing, not below base_link, fixed or part of a
  // mimic cycle, a mesh URI has an unsupported scheme, a primitive has a non-positive or
  // non-finite size, assimp cannot read a mesh, or a mesh has no triangles.
  static Result<RobotModel> FromUrdfFile(const std::string& path, const std::string& base_link);

  // Independent movable joints (revolute/continuous/prismatic, NOT mimic joints) below base_link,
  // in the order documented at the top of this file (depth-first, siblings by joint name).
  const std::vector<std::string>& joint_names() const;
  // (lower, upper) per joint_names() entry, from the URDF <limit>; continuous joints (and joints
  // whose URDF gives no limit) get (-inf, +inf). LinkPoses() never clamps.
  const std::vector<std::pair<double, double>>& limits() const;  // per joint_names() entry
  // Links with visual geometry, in a deterministic order (sorted by link name).
  const std::vector<RobotLinkGeometry>& links() const;
  const std::string& base_link() const;
  // The URDF's path as given to FromUrdfFile (error messages start with it).
  const std::string& source() const;

  // base_from_link for every links() entry at joint values q (joint_names() order). Mimic joints
  // follow their master: value = multiplier * master + offset. InvalidArgument on size mismatch or
  // non-finite q (naming the joint). Thread-safe (const).
  Result<std::vector<Mat4>> LinkPoses(std::span<const double> q) const;
  // base_from_link for any link below base_link (including links without geometry, e.g. a
  // flange or TCP). NotFound naming the link (and a few known names) if absent.
  Result<Mat4> LinkPose(std::span<const double> q, const std::string& link) const;

 private:
  struct Impl;
  explicit RobotModel(std::shared_ptr<const Impl> impl);
  std::shared_ptr<const Impl> impl_;
};

// Area-weighted deterministic surface samples with the (unit) face normal of the triangle each
// lies on, roughly one per `spacing_m`^2 of area (at least one per triangle of non-zero area is NOT
// required). Same seed -> same samples on every machine (use a fixed-algorithm RNG, e.g.
// splitmix64, not std::uniform_real_distribution, whose output is implementation-defined).
//
// Exactly round(area / spacing_m^2) samples, stratified along the triangles' cumulative area (the
// k-th sample falls in the k-th of N equal slices of area, at a random place in it), so that no
// region is left bare by chance as it can be with independent draws; within its triangle a sample
// is uniform. Samples come in triangle order. Degenerate triangles (zero area, or so thin that
// their normal is numerically undefined) and triangles whose indices are out of range get none.
// Normals are (v1 - v0) x (v2 - v0) normalised: outward when the winding is counter-clockwise seen
// from outside. spacing_m must be positive and finite (else no samples); the caller bounds the
// count (an area of 1 m^2 at 1 mm spacing is a million samples).
struct SurfaceSamples {
  std::vector<std::array<double, 3>> points, normals;
};
SurfaceSamples SampleSurfaceWithNormals(const TriangleMesh& mesh, double spacing_m, uint64_t seed);

}  // namespace lastcot
