#include "stages/pointcloud/fps.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <utility>

// How the exact result is computed fast
// --------------------------------------
// The plain algorithm keeps, per point, best = squared distance to the nearest chosen point, and
// per sample lowers every best and takes the argmax. Here a copy of the points is grouped into
// blocks that are small in space: the points are sorted along a Morton (Z-order) curve and cut
// into leaves of at most kLeafSize points where the curve's cells split (Prepare), and runs of
// kGroupSize leaves form groups. Each leaf and group keeps its exact bounding box and the largest
// best inside. A new sample c cannot lower any best inside a box whose squared distance to c is
// at least that box's largest best, so such a group or leaf is skipped; every other point gets
// exactly the plain loop's update. The chosen sequence is therefore the plain loop's, ties
// included; only the work differs (on the benchmark's 128x128 frames, ~3,000 points: about 3.5
// leaves of 32 points are updated per sample instead of every point).
//
// Why this shape rather than the binary kd-tree used before: at a few thousand points the tree's
// time went to per-node branches and to a data-dependent branch per point (the running argmax).
// Here every step is a straight loop over structure-of-arrays float64 buffers, W values at a time
// (GCC vector extensions, compiled for AVX-512, AVX2 and SSE2 and chosen at run time); the index
// of the maximum is looked for only once per sample, in the leaves that hold it. Two levels of
// boxes keep the per-sample scan short up to full 640x480 images (307,200 points: ~15,600 leaves
// in ~1,000 groups).
//
// Exactness does not depend on the grouping (any grouping gives the same result; a poor one is
// only slower), nor on the vector width: every point's distance is the same three subtractions,
// three products and two additions, in the plain loop's order, and this file is compiled with
// -ffp-contract=off so that no multiply-add is fused, whatever the target.

// Vectors are passed only between functions inlined into one target-specific function (below),
// so the ABI notes GCC gives for vector arguments (emitted at the end of the file) do not apply.
#pragma GCC diagnostic ignored "-Wpsabi"

namespace lastcot::pointcloud {
namespace {

constexpr int kMaxLanes = 8;        // doubles per vector operation at most (AVX-512)
constexpr int64_t kLeafSize = 32;   // points per leaf; a multiple of kMaxLanes
constexpr int64_t kGroupSize = 16;  // leaves per group; a multiple of kMaxLanes
constexpr int kMortonBits = 10;     // per axis, at most: a 1024^3 grid over the bounding cube
constexpr double kInf = std::numeric_limits<double>::infinity();

static_assert(kLeafSize % kMaxLanes == 0 && kGroupSize % kMaxLanes == 0);

// The working copy of one call. It is kept per thread (FarthestPointSample) so that a stage
// sampling frame after frame reuses its buffers: allocating them afresh cost more than the
// sampling itself (the freed memory goes back to the kernel, and every page faults in again:
// measured 180 us instead of 25 us to prepare a 3,000-point cloud, 12 ms instead of 0.8 ms for
// 75,000 points). The buffers keep the size of the largest cloud the thread has sampled, about
// 80 bytes per point (e.g. 25 MB for a full 640x480 image).
struct Layout {
  // Leaf l holds points [l kLeafSize, (l + 1) kLeafSize): a leaf has up to kLeafSize real points
  // and is padded to that size, so that every leaf update is the same unrolled loop (a loop
  // whose trip count varies costs a mispredicted branch per leaf).
  int64_t num_points = 0;  // real_leaves * kLeafSize
  int64_t num_leaves = 0;  // rounded up to kGroupSize; the extra leaves are padding
  int64_t num_groups = 0;  // rounded up to kMaxLanes; the extra groups are padding
  // Points in Morton order (structure of arrays). Padding points have best = -inf: they never
  // change and never win.
  std::vector<double> x, y, z, best;
  // The point's index in the caller's array, as a double (exact: n < 2^53) so that every
  // vector operation is on doubles.
  std::vector<double> index;
  // Leaves and groups: box per axis and the largest best below. Padding leaves and groups have
  // max = -inf (never "near enough", never the max).
  std::array<std::vector<double>, 3> leaf_lo, leaf_hi, group_lo, group_hi;
  std::vector<double> leaf_max, group_max;
  // Sorting scratch.
  std::vector<uint32_t> code, code_tmp, order, order_tmp, count;
  std::vector<std::pair<int64_t, int64_t>> ranges;  // leaves in sorted positions
};

// kSpread[v]: the bits of v moved to every third bit (bit i -> bit 3 i), for Morton codes.
constexpr std::array<uint32_t, 1 << kMortonBits> kSpread = [] {
  std::array<uint32_t, 1 << kMortonBits> t{};
  for (uint32_t v = 0; v < t.size(); ++v) {
    for (int i = 0; i < kMortonBits; ++i) t[v] |= ((v >> i) & 1u) << (3 * i);
  }
  return t;
}();

// Cuts the Morton-sorted codes [b, e) into leaves of at most kLeafSize points, appended to
// `out` in order: a range is split where the highest bit that differs inside it flips (so every
// leaf is one cell of an implicit binary space partition, compact in space, never the tail of
// one region plus the head of another).
void SplitLeaves(const uint32_t* code, int64_t b, int64_t e,
                 std::vector<std::pair<int64_t, int64_t>>& out) {
  while (e - b > kLeafSize) {
    const uint32_t diff = code[b] ^ code[e - 1];
    if (diff == 0) {  // one grid cell: cut in order
      out.emplace_back(b, b + kLeafSize);
      b += kLeafSize;
      continue;
    }
    const uint32_t bit = 1u << (31 - __builtin_clz(diff));
    const int64_t mid =
        std::partition_point(code + b, code + e, [&](uint32_t c) { return (c & bit) == 0; }) - code;
    SplitLeaves(code, b, mid, out);
    b = mid;
  }
  if (e > b) out.emplace_back(b, e);
}

// Fills `L` for the n points xyz: Morton order, leaves, groups, boxes, best = +inf.
void Prepare(const double* xyz, int64_t n, Layout& L) {
  // Morton codes on a cubic grid over the bounding box (cubic cells keep blocks round). Small
  // clouds use a coarser grid (8 bits per axis, still finer than their point spacing) so that
  // the sort below needs only small histograms.
  double lx = kInf, ly = kInf, lz = kInf, hx = -kInf, hy = -kInf, hz = -kInf;
  for (int64_t i = 0; i < n; ++i) {
    const double* p = xyz + 3 * i;
    lx = std::min(lx, p[0]);
    ly = std::min(ly, p[1]);
    lz = std::min(lz, p[2]);
    hx = std::max(hx, p[0]);
    hy = std::max(hy, p[1]);
    hz = std::max(hz, p[2]);
  }
  const int bits = n >= (1 << 15) ? kMortonBits : 8;
  const double extent = std::max({hx - lx, hy - ly, hz - lz});
  const double cells = 1 << bits;
  const double scale = extent > 0 ? cells / extent : 0;
  // Grid cell of v on one axis, in [0, cells); NaN (0 * inf for a tiny extent) goes to the last
  // cell. Only the order of the points depends on it, never the result.
  const auto cell = [&](double v, double lo) {
    const double q = (v - lo) * scale;
    return kSpread[q >= 0 && q < cells ? static_cast<uint32_t>(q)
                                       : static_cast<uint32_t>(cells - 1)];
  };
  L.code.resize(n);
  for (int64_t i = 0; i < n; ++i) {
    const double* p = xyz + 3 * i;
    L.code[i] = cell(p[0], lx) | cell(p[1], ly) << 1 | cell(p[2], lz) << 2;
  }
  // Stable LSD radix sort by code in two passes of half the code's bits each (linear; equal
  // codes keep index order); both histograms come from one scan.
  const int digit = (3 * bits + 1) / 2;
  const uint32_t mask = (1u << digit) - 1;
  L.count.assign(size_t{2} << digit, 0);
  uint32_t* count_lo = L.count.data();
  uint32_t* count_hi = count_lo + (size_t{1} << digit);
  for (int64_t i = 0; i < n; ++i) {
    ++count_lo[L.code[i] & mask];
    ++count_hi[L.code[i] >> digit];
  }
  uint32_t sum_lo = 0, sum_hi = 0;
  for (size_t b = 0; b < (size_t{1} << digit); ++b) {
    const uint32_t c_lo = count_lo[b], c_hi = count_hi[b];
    count_lo[b] = sum_lo;
    count_hi[b] = sum_hi;
    sum_lo += c_lo;
    sum_hi += c_hi;
  }
  L.code_tmp.resize(n);
  L.order_tmp.resize(n);
  for (int64_t i = 0; i < n; ++i) {
    const uint32_t slot = count_lo[L.code[i] & mask]++;
    L.code_tmp[slot] = L.code[i];
    L.order_tmp[slot] = static_cast<uint32_t>(i);
  }
  L.order.resize(n);
  for (int64_t i = 0; i < n; ++i) {
    const uint32_t slot = count_hi[L.code_tmp[i] >> digit]++;
    L.code[slot] = L.code_tmp[i];
    L.order[slot] = L.order_tmp[i];
  }
  L.ranges.clear();
  SplitLeaves(L.code.data(), 0, n, L.ranges);
  const int64_t real_leaves = static_cast<int64_t>(L.ranges.size());
  L.num_leaves = (real_leaves + kGroupSize - 1) / kGroupSize * kGroupSize;
  const int64_t real_groups = L.num_leaves / kGroupSize;
  L.num_groups = (real_groups + kMaxLanes - 1) / kMaxLanes * kMaxLanes;
  const int64_t np = real_leaves * kLeafSize;
  L.num_points = np;

  // Points, structure of arrays, leaf by leaf (padding points: best = -inf), and the leaves'
  // exact boxes of their real points.
  const size_t nl = static_cast<size_t>(L.num_leaves), ng = static_cast<size_t>(L.num_groups);
  L.x.resize(np);
  L.y.resize(np);
  L.z.resize(np);
  L.best.resize(np);
  L.index.resize(np);
  for (int a = 0; a < 3; ++a) {
    L.leaf_lo[a].assign(nl, 0.0);
    L.leaf_hi[a].assign(nl, 0.0);
    L.group_lo[a].assign(ng, 0.0);
    L.group_hi[a].assign(ng, 0.0);
  }
  L.leaf_max.assign(nl, -kInf);
  L.group_max.assign(ng, -kInf);
  for (int64_t l = 0; l < real_leaves; ++l) {
    int64_t p = l * kLeafSize;
    double bx = kInf, by = kInf, bz = kInf, tx = -kInf, ty = -kInf, tz = -kInf;
    for (int64_t s = L.ranges[l].first; s < L.ranges[l].second; ++s, ++p) {
      const double* q = xyz + 3 * static_cast<int64_t>(L.order[s]);
      L.x[p] = q[0];
      L.y[p] = q[1];
      L.z[p] = q[2];
      L.best[p] = kInf;
      L.index[p] = static_cast<double>(L.order[s]);
      bx = std::min(bx, q[0]);
      by = std::min(by, q[1]);
      bz = std::min(bz, q[2]);
      tx = std::max(tx, q[0]);
      ty = std::max(ty, q[1]);
      tz = std::max(tz, q[2]);
    }
    for (; p < (l + 1) * kLeafSize; ++p) {
      L.x[p] = L.y[p] = L.z[p] = 0;
      L.best[p] = -kInf;
      L.index[p] = kInf;
    }
    L.leaf_lo[0][l] = bx;
    L.leaf_lo[1][l] = by;
    L.leaf_lo[2][l] = bz;
    L.leaf_hi[0][l] = tx;
    L.leaf_hi[1][l] = ty;
    L.leaf_hi[2][l] = tz;
    L.leaf_max[l] = kInf;  // nothing chosen yet: the first sample updates every point
  }
  // Groups: boxes of their real leaves.
  for (int64_t g = 0; g < real_groups; ++g) {
    const int64_t b = g * kGroupSize, e = std::min(b + kGroupSize, real_leaves);
    for (int a = 0; a < 3; ++a) {
      double g_lo = L.leaf_lo[a][b], g_hi = L.leaf_hi[a][b];
      for (int64_t l = b + 1; l < e; ++l) {
        g_lo = std::min(g_lo, L.leaf_lo[a][l]);
        g_hi = std::max(g_hi, L.leaf_hi[a][l]);
      }
      L.group_lo[a][g] = g_lo;
      L.group_hi[a][g] = g_hi;
    }
    L.group_max[g] = kInf;
  }
}

// ---------------------------------------------------------------- the sampler, W lanes wide
// Everything below is inlined (always_inline) into one function per instruction set
// (SampleAvx512 / SampleAvx2 / SamplePortable), so vectors never cross a call and their ABI does
// not matter (hence the -Wpsabi pragma above, and vector arguments by reference). The vector code
// is kept to single compare-and-select steps: GCC 12 turns those into clean SIMD for every width,
// while compound mask logic (e.g. a per-lane "larger, or equal with a lower index") came out as
// scalar code.
#define LASTCOT_FPS_INLINE inline __attribute__((always_inline))
// Lambdas too: a lambda is a function of its own, compiled for the default instruction set
// unless it is inlined into the target-specific caller.
#define LASTCOT_FPS_INLINE_LAMBDA __attribute__((always_inline))

// GCC vector extensions: W doubles; comparisons give int64 masks (all ones / zero).
template <int W>
struct Vec {
  typedef double D __attribute__((vector_size(W * sizeof(double))));
  typedef int64_t I __attribute__((vector_size(W * sizeof(int64_t))));
};

template <int W>
struct Sampler {
  static_assert(kMaxLanes % W == 0);
  using D = typename Vec<W>::D;
  using I = typename Vec<W>::I;
  template <size_t... l>
  static constexpr I Iota(std::index_sequence<l...>) {
    return I{static_cast<int64_t>(l)...};
  }
  template <size_t... l>
  static constexpr I XorIota(int64_t h, std::index_sequence<l...>) {
    return I{static_cast<int64_t>(l) ^ h...};
  }
  static constexpr I kLane = Iota(std::make_index_sequence<W>());
  // Lane permutations swapping blocks of 4, 2, 1 lanes (the halving steps of a reduction).
  static constexpr I kSwap4 = XorIota(W >= 8 ? 4 : 0, std::make_index_sequence<W>());
  static constexpr I kSwap2 = XorIota(W >= 4 ? 2 : 0, std::make_index_sequence<W>());
  static constexpr I kSwap1 = XorIota(W >= 2 ? 1 : 0, std::make_index_sequence<W>());

  static LASTCOT_FPS_INLINE D Load(const double* p) {
    D v;
    std::memcpy(&v, p, sizeof v);
    return v;
  }
  static LASTCOT_FPS_INLINE void Store(double* p, const D& v) { std::memcpy(p, &v, sizeof v); }
  template <size_t... l>
  static LASTCOT_FPS_INLINE D Splat(double v, std::index_sequence<l...>) {
    return D{((void)l, v)...};
  }
  static LASTCOT_FPS_INLINE D Splat(double v) { return Splat(v, std::make_index_sequence<W>()); }
  // std::min and std::max, lane by lane.
  static LASTCOT_FPS_INLINE D Min(const D& a, const D& b) { return b < a ? b : a; }
  static LASTCOT_FPS_INLINE D Max(const D& a, const D& b) { return a < b ? b : a; }
  // The largest lane, in every lane (the butterfly leaves it everywhere; no scalar round trip).
  static LASTCOT_FPS_INLINE D MaxAll(const D& in) {
    D v = in;
    if constexpr (W >= 8) v = Max(v, __builtin_shuffle(v, kSwap4));
    if constexpr (W >= 4) v = Max(v, __builtin_shuffle(v, kSwap2));
    if constexpr (W >= 2) v = Max(v, __builtin_shuffle(v, kSwap1));
    return v;
  }
  static LASTCOT_FPS_INLINE double MinLane(const D& in) {
    D v = in;
    if constexpr (W >= 8) v = Min(v, __builtin_shuffle(v, kSwap4));
    if constexpr (W >= 4) v = Min(v, __builtin_shuffle(v, kSwap2));
    if constexpr (W >= 2) v = Min(v, __builtin_shuffle(v, kSwap1));
    return v[0];
  }
  // Bit l set where lane l of the mask is set.
  static LASTCOT_FPS_INLINE uint32_t Bits(const I& mask) {
    if constexpr (W == 8) {
      // One byte per lane (a single narrowing move with AVX-512), gathered by a multiply.
      typedef int8_t B __attribute__((vector_size(W)));
      const B bytes = __builtin_convertvector(mask, B);
      uint64_t u;
      std::memcpy(&u, &bytes, sizeof u);
      return static_cast<uint32_t>(((u & 0x0101010101010101ull) * 0x0102040810204080ull) >> 56);
    } else {
      I v = mask & (I{} + 1) << kLane;
      if constexpr (W >= 4) v |= __builtin_shuffle(v, kSwap2);
      if constexpr (W >= 2) v |= __builtin_shuffle(v, kSwap1);
      return static_cast<uint32_t>(v[0]);
    }
  }
  // v with lane `lane` replaced by that lane of x.
  static LASTCOT_FPS_INLINE D Put(const D& v, int lane, const D& x) {
    return kLane == lane ? x : v;
  }

  // Raw pointers into the Layout, copied into this (local, never escaping) object so that they
  // stay in registers: the compiler must assume a store through a vector may overwrite a
  // std::vector's own data pointer, and would reload it after every store.
  struct Boxes {
    const double* lo[3];
    const double* hi[3];
    double* max;
  };
  const double *x, *y, *z, *index;
  double* best;
  Boxes leaves, groups;
  int64_t num_groups;
  double c[3];  // the point just chosen

  explicit Sampler(Layout& L)
      : x(L.x.data()),
        y(L.y.data()),
        z(L.z.data()),
        index(L.index.data()),
        best(L.best.data()),
        leaves{{L.leaf_lo[0].data(), L.leaf_lo[1].data(), L.leaf_lo[2].data()},
               {L.leaf_hi[0].data(), L.leaf_hi[1].data(), L.leaf_hi[2].data()},
               L.leaf_max.data()},
        groups{{L.group_lo[0].data(), L.group_lo[1].data(), L.group_lo[2].data()},
               {L.group_hi[0].data(), L.group_hi[1].data(), L.group_hi[2].data()},
               L.group_max.data()},
        num_groups(L.num_groups),
        c{0, 0, 0} {}

  // Squared distances from c to W boxes (lo/hi arrays at the same offset). A lower bound of the
  // (equally rounded) squared distance from c to any point inside: rounding is monotonic, so
  // lo <= p gives fl(lo - c) <= fl(p - c) for c < lo, and likewise on every axis, through the
  // squares and the sum (summed in the same order as the point distances). On each axis the gap
  // is max(lo - c, c - hi, 0): at most one of the two differences is positive.
  LASTCOT_FPS_INLINE D Gap(const Boxes& boxes, int a, int64_t at) const {
    return Max(Max(Load(boxes.lo[a] + at) - c[a], c[a] - Load(boxes.hi[a] + at)), D{});
  }
  LASTCOT_FPS_INLINE D BoxDistance2(const Boxes& boxes, int64_t at) const {
    const D gx = Gap(boxes, 0, at), gy = Gap(boxes, 1, at), gz = Gap(boxes, 2, at);
    return gx * gx + gy * gy + gz * gz;
  }

  // The plain loop's update on one leaf's points; returns the leaf's new max (in every lane).
  LASTCOT_FPS_INLINE D UpdateLeaf(int64_t leaf) {
    D vmax = Splat(-kInf);
#pragma GCC unroll 16
    for (int64_t p = leaf * kLeafSize; p < (leaf + 1) * kLeafSize; p += W) {
      const D dx = Load(x + p) - c[0], dy = Load(y + p) - c[1], dz = Load(z + p) - c[2];
      const D d = dx * dx + dy * dy + dz * dz;
      const D m = Min(Load(best + p), d);
      Store(best + p, m);
      vmax = Max(vmax, m);
    }
    return MaxAll(vmax);
  }

  // One level of the hierarchy: the `count` boxes from `begin` (a multiple of W). Updates those
  // that c can reach (box distance below their max; update(i) returns box i's new max) and
  // returns the largest max (in every lane). New maxima are merged into the chunk in registers
  // and stored as a whole vector: later vector loads of values stored one by one would stall (no
  // store-to-load forwarding from several narrow stores into one wide load).
  template <typename Update>
  LASTCOT_FPS_INLINE D Level(const Boxes& boxes, int64_t begin, int64_t count, Update update) {
    D vmax = Splat(-kInf);
    for (int64_t at = begin; at < begin + count; at += W) {
      D m = Load(boxes.max + at);
      uint32_t bits = Bits(BoxDistance2(boxes, at) < m);
      if (bits != 0) {
        for (; bits != 0; bits &= bits - 1) {
          const int lane = __builtin_ctz(bits);
          m = Put(m, lane, update(at + lane));
        }
        Store(boxes.max + at, m);
      }
      vmax = Max(vmax, m);
    }
    return MaxAll(vmax);
  }

  // Calls f(i) for each of the `count` boxes from `begin` whose max equals mx.
  template <typename F>
  LASTCOT_FPS_INLINE void ForEachAt(const double* box_max, int64_t begin, int64_t count,
                                    const D& mx, F f) {
    for (int64_t at = begin; at < begin + count; at += W) {
      for (uint32_t bits = Bits(Load(box_max + at) == mx); bits != 0; bits &= bits - 1) {
        f(at + __builtin_ctz(bits));
      }
    }
  }

  // Adds c to the chosen set; returns the next farthest point (lowest index on ties).
  LASTCOT_FPS_INLINE int64_t Add() {
    const D mx = Level(groups, 0, num_groups, [&](int64_t group) LASTCOT_FPS_INLINE_LAMBDA {
      return Level(leaves, group * kGroupSize, kGroupSize,
                   [&](int64_t leaf) LASTCOT_FPS_INLINE_LAMBDA { return UpdateLeaf(leaf); });
    });
    // The maxima are exact at every level, so the points at the max are in the leaves at the max
    // of the groups at the max (usually one of each): only those are searched for the lowest
    // index, instead of tracking an index through every update.
    D varg = Splat(kInf);
    ForEachAt(groups.max, 0, num_groups, mx, [&](int64_t group) LASTCOT_FPS_INLINE_LAMBDA {
      ForEachAt(leaves.max, group * kGroupSize, kGroupSize, mx,
                [&](int64_t leaf) LASTCOT_FPS_INLINE_LAMBDA {
#pragma GCC unroll 16
                  for (int64_t p = leaf * kLeafSize; p < (leaf + 1) * kLeafSize; p += W) {
                    varg = Min(varg, Load(best + p) == mx ? Load(index + p) : varg);
                  }
                });
    });
    return static_cast<int64_t>(MinLane(varg));
  }

  static LASTCOT_FPS_INLINE void Run(const double* xyz, int64_t k, int64_t start, Layout& L,
                                     int64_t* out) {
    Sampler s(L);
    int64_t next = start;
    for (int64_t i = 0; i < k; ++i) {
      out[i] = next;
      for (int a = 0; a < 3; ++a) s.c[a] = xyz[3 * next + a];
      next = s.Add();
    }
  }
};

// One instantiation per instruction set; the results are the same, bit for bit (the same
// operations in the same order per point, no fused multiply-add).
#if defined(__x86_64__) || defined(__i386__)
__attribute__((target("avx512f"))) void SampleAvx512(const double* xyz, int64_t k, int64_t start,
                                                     Layout& L, int64_t* out) {
  Sampler<8>::Run(xyz, k, start, L, out);
}
__attribute__((target("avx2"))) void SampleAvx2(const double* xyz, int64_t k, int64_t start,
                                                Layout& L, int64_t* out) {
  Sampler<4>::Run(xyz, k, start, L, out);
}
#endif
void SamplePortable(const double* xyz, int64_t k, int64_t start, Layout& L, int64_t* out) {
  Sampler<2>::Run(xyz, k, start, L, out);
}

}  // namespace

namespace fps_internal {

bool Supported(Isa isa) {
#if defined(__x86_64__) || defined(__i386__)
  if (isa == Isa::kAvx512) return __builtin_cpu_supports("avx512f");
  if (isa == Isa::kAvx2) return __builtin_cpu_supports("avx2");
#else
  if (isa != Isa::kPortable) return false;
#endif
  return true;
}

std::vector<int64_t> FarthestPointSampleWith(Isa isa, const double* xyz, int64_t n, int64_t k,
                                             int64_t start) {
  std::vector<int64_t> chosen;
  k = std::min(k, n);
  if (k <= 0 || start < 0 || start >= n || !Supported(isa)) return chosen;
  thread_local Layout layout;  // see Layout
  Prepare(xyz, n, layout);
  chosen.resize(static_cast<size_t>(k));
#if defined(__x86_64__) || defined(__i386__)
  if (isa == Isa::kAvx512) {
    SampleAvx512(xyz, k, start, layout, chosen.data());
    return chosen;
  }
  if (isa == Isa::kAvx2) {
    SampleAvx2(xyz, k, start, layout, chosen.data());
    return chosen;
  }
#endif
  SamplePortable(xyz, k, start, layout, chosen.data());
  return chosen;
}

}  // namespace fps_internal

std::vector<int64_t> FarthestPointSample(const double* xyz, int64_t n, int64_t k, int64_t start) {
  using fps_internal::Isa;
  static const Isa best = fps_internal::Supported(Isa::kAvx512) ? Isa::kAvx512
                          : fps_internal::Supported(Isa::kAvx2) ? Isa::kAvx2
                                                                : Isa::kPortable;
  return fps_internal::FarthestPointSampleWith(best, xyz, n, k, start);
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
