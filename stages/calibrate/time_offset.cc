#include "stages/calibrate/time_offset.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <string>

namespace lastcot::calibrate {
namespace {

// x sampled at `times` (strictly increasing), linearly interpolated at t0 + k / hz, k < count.
std::vector<double> Resample(std::span<const double> times, std::span<const double> x, double hz,
                             size_t count) {
  std::vector<double> out(count);
  size_t j = 0;
  for (size_t k = 0; k < count; ++k) {
    const double t = times[0] + static_cast<double>(k) / hz;
    while (j + 2 < times.size() && times[j + 1] <= t) ++j;
    const double u = std::clamp((t - times[j]) / (times[j + 1] - times[j]), 0.0, 1.0);
    out[k] = x[j] + u * (x[j + 1] - x[j]);
  }
  return out;
}

// Pearson correlation of a[i] with b[i], i < n; 0 when either is constant there.
double Pearson(const double* a, const double* b, size_t n) {
  double ma = 0, mb = 0;
  for (size_t i = 0; i < n; ++i) {
    ma += a[i];
    mb += b[i];
  }
  ma /= n;
  mb /= n;
  double sab = 0, saa = 0, sbb = 0;
  for (size_t i = 0; i < n; ++i) {
    sab += (a[i] - ma) * (b[i] - mb);
    saa += (a[i] - ma) * (a[i] - ma);
    sbb += (b[i] - mb) * (b[i] - mb);
  }
  if (!(saa > 0) || !(sbb > 0)) return 0;
  return sab / std::sqrt(saa * sbb);
}

// Constant within rounding: the spread is below 1e-9 of the largest magnitude (or all zero).
bool IsConstant(const std::vector<double>& x) {
  const auto [lo, hi] = std::minmax_element(x.begin(), x.end());
  const double scale = std::max(std::abs(*lo), std::abs(*hi));
  return !(*hi - *lo > 1e-9 * scale);
}

std::string Fmt(double v) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%g", v);
  return buf;
}

}  // namespace

Result<LagEstimate> EstimateLag(std::span<const double> times_s, std::span<const double> reference,
                                std::span<const double> delayed, double max_lag_s,
                                double resample_hz) {
  const std::string where = "time offset: ";
  if (!(max_lag_s > 0) || !std::isfinite(max_lag_s)) {
    return InvalidArgument(where + "max_lag_s: must be a finite number > 0 (seconds)");
  }
  if (!(resample_hz > 0) || !std::isfinite(resample_hz)) {
    return InvalidArgument(where + "resample_hz: must be a finite number > 0 (Hz)");
  }
  if (reference.size() != times_s.size() || delayed.size() != times_s.size()) {
    return InvalidArgument(where + std::to_string(times_s.size()) + " times, " +
                           std::to_string(reference.size()) + " reference and " +
                           std::to_string(delayed.size()) +
                           " delayed samples: one of each per time");
  }
  const int64_t max_lag = static_cast<int64_t>(std::floor(max_lag_s * resample_hz + 1e-9));
  if (max_lag < 1) {
    return InvalidArgument(where + "max_lag_s * resample_hz = " + Fmt(max_lag_s * resample_hz) +
                           " < 1: no lag to search (raise max_lag_s or resample_hz)");
  }
  if (times_s.size() < 2) {
    return InvalidData(where + std::to_string(times_s.size()) +
                       " samples: too short for a lag");
  }
  for (size_t i = 0; i < times_s.size(); ++i) {
    if (!std::isfinite(times_s[i]) || (i > 0 && !(times_s[i] > times_s[i - 1]))) {
      return InvalidData(where + "times_s[" + std::to_string(i) + "] = " + Fmt(times_s[i]) +
                         ": times must be finite and strictly increasing");
    }
    if (!std::isfinite(reference[i])) {
      return InvalidData(where + "reference[" + std::to_string(i) + "] is not finite");
    }
    if (!std::isfinite(delayed[i])) {
      return InvalidData(where + "delayed[" + std::to_string(i) + "] is not finite");
    }
  }
  const double span = times_s.back() - times_s.front();
  const size_t count = static_cast<size_t>(std::floor(span * resample_hz + 1e-9)) + 1;
  const size_t needed = static_cast<size_t>(2 * max_lag + 4);
  if (count < needed) {
    return InvalidData(where + "the signals span " + Fmt(span) + " s = " + std::to_string(count) +
                       " samples at " + Fmt(resample_hz) + " Hz; a lag search up to " +
                       Fmt(max_lag_s) + " s needs at least " + std::to_string(needed) +
                       " (2 * max_lag_s * resample_hz + 4): too short");
  }
  const std::vector<double> ref = Resample(times_s, reference, resample_hz, count);
  const std::vector<double> del = Resample(times_s, delayed, resample_hz, count);
  if (IsConstant(ref)) {
    return InvalidData(where + "the reference signal is constant (no motion): no lag is defined");
  }
  if (IsConstant(del)) {
    return InvalidData(where + "the delayed signal is constant (no motion): no lag is defined");
  }

  // c[l + L]: delayed[k] against reference[k - l].
  std::vector<double> c(2 * max_lag + 1);
  for (int64_t l = -max_lag; l <= max_lag; ++l) {
    const size_t overlap = count - static_cast<size_t>(std::abs(l));
    const double* d = del.data() + (l > 0 ? l : 0);
    const double* r = ref.data() + (l < 0 ? -l : 0);
    c[l + max_lag] = Pearson(d, r, overlap);
  }
  const size_t best = std::max_element(c.begin(), c.end()) - c.begin();
  if (!(c[best] > 0)) {
    return InvalidData(where + "no lag in [-" + Fmt(max_lag_s) + ", " + Fmt(max_lag_s) +
                       "] s correlates the signals positively (best " + Fmt(c[best]) +
                       "): they do not show the same motion");
  }
  if (best == 0 || best + 1 == c.size()) {
    return InvalidData(where + "the correlation peaks at the edge of the search range (lag " +
                       Fmt((static_cast<double>(best) - max_lag) / resample_hz) +
                       " s): the lag may be larger; raise max_lag_s");
  }
  double offset = 0;
  const double denom = c[best - 1] - 2 * c[best] + c[best + 1];
  if (denom < 0) offset = std::clamp(0.5 * (c[best - 1] - c[best + 1]) / denom, -0.5, 0.5);
  LagEstimate e;
  e.lag_s = (static_cast<double>(best) - max_lag + offset) / resample_hz;
  e.peak_correlation = c[best];
  e.samples = static_cast<int>(count);
  return e;
}

std::vector<double> JointSpeed(std::span<const double> times_s,
                               const std::vector<std::vector<double>>& q) {
  const size_t n = q.size();
  if (n < 2 || times_s.size() != n) return {};
  for (const std::vector<double>& row : q) {
    if (row.size() != q[0].size()) return {};
  }
  std::vector<double> v(n);
  for (size_t t = 1; t < n; ++t) {
    double s = 0;
    for (size_t j = 0; j < q[t].size(); ++j) s += (q[t][j] - q[t - 1][j]) * (q[t][j] - q[t - 1][j]);
    v[t] = std::sqrt(s) / (times_s[t] - times_s[t - 1]);
  }
  v[0] = v[1];
  return v;
}

std::vector<double> DepthMotionEnergy(const std::vector<std::span<const float>>& depth_frames) {
  const size_t n = depth_frames.size();
  if (n < 2) return {};
  for (const std::span<const float>& f : depth_frames) {
    if (f.size() != depth_frames[0].size()) return {};
  }
  auto valid = [](float d) { return std::isfinite(d) && d > 0; };
  std::vector<double> e(n);
  for (size_t t = 1; t < n; ++t) {
    const std::span<const float> a = depth_frames[t - 1], b = depth_frames[t];
    double sum = 0;
    size_t count = 0;
    for (size_t i = 0; i < a.size(); ++i) {
      if (!valid(a[i]) || !valid(b[i])) continue;
      sum += std::abs(static_cast<double>(b[i]) - static_cast<double>(a[i]));
      ++count;
    }
    e[t] = count > 0 ? sum / static_cast<double>(count)
                     : std::numeric_limits<double>::quiet_NaN();
  }
  e[0] = e[1];
  return e;
}

}  // namespace lastcot::calibrate
