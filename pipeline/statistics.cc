#include "pipeline/statistics.h"

#include "pipeline/files.h"

#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <memory>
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

namespace {
struct ValueFile {
  std::string path;
  int64_t rows = 0;
};
// The statistics over value files holding n rows in all (the spill file, or shards' partials),
// given the exact sums, min and max.
Result<std::vector<DimStats>> StatsFromFiles(const std::vector<std::string>& names, int64_t n,
                                             const std::vector<ExactSum>& sums,
                                             const std::vector<double>& min_,
                                             const std::vector<double>& max_,
                                             const std::vector<ValueFile>& files,
                                             const StatsLimits& limits_, int* passes_);
}  // namespace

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
  sum_.assign(dims_, ExactSum());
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
    sum_[d].Add(row[d]);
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
  Result<std::vector<DimStats>> r = [&]() -> Result<std::vector<DimStats>> {
    if (spill_ == nullptr) return FinishInMemory();
    LASTCOT_RETURN_IF_ERROR(FlushBuffer());
    if (std::fflush(spill_) != 0) {
      return IoError("statistics: flushing spill file " + spill_path_ + ": " + Errno());
    }
    return StatsFromFiles(names_, rows_, sum_, min_, max_, {{spill_path_, rows_}}, limits_,
                          &passes_);
  }();
  RemoveSpill();
  buffer_.clear();
  buffer_.shrink_to_fit();
  return r;
}

namespace {

DimStats BaseStats(const std::string& name, const ExactSum& sum, double mn, double mx, int64_t n,
                   long double* mean_ld) {
  DimStats s;
  s.name = name;
  s.min = mn;
  s.max = mx;
  *mean_ld = sum.Value() / static_cast<long double>(n);
  s.mean = mn == mx ? mn : static_cast<double>(*mean_ld);
  return s;
}

double StdFromSumSq(const ExactSum& ss, int64_t n, double mn, double mx) {
  if (mn == mx) return 0.0;
  return static_cast<double>(std::sqrt(ss.Value() / static_cast<long double>(n)));
}

// The squared deviation, rounded once to long double: a function of the value alone, so the exact
// sum of these is the same in any order.
inline long double SquaredDeviation(double v, long double mean) {
  const long double dev = static_cast<long double>(v) - mean;
  return dev * dev;
}

}  // namespace

Result<std::vector<DimStats>> StatsAccumulator::FinishInMemory() {
  std::vector<DimStats> out;
  std::vector<double> col(rows_);
  for (int d = 0; d < dims_; ++d) {
    long double mean_ld = 0.0L;
    DimStats s = BaseStats(names_[d], sum_[d], min_[d], max_[d], rows_, &mean_ld);
    ExactSum ss;
    for (int64_t r = 0; r < rows_; ++r) {
      const double v = buffer_[r * dims_ + d];
      col[r] = v;
      ss.Add(SquaredDeviation(v, mean_ld));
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

namespace {

Result<std::vector<DimStats>> StatsFromFiles(const std::vector<std::string>& names, int64_t n,
                                             const std::vector<ExactSum>& sums,
                                             const std::vector<double>& min_,
                                             const std::vector<double>& max_,
                                             const std::vector<ValueFile>& files,
                                             const StatsLimits& limits_, int* passes_) {
  const int dims_ = static_cast<int>(names.size());
  const int64_t cap = limits_.in_memory_cap;
  const int32_t bins = limits_.histogram_bins;
  const int64_t histogram_cost = int64_t{bins} * 24;
  for (const ValueFile& f : files) {
    std::error_code ec;
    const uintmax_t size = std::filesystem::file_size(f.path, ec);
    if (ec || size != static_cast<uintmax_t>(f.rows) * dims_ * sizeof(double)) {
      return DataLoss("statistics: value file " + f.path + " should hold " +
                      std::to_string(f.rows) + " rows of " + std::to_string(dims_) +
                      " float64 values but " +
                      (ec ? "cannot be read: " + ec.message()
                          : "has " + std::to_string(size) + " bytes"));
    }
  }

  std::vector<long double> mean_ld(dims_);
  std::vector<DimStats> out;
  for (int d = 0; d < dims_; ++d) {
    out.push_back(BaseStats(names[d], sums[d], min_[d], max_[d], n, &mean_ld[d]));
  }
  std::vector<ExactSum> ss(dims_);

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

    // One pass over the files.
    for (const ValueFile& f : files) {
      std::unique_ptr<std::FILE, int (*)(std::FILE*)> file(std::fopen(f.path.c_str(), "rb"),
                                                           &std::fclose);
      if (!file) return IoError("statistics: cannot open value file " + f.path + ": " + Errno());
      int64_t rows_read = 0;
      while (rows_read < f.rows) {
        const int64_t want = std::min<int64_t>(chunk_values / dims_, f.rows - rows_read);
        const size_t got = std::fread(chunk.data(), sizeof(double), want * dims_, file.get());
        if (got != static_cast<size_t>(want * dims_)) {
          return DataLoss("statistics: value file " + f.path + " is short: read " +
                          std::to_string(rows_read * dims_ + static_cast<int64_t>(got)) +
                          " values, expected " + std::to_string(f.rows * dims_) +
                          (std::ferror(file.get()) ? ": " + Errno() : std::string()));
        }
        if (first_pass) {
          for (int64_t r = 0; r < want; ++r) {
            for (int d = 0; d < dims_; ++d) {
              ss[d].Add(SquaredDeviation(chunk[r * dims_ + d], mean_ld[d]));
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
    }
    first_pass = false;
    ++*passes_;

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

}  // namespace

Result<StatsPartial> StatsAccumulator::FinishPartial(const std::string& values_path) {
  if (!sticky_error_.ok()) return sticky_error_;
  if (finished_) return InvalidArgument("statistics: FinishPartial() after Finish()");
  finished_ = true;
  StatsPartial p;
  p.rows = rows_;
  p.sum = sum_;
  p.min = min_;
  p.max = max_;
  p.values_path = values_path;
  if (spill_ == nullptr) {
    const std::string_view bytes(reinterpret_cast<const char*>(buffer_.data()),
                                 buffer_.size() * sizeof(double));
    Status st = WriteFileAtomic(values_path, bytes);
    buffer_.clear();
    buffer_.shrink_to_fit();
    if (!st.ok()) return st;
    return p;
  }
  // The spill file already holds the rows: complete it on disk and rename it into place.
  Status st = FlushBuffer();
  if (st.ok() && (std::fflush(spill_) != 0 || ::fsync(::fileno(spill_)) != 0)) {
    st = IoError("statistics: flushing spill file " + spill_path_ + ": " + Errno());
  }
  if (st.ok() && std::rename(spill_path_.c_str(), values_path.c_str()) != 0) {
    st = IoError("statistics: renaming " + spill_path_ + " to " + values_path + ": " + Errno());
  }
  if (!st.ok()) {
    RemoveSpill();
    return st;
  }
  std::fclose(spill_);
  spill_ = nullptr;
  return p;
}

nlohmann::json StatsPartial::ToJson() const {
  nlohmann::json s = nlohmann::json::array();
  for (const ExactSum& e : sum) s.push_back(e.ToString());
  return {{"rows", rows}, {"sum", s}, {"min", min}, {"max", max}};
}

Result<StatsPartial> StatsPartial::FromJson(const nlohmann::json& j, int dims,
                                            std::string values_path) {
  StatsPartial p;
  p.values_path = std::move(values_path);
  try {
    p.rows = j.at("rows").get<int64_t>();
    p.min = j.at("min").get<std::vector<double>>();
    p.max = j.at("max").get<std::vector<double>>();
    for (const nlohmann::json& s : j.at("sum")) {
      LASTCOT_ASSIGN_OR_RETURN(ExactSum e, ExactSum::Parse(s.get<std::string>()));
      p.sum.push_back(e);
    }
  } catch (const nlohmann::json::exception& e) {
    return InvalidData("statistics partial for " + p.values_path + ": " + e.what());
  }
  if (p.rows < 0 || p.sum.size() != static_cast<size_t>(dims) ||
      p.min.size() != static_cast<size_t>(dims) || p.max.size() != static_cast<size_t>(dims)) {
    return InvalidData("statistics partial for " + p.values_path + ": expected " +
                       std::to_string(dims) + " dims and a row count");
  }
  return p;
}

Result<std::vector<DimStats>> MergeStats(const std::vector<std::string>& names,
                                         const std::vector<StatsPartial>& parts,
                                         StatsLimits limits, int* passes) {
  const int dims = static_cast<int>(names.size());
  if (limits.in_memory_cap < 1) limits.in_memory_cap = 1;
  if (limits.histogram_bins < 2) limits.histogram_bins = 2;
  if (limits.pass_memory_bytes < 1) limits.pass_memory_bytes = 1;
  std::vector<ExactSum> sum(dims);
  std::vector<double> mn(dims, std::numeric_limits<double>::infinity());
  std::vector<double> mx(dims, -std::numeric_limits<double>::infinity());
  std::vector<ValueFile> files;
  int64_t n = 0;
  for (const StatsPartial& p : parts) {
    if (p.sum.size() != static_cast<size_t>(dims) || p.min.size() != p.sum.size() ||
        p.max.size() != p.sum.size()) {
      return InvalidArgument("statistics: partial " + p.values_path + " has " +
                             std::to_string(p.sum.size()) + " dims, expected " +
                             std::to_string(dims));
    }
    if (p.rows == 0) continue;
    for (int d = 0; d < dims; ++d) {
      sum[d].Merge(p.sum[d]);
      mn[d] = std::min(mn[d], p.min[d]);
      mx[d] = std::max(mx[d], p.max[d]);
    }
    files.push_back({p.values_path, p.rows});
    n += p.rows;
  }
  if (dims > 0 && n == 0) return InvalidArgument("statistics: no values were added");
  int local_passes = 0;
  return StatsFromFiles(names, n, sum, mn, mx, files, limits, passes ? passes : &local_passes);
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
