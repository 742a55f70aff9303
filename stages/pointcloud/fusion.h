// Multi-view fusion through an OctoMap occupancy map (octomap::ColorOcTree).
//
// Each view is inserted with ColorOcTree::insertPointCloud from its own sensor origin: every voxel
// a ray passes through gets a "miss" (free-space) update and the voxel of its end point a "hit".
// Within one view, a voxel that is both hit and passed through counts as hit (OctoMap's rule).
// Across views the log-odds add up, so free space seen by one camera lowers voxels that another
// camera reported, which is what removes flying pixels at depth edges (mixed pixels floating in
// front of or behind an edge, in space that another view sees through).
// Free-space updates are limited to the box of all input points plus one voxel (OctoMap's BBX
// limit; see limit_to_points_box): the output is the same, the free space near the cameras is
// skipped. The output is the centres of the voxels that are occupied after all views, each with the mean
// colour of the input points that fell into it, sorted by OctoMap key (x key, then y, then z), so
// the same input gives the same bytes.
//
// Occupancy arithmetic with OctoMap's defaults (hit 0.7 -> log-odds +0.847, miss 0.4 -> -0.405,
// occupied iff log-odds >= logit(occupancy_threshold) = 0): a voxel hit once needs at least three
// miss updates, i.e. three other views whose rays pass through it, before it reads free. A rig with
// two cameras that wants one view to carve the other's flying pixels needs
// prob_miss < 1 - prob_hit (e.g. hit 0.7, miss 0.2: +0.847 - 1.386 < 0). Recipes set both; the
// manifest records them (ToJson).
//
// Usage:
//   FusionOptions opt;  // or LASTCOT_ASSIGN_OR_RETURN(opt, FusionOptions::FromJson(recipe["fusion"]))
//   std::vector<ViewCloud> views = {{{cx, cy, cz}, xyz_world, rgb}, ...};
//   LASTCOT_ASSIGN_OR_RETURN(FusedCloud fused, FuseViews(views, opt));
//   // fused.xyz_world[3 * i + c], fused.rgb[3 * i + c], fused.counts.points_removed
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include <nlohmann/json.hpp>

#include "pipeline/status.h"

namespace lastcot::pointcloud {

struct FusionOptions {
  double resolution_m = 0.005;  // voxel edge (OctoMap's key range is 65,536 voxels per axis)
  // OctoMap's defaults (OccupancyOcTreeBase): hit 0.7, miss 0.4, clamping 0.1192 / 0.971.
  double prob_hit = 0.7;     // in (0.5, 1)
  double prob_miss = 0.4;    // in (0, 0.5)
  double clamping_min = 0.1192;
  double clamping_max = 0.971;  // 0 < clamping_min < occupancy_threshold <= clamping_max < 1
  double occupancy_threshold = 0.5;  // occupied iff probability >= this (OctoMap's rule)
  // Rays longer than this are cut there and give no hit (OctoMap maxrange); 0 = no limit.
  double max_range_m = 0.0;
  // OctoMap's insertPointCloud `discretize`: cast one ray per end-point voxel (to its centre)
  // instead of one per point; faster on dense clouds, same hits. OctoMap's default: false.
  bool discretize = false;
  // Free-space updates only inside the axis-aligned box of all input points (OctoMap's BBX limit,
  // set to that box). Only voxels holding input points can be output and they all lie in the box,
  // so the output is the same as without the limit; the map just skips the free space between the
  // cameras and the workspace (several times faster). Not applied when max_range_m > 0 (OctoMap's
  // BBX mode does not cut over-long rays). Default true.
  bool limit_to_points_box = true;

  // Keys: the field names above. Missing keys keep their defaults; unknown keys are
  // kInvalidArgument naming them; values are validated.
  static Result<FusionOptions> FromJson(const nlohmann::json& j);
  nlohmann::json ToJson() const;  // every field
  Status Validate() const;
};

struct ViewCloud {
  std::array<double, 3> origin_world{};  // sensor (camera centre) in the world frame
  std::vector<float> xyz_world;          // 3 per point; non-finite points are skipped and counted
  std::vector<uint8_t> rgb;              // 3 per point, or empty for no colour (all views alike)
};

struct FusionCounts {
  int64_t points_in = 0;            // all points of all views
  int64_t points_nonfinite = 0;     // skipped: NaN / inf coordinate (invalid depth)
  int64_t points_out_of_range = 0;  // skipped: outside OctoMap's key range at this resolution
  int64_t points_inserted = 0;      // points_in - the two above
  int64_t points_kept = 0;          // inserted points whose voxel is occupied at the end
  int64_t points_removed = 0;       // inserted points whose voxel is free or unknown at the end
  int64_t voxels_out = 0;           // occupied voxels = output points

  nlohmann::json ToJson() const;
};

struct FusedCloud {
  std::vector<float> xyz_world;  // 3 per voxel: voxel centres, sorted by OctoMap key
  std::vector<uint8_t> rgb;      // 3 per voxel (rounded mean of its points); empty without colour
  FusionCounts counts;                // totals
  std::vector<FusionCounts> per_view; // same fields per input view (voxels_out: voxels it kept)
};

// Errors: invalid options; no views; xyz size not a multiple of 3; rgb size not equal to xyz
// size; some views with colour and some without; non-finite or out-of-range sensor origin.
// A fusion that leaves no occupied voxel is not an error: voxels_out = 0, the caller decides.
Result<FusedCloud> FuseViews(const std::vector<ViewCloud>& views, const FusionOptions& options);

}  // namespace lastcot::pointcloud
