#include "pipeline/statistics.h"

#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <utility>

namespace lastcot {

namespace {

constexpr double kQuantiles[2] = {0.01, 0.99};

std::string Errno() { return std::strerror(errno); }

// Values per read/write chunk of the spill file: bounded by the memory cap, a whole number of rows.
int64_t ChunkValues(int64_t cap, int dims) {
  int64_t v = std::min<int64_t>(std::max<int64_t>(cap, 1), int64_t{1} << 16);
  v = std::max<int64_t>(v / dims, 1) * dims;
  return v;
}

// The order statistic(s) one quantile needs, narrowed pass by pass. The candidate set is always
// the values in the closed range [cmin, cmax] (all copies of a value fall in the same histogram
// bin, so every narrowing step keeps a value range); `below` values lie under it.
struct Target {
  int dim = 0;
  int which = 0;  // index into kQuantiles
  QuantilePlan plan;
  bool need_upper = false;
  int64_t below = 0;
  int64_t count = 0;
  double cmin = 0.0;
  double cmax = 0.0;
  bool have_lower = false;
  bool have_upper = false;
  double lower = 0.0;
  double upper = 0.0;
};

// Monotone non-decreasing map of [cmin, cmax] onto 0..bins-1 (cmin -> 0, cmax -> bins-1), safe for
// ranges that overflow (halved) and for tiny ranges (divide, never multiply by a huge scale).
struct BinMap {
  double lo = 0.0;
  double width = 1.0;
  bool halve = false;
  int32_t bins = 2;

  BinMap(double cmin, double cmax, int32_t n) : lo(cmin), bins(n) {
    width = cmax - cmin;
    if (!std::isfinite(width)) {
      halve = true;
      width = cmax * 0.5 - cmin * 0.5;
    }
  }
  int32_t operator()(double v) const {
    const double t = halve ? (v * 0.5 - lo * 0.5) / width : (v - lo) / width;
    const double s = t * bins;
    if (!(s > 0.0)) return 0;
    if (s >= bins) return bins - 1;
    return static_cast<int32_t>(s);
  }
};

// Reads the two ranks of `plan` from `values` (reordered) and interpolates like numpy.
double QuantileInMemory(std::vector<double>& values, const QuantilePlan& plan) {
  auto lo_it = values.begin() + plan.lower_rank;
  std::nth_element(values.begin(), lo_it, values.end());
  const double a = *lo_it;
  double b = a;
  if (plan.upper_rank != plan.lower_rank) b = *std::min_element(lo_it + 1, values.end());
  return NumpyLerp(a, b, plan.gamma);
}

}  // namespace

QuantilePlan PlanQuantile(int64_t n, double q) {
  // numpy 1.24 `_quantile`, method "linear": virtual = (n - 1) * q; previous = floor(virtual),
  // next = previous + 1; both = n - 1 when virtual >= n - 1, both = 0 when virtual < 0;
  // gamma = virtual - previous.
  QuantilePlan p;
  if (n <= 0) return p;
  const double virtual_index = static_cast<double>(n - 1) * q;
  if (virtual_index >= static_cast<double>(n - 1)) {
    p.lower_rank = p.upper_rank = n - 1;
    p.gamma = 0.0;  // numpy's weight here is irrelevant: both neighbours are the same value
  } else if (virtual_index < 0.0) {
    p.lower_rank = p.upper_rank = 0;
    p.gamma = 0.0;
  } else {
    const double prev = std::floor(virtual_index);
    p.lower_rank = static_cast<int64_t>(prev);
    p.upper_rank = p.lower_rank + 1;
    p.gamma = virtual_index - prev;
  }
  return p;
}

double NumpyLerp(double a, double b, double t) {
  const double diff = b - a;
  if (t >= 0.5) return b - diff * (1.0 - t);
  return a + diff * t;
}

StatsAccumulator::StatsAccumulator(int dims, std::vector<std::string> names, std::string spill_dir,
                                   StatsLimits limits)
    : dims_(std::max(dims, 0)),
      names_(std::move(names)),
      spill_dir_(std::move(spill_dir)),
      limits_(limits) {
  if (limits_.in_memory_cap < 1) limits_.in_memory_cap = 1;
  if (limits_.histogram_bins < 2) limits_.histogram_bins = 2;
  if (limits_.pass_memory_bytes < 1) limits_.pass_memory_bytes = 1;
  for (size_t i = names_.size(); i < static_cast<size_t>(dims_); ++i) {
    names_.push_back("dim" + std::to_string(i));
  }
  names_.resize(dims_);
  sum_.assign(dims_, 0.0L);
  sum_c_.assign(dims_, 0.0L);
  min_.assign(dims_, std::numeric_limits<double>::infinity());
  max_.assign(dims_, -std::numeric_limits<double>::infinity());
}

StatsAccumulator::~StatsAccumulator() { RemoveSpill(); }

void StatsAccumulator::RemoveSpill() {
  if (spill_ != nullptr) {
    std::fclose(spill_);
    spill_ = nullptr;
    ::unlink(spill_path_.c_str());
  }
}

Status StatsAccumulator::Add(const double* row) {
  if (!sticky_error_.ok()) return sticky_error_;
  if (finished_) return InvalidArgument("statistics: Add() after Finish()");
  for (int d = 0; d < dims_; ++d) {
    if (!std::isfinite(row[d])) {
      return InvalidData("statistics: row " + std::to_string(rows_) + ": " + names_[d] +
                         ": non-finite value " + std::to_string(row[d]));
    }
  }
  for (int d = 0; d < dims_; ++d) {
    const long double x = row[d];
    // Neumaier's compensated sum in long double.
    const long double t = sum_[d] + x;
    if (std::fabs(sum_[d]) >= std::fabs(x)) {
      sum_c_[d] += (sum_[d] - t) + x;
    } else {
      sum_c_[d] += (x - t) + sum_[d];
    }
    sum_[d] = t;
    min_[d] = std::min(min_[d], row[d]);
    max_[d] = std::max(max_[d], row[d]);
  }
  buffer_.insert(buffer_.end(), row, row + dims_);
  ++rows_;
  Status st;
  if (spill_ == nullptr) {
    if (static_cast<int64_t>(buffer_.size()) > limits_.in_memory_cap) st = StartSpill();
  } else if (static_cast<int64_t>(buffer_.size()) >= ChunkValues(limits_.in_memory_cap, dims_)) {
    st = FlushBuffer();
  }
  if (!st.ok()) sticky_error_ = st;
  return st;
}

Status StatsAccumulator::StartSpill() {
  std::string tmpl = (spill_dir_.empty() ? std::string(".") : spill_dir_) + "/stats-XXXXXX.tmp";
  std::vector<char> path(tmpl.begin(), tmpl.end());
  path.push_back('\0');
  const int fd = ::mkstemps(path.data(), 4);
  if (fd < 0) {
    return IoError("statistics: cannot create spill file in " + spill_dir_ + ": " + Errno());
  }
  spill_path_ = path.data();
  spill_ = ::fdopen(fd, "w+b");
  if (spill_ == nullptr) {
    const std::string err = Errno();
    ::close(fd);
    ::unlink(spill_path_.c_str());
    return IoError("statistics: cannot open spill file " + spill_path_ + ": " + err);
  }
  spilled_ = true;
  Status st = FlushBuffer();
  buffer_.shrink_to_fit();
  return st;
}

Status StatsAccumulator::FlushBuffer() {
  if (buffer_.empty()) return Status::Ok();
  const size_t n = std::fwrite(buffer_.data(), sizeof(double), buffer_.size(), spill_);
  if (n != buffer_.size()) {
    return IoError("statistics: writing spill file " + spill_path_ + ": " + Errno());
  }
  buffer_.clear();
  return Status::Ok();
}

Result<std::vector<DimStats>> StatsAccumulator::Finish() {
  if (!sticky_error_.ok()) return sticky_error_;
  if (finished_) return InvalidArgument("statistics: Finish() called twice");
  finished_ = true;
  if (dims_ > 0 && rows_ == 0) {
    RemoveSpill();
    return InvalidArgument("statistics: no values were added");
  }
  Result<std::vector<DimStats>> r = spill_ == nullptr ? FinishInMemory() : FinishFromSpill();
  RemoveSpill();
  buffer_.clear();
  buffer_.shrink_to_fit();
  return r;
}

namespace {

DimStats BaseStats(const std::string& name, long double sum, long double comp, double mn, double mx,
                   int64_t n, long double* mean_ld) {
  DimStats s;
  s.name = name;
  s.min = mn;
  s.max = mx;
  *mean_ld = (sum + comp) / static_cast<long double>(n);
  s.mean = mn == mx ? mn : static_cast<double>(*mean_ld);
  return s;
}

double StdFromSumSq(long double ss, int64_t n, double mn, double mx) {
  if (mn == mx) return 0.0;
  return static_cast<double>(std::sqrt(ss / static_cast<long double>(n)));
}

}  // namespace

Result<std::vector<DimStats>> StatsAccumulator::FinishInMemory() {
  std::vector<DimStats> out;
  std::vector<double> col(rows_);
  for (int d = 0; d < dims_; ++d) {
    long double mean_ld = 0.0L;
    DimStats s = BaseStats(names_[d], sum_[d], sum_c_[d], min_[d], max_[d], rows_, &mean_ld);
    long double ss = 0.0L;
    for (int64_t r = 0; r < rows_; ++r) {
      const double v = buffer_[r * dims_ + d];
      col[r] = v;
      const long double dev = static_cast<long double>(v) - mean_ld;
      ss += dev * dev;
    }
    s.std = StdFromSumSq(ss, rows_, s.min, s.max);
    double* q[2] = {&s.q01, &s.q99};
    for (int w = 0; w < 2; ++w) {
      *q[w] = s.min == s.max ? s.min : QuantileInMemory(col, PlanQuantile(rows_, kQuantiles[w]));
    }
    out.push_back(std::move(s));
  }
  return out;
}

Result<std::vector<DimStats>> StatsAccumulator::FinishFromSpill() {
  LASTCOT_RETURN_IF_ERROR(FlushBuffer());
  if (std::fflush(spill_) != 0) {
    return IoError("statistics: flushing spill file " + spill_path_ + ": " + Errno());
  }
  const int64_t n = rows_;
  const int64_t cap = limits_.in_memory_cap;
  const int32_t bins = limits_.histogram_bins;
  const int64_t histogram_cost = int64_t{bins} * 24;

  std::vector<long double> mean_ld(dims_);
  std::vector<DimStats> out;
  for (int d = 0; d < dims_; ++d) {
    out.push_back(BaseStats(names_[d], sum_[d], sum_c_[d], min_[d], max_[d], n, &mean_ld[d]));
  }
  std::vector<long double> ss(dims_, 0.0L);

  std::vector<Target> targets;
  for (int d = 0; d < dims_; ++d) {
    for (int w = 0; w < 2; ++w) {
      Target t;
      t.dim = d;
      t.which = w;
      t.plan = PlanQuantile(n, kQuantiles[w]);
      t.need_upper = t.plan.upper_rank != t.plan.lower_rank;
      t.below = 0;
      t.count = n;
      t.cmin = min_[d];
      t.cmax = max_[d];
      targets.push_back(t);
    }
  }

  const int64_t chunk_values = ChunkValues(cap, dims_);
  std::vector<double> chunk(chunk_values);
  bool first_pass = true;
  // Each pass strictly shrinks every histogrammed candidate set, so this terminates; the bound
  // only guards against a bug turning into an endless loop.
  for (int guard = 0; guard < 100000; ++guard) {
    // Resolve what needs no pass: candidates all equal (ties, constant dims).
    std::vector<Target*> pending;
    for (Target& t : targets) {
      if (t.have_lower) continue;
      if (t.cmin == t.cmax) {
        t.lower = t.cmin;
        t.have_lower = true;
        if (t.need_upper && !t.have_upper) {
          if (t.plan.upper_rank >= t.below + t.count) {
            return Internal("statistics: quantile narrowing lost the upper neighbour");
          }
          t.upper = t.cmin;
          t.have_upper = true;
        }
        continue;
      }
      pending.push_back(&t);
    }
    if (pending.empty()) break;

    // Take as many targets as the pass memory allows (at least one).
    std::vector<Target*> group;
    int64_t used = 0;
    for (Target* t : pending) {
      const int64_t cost = t->count <= cap ? t->count * 8 : histogram_cost;
      if (!group.empty() && used + cost > limits_.pass_memory_bytes) continue;
      group.push_back(t);
      used += cost;
    }

    struct Work {
      bool gather = false;
      std::vector<double> values;
      std::vector<int64_t> counts;
      std::vector<double> bmin, bmax;
    };
    std::vector<Work> work(group.size());
    std::vector<BinMap> maps;
    for (size_t i = 0; i < group.size(); ++i) {
      Target& t = *group[i];
      work[i].gather = t.count <= cap;
      maps.emplace_back(t.cmin, t.cmax, bins);
      if (work[i].gather) {
        work[i].values.reserve(t.count);
      } else {
        work[i].counts.assign(bins, 0);
        work[i].bmin.assign(bins, std::numeric_limits<double>::infinity());
        work[i].bmax.assign(bins, -std::numeric_limits<double>::infinity());
      }
    }

    // One pass over the file.
    if (std::fseek(spill_, 0, SEEK_SET) != 0) {
      return IoError("statistics: seeking spill file " + spill_path_ + ": " + Errno());
    }
    int64_t rows_read = 0;
    while (rows_read < n) {
      const int64_t want = std::min<int64_t>(chunk_values / dims_, n - rows_read);
      const size_t got = std::fread(chunk.data(), sizeof(double), want * dims_, spill_);
      if (got != static_cast<size_t>(want * dims_)) {
        return DataLoss("statistics: spill file " + spill_path_ + " is short: read " +
                        std::to_string(rows_read * dims_ + static_cast<int64_t>(got)) +
                        " values, wrote " + std::to_string(n * dims_) +
                        (std::ferror(spill_) ? ": " + Errno() : std::string()));
      }
      if (first_pass) {
        for (int64_t r = 0; r < want; ++r) {
          for (int d = 0; d < dims_; ++d) {
            const long double dev = static_cast<long double>(chunk[r * dims_ + d]) - mean_ld[d];
            ss[d] += dev * dev;
          }
        }
      }
      for (size_t i = 0; i < group.size(); ++i) {
        const Target& t = *group[i];
        Work& wk = work[i];
        const BinMap& map = maps[i];
        const double* p = chunk.data() + t.dim;
        for (int64_t r = 0; r < want; ++r, p += dims_) {
          const double v = *p;
          if (v < t.cmin || v > t.cmax) continue;
          if (wk.gather) {
            wk.values.push_back(v);
          } else {
            const int32_t b = map(v);
            ++wk.counts[b];
            if (v < wk.bmin[b]) wk.bmin[b] = v;
            if (v > wk.bmax[b]) wk.bmax[b] = v;
          }
        }
      }
      rows_read += want;
    }
    first_pass = false;
    ++passes_;

    for (size_t i = 0; i < group.size(); ++i) {
      Target& t = *group[i];
      Work& wk = work[i];
      if (wk.gather) {
        if (static_cast<int64_t>(wk.values.size()) != t.count) {
          return Internal("statistics: spill re-read found " + std::to_string(wk.values.size()) +
                          " candidates, expected " + std::to_string(t.count));
        }
        const int64_t r = t.plan.lower_rank - t.below;
        if (r < 0 || r >= t.count) return Internal("statistics: quantile rank outside candidates");
        auto it = wk.values.begin() + r;
        std::nth_element(wk.values.begin(), it, wk.values.end());
        t.lower = *it;
        t.have_lower = true;
        if (t.need_upper && !t.have_upper) {
          if (r + 1 >= t.count) return Internal("statistics: upper neighbour outside candidates");
          t.upper = *std::min_element(it + 1, wk.values.end());
          t.have_upper = true;
        }
        continue;
      }
      int64_t total = 0;
      for (int64_t c : wk.counts) total += c;
      if (total != t.count) {
        return Internal("statistics: spill re-read histogrammed " + std::to_string(total) +
                        " candidates, expected " + std::to_string(t.count));
      }
      int64_t acc = t.below;
      int32_t b = 0;
      for (; b < bins; ++b) {
        if (t.plan.lower_rank < acc + wk.counts[b]) break;
        acc += wk.counts[b];
      }
      if (b == bins) return Internal("statistics: quantile rank outside histogram");
      t.below = acc;
      t.count = wk.counts[b];
      t.cmin = wk.bmin[b];
      t.cmax = wk.bmax[b];
      if (t.need_upper && !t.have_upper && t.plan.upper_rank >= t.below + t.count) {
        int32_t b2 = b + 1;
        while (b2 < bins && wk.counts[b2] == 0) ++b2;
        if (b2 == bins) return Internal("statistics: upper neighbour outside histogram");
        t.upper = wk.bmin[b2];
        t.have_upper = true;
      }
    }
  }
  for (const Target& t : targets) {
    if (!t.have_lower) return Internal("statistics: quantile narrowing did not converge");
  }

  for (int d = 0; d < dims_; ++d) out[d].std = StdFromSumSq(ss[d], n, out[d].min, out[d].max);
  for (const Target& t : targets) {
    const double v = NumpyLerp(t.lower, t.need_upper ? t.upper : t.lower, t.plan.gamma);
    (t.which == 0 ? out[t.dim].q01 : out[t.dim].q99) = v;
  }
  return out;
}

nlohmann::json MakeStatsBlockJson(const std::vector<DimStats>& stats,
                                  const std::vector<bool>& mask) {
  nlohmann::json mean = nlohmann::json::array(), std = nlohmann::json::array(),
                 mx = nlohmann::json::array(), mn = nlohmann::json::array(),
                 q01 = nlohmann::json::array(), q99 = nlohmann::json::array(),
                 m = nlohmann::json::array(), names = nlohmann::json::array();
  for (size_t i = 0; i < stats.size(); ++i) {
    const DimStats& s = stats[i];
    mean.push_back(s.mean);
    std.push_back(s.std);
    mx.push_back(s.max);
    mn.push_back(s.min);
    q01.push_back(s.q01);
    q99.push_back(s.q99);
    m.push_back(i < mask.size() ? static_cast<bool>(mask[i]) : true);
    names.push_back(s.name);
  }
  nlohmann::json j;
  j["mean"] = mean;
  j["std"] = std;
  j["max"] = mx;
  j["min"] = mn;
  j["q01"] = q01;
  j["q99"] = q99;
  j["p01"] = q01;
  j["p99"] = q99;
  j["mask"] = m;
  j["names"] = names;
  return j;
}

nlohmann::json MakeDatasetStatisticsJson(const std::string& dataset_name,
                                         const std::vector<DimStats>& action_stats,
                                         const std::vector<bool>& action_mask,
                                         const std::vector<DimStats>& state_stats,
                                         const std::vector<bool>& state_mask,
                                         int64_t num_transitions, int64_t num_trajectories,
                                         const std::string& state_key) {
  nlohmann::json inner;
  inner["action"] = MakeStatsBlockJson(action_stats, action_mask);
  inner[state_key] = MakeStatsBlockJson(state_stats, state_mask);
  inner["num_transitions"] = num_transitions;
  inner["num_trajectories"] = num_trajectories;
  nlohmann::json j;
  j[dataset_name] = std::move(inner);
  return j;
}

}  // namespace lastcot
