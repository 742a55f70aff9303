#include "stages/pointcloud/inspect.h"

#include <pcl/io/pcd_io.h>
#include <pcl/io/ply_io.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numeric>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "pipeline/files.h"
#include "pipeline/image.h"

namespace lastcot::pointcloud {

std::string SafeFileName(int64_t ordinal, const std::string& id) {
  char prefix[32];
  std::snprintf(prefix, sizeof(prefix), "%05lld_", static_cast<long long>(ordinal));
  std::string out = prefix;
  for (char c : id) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
                    c == '.' || c == '_' || c == '-';
    const char put = ok ? c : '_';
    // No "..": a dot never follows a dot.
    if (put == '.' && out.back() == '.') continue;
    out.push_back(put);
    if (out.size() >= 120) break;
  }
  // The digit prefix already makes it non-empty and not "." / ".."; no character is '/'.
  return out;
}

Result<std::string> EncodeCloudFile(const Cloud& cloud, CloudFormat format,
                                    const std::string& scratch_path) {
  pcl::PointCloud<pcl::PointXYZRGB> pc;
  const int64_t n = cloud.size();
  pc.resize(static_cast<size_t>(n));
  for (int64_t i = 0; i < n; ++i) {
    pcl::PointXYZRGB& p = pc[i];
    p.x = static_cast<float>(cloud.xyz[3 * i]);
    p.y = static_cast<float>(cloud.xyz[3 * i + 1]);
    p.z = static_cast<float>(cloud.xyz[3 * i + 2]);
    p.r = cloud.rgb[3 * i];
    p.g = cloud.rgb[3 * i + 1];
    p.b = cloud.rgb[3 * i + 2];
  }
  pc.width = static_cast<uint32_t>(n);
  pc.height = 1;
  pc.is_dense = true;
  int rc = -1;
  if (n == 0) {
    return InvalidArgument("no points to export");  // PCL refuses empty clouds
  }
  if (format == CloudFormat::kPly) {
    rc = pcl::io::savePLYFileBinary(scratch_path, pc);
  } else if (format == CloudFormat::kPcd) {
    rc = pcl::io::savePCDFileBinary(scratch_path, pc);
  } else {
    return InvalidArgument("no cloud format chosen");
  }
  Result<std::string> bytes =
      rc == 0 ? ReadFileToString(scratch_path) : Result<std::string>(IoError("PCL could not write"));
  std::remove(scratch_path.c_str());
  if (!bytes.ok()) return bytes.status().WithContext(scratch_path);
  return bytes;
}

Result<std::string> RenderPreviewPng(const SampledCloud& s, const std::optional<CropBox>& crop) {
  constexpr int kPanel = 200, kTitle = 18, kMargin = 8;
  const int n = std::min<int>(s.num_valid, static_cast<int>(s.xyz.size() / 3));
  double lo[3], hi[3];
  if (crop) {
    for (int a = 0; a < 3; ++a) {
      lo[a] = crop->min[a];
      hi[a] = crop->max[a];
    }
  } else {
    for (int a = 0; a < 3; ++a) {
      lo[a] = n ? std::numeric_limits<double>::infinity() : -1;
      hi[a] = n ? -std::numeric_limits<double>::infinity() : 1;
    }
    for (int i = 0; i < n; ++i) {
      for (int a = 0; a < 3; ++a) {
        lo[a] = std::min(lo[a], static_cast<double>(s.xyz[3 * i + a]));
        hi[a] = std::max(hi[a], static_cast<double>(s.xyz[3 * i + a]));
      }
    }
  }
  cv::Mat img(kTitle + kPanel, 3 * kPanel + 2 * kMargin, CV_8UC3, cv::Scalar(255, 255, 255));
  struct View {
    const char* title;
    int h, v;          // world axes shown horizontally / vertically
    double h_sign;     // +1: axis grows to the right
    int depth_axis;    // drawn in order of increasing depth_sign * coordinate (nearest last)
    double depth_sign;
  };
  const View views[3] = {{"top (x, y)", 0, 1, 1.0, 2, 1.0},
                         {"front (y, z)", 1, 2, 1.0, 0, 1.0},
                         {"side (x, z)", 0, 2, 1.0, 1, -1.0}};
  for (int p = 0; p < 3; ++p) {
    const View& view = views[p];
    const int x0 = p * (kPanel + kMargin);
    cv::Mat panel = img(cv::Rect(x0, kTitle, kPanel, kPanel));
    panel.setTo(cv::Scalar(40, 40, 40));
    cv::putText(img, view.title, cv::Point(x0 + 4, kTitle - 5), cv::FONT_HERSHEY_SIMPLEX, 0.45,
                cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
    const double span = std::max({hi[view.h] - lo[view.h], hi[view.v] - lo[view.v], 1e-9});
    const double scale = (kPanel - 4) / span;
    const double ch = 0.5 * (lo[view.h] + hi[view.h]), cv_ = 0.5 * (lo[view.v] + hi[view.v]);
    std::vector<int> order(n);
    std::iota(order.begin(), order.end(), 0);
    std::stable_sort(order.begin(), order.end(), [&](int a, int b) {
      return view.depth_sign * s.xyz[3 * a + view.depth_axis] <
             view.depth_sign * s.xyz[3 * b + view.depth_axis];
    });
    for (int i : order) {
      const double hx = view.h_sign * (s.xyz[3 * i + view.h] - ch);
      const double vy = s.xyz[3 * i + view.v] - cv_;
      const int px = static_cast<int>(std::floor(kPanel / 2.0 + hx * scale));
      const int py = static_cast<int>(std::floor(kPanel / 2.0 - vy * scale));  // image y down
      if (px < 0 || py < 0 || px >= kPanel - 1 || py >= kPanel - 1) continue;
      const cv::Scalar bgr(s.rgb[3 * i + 2], s.rgb[3 * i + 1], s.rgb[3 * i]);
      cv::rectangle(panel, cv::Point(px, py), cv::Point(px + 1, py + 1), bgr, cv::FILLED);
    }
  }
  return EncodeImage(".png", img);
}

}  // namespace lastcot::pointcloud
