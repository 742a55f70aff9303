// Exact per-dimension dataset statistics with memory bounded independently of the number of rows,
// and the OpenVLA / Octo `dataset_statistics.json` layout.
//
// The numbers match numpy on the whole dataset (all steps of all episodes, never per-episode
// averages; see field notes "Statistics and normalisation"):
//   mean = np.mean(x), std = np.std(x) (population, ddof=0), min, max,
//   q01 = np.quantile(x, 0.01), q99 = np.quantile(x, 0.99) (numpy's default method "linear":
//   virtual index (n-1)*q, interpolation between the two neighbouring order statistics with
//   numpy's own lerp formula, so quantiles are bit-identical to numpy's).
// Mean and std are exact sums (ExactSum: the sum of the values, then in a second pass over the data
// the sum of the squared deviations from the mean, each square rounded once to long double) divided
// by n, so they agree with numpy to ~1e-13 of the data's magnitude (numpy's float64 summation is
// the less accurate of the two) and do not depend on the order of the rows.
//
// Order independence is what makes the statistics mergeable exactly: a shard's StatsPartial (its
// row count, exact sums, min, max and a file of its values) and MergeStats over all shards'
// partials give bit-identical results to one accumulator fed every row, in any split. The
// quantiles come from the same histogram narrowing over the partials' value files (exact: no
// sketch, no rank error).
//
// Memory: while rows * dims <= limits.in_memory_cap the values stay in memory and Finish() uses
// nth_element directly. Beyond that the values go to a temporary file
// `<spill_dir>/stats-XXXXXX.tmp` (deleted by Finish() and by the destructor) and Finish() finds
// each needed order statistic by histogram narrowing passes over the file: histogram the candidates
// into `histogram_bins` bins over [candidate min, candidate max], keep the bin holding the wanted
// rank, repeat until the candidates fit in `in_memory_cap` values (then nth_element) or are all
// equal (heavy ties, gripper 0/1). Every pass shrinks the candidate range by the bin count, so a
// few passes suffice. Both paths give bit-identical results.
//
// Usage:
//   StatsAccumulator acc(7, names, workspace_tmp_dir);
//   for (episode : episodes) for (step : steps) LASTCOT_RETURN_IF_ERROR(acc.Add(row));
//   LASTCOT_ASSIGN_OR_RETURN(std::vector<DimStats> stats, acc.Finish());
//   nlohmann::json j = MakeDatasetStatisticsJson("bridge", stats, mask, state_stats, state_mask,
//                                                num_steps, num_episodes);
#pragma once

#include <cstdint>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pipeline/exact_sum.h"
#include "pipeline/status.h"

namespace lastcot {

struct DimStats {
  std::string name;
  double mean = 0.0;
  double std = 0.0;  // population (ddof = 0), like np.std
  double min = 0.0;
  double max = 0.0;
  double q01 = 0.0;  // np.quantile(x, 0.01)
  double q99 = 0.0;  // np.quantile(x, 0.99)
};

// np.quantile(sorted, q) given the order statistics: the two ranks numpy reads and its weight.
struct QuantilePlan {
  int64_t lower_rank = 0;  // 0-based rank in ascending order
  int64_t upper_rank = 0;  // lower_rank + 1, or lower_rank when at the top
  double gamma = 0.0;      // interpolation weight, exactly numpy's
};
QuantilePlan PlanQuantile(int64_t n, double q);
// numpy's _lerp(a, b, t): a + (b - a) * t, or b - (b - a) * (1 - t) when t >= 0.5.
double NumpyLerp(double a, double b, double t);

struct StatsLimits {
  // Most values held in memory: the in-memory fast path while rows * dims fits, the size at which a
  // narrowing pass switches to nth_element, and the write buffer of the spill file.
  int64_t in_memory_cap = int64_t{1} << 20;
  int32_t histogram_bins = 1 << 16;  // >= 2
  // Memory for one narrowing pass (histograms at 24 bytes/bin and gathered candidates at 8 bytes
  // each); quantile targets that do not fit are handled in further passes. At least one target is
  // always processed per pass. With the defaults an accumulator holds at most ~8 MiB of values
  // plus this, whatever the number of rows.
  int64_t pass_memory_bytes = int64_t{16} << 20;
};

// The statistics contribution of some rows (a shard): enough to merge exactly with the others.
struct StatsPartial {
  int64_t rows = 0;
  std::vector<ExactSum> sum;  // per dim
  std::vector<double> min, max;
  std::string values_path;    // the rows: row-major little-endian float64, rows * dims values

  // Without values_path (the part manifest sits beside the file).
  nlohmann::json ToJson() const;
  static Result<StatsPartial> FromJson(const nlohmann::json& j, int dims, std::string values_path);
};

class StatsAccumulator {
 public:
  // `names` has `dims` entries (copied into DimStats::name). `spill_dir` must exist when the data
  // outgrows memory; it is only touched then.
  StatsAccumulator(int dims, std::vector<std::string> names, std::string spill_dir,
                   StatsLimits limits = {});
  ~StatsAccumulator();
  StatsAccumulator(const StatsAccumulator&) = delete;
  StatsAccumulator& operator=(const StatsAccumulator&) = delete;

  // One step: `row` points at dims() values. Non-finite values are kInvalidData (naming the dim and
  // the 0-based row count); spill-file failures are kIoError.
  Status Add(const double* row);

  // Statistics per dim, in dim order. kInvalidArgument when no row was added (and dims > 0), or
  // when called twice. Deletes the spill file.
  Result<std::vector<DimStats>> Finish();

  // Instead of Finish(), for a shard: writes every added value to `values_path` (atomically; the
  // spill file is renamed there when there is one) and returns the partial for MergeStats. Zero
  // rows is fine (an empty shard).
  Result<StatsPartial> FinishPartial(const std::string& values_path);

  int dims() const { return dims_; }
  int64_t rows() const { return rows_; }
  bool spilled() const { return spilled_; }
  // The spill file's path (kept after its deletion, for logs); empty when never spilled.
  const std::string& spill_path() const { return spill_path_; }
  int passes() const { return passes_; }  // passes over the spill file made by Finish()

 private:
  Status StartSpill();
  Status FlushBuffer();
  Result<std::vector<DimStats>> FinishInMemory();
  void RemoveSpill();

  int dims_;
  std::vector<std::string> names_;
  std::string spill_dir_;
  StatsLimits limits_;
  int64_t rows_ = 0;
  bool finished_ = false;
  Status sticky_error_;  // first Add() failure; later calls return it

  std::vector<ExactSum> sum_;
  std::vector<double> min_;
  std::vector<double> max_;

  std::vector<double> buffer_;  // row-major: all values (in memory) or the unwritten tail (spill)
  std::FILE* spill_ = nullptr;
  bool spilled_ = false;
  std::string spill_path_;
  int passes_ = 0;
};

// The statistics of all the partials' rows together (`names` has one entry per dim): bit-identical
// to StatsAccumulator::Finish() over the same rows in any order. Reads the value files (one pass
// for std, then the narrowing passes); `passes`, when given, receives the count. Value files whose
// size does not match their row count are kDataLoss naming the file.
Result<std::vector<DimStats>> MergeStats(const std::vector<std::string>& names,
                                         const std::vector<StatsPartial>& parts,
                                         StatsLimits limits = {}, int* passes = nullptr);

// OpenVLA's dataset_statistics layout (Octo's p01/p99 duplicates included):
// {"<dataset_name>": {"action": {"mean", "std", "max", "min", "q01", "q99", "p01", "p99", "mask",
//  "names"}, "<state_key>": {...}, "num_transitions": N, "num_trajectories": M}}.
// `state_key` is "proprio" for OpenVLA/Octo; LaST0's statistics file calls it "state".
// Masks must have one entry per dim (checked by the caller; missing entries are written as true).
nlohmann::json MakeDatasetStatisticsJson(const std::string& dataset_name,
                                         const std::vector<DimStats>& action_stats,
                                         const std::vector<bool>& action_mask,
                                         const std::vector<DimStats>& state_stats,
                                         const std::vector<bool>& state_mask,
                                         int64_t num_transitions, int64_t num_trajectories,
                                         const std::string& state_key = "proprio");
// One block: {"mean": [...], ..., "mask": [...], "names": [...]}.
nlohmann::json MakeStatsBlockJson(const std::vector<DimStats>& stats,
                                  const std::vector<bool>& mask);

}  // namespace lastcot
