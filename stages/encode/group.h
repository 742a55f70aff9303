// Uni3D's point grouping, in C++: farthest-point centres and k-nearest-neighbour groups, the
// input of the TorchScript group encoder (tools/export_encoders.py; Uni3D models/point_encoder.py
// Group + Encoder, which LaST0 runs on the point-cloud stage's 1,024 sampled points).
//
// The arithmetic is pinned so that the Python reference (export_encoders.py --tiny-random) picks
// the same points: float32 squared distances ((dx*dx + dy*dy) + dz*dz, dx = x_j - x_c, no fused
// multiply-add), FPS from a fixed start index 0 (LaST0 starts at random: a fixed start makes the
// latent a function of the cloud; it is recorded), ties to the lowest index; each group is its
// centre's K nearest points ordered by (distance, index). Uni3D's own kNN uses
// |a|^2 + |b|^2 - 2ab, which can break near-ties differently; the group encoder max-pools over the
// group, so only which points are chosen matters, not their order.
//
//   LASTCOT_ASSIGN_OR_RETURN(Groups g, GroupCloud(xyz, rgb, mask, 1024, {}));
//   // g.features: 512 x 64 x 3 floats (point - centre), g.centers: 512 x 3
#pragma once

#include <cstdint>
#include <vector>

#include "pipeline/status.h"

namespace lastcot::encode {

struct GroupOptions {
  int num_group = 512;   // G: Uni3D-B's and LaST0's value
  int group_size = 64;   // K: Uni3D's scripts' value (its code default is 32)
  // Append rgb / 255 to each point's offset (Uni3D's 6-channel input); LaST0 uses xyz only.
  bool rgb = false;
  // Uni3D's pc_normalize before grouping: centre on the mean of the valid points and divide by the
  // largest distance from it (computed in float64); LaST0 feeds raw coordinates.
  bool normalize = false;
  Status Validate() const;
};

struct Groups {
  int num_group = 0, group_size = 0, channels = 0;
  std::vector<float> features;       // G x K x C: (point - centre)[, rgb / 255]
  std::vector<float> centers;        // G x 3 (normalised coordinates when normalize)
  std::vector<int32_t> center_index; // G indices into the valid points, FPS order
};

// xyz: n x 3 float32 (finite); rgb: n x 3 uint8, needed only with options.rgb; mask: n uint8
// (1 = real point) or null for all real. Only real points are grouped; fewer real points than
// num_group (or than group_size) is an error, never a padded or zero group.
Result<Groups> GroupCloud(const float* xyz, const uint8_t* rgb, const uint8_t* mask, int64_t n,
                          const GroupOptions& options);

}  // namespace lastcot::encode
