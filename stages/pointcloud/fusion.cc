#include "stages/pointcloud/fusion.h"

#include <algorithm>
#include <cmath>
#include <string>
#include <unordered_map>
#include <unordered_set>

#include <octomap/ColorOcTree.h>
#include <octomap/OcTreeKey.h>
#include <octomap/Pointcloud.h>

namespace lastcot::pointcloud {
namespace {

const char* const kKeys[] = {"resolution_m", "prob_hit",           "prob_miss",  "clamping_min",
                             "clamping_max", "occupancy_threshold", "max_range_m", "discretize", "limit_to_points_box"};

bool KeyLess(const octomap::OcTreeKey& a, const octomap::OcTreeKey& b) {
  if (a[0] != b[0]) return a[0] < b[0];
  if (a[1] != b[1]) return a[1] < b[1];
  return a[2] < b[2];
}

std::string Num(double x) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%g", x);
  return buf;
}

}  // namespace

Status FusionOptions::Validate() const {
  auto bad = [](const std::string& m) { return InvalidArgument("fusion options: " + m); };
  if (!(std::isfinite(resolution_m) && resolution_m > 0)) {
    return bad("resolution_m must be a positive number, got " + Num(resolution_m));
  }
  if (!(prob_hit > 0.5 && prob_hit < 1.0)) return bad("prob_hit must be in (0.5, 1), got " + Num(prob_hit));
  if (!(prob_miss > 0.0 && prob_miss < 0.5)) {
    return bad("prob_miss must be in (0, 0.5), got " + Num(prob_miss));
  }
  if (!(occupancy_threshold > 0.0 && occupancy_threshold < 1.0)) {
    return bad("occupancy_threshold must be in (0, 1), got " + Num(occupancy_threshold));
  }
  if (!(clamping_min > 0.0 && clamping_min < occupancy_threshold && occupancy_threshold <= clamping_max &&
        clamping_max < 1.0)) {
    return bad("need 0 < clamping_min < occupancy_threshold <= clamping_max < 1, got " + Num(clamping_min) +
               ", " + Num(occupancy_threshold) + ", " + Num(clamping_max));
  }
  if (!(std::isfinite(max_range_m) && max_range_m >= 0)) {
    return bad("max_range_m must be >= 0 (0 = no limit), got " + Num(max_range_m));
  }
  return Status::Ok();
}

Result<FusionOptions> FusionOptions::FromJson(const nlohmann::json& j) {
  FusionOptions o;
  if (j.is_null()) return o;
  if (!j.is_object()) return InvalidArgument("fusion options: expected an object");
  std::string unknown;
  for (auto it = j.begin(); it != j.end(); ++it) {
    const std::string& k = it.key();
    if (k == "discretize" || k == "limit_to_points_box") {
      if (!it->is_boolean()) return InvalidArgument("fusion options: \"" + k + "\" must be a bool");
      (k == "discretize" ? o.discretize : o.limit_to_points_box) = it->get<bool>();
      continue;
    }
    double* field = k == "resolution_m"          ? &o.resolution_m
                    : k == "prob_hit"            ? &o.prob_hit
                    : k == "prob_miss"           ? &o.prob_miss
                    : k == "clamping_min"        ? &o.clamping_min
                    : k == "clamping_max"        ? &o.clamping_max
                    : k == "occupancy_threshold" ? &o.occupancy_threshold
                    : k == "max_range_m"         ? &o.max_range_m
                                                 : nullptr;
    if (field == nullptr) {
      unknown += (unknown.empty() ? "" : ", ") + k;
      continue;
    }
    if (!it->is_number()) return InvalidArgument("fusion options: \"" + k + "\" must be a number");
    *field = it->get<double>();
  }
  if (!unknown.empty()) {
    std::string known;
    for (const char* k : kKeys) known += (known.empty() ? "" : ", ") + std::string(k);
    return InvalidArgument("fusion options: unknown key(s): " + unknown + " (known: " + known + ")");
  }
  LASTCOT_RETURN_IF_ERROR(o.Validate());
  return o;
}

nlohmann::json FusionOptions::ToJson() const {
  nlohmann::json j;
  j["resolution_m"] = resolution_m;
  j["prob_hit"] = prob_hit;
  j["prob_miss"] = prob_miss;
  j["clamping_min"] = clamping_min;
  j["clamping_max"] = clamping_max;
  j["occupancy_threshold"] = occupancy_threshold;
  j["max_range_m"] = max_range_m;
  j["discretize"] = discretize;
  j["limit_to_points_box"] = limit_to_points_box;
  return j;
}

nlohmann::json FusionCounts::ToJson() const {
  nlohmann::json j;
  j["points_in"] = points_in;
  j["points_nonfinite"] = points_nonfinite;
  j["points_out_of_range"] = points_out_of_range;
  j["points_inserted"] = points_inserted;
  j["points_kept"] = points_kept;
  j["points_removed"] = points_removed;
  j["voxels_out"] = voxels_out;
  return j;
}

Result<FusedCloud> FuseViews(const std::vector<ViewCloud>& views, const FusionOptions& options) {
  LASTCOT_RETURN_IF_ERROR(options.Validate());
  if (views.empty()) return InvalidArgument("fusion: no views");
  bool colour = false;
  for (const ViewCloud& v : views) colour = colour || !v.rgb.empty();
  for (size_t v = 0; v < views.size(); ++v) {
    const std::string where = "fusion: view " + std::to_string(v);
    if (views[v].xyz_world.size() % 3 != 0) {
      return InvalidArgument(where + ": xyz_world size " + std::to_string(views[v].xyz_world.size()) +
                             " is not a multiple of 3");
    }
    if (views[v].xyz_world.empty()) continue;
    if (colour && views[v].rgb.size() != views[v].xyz_world.size()) {
      return InvalidArgument(where + ": rgb size " + std::to_string(views[v].rgb.size()) +
                             " differs from xyz_world size " + std::to_string(views[v].xyz_world.size()) +
                             (views[v].rgb.empty() ? " (colour must be given for all views or none)" : ""));
    }
  }

  octomap::ColorOcTree tree(options.resolution_m);
  tree.setProbHit(options.prob_hit);
  tree.setProbMiss(options.prob_miss);
  tree.setClampingThresMin(options.clamping_min);
  tree.setClampingThresMax(options.clamping_max);
  tree.setOccupancyThres(options.occupancy_threshold);
  const double max_range = options.max_range_m > 0 ? options.max_range_m : -1.0;

  struct Acc {
    uint64_t r = 0, g = 0, b = 0, n = 0;
  };
  std::unordered_map<octomap::OcTreeKey, Acc, octomap::OcTreeKey::KeyHash> acc;
  std::vector<std::vector<octomap::OcTreeKey>> view_keys(views.size());
  FusedCloud out;
  out.per_view.resize(views.size());

  std::vector<octomap::Pointcloud> clouds(views.size());
  std::vector<octomap::point3d> origins(views.size());
  float lo[3] = {INFINITY, INFINITY, INFINITY}, hi[3] = {-INFINITY, -INFINITY, -INFINITY};
  for (size_t v = 0; v < views.size(); ++v) {
    const ViewCloud& view = views[v];
    const auto& o = view.origin_world;
    octomap::OcTreeKey key;
    origins[v] = octomap::point3d(static_cast<float>(o[0]), static_cast<float>(o[1]), static_cast<float>(o[2]));
    if (!std::isfinite(o[0]) || !std::isfinite(o[1]) || !std::isfinite(o[2]) ||
        !tree.coordToKeyChecked(origins[v], key)) {
      return InvalidArgument("fusion: view " + std::to_string(v) + ": sensor origin (" + Num(o[0]) + ", " +
                             Num(o[1]) + ", " + Num(o[2]) + ") is not finite or outside the map's range");
    }
    FusionCounts& c = out.per_view[v];
    const size_t n = view.xyz_world.size() / 3;
    c.points_in = static_cast<int64_t>(n);
    octomap::Pointcloud& cloud = clouds[v];
    cloud.reserve(n);
    view_keys[v].reserve(n);
    for (size_t i = 0; i < n; ++i) {
      const float* p = &view.xyz_world[3 * i];
      if (!std::isfinite(p[0]) || !std::isfinite(p[1]) || !std::isfinite(p[2])) {
        ++c.points_nonfinite;
        continue;
      }
      const octomap::point3d q(p[0], p[1], p[2]);
      if (!tree.coordToKeyChecked(q, key)) {
        ++c.points_out_of_range;
        continue;
      }
      cloud.push_back(q);
      view_keys[v].push_back(key);
      for (int k = 0; k < 3; ++k) {
        lo[k] = std::min(lo[k], p[k]);
        hi[k] = std::max(hi[k], p[k]);
      }
      Acc& a = acc[key];
      if (colour) {
        a.r += view.rgb[3 * i];
        a.g += view.rgb[3 * i + 1];
        a.b += view.rgb[3 * i + 2];
      }
      ++a.n;
    }
    c.points_inserted = static_cast<int64_t>(cloud.size());
  }
  // Only end-point voxels can be output, and they all lie in the box of the points: free-space
  // updates outside it change nothing we return. OctoMap's BBX limit skips them (same output).
  // Its BBX branch does not cut over-long rays at maxrange, so it is used only without one.
  if (options.limit_to_points_box && max_range < 0 && !acc.empty()) {
    // One voxel of margin: with `discretize` the end points become voxel centres, which may lie
    // just outside the points' own box.
    const float m = static_cast<float>(options.resolution_m);
    octomap::point3d bmin(lo[0] - m, lo[1] - m, lo[2] - m), bmax(hi[0] + m, hi[1] + m, hi[2] + m);
    tree.setBBXMin(bmin);
    tree.setBBXMax(bmax);
    tree.useBBXLimit(true);
  }
  for (size_t v = 0; v < views.size(); ++v) {
    // lazy_eval: inner nodes are updated once after all views (no pruning in between).
    tree.insertPointCloud(clouds[v], origins[v], max_range, /*lazy_eval=*/true, options.discretize);
  }
  // ColorOcTree::updateInnerOccupancy dereferences the root: skip it for an empty map.
  if (tree.getRoot() != nullptr) tree.updateInnerOccupancy();

  // Occupied voxels can only be end-point voxels, so looking up the accumulated keys finds them all.
  std::unordered_set<octomap::OcTreeKey, octomap::OcTreeKey::KeyHash> occupied;
  std::vector<octomap::OcTreeKey> keys;
  for (const auto& [key, a] : acc) {
    const octomap::ColorOcTreeNode* node = tree.search(key);
    if (node != nullptr && tree.isNodeOccupied(node)) {
      occupied.insert(key);
      keys.push_back(key);
    }
  }
  std::sort(keys.begin(), keys.end(), KeyLess);

  out.xyz_world.reserve(3 * keys.size());
  if (colour) out.rgb.reserve(3 * keys.size());
  for (const auto& key : keys) {
    const octomap::point3d p = tree.keyToCoord(key);
    out.xyz_world.insert(out.xyz_world.end(), {p.x(), p.y(), p.z()});
    if (colour) {
      const Acc& a = acc.at(key);
      const auto mean = [&](uint64_t s) { return static_cast<uint8_t>((s + a.n / 2) / a.n); };
      const uint8_t r = mean(a.r), g = mean(a.g), b = mean(a.b);
      out.rgb.insert(out.rgb.end(), {r, g, b});
      tree.setNodeColor(key, r, g, b);
    }
  }

  for (size_t v = 0; v < views.size(); ++v) {
    FusionCounts& c = out.per_view[v];
    std::unordered_set<octomap::OcTreeKey, octomap::OcTreeKey::KeyHash> kept_voxels;
    for (const auto& key : view_keys[v]) {
      if (occupied.count(key)) {
        ++c.points_kept;
        kept_voxels.insert(key);
      }
    }
    c.points_removed = c.points_inserted - c.points_kept;
    c.voxels_out = static_cast<int64_t>(kept_voxels.size());
    out.counts.points_in += c.points_in;
    out.counts.points_nonfinite += c.points_nonfinite;
    out.counts.points_out_of_range += c.points_out_of_range;
    out.counts.points_inserted += c.points_inserted;
    out.counts.points_kept += c.points_kept;
    out.counts.points_removed += c.points_removed;
  }
  out.counts.voxels_out = static_cast<int64_t>(keys.size());
  return out;
}

}  // namespace lastcot::pointcloud
