#include "stages/validate/diagnostics.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <utility>

namespace lastcot {

namespace {

Status OptError(const std::string& field, const std::string& what) {
  return InvalidArgument("diagnostics options: " + field + " " + what);
}

// SplitMix64 (Steele, Lea, Flood 2014): a fixed, library-independent hash of the vector index.
uint64_t SplitMix64(uint64_t x) {
  uint64_t z = x + 0x9E3779B97F4A7C15ull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}
constexpr uint64_t kSampleSeed = 0x6C617374636F7400ull;  // "lastcot\0"

Json NumberOrNull(double v, bool valid) { return valid && std::isfinite(v) ? Json(v) : Json(); }

}  // namespace

// ---------------------------------------------------------------------------------------------
// Options

Status DiagnosticsOptions::Validate() const {
  if (strides.empty()) return OptError("strides", "must not be empty");
  if (static_cast<int>(strides.size()) > kMaxStrides) {
    return OptError("strides", "must have at most " + std::to_string(kMaxStrides) +
                                   " entries (got " + std::to_string(strides.size()) + ")");
  }
  for (size_t i = 0; i < strides.size(); ++i) {
    const std::string field = "strides[" + std::to_string(i) + "]";
    if (strides[i] < 1) {
      return OptError(field, "must be >= 1 (got " + std::to_string(strides[i]) + ")");
    }
    for (size_t j = 0; j < i; ++j) {
      if (strides[j] == strides[i]) {
        return OptError(field, "duplicates strides[" + std::to_string(j) + "] (" +
                                   std::to_string(strides[i]) + ")");
      }
    }
  }
  if (horizon < 1 || horizon > kMaxHorizon) {
    return OptError("horizon", "must be in 1.." + std::to_string(kMaxHorizon) + " (got " +
                                   std::to_string(horizon) + ")");
  }
  if (pca_components < 1 || pca_components > kMaxPcaComponents) {
    return OptError("pca_components", "must be in 1.." + std::to_string(kMaxPcaComponents) +
                                          " (got " + std::to_string(pca_components) + ")");
  }
  if (max_pca_points < 0 || max_pca_points > kMaxPcaPoints) {
    return OptError("max_pca_points", "must be in 0.." + std::to_string(kMaxPcaPoints) + " (got " +
                                          std::to_string(max_pca_points) + ")");
  }
  return Status::Ok();
}

Json DiagnosticsOptions::ToJson() const {
  return Json{{"strides", strides},
              {"horizon", horizon},
              {"standardize", standardize},
              {"pca_components", pca_components},
              {"max_pca_points", max_pca_points}};
}

Result<DiagnosticsOptions> DiagnosticsOptions::FromJson(const Json& j) {
  const std::string where = "diagnostics options";
  DiagnosticsOptions o;
  if (j.is_null()) return o;
  if (!j.is_object()) {
    return InvalidArgument(where + ": expected a JSON object, got " + j.type_name());
  }
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(
      j, {"strides", "horizon", "standardize", "pca_components", "max_pca_points"}, where));
  auto type_error = [&](const std::string& key, const char* want, const Json& v) {
    return InvalidArgument(where + ": " + key + ": expected " + want + ", got " + v.type_name() +
                           " " + DumpLine(v));
  };
  auto to_int = [&](const std::string& key, const Json& v, int* out) -> Status {
    if (!v.is_number_integer()) return type_error(key, "an integer", v);
    if (v.is_number_unsigned() ? v.get<uint64_t>() > uint64_t{std::numeric_limits<int>::max()}
                               : (v.get<int64_t>() > std::numeric_limits<int>::max() ||
                                  v.get<int64_t>() < std::numeric_limits<int>::min())) {
      return type_error(key, "a 32-bit integer", v);
    }
    *out = static_cast<int>(v.get<int64_t>());
    return Status::Ok();
  };
  auto get_int = [&](const char* key, int* out) -> Status {
    if (!j.contains(key) || j.at(key).is_null()) return Status::Ok();
    return to_int(key, j.at(key), out);
  };
  if (j.contains("strides") && !j.at("strides").is_null()) {
    const Json& v = j.at("strides");
    if (!v.is_array()) return type_error("strides", "a list of integers", v);
    o.strides.clear();
    for (size_t i = 0; i < v.size(); ++i) {
      int s = 0;
      LASTCOT_RETURN_IF_ERROR(to_int("strides[" + std::to_string(i) + "]", v[i], &s));
      o.strides.push_back(s);
    }
  }
  LASTCOT_RETURN_IF_ERROR(get_int("horizon", &o.horizon));
  LASTCOT_RETURN_IF_ERROR(get_int("pca_components", &o.pca_components));
  LASTCOT_RETURN_IF_ERROR(get_int("max_pca_points", &o.max_pca_points));
  if (j.contains("standardize") && !j.at("standardize").is_null()) {
    const Json& v = j.at("standardize");
    if (!v.is_boolean()) return type_error("standardize", "a boolean", v);
    o.standardize = v.get<bool>();
  }
  LASTCOT_RETURN_IF_ERROR(o.Validate());
  return o;
}

// ---------------------------------------------------------------------------------------------
// StrideDiagnostics

StrideDiagnostics::StrideDiagnostics(int dims, DiagnosticsOptions options)
    : dims_(dims), options_(std::move(options)) {
  init_status_ = options_.Validate();
  if (!init_status_.ok()) return;
  if (dims < 1 || dims > kMaxDims) {
    init_status_ = InvalidArgument("diagnostics: dims must be in 1.." + std::to_string(kMaxDims) +
                                   " (got " + std::to_string(dims) + ")");
    return;
  }
  const int h = options_.horizon;
  shift_ = Eigen::VectorXd::Zero(dims);
  sum_ = Eigen::VectorXd::Zero(dims);
  sum_sq_ = Eigen::VectorXd::Zero(dims);
  min_ = Eigen::VectorXd::Constant(dims, std::numeric_limits<double>::infinity());
  max_ = Eigen::VectorXd::Constant(dims, -std::numeric_limits<double>::infinity());
  scatter_ = Eigen::MatrixXd::Zero(dims, dims);
  block_.resize(kCovarianceBlockRows, dims);
  auto make_row = [&](int stride) {
    Row r;
    r.stride = stride;
    r.sq_diff.assign(static_cast<size_t>(h) * dims, 0.0);
    r.pairs.assign(h, 0);
    r.gap_sum.assign(h, 0);
    r.norm_sum.assign(h, 0.0);
    r.pass2_pairs.assign(h, 0);
    return r;
  };
  for (int s : options_.strides) rows_.push_back(make_row(s));
  rows_.push_back(make_row(0));
  sample_.resize(options_.max_pca_points, dims);
  heap_.reserve(options_.max_pca_points);
  scratch_.assign(dims, 0.0);
}

void StrideDiagnostics::AccumulatePair(const double* a, const double* b, int64_t gap, int k,
                                       Row* row) {
  const size_t ki = static_cast<size_t>(k - 1);
  if (!second_pass_) {
    double* sq = row->sq_diff.data() + ki * dims_;
    double norm2 = 0;
    for (int j = 0; j < dims_; ++j) {
      const double d = b[j] - a[j];
      sq[j] += d * d;
      norm2 += d * d;
    }
    ++row->pairs[ki];
    row->gap_sum[ki] += gap;
    // Unstandardised: the raw norm is the reported one, no second pass needed.
    if (!options_.standardize) row->norm_sum[ki] += std::sqrt(norm2);
  } else {
    const double* w = pass2_inv_sigma_.data();
    double norm2 = 0;
    for (int j = 0; j < dims_; ++j) {
      const double d = (b[j] - a[j]) * w[j];
      norm2 += d * d;
    }
    ++row->pass2_pairs[ki];
    row->norm_sum[ki] += std::sqrt(norm2);
  }
}

void StrideDiagnostics::AddToMoments(const double* x) {
  if (num_vectors_ == 0) shift_ = Eigen::Map<const Eigen::VectorXd>(x, dims_);
  auto d = block_.row(block_rows_);
  for (int j = 0; j < dims_; ++j) {
    const double v = x[j] - shift_[j];
    d[j] = v;
    sum_[j] += v;
    sum_sq_[j] += v * v;
    min_[j] = std::min(min_[j], x[j]);
    max_[j] = std::max(max_[j], x[j]);
  }
  if (++block_rows_ == kCovarianceBlockRows) FlushCovarianceBlock();

  // Bottom-k by hash of the global index: a uniform sample that does not depend on how the
  // vectors are split into episodes.
  const int cap = options_.max_pca_points;
  if (cap > 0) {
    const SampleKey key{SplitMix64(static_cast<uint64_t>(num_vectors_) ^ kSampleSeed), num_vectors_,
                        0};
    auto less = [](const SampleKey& l, const SampleKey& r) {
      return l.hash != r.hash ? l.hash < r.hash : l.index < r.index;
    };
    int slot = -1;
    if (static_cast<int>(heap_.size()) < cap) {
      slot = static_cast<int>(heap_.size());
    } else if (less(key, heap_.front())) {
      std::pop_heap(heap_.begin(), heap_.end(), less);
      slot = heap_.back().slot;
      heap_.pop_back();
    }
    if (slot >= 0) {
      sample_.row(slot) = Eigen::Map<const Eigen::RowVectorXd>(x, dims_);
      heap_.push_back(SampleKey{key.hash, key.index, slot});
      std::push_heap(heap_.begin(), heap_.end(), less);
    }
  }
  ++num_vectors_;
}

void StrideDiagnostics::FlushCovarianceBlock() {
  if (block_rows_ == 0) return;
  scatter_.selfadjointView<Eigen::Lower>().rankUpdate(block_.topRows(block_rows_).transpose());
  block_rows_ = 0;
}

Status StrideDiagnostics::AddEpisode(std::span<const double> values, int64_t steps,
                                     const std::vector<int64_t>& keyframes) {
  if (!init_status_.ok()) return init_status_;
  // --- Check everything first: a failed call changes nothing.
  if (steps < 0) return InvalidArgument("steps must be >= 0 (got " + std::to_string(steps) + ")");
  if (steps > static_cast<int64_t>(values.size()) / dims_ ||
      static_cast<int64_t>(values.size()) != steps * dims_) {
    return InvalidArgument("values has " + std::to_string(values.size()) +
                           " doubles, expected steps (" + std::to_string(steps) + ") x dims (" +
                           std::to_string(dims_) + ")" +
                           (steps <= std::numeric_limits<int64_t>::max() / dims_
                                ? " = " + std::to_string(steps * dims_)
                                : std::string()));
  }
  for (size_t i = 0; i < keyframes.size(); ++i) {
    const int64_t kf = keyframes[i];
    if (kf < 0 || kf >= steps) {
      return InvalidArgument("keyframes[" + std::to_string(i) + "] = " + std::to_string(kf) +
                             " is outside the episode's steps [0, " + std::to_string(steps) + ")");
    }
    if (i > 0 && kf <= keyframes[i - 1]) {
      return InvalidArgument("keyframes[" + std::to_string(i) + "] = " + std::to_string(kf) +
                             " is not greater than keyframes[" + std::to_string(i - 1) +
                             "] = " + std::to_string(keyframes[i - 1]) +
                             " (keyframes must be strictly increasing)");
    }
  }
  for (int64_t t = 0; t < steps; ++t) {
    const double* x = values.data() + t * dims_;
    for (int j = 0; j < dims_; ++j) {
      if (!std::isfinite(x[j])) {
        return InvalidData("step " + std::to_string(t) + ": dim " + std::to_string(j) +
                           ": value is " +
                           (std::isnan(x[j]) ? "NaN" : (x[j] > 0 ? "+inf" : "-inf")));
      }
    }
  }

  // --- Accumulate.
  const double* base = values.data();
  auto at = [&](int64_t t) { return base + t * dims_; };
  if (!second_pass_) {
    for (int64_t t = 0; t < steps; ++t) AddToMoments(at(t));
    ++num_episodes_;
    num_keyframes_ += static_cast<int64_t>(keyframes.size());
  } else {
    pass2_vectors_ += steps;
    ++pass2_episodes_;
  }
  const int h = options_.horizon;
  for (size_t r = 0; r + 1 < rows_.size(); ++r) {
    Row& row = rows_[r];
    for (int k = 1; k <= h; ++k) {
      const int64_t gap = static_cast<int64_t>(row.stride) * k;
      for (int64_t t = 0; t + gap < steps; ++t) AccumulatePair(at(t), at(t + gap), gap, k, &row);
    }
  }
  Row& kf_row = rows_.back();
  const int64_t nk = static_cast<int64_t>(keyframes.size());
  for (int k = 1; k <= h; ++k) {
    for (int64_t j = 0; j + k < nk; ++j) {
      AccumulatePair(at(keyframes[j]), at(keyframes[j + k]), keyframes[j + k] - keyframes[j], k,
                     &kf_row);
    }
  }
  return Status::Ok();
}

void StrideDiagnostics::ComputeScales(Eigen::VectorXd* mean, Eigen::VectorXd* inv_sigma,
                                      std::vector<char>* constant) const {
  mean->setZero(dims_);
  inv_sigma->setOnes(dims_);
  constant->assign(dims_, 0);
  if (num_vectors_ == 0) return;
  const double n = static_cast<double>(num_vectors_);
  for (int j = 0; j < dims_; ++j) {
    const double m = sum_[j] / n;  // mean of the shifted values
    (*mean)[j] = shift_[j] + m;
    const double var = std::max(0.0, sum_sq_[j] / n - m * m);
    // min == max is exact; var <= 0 with min != max would be rounding, treated the same way.
    if (min_[j] == max_[j] || !(var > 0)) {
      (*constant)[j] = 1;
    } else if (options_.standardize) {
      (*inv_sigma)[j] = 1.0 / std::sqrt(var);
    }
  }
}

Status StrideDiagnostics::StartSecondPass() {
  if (!init_status_.ok()) return init_status_;
  if (second_pass_) return InvalidArgument("diagnostics: StartSecondPass called twice");
  if (!WantsSecondPass()) {
    return InvalidArgument(
        "diagnostics: no second pass with standardize = false (one pass computes everything)");
  }
  Eigen::VectorXd mean;
  std::vector<char> constant;
  ComputeScales(&mean, &pass2_inv_sigma_, &constant);
  second_pass_ = true;
  return Status::Ok();
}

Result<Json> StrideDiagnostics::Finish() const {
  if (!init_status_.ok()) return init_status_;
  const int h = options_.horizon;
  if (second_pass_) {
    bool same = pass2_vectors_ == num_vectors_ && pass2_episodes_ == num_episodes_;
    for (const Row& row : rows_) same = same && row.pass2_pairs == row.pairs;
    if (!same) {
      return InvalidArgument("diagnostics: the second pass saw " + std::to_string(pass2_vectors_) +
                             " vectors in " + std::to_string(pass2_episodes_) +
                             " episodes, the first " + std::to_string(num_vectors_) + " in " +
                             std::to_string(num_episodes_) +
                             (pass2_vectors_ == num_vectors_ && pass2_episodes_ == num_episodes_
                                  ? " but different pairs (different keyframes or episode lengths)"
                                  : "") +
                             ": pass 2 must repeat pass 1's AddEpisode calls in the same order");
    }
  }

  Eigen::VectorXd mean, inv_sigma;
  std::vector<char> constant;
  ComputeScales(&mean, &inv_sigma, &constant);
  const int64_t num_constant = std::count(constant.begin(), constant.end(), 1);
  // Weight of each dimension's squared difference: 1 / sigma^2 (1 when not standardising).
  Eigen::VectorXd w = inv_sigma.array().square();
  const bool mean_computed = !options_.standardize || second_pass_;

  Json out;
  out["horizon"] = h;
  out["standardized"] = options_.standardize;
  out["dims"] = dims_;
  out["num_episodes"] = num_episodes_;
  out["num_vectors"] = num_vectors_;
  out["num_keyframes"] = num_keyframes_;
  out["constant_dims"] = num_constant;
  out["mean_distance_computed"] = mean_computed;

  // sqrt(2 tr Cov(z)): E||z - z'||^2 for independent z, z' is 2 tr Cov.
  if (num_vectors_ > 0) {
    const double n = static_cast<double>(num_vectors_);
    double trace = 0;
    for (int j = 0; j < dims_; ++j) {
      if (constant[j]) continue;
      const double m = sum_[j] / n;
      trace += std::max(0.0, sum_sq_[j] / n - m * m) * w[j];
    }
    out["independent_pair_rms"] = std::sqrt(2.0 * trace);
  } else {
    out["independent_pair_rms"] = nullptr;
  }

  Json rows = Json::array();
  for (const Row& row : rows_) {
    Json jr;
    jr["policy"] = row.stride > 0 ? "stride " + std::to_string(row.stride) : "keyframes";
    jr["stride"] = row.stride > 0 ? Json(row.stride) : Json();
    Json rms = Json::array(), mean_d = Json::array(), gap = Json::array(), pairs = Json::array();
    for (int k = 0; k < h; ++k) {
      const int64_t p = row.pairs[k];
      const double* sq = row.sq_diff.data() + static_cast<size_t>(k) * dims_;
      double s = 0;
      for (int j = 0; j < dims_; ++j) s += w[j] * sq[j];
      rms.push_back(NumberOrNull(std::sqrt(s / static_cast<double>(p)), p > 0));
      mean_d.push_back(
          NumberOrNull(row.norm_sum[k] / static_cast<double>(p), p > 0 && mean_computed));
      gap.push_back(
          NumberOrNull(static_cast<double>(row.gap_sum[k]) / static_cast<double>(p), p > 0));
      pairs.push_back(p);
    }
    jr["rms_distance"] = std::move(rms);
    jr["mean_distance"] = std::move(mean_d);
    jr["mean_step_gap"] = std::move(gap);
    jr["pairs"] = std::move(pairs);
    rows.push_back(std::move(jr));
  }
  out["rows"] = std::move(rows);

  // --- PCA of the (standardised) covariance.
  const int comps = std::min(options_.pca_components, dims_);
  Json pca;
  pca["components"] = comps;
  pca["num_vectors"] = num_vectors_;
  Json ratios = Json::array(), variances = Json::array(), points = Json::array();
  if (num_vectors_ > 0) {
    const double n = static_cast<double>(num_vectors_);
    Eigen::MatrixXd cov = scatter_;
    if (block_rows_ > 0) {
      cov.selfadjointView<Eigen::Lower>().rankUpdate(block_.topRows(block_rows_).transpose());
    }
    // Lower triangle only (what the solver reads): (S - s s^T / N) / N, then z-scaled.
    for (int c = 0; c < dims_; ++c) {
      for (int r = c; r < dims_; ++r) {
        double v = (cov(r, c) - sum_[r] * sum_[c] / n) / n;
        if (constant[r] || constant[c]) v = 0;
        cov(r, c) = v * inv_sigma[r] * inv_sigma[c];
      }
    }
    Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> solver(cov, Eigen::ComputeEigenvectors);
    if (solver.info() != Eigen::Success) {
      return Internal("diagnostics: the PCA eigen-decomposition did not converge");
    }
    const Eigen::VectorXd& evals = solver.eigenvalues();  // ascending
    double total = 0;
    for (int i = 0; i < dims_; ++i) total += std::max(0.0, evals[i]);
    Eigen::MatrixXd basis(dims_, comps);
    for (int c = 0; c < comps; ++c) {
      const int idx = dims_ - 1 - c;
      Eigen::VectorXd v = solver.eigenvectors().col(idx);
      int arg = 0;
      for (int j = 1; j < dims_; ++j) {
        if (std::abs(v[j]) > std::abs(v[arg])) arg = j;
      }
      if (v[arg] < 0) v = -v;
      basis.col(c) = v;
      const double lambda = std::max(0.0, evals[idx]);
      variances.push_back(lambda);
      ratios.push_back(NumberOrNull(lambda / total, total > 0));
    }
    std::vector<SampleKey> keys = heap_;
    std::sort(keys.begin(), keys.end(),
              [](const SampleKey& a, const SampleKey& b) { return a.index < b.index; });
    Eigen::VectorXd z(dims_);
    for (const SampleKey& key : keys) {
      for (int j = 0; j < dims_; ++j) {
        z[j] = constant[j] ? 0.0 : (sample_(key.slot, j) - mean[j]) * inv_sigma[j];
      }
      const Eigen::VectorXd coords = basis.transpose() * z;
      Json p = Json::array();
      for (int c = 0; c < comps; ++c) p.push_back(coords[c]);
      points.push_back(std::move(p));
    }
  }
  pca["num_points"] = points.size();
  pca["explained_variance_ratio"] = std::move(ratios);
  pca["explained_variance"] = std::move(variances);
  pca["points"] = std::move(points);
  out["pca"] = std::move(pca);
  out["options"] = options_.ToJson();
  return out;
}

}  // namespace lastcot
