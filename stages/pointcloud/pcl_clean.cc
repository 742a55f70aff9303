// The cleaning steps that use PCL. PCL headers stay in this file (they compile slowly).
#include <pcl/console/print.h>
#include <pcl/filters/radius_outlier_removal.h>
#include <pcl/filters/statistical_outlier_removal.h>
#include <pcl/filters/voxel_grid.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <mutex>

#include "stages/pointcloud/pointcloud.h"

namespace lastcot::pointcloud {
namespace {

// PCL prints warnings (e.g. about few neighbours) on stdout/stderr from worker threads; lastcot
// reports what matters itself, through counts and Status.
void QuietPcl() {
  static std::once_flag once;
  std::call_once(once, [] { pcl::console::setVerbosityLevel(pcl::console::L_ERROR); });
}

pcl::PointCloud<pcl::PointXYZRGB>::Ptr ToPcl(const Cloud& c) {
  auto out = std::make_shared<pcl::PointCloud<pcl::PointXYZRGB>>();
  const int64_t n = c.size();
  out->resize(static_cast<size_t>(n));
  for (int64_t i = 0; i < n; ++i) {
    pcl::PointXYZRGB& p = (*out)[i];
    p.x = static_cast<float>(c.xyz[3 * i]);
    p.y = static_cast<float>(c.xyz[3 * i + 1]);
    p.z = static_cast<float>(c.xyz[3 * i + 2]);
    p.r = c.rgb[3 * i];
    p.g = c.rgb[3 * i + 1];
    p.b = c.rgb[3 * i + 2];
  }
  out->width = static_cast<uint32_t>(n);
  out->height = 1;
  out->is_dense = true;  // every point is finite by construction
  return out;
}

// Keeps only `keep` (increasing indices) of the cloud, with their exact double coordinates.
void KeepIndices(const pcl::Indices& keep, Cloud* c) {
  Cloud out;
  out.xyz.reserve(keep.size() * 3);
  out.rgb.reserve(keep.size() * 3);
  for (const auto i : keep) {
    out.xyz.insert(out.xyz.end(), c->xyz.begin() + 3 * i, c->xyz.begin() + 3 * i + 3);
    out.rgb.insert(out.rgb.end(), c->rgb.begin() + 3 * i, c->rgb.begin() + 3 * i + 3);
  }
  *c = std::move(out);
}

}  // namespace

Result<int64_t> RemoveOutliers(const OutlierOptions& opts, Cloud* cloud) {
  if (opts.method == OutlierMethod::kNone || cloud->size() == 0) return int64_t{0};
  QuietPcl();
  const int64_t before = cloud->size();
  auto pc = ToPcl(*cloud);
  pcl::Indices keep;
  if (opts.method == OutlierMethod::kStatistical) {
    // PCL 1.13 reads past the neighbour list when the cloud has no more than mean_k points
    // (it assumes mean_k + 1 results), so small clouds use every other point as a neighbour, and
    // a single point has none to be an outlier against.
    if (before < 2) return int64_t{0};
    pcl::StatisticalOutlierRemoval<pcl::PointXYZRGB> f;
    f.setInputCloud(pc);
    f.setMeanK(static_cast<int>(std::min<int64_t>(opts.mean_k, before - 1)));
    f.setStddevMulThresh(opts.std_mul);
    f.filter(keep);
  } else {
    pcl::RadiusOutlierRemoval<pcl::PointXYZRGB> f;
    f.setInputCloud(pc);
    f.setRadiusSearch(opts.radius);
    f.setMinNeighborsInRadius(opts.min_neighbors);
    f.filter(keep);
  }
  // PCL returns the surviving indices in input order; keep that order (FPS starts at index 0).
  KeepIndices(keep, cloud);
  return before - cloud->size();
}

Result<int64_t> VoxelDownsample(double leaf, Cloud* cloud) {
  if (leaf <= 0 || cloud->size() == 0) return int64_t{0};
  QuietPcl();
  const int64_t before = cloud->size();
  // pcl::VoxelGrid silently returns its input unchanged when the grid would need more than 2^31
  // cells (a warning on the console only). Detect that here and fail instead.
  double lo[3], hi[3];
  for (int a = 0; a < 3; ++a) {
    lo[a] = std::numeric_limits<double>::infinity();
    hi[a] = -lo[a];
  }
  for (int64_t i = 0; i < before; ++i) {
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], cloud->xyz[3 * i + a]);
      hi[a] = std::max(hi[a], cloud->xyz[3 * i + a]);
    }
  }
  double cells = 1;
  for (int a = 0; a < 3; ++a) cells *= std::floor(hi[a] / leaf) - std::floor(lo[a] / leaf) + 1;
  // Half of PCL's limit: a margin for PCL computing the same extent in float.
  if (cells > std::numeric_limits<int32_t>::max() / 2.0) {
    return InvalidArgument("voxel_size " + std::to_string(leaf) +
                           " m is too small for the cloud's extent (" + std::to_string(cells) +
                           " voxels; PCL's VoxelGrid supports about 2^31)");
  }
  auto pc = ToPcl(*cloud);
  pcl::VoxelGrid<pcl::PointXYZRGB> f;
  f.setInputCloud(pc);
  const float l = static_cast<float>(leaf);
  f.setLeafSize(l, l, l);
  f.setDownsampleAllData(true);  // average colour too
  pcl::PointCloud<pcl::PointXYZRGB> out;
  f.filter(out);
  Cloud c;
  c.xyz.reserve(out.size() * 3);
  c.rgb.reserve(out.size() * 3);
  for (const pcl::PointXYZRGB& p : out) {
    c.xyz.insert(c.xyz.end(), {p.x, p.y, p.z});
    c.rgb.insert(c.rgb.end(), {p.r, p.g, p.b});
  }
  *cloud = std::move(c);
  return before - cloud->size();
}

}  // namespace lastcot::pointcloud
