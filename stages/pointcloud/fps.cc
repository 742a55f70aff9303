#include "stages/pointcloud/fps.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

namespace lastcot::pointcloud {
namespace {

// Points per leaf of the kd-tree. Small enough that a new sample touches few points beyond its
// neighbourhood, large enough that the per-node bookkeeping stays cheap.
constexpr int64_t kLeafSize = 32;

// A kd-tree node over a contiguous range of the leaf-ordered point arrays.
struct Node {
  int64_t begin = 0, end = 0;
  int32_t left = -1, right = -1;  // children; -1 for a leaf
  double lo[3], hi[3];            // bounding box of the node's points
  double max_best = std::numeric_limits<double>::infinity();  // largest distance below this node
  int64_t arg = -1;  // lowest original index attaining max_best
};

// Squared distance from c to the box; never more than the (equally rounded) squared distance
// from c to any point inside it, because rounding is monotonic: lo <= p gives fl(lo - c) <=
// fl(p - c) for c < lo, and likewise on every axis, through the squares and the sum (summed in
// the same order as the point distances).
double BoxDistance2(const double* c, const Node& node) {
  double s = 0;
  for (int a = 0; a < 3; ++a) {
    double d = 0;
    if (c[a] < node.lo[a]) {
      d = node.lo[a] - c[a];
    } else if (c[a] > node.hi[a]) {
      d = c[a] - node.hi[a];
    }
    s += d * d;
  }
  return s;
}

class Sampler {
 public:
  Sampler(const double* xyz, int64_t n) : xyz_(xyz) {
    // The tree is built over copies of the points (coordinates beside their index, reordered in
    // place into leaf order), so partitioning and updates stream through memory.
    pts_.resize(n);
    for (int64_t i = 0; i < n; ++i) pts_[i] = {{xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]}, i};
    nodes_.reserve(static_cast<size_t>(2 * (n / kLeafSize + 1)));
    double lo[3], hi[3];
    Bounds(0, n, lo, hi);
    Build(0, n, lo, hi);
    best_.assign(n, std::numeric_limits<double>::infinity());
  }

  // Adds point `i` to the chosen set; returns the next farthest point (lowest index on ties).
  int64_t Add(int64_t i) {
    c_[0] = xyz_[3 * i];
    c_[1] = xyz_[3 * i + 1];
    c_[2] = xyz_[3 * i + 2];
    Update(0);
    return nodes_[0].arg;
  }

 private:
  struct Point {
    double p[3];
    int64_t index;  // in the caller's array
  };

  void Bounds(int64_t begin, int64_t end, double* lo, double* hi) const {
    double l0 = std::numeric_limits<double>::infinity(), l1 = l0, l2 = l0;
    double h0 = -l0, h1 = -l0, h2 = -l0;
    for (int64_t j = begin; j < end; ++j) {
      const double* p = pts_[j].p;
      l0 = std::min(l0, p[0]);
      l1 = std::min(l1, p[1]);
      l2 = std::min(l2, p[2]);
      h0 = std::max(h0, p[0]);
      h1 = std::max(h1, p[1]);
      h2 = std::max(h2, p[2]);
    }
    lo[0] = l0, lo[1] = l1, lo[2] = l2;
    hi[0] = h0, hi[1] = h1, hi[2] = h2;
  }

  Node MakeLeaf(int64_t begin, int64_t end) {
    Node node;
    node.begin = begin;
    node.end = end;
    // Ascending original indices: a strict > scan then finds the lowest index of a tie.
    std::sort(pts_.begin() + begin, pts_.begin() + end,
              [](const Point& a, const Point& b) { return a.index < b.index; });
    Bounds(begin, end, node.lo, node.hi);
    return node;
  }

  // Builds the node over [begin, end); `lo`/`hi` enclose its points (possibly loosely: they only
  // choose the split axis). Exact boxes, used for pruning, are computed bottom-up. Returns the
  // node's index.
  int32_t Build(int64_t begin, int64_t end, const double* lo, const double* hi) {
    const int32_t id = static_cast<int32_t>(nodes_.size());
    nodes_.emplace_back();
    Node node;
    node.begin = begin;
    node.end = end;
    if (end - begin <= kLeafSize) {
      node = MakeLeaf(begin, end);
    } else {
      // Split at the middle of the box's longest side (one partitioning pass, cheaper than a
      // median); a side left empty means the box was loose there: halve it and try again.
      double box_lo[3] = {lo[0], lo[1], lo[2]}, box_hi[3] = {hi[0], hi[1], hi[2]};
      int64_t mid = begin;
      int axis = 0;
      for (int attempt = 0; attempt < 200 && (mid == begin || mid == end); ++attempt) {
        axis = 0;
        for (int a = 1; a < 3; ++a) {
          if (box_hi[a] - box_lo[a] > box_hi[axis] - box_lo[axis]) axis = a;
        }
        const double split = 0.5 * (box_lo[axis] + box_hi[axis]);
        mid = std::partition(pts_.begin() + begin, pts_.begin() + end,
                             [&](const Point& p) { return p.p[axis] < split; }) -
              pts_.begin();
        if (mid == begin) box_lo[axis] = split;
        if (mid == end) box_hi[axis] = split;
      }
      if (mid == begin || mid == end) {
        // All points (numerically) equal: one leaf, whatever its size.
        nodes_[id] = MakeLeaf(begin, end);
        return id;
      }
      const double split = 0.5 * (box_lo[axis] + box_hi[axis]);
      double left_hi[3] = {box_hi[0], box_hi[1], box_hi[2]};
      double right_lo[3] = {box_lo[0], box_lo[1], box_lo[2]};
      left_hi[axis] = split;
      right_lo[axis] = split;
      node.left = Build(begin, mid, box_lo, left_hi);
      node.right = Build(mid, end, right_lo, box_hi);
      const Node& l = nodes_[node.left];
      const Node& r = nodes_[node.right];
      for (int a = 0; a < 3; ++a) {
        node.lo[a] = std::min(l.lo[a], r.lo[a]);
        node.hi[a] = std::max(l.hi[a], r.hi[a]);
      }
    }
    nodes_[id] = node;
    return id;
  }

  // Lowers the distances below `id` by the new point c_. A subtree whose box is at least its
  // largest distance away cannot change (BoxDistance2) and is skipped: this is what makes the
  // result identical to the plain O(n k) loop while visiting only c_'s neighbourhood.
  void Update(int32_t id) {
    Node& node = nodes_[id];
    if (!(BoxDistance2(c_, node) < node.max_best)) return;
    if (node.left < 0) {
      double mx = -1;
      int64_t arg = -1;
      for (int64_t j = node.begin; j < node.end; ++j) {
        const double* p = pts_[j].p;
        const double dx = p[0] - c_[0], dy = p[1] - c_[1], dz = p[2] - c_[2];
        const double d = dx * dx + dy * dy + dz * dz;
        const double m = std::min(best_[j], d);
        best_[j] = m;
        if (m > mx) {  // strictly: the lowest index wins a tie
          mx = m;
          arg = pts_[j].index;
        }
      }
      node.max_best = mx;
      node.arg = arg;
      return;
    }
    Update(node.left);
    Update(node.right);
    const Node& l = nodes_[node.left];
    const Node& r = nodes_[node.right];
    const bool take_left = l.max_best > r.max_best || (l.max_best == r.max_best && l.arg < r.arg);
    node.max_best = take_left ? l.max_best : r.max_best;
    node.arg = take_left ? l.arg : r.arg;
  }

  const double* xyz_;
  std::vector<Point> pts_;    // leaf order
  std::vector<Node> nodes_;   // nodes_[0] is the root
  std::vector<double> best_;  // leaf order: squared distance to the chosen set
  double c_[3] = {0, 0, 0};
};

}  // namespace

// Exact FPS over a kd-tree whose nodes remember the largest current distance below them (see
// Sampler::Update): the chosen sequence is identical to the plain algorithm's, ties included;
// only the work differs.
std::vector<int64_t> FarthestPointSample(const double* xyz, int64_t n, int64_t k, int64_t start) {
  std::vector<int64_t> chosen;
  k = std::min(k, n);
  if (k <= 0 || start < 0 || start >= n) return chosen;
  chosen.reserve(static_cast<size_t>(k));
  Sampler sampler(xyz, n);
  int64_t next = start;
  for (int64_t s = 0; s < k; ++s) {
    chosen.push_back(next);
    next = sampler.Add(next);
  }
  return chosen;
}

double CoverageRadius(const double* xyz, int64_t n, const std::vector<int64_t>& chosen) {
  double worst = 0;
  for (int64_t i = 0; i < n; ++i) {
    double nearest = std::numeric_limits<double>::infinity();
    for (int64_t c : chosen) {
      const double dx = xyz[3 * i] - xyz[3 * c], dy = xyz[3 * i + 1] - xyz[3 * c + 1],
                   dz = xyz[3 * i + 2] - xyz[3 * c + 2];
      nearest = std::min(nearest, dx * dx + dy * dy + dz * dz);
    }
    worst = std::max(worst, nearest);
  }
  return std::sqrt(worst);
}

}  // namespace lastcot::pointcloud
