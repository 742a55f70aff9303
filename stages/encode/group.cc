#include "stages/encode/group.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <string>

namespace lastcot::encode {
namespace {

// Squared distance in float32, evaluated exactly as the Python reference does (the file is built
// with -ffp-contract=off so no multiply-add is fused).
inline float Dist2(const float* a, const float* b) {
  const float dx = a[0] - b[0], dy = a[1] - b[1], dz = a[2] - b[2];
  return (dx * dx + dy * dy) + dz * dz;
}

}  // namespace

Status GroupOptions::Validate() const {
  if (num_group < 1) return InvalidArgument("geometric.num_group must be >= 1");
  if (group_size < 1) return InvalidArgument("geometric.group_size must be >= 1");
  return Status::Ok();
}

Result<Groups> GroupCloud(const float* xyz, const uint8_t* rgb, const uint8_t* mask, int64_t n,
                          const GroupOptions& o) {
  LASTCOT_RETURN_IF_ERROR(o.Validate());
  if (o.rgb && rgb == nullptr) return InvalidArgument("geometric input xyz_rgb needs colours");
  // The real points, in cloud order.
  std::vector<float> p;
  std::vector<uint8_t> c;
  p.reserve(static_cast<size_t>(n) * 3);
  for (int64_t i = 0; i < n; ++i) {
    if (mask != nullptr && mask[i] == 0) continue;
    for (int k = 0; k < 3; ++k) {
      if (!std::isfinite(xyz[3 * i + k])) {
        return InvalidData("point " + std::to_string(i) + " has a non-finite coordinate");
      }
      p.push_back(xyz[3 * i + k]);
      if (o.rgb) c.push_back(rgb[3 * i + k]);
    }
  }
  const int64_t m = static_cast<int64_t>(p.size() / 3);
  if (m < o.num_group || m < o.group_size) {
    return InvalidData("the cloud has " + std::to_string(m) + " valid points, fewer than " +
                       std::to_string(std::max(o.num_group, o.group_size)) +
                       " (num_group " + std::to_string(o.num_group) + ", group_size " +
                       std::to_string(o.group_size) + ")");
  }
  if (o.normalize) {
    double mean[3] = {0, 0, 0};
    for (int64_t i = 0; i < m; ++i)
      for (int k = 0; k < 3; ++k) mean[k] += p[3 * i + k];
    for (double& v : mean) v /= static_cast<double>(m);
    double scale = 0;
    for (int64_t i = 0; i < m; ++i) {
      double s = 0;
      for (int k = 0; k < 3; ++k) s += (p[3 * i + k] - mean[k]) * (p[3 * i + k] - mean[k]);
      scale = std::max(scale, std::sqrt(s));
    }
    if (scale <= 0) return InvalidData("the cloud's points all coincide: cannot normalise");
    for (int64_t i = 0; i < m; ++i)
      for (int k = 0; k < 3; ++k) p[3 * i + k] = static_cast<float>((p[3 * i + k] - mean[k]) / scale);
  }

  Groups g;
  g.num_group = o.num_group;
  g.group_size = o.group_size;
  g.channels = o.rgb ? 6 : 3;
  // Farthest point sampling from index 0.
  std::vector<float> dist(m, std::numeric_limits<float>::infinity());
  g.center_index.resize(o.num_group);
  int64_t last = 0;
  for (int s = 0; s < o.num_group; ++s) {
    g.center_index[s] = static_cast<int32_t>(last);
    if (s + 1 == o.num_group) break;
    const float* q = &p[3 * last];
    int64_t best = 0;
    float best_d = -1.0f;
    for (int64_t j = 0; j < m; ++j) {
      const float d = std::min(dist[j], Dist2(&p[3 * j], q));
      dist[j] = d;
      if (d > best_d) {  // strict: ties keep the lowest index
        best_d = d;
        best = j;
      }
    }
    last = best;
  }
  // k nearest neighbours of each centre, ordered by (distance, index).
  g.centers.resize(static_cast<size_t>(o.num_group) * 3);
  g.features.resize(static_cast<size_t>(o.num_group) * o.group_size * g.channels);
  std::vector<std::pair<float, int32_t>> d(m);
  for (int s = 0; s < o.num_group; ++s) {
    const float* ctr = &p[3 * static_cast<int64_t>(g.center_index[s])];
    for (int k = 0; k < 3; ++k) g.centers[3 * s + k] = ctr[k];
    for (int64_t j = 0; j < m; ++j) d[j] = {Dist2(&p[3 * j], ctr), static_cast<int32_t>(j)};
    std::partial_sort(d.begin(), d.begin() + o.group_size, d.end());  // pair order = (d2, index)
    float* f = &g.features[static_cast<size_t>(s) * o.group_size * g.channels];
    for (int k = 0; k < o.group_size; ++k, f += g.channels) {
      const int64_t j = d[k].second;
      for (int a = 0; a < 3; ++a) f[a] = p[3 * j + a] - ctr[a];
      if (o.rgb) {
        for (int a = 0; a < 3; ++a) f[3 + a] = static_cast<float>(c[3 * j + a]) / 255.0f;
      }
    }
  }
  return g;
}

}  // namespace lastcot::encode
