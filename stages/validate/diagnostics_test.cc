#include "stages/validate/diagnostics.h"

#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <cmath>
#include <cstdint>
#include <vector>

namespace lastcot {
namespace {

// Deterministic pseudo-random numbers in [-1, 1) for the tests (no std:: distributions).
class TestRng {
 public:
  explicit TestRng(uint64_t seed) : s_(seed) {}
  double Next() {
    s_ = s_ * 6364136223846793005ull + 1442695040888963407ull;
    return static_cast<double>(s_ >> 11) / static_cast<double>(1ull << 52) - 1.0;
  }

 private:
  uint64_t s_;
};

DiagnosticsOptions Raw() {
  DiagnosticsOptions o;
  o.standardize = false;
  return o;
}

std::vector<double> Ramp(int64_t steps, double start = 0) {
  std::vector<double> v(steps);
  for (int64_t t = 0; t < steps; ++t) v[t] = start + static_cast<double>(t);
  return v;
}

Json FinishOk(StrideDiagnostics& d) {
  Result<Json> r = d.Finish();
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  return r.ok() ? *r : Json();
}

const Json& RowOf(const Json& j, const std::string& policy) {
  for (const Json& r : j.at("rows")) {
    if (r.at("policy") == policy) return r;
  }
  ADD_FAILURE() << "no row " << policy;
  static const Json kNull;
  return kNull;
}

// ---------------------------------------------------------------------------------------------
// Options

TEST(DiagnosticsOptions, DefaultsAreValidAndRoundTrip) {
  DiagnosticsOptions o;
  EXPECT_TRUE(o.Validate().ok());
  EXPECT_EQ(o.strides, (std::vector<int>{1, 2, 4, 8, 16}));
  EXPECT_EQ(o.horizon, 4);
  Result<DiagnosticsOptions> back = DiagnosticsOptions::FromJson(o.ToJson());
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->ToJson(), o.ToJson());
  Result<DiagnosticsOptions> defaults = DiagnosticsOptions::FromJson(Json());
  ASSERT_TRUE(defaults.ok());
  EXPECT_EQ(defaults->ToJson(), o.ToJson());
}

TEST(DiagnosticsOptions, FromJsonReadsFieldsAndRejectsBadOnes) {
  Result<DiagnosticsOptions> r = DiagnosticsOptions::FromJson(
      Json{{"strides", {3, 6}}, {"horizon", 2}, {"standardize", false}, {"max_pca_points", 10}});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->strides, (std::vector<int>{3, 6}));
  EXPECT_EQ(r->horizon, 2);
  EXPECT_FALSE(r->standardize);
  EXPECT_EQ(r->max_pca_points, 10);
  EXPECT_EQ(r->pca_components, 2);

  Result<DiagnosticsOptions> unknown = DiagnosticsOptions::FromJson(Json{{"strid", {1}}});
  ASSERT_FALSE(unknown.ok());
  EXPECT_NE(unknown.status().message().find("strid"), std::string::npos);
  Result<DiagnosticsOptions> type = DiagnosticsOptions::FromJson(Json{{"strides", {1, 2.5}}});
  ASSERT_FALSE(type.ok());
  EXPECT_NE(type.status().message().find("strides[1]"), std::string::npos);
  Result<DiagnosticsOptions> boolean = DiagnosticsOptions::FromJson(Json{{"standardize", 1}});
  ASSERT_FALSE(boolean.ok());
  EXPECT_NE(boolean.status().message().find("standardize"), std::string::npos);
  Result<DiagnosticsOptions> invalid = DiagnosticsOptions::FromJson(Json{{"horizon", 0}});
  ASSERT_FALSE(invalid.ok());
  EXPECT_NE(invalid.status().message().find("horizon"), std::string::npos);
}

TEST(DiagnosticsOptions, ValidateNamesTheField) {
  auto message = [](DiagnosticsOptions o) {
    Status s = o.Validate();
    EXPECT_FALSE(s.ok());
    EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
    return s.message();
  };
  DiagnosticsOptions o;
  o.strides = {1, 0, 4};
  EXPECT_EQ(message(o), "diagnostics options: strides[1] must be >= 1 (got 0)");
  o.strides = {};
  EXPECT_EQ(message(o), "diagnostics options: strides must not be empty");
  o.strides = {2, 4, 2};
  EXPECT_NE(message(o).find("strides[2] duplicates strides[0]"), std::string::npos);
  o = DiagnosticsOptions();
  o.horizon = 0;
  EXPECT_EQ(message(o), "diagnostics options: horizon must be in 1..64 (got 0)");
  o = DiagnosticsOptions();
  o.pca_components = 0;
  EXPECT_NE(message(o).find("pca_components"), std::string::npos);
  o = DiagnosticsOptions();
  o.max_pca_points = -1;
  EXPECT_NE(message(o).find("max_pca_points"), std::string::npos);

  // Invalid options or dims surface from the constructor's status and every later call.
  DiagnosticsOptions bad;
  bad.horizon = -3;
  StrideDiagnostics d(2, bad);
  EXPECT_FALSE(d.status().ok());
  std::vector<double> v = {1, 2};
  EXPECT_NE(d.AddEpisode(v, 1, {}).message().find("horizon"), std::string::npos);
  EXPECT_FALSE(d.Finish().ok());
  StrideDiagnostics zero_dims(0, DiagnosticsOptions());
  EXPECT_NE(zero_dims.status().message().find("dims must be in 1..8192 (got 0)"),
            std::string::npos);
}

// ---------------------------------------------------------------------------------------------
// Distances on hand examples

TEST(StrideDiagnostics, LinearRampRawDistanceIsStrideTimesK) {
  const int64_t steps = 40;
  StrideDiagnostics d(1, Raw());
  std::vector<double> v = Ramp(steps);
  ASSERT_TRUE(d.AddEpisode(v, steps, {}).ok());
  EXPECT_FALSE(d.WantsSecondPass());
  Json j = FinishOk(d);
  EXPECT_EQ(j.at("standardized"), false);
  EXPECT_EQ(j.at("mean_distance_computed"), true);
  EXPECT_EQ(j.at("num_vectors"), steps);
  ASSERT_EQ(j.at("rows").size(), 6u);
  for (int s : {1, 2, 4, 8, 16}) {
    const Json& row = RowOf(j, "stride " + std::to_string(s));
    EXPECT_EQ(row.at("stride"), s);
    for (int k = 1; k <= 4; ++k) {
      const int64_t pairs = std::max<int64_t>(0, steps - s * k);
      EXPECT_EQ(row.at("pairs")[k - 1], pairs) << s << " " << k;
      if (pairs == 0) {
        EXPECT_TRUE(row.at("rms_distance")[k - 1].is_null());
        EXPECT_TRUE(row.at("mean_distance")[k - 1].is_null());
        EXPECT_TRUE(row.at("mean_step_gap")[k - 1].is_null());
      } else {
        EXPECT_DOUBLE_EQ(row.at("rms_distance")[k - 1].get<double>(), s * k);
        EXPECT_DOUBLE_EQ(row.at("mean_distance")[k - 1].get<double>(), s * k);
        EXPECT_DOUBLE_EQ(row.at("mean_step_gap")[k - 1].get<double>(), s * k);
      }
    }
  }
  // Stride 16: 40 - 48 < 0 -> k = 3, 4 have no pairs.
  EXPECT_EQ(RowOf(j, "stride 16").at("pairs"), (Json{24, 8, 0, 0}));
  // No keyframes given: the keyframes row exists, empty.
  const Json& kf = RowOf(j, "keyframes");
  EXPECT_TRUE(kf.at("stride").is_null());
  EXPECT_EQ(kf.at("pairs"), (Json{0, 0, 0, 0}));
  // Raw units: E||x - x'||^2 = 2 var, var of 0..39 = (40^2 - 1) / 12.
  EXPECT_NEAR(j.at("independent_pair_rms").get<double>(), std::sqrt(2 * (1600.0 - 1) / 12), 1e-9);
}

TEST(StrideDiagnostics, LinearRampStandardizedDividesByPopulationStd) {
  const int64_t steps = 40;
  const double sigma = std::sqrt((steps * steps - 1) / 12.0);  // population std of 0..39
  DiagnosticsOptions o;
  o.strides = {1, 8};
  StrideDiagnostics d(1, o);
  std::vector<double> v = Ramp(steps, 1000.0);  // an offset changes nothing
  ASSERT_TRUE(d.AddEpisode(v, steps, {}).ok());
  ASSERT_TRUE(d.WantsSecondPass());

  // One pass: exact RMS, no mean distance.
  Json one = FinishOk(d);
  EXPECT_EQ(one.at("mean_distance_computed"), false);
  const Json& row8 = RowOf(one, "stride 8");
  for (int k = 1; k <= 4; ++k) {
    EXPECT_NEAR(row8.at("rms_distance")[k - 1].get<double>(), 8.0 * k / sigma, 1e-12);
    EXPECT_TRUE(row8.at("mean_distance")[k - 1].is_null());
  }
  EXPECT_NEAR(one.at("independent_pair_rms").get<double>(), std::sqrt(2.0), 1e-12);

  // Second pass: mean distance too.
  ASSERT_TRUE(d.StartSecondPass().ok());
  ASSERT_TRUE(d.AddEpisode(v, steps, {}).ok());
  Json two = FinishOk(d);
  EXPECT_EQ(two.at("mean_distance_computed"), true);
  for (int s : {1, 8}) {
    const Json& row = RowOf(two, "stride " + std::to_string(s));
    for (int k = 1; k <= 4; ++k) {
      EXPECT_NEAR(row.at("rms_distance")[k - 1].get<double>(), s * k / sigma, 1e-12);
      EXPECT_NEAR(row.at("mean_distance")[k - 1].get<double>(), s * k / sigma, 1e-12);
    }
  }
  EXPECT_EQ(FinishOk(d), two);  // Finish is repeatable
}

TEST(StrideDiagnostics, KeyframeDistancesOnAHandExample) {
  // 2-D: x = (t^2, 0) except that step 5 also moves in y, so Euclidean mean != RMS.
  //   step:  0      2      5
  //   value: (0,0)  (4,0)  (25,20)
  std::vector<double> v;
  for (int t = 0; t < 6; ++t) {
    v.push_back(t * t);
    v.push_back(t == 5 ? 20.0 : 0.0);
  }
  DiagnosticsOptions o = Raw();
  o.strides = {1};
  StrideDiagnostics d(2, o);
  ASSERT_TRUE(d.AddEpisode(v, 6, {0, 2, 5}).ok());
  Json j = FinishOk(d);
  EXPECT_EQ(j.at("num_keyframes"), 3);
  const Json& kf = RowOf(j, "keyframes");
  EXPECT_EQ(kf.at("pairs"), (Json{2, 1, 0, 0}));
  // k = 1: (0 -> 2): |(4, 0)| = 4; (2 -> 5): |(21, 20)| = 29.
  EXPECT_DOUBLE_EQ(kf.at("mean_distance")[0].get<double>(), (4.0 + 29.0) / 2);
  EXPECT_DOUBLE_EQ(kf.at("rms_distance")[0].get<double>(), std::sqrt((16.0 + 841.0) / 2));
  EXPECT_DOUBLE_EQ(kf.at("mean_step_gap")[0].get<double>(), 2.5);
  // k = 2: (0 -> 5): |(25, 20)| = sqrt(1025).
  EXPECT_DOUBLE_EQ(kf.at("mean_distance")[1].get<double>(), std::sqrt(1025.0));
  EXPECT_DOUBLE_EQ(kf.at("rms_distance")[1].get<double>(), std::sqrt(1025.0));
  EXPECT_DOUBLE_EQ(kf.at("mean_step_gap")[1].get<double>(), 5.0);
  EXPECT_TRUE(kf.at("rms_distance")[2].is_null());
  EXPECT_TRUE(kf.at("mean_distance")[3].is_null());
}

// Brute force over all pairs, two passes in the test, against both accumulations.
TEST(StrideDiagnostics, MatchesBruteForceOnRandomData) {
  const int dims = 5;
  DiagnosticsOptions o;
  o.strides = {1, 3};
  o.horizon = 3;
  TestRng rng(7);
  std::vector<std::vector<double>> eps;
  std::vector<std::vector<int64_t>> kfs;
  const std::vector<int64_t> lengths = {30, 2, 0, 17, 64};
  for (int64_t n : lengths) {
    std::vector<double> v(n * dims);
    for (int64_t t = 0; t < n; ++t) {
      for (int j = 0; j < dims; ++j) v[t * dims + j] = (j + 1) * (rng.Next() + 0.01 * t * j);
    }
    std::vector<int64_t> kf;
    for (int64_t t = 0; t < n; t += 1 + (t % 4)) kf.push_back(t);
    eps.push_back(v);
    kfs.push_back(kf);
  }
  StrideDiagnostics d(dims, o);
  for (size_t e = 0; e < eps.size(); ++e)
    ASSERT_TRUE(d.AddEpisode(eps[e], lengths[e], kfs[e]).ok());
  ASSERT_TRUE(d.StartSecondPass().ok());
  for (size_t e = 0; e < eps.size(); ++e)
    ASSERT_TRUE(d.AddEpisode(eps[e], lengths[e], kfs[e]).ok());
  Json j = FinishOk(d);

  // Dataset mean / population std.
  std::vector<double> mean(dims, 0), sd(dims, 0);
  double n = 0;
  for (size_t e = 0; e < eps.size(); ++e) {
    for (int64_t t = 0; t < lengths[e]; ++t) {
      for (int k = 0; k < dims; ++k) mean[k] += eps[e][t * dims + k];
    }
    n += lengths[e];
  }
  for (double& m : mean) m /= n;
  for (size_t e = 0; e < eps.size(); ++e) {
    for (int64_t t = 0; t < lengths[e]; ++t) {
      for (int k = 0; k < dims; ++k) sd[k] += std::pow(eps[e][t * dims + k] - mean[k], 2);
    }
  }
  for (double& s : sd) s = std::sqrt(s / n);
  auto dist = [&](size_t e, int64_t a, int64_t b) {
    double s = 0;
    for (int k = 0; k < dims; ++k) {
      s += std::pow((eps[e][b * dims + k] - eps[e][a * dims + k]) / sd[k], 2);
    }
    return std::sqrt(s);
  };
  auto check = [&](const Json& row, auto pairs_of) {
    for (int k = 1; k <= o.horizon; ++k) {
      double sum = 0, sum_sq = 0;
      int64_t count = 0;
      for (size_t e = 0; e < eps.size(); ++e) {
        for (auto [a, b] : pairs_of(e, k)) {
          const double dd = dist(e, a, b);
          sum += dd;
          sum_sq += dd * dd;
          ++count;
        }
      }
      ASSERT_EQ(row.at("pairs")[k - 1], count);
      ASSERT_GT(count, 0);
      EXPECT_NEAR(row.at("mean_distance")[k - 1].get<double>(), sum / count, 1e-10);
      EXPECT_NEAR(row.at("rms_distance")[k - 1].get<double>(), std::sqrt(sum_sq / count), 1e-10);
    }
  };
  for (int s : o.strides) {
    check(RowOf(j, "stride " + std::to_string(s)), [&](size_t e, int k) {
      std::vector<std::pair<int64_t, int64_t>> p;
      for (int64_t t = 0; t + s * k < lengths[e]; ++t) p.push_back({t, t + s * k});
      return p;
    });
  }
  check(RowOf(j, "keyframes"), [&](size_t e, int k) {
    std::vector<std::pair<int64_t, int64_t>> p;
    for (size_t i = 0; i + k < kfs[e].size(); ++i) p.push_back({kfs[e][i], kfs[e][i + k]});
    return p;
  });
}

TEST(StrideDiagnostics, ShortEpisodesAndConstantDimensions) {
  // Dim 1 is constant: no scale; it contributes nothing, and the PCA sees only dim 0.
  DiagnosticsOptions o;
  o.strides = {8};
  StrideDiagnostics d(2, o);
  std::vector<double> short_ep = {0, 5, 1, 5, 2, 5};  // 3 steps < stride 8
  ASSERT_TRUE(d.AddEpisode(short_ep, 3, {}).ok());
  ASSERT_TRUE(d.AddEpisode({}, 0, {}).ok());  // empty episode accepted
  Json j = FinishOk(d);
  EXPECT_EQ(j.at("num_episodes"), 2);
  EXPECT_EQ(j.at("constant_dims"), 1);
  const Json& row = RowOf(j, "stride 8");
  EXPECT_EQ(row.at("pairs"), (Json{0, 0, 0, 0}));
  for (const Json& x : row.at("rms_distance")) EXPECT_TRUE(x.is_null());
  // One standardised dimension: sqrt(2 * 1).
  EXPECT_NEAR(j.at("independent_pair_rms").get<double>(), std::sqrt(2.0), 1e-12);
  const Json& ratios = j.at("pca").at("explained_variance_ratio");
  ASSERT_EQ(ratios.size(), 2u);
  EXPECT_NEAR(ratios[0].get<double>(), 1.0, 1e-12);
  EXPECT_NEAR(ratios[1].get<double>(), 0.0, 1e-12);
  for (const Json& p : j.at("pca").at("points")) {
    EXPECT_TRUE(std::isfinite(p[0].get<double>()));
  }

  // All dims constant: ratios null, nothing divides by zero.
  StrideDiagnostics c(2, o);
  std::vector<double> flat = {3, 5, 3, 5, 3, 5, 3, 5, 3, 5, 3, 5, 3, 5, 3, 5, 3, 5};
  ASSERT_TRUE(c.AddEpisode(flat, 9, {0, 4, 8}).ok());
  Json jc = FinishOk(c);
  EXPECT_EQ(jc.at("constant_dims"), 2);
  EXPECT_TRUE(jc.at("pca").at("explained_variance_ratio")[0].is_null());
  EXPECT_DOUBLE_EQ(RowOf(jc, "stride 8").at("rms_distance")[0].get<double>(), 0.0);
  EXPECT_DOUBLE_EQ(RowOf(jc, "keyframes").at("rms_distance")[1].get<double>(), 0.0);

  // No data at all.
  StrideDiagnostics none(3, o);
  Json jn = FinishOk(none);
  EXPECT_EQ(jn.at("num_vectors"), 0);
  EXPECT_TRUE(jn.at("independent_pair_rms").is_null());
  EXPECT_TRUE(jn.at("pca").at("points").empty());
}

// ---------------------------------------------------------------------------------------------
// PCA

// Points on the line base + t * dir in 3-D, plus noise of 1e-4.
std::vector<double> LinePoints(int n, const Eigen::Vector3d& dir, uint64_t seed) {
  TestRng rng(seed);
  const Eigen::Vector3d base(0.3, -1.0, 2.0);
  std::vector<double> v;
  for (int i = 0; i < n; ++i) {
    const double t = -1.0 + 2.0 * i / (n - 1);
    Eigen::Vector3d p = base + t * dir;
    for (int j = 0; j < 3; ++j) v.push_back(p[j] + 1e-4 * rng.Next());
  }
  return v;
}

TEST(StrideDiagnostics, PcaOfALineInThreeDimensions) {
  const int n = 500;
  const std::vector<Eigen::Vector3d> dirs = {
      {1.0, 2.0, -0.5}, {1.0, -2.0, 0.5}, {-3.0, 1.0, 1.0}, {0.2, 0.1, -1.0}};
  for (bool standardize : {false, true}) {
    for (const Eigen::Vector3d& dir : dirs) {
      DiagnosticsOptions o;
      o.standardize = standardize;
      StrideDiagnostics d(3, o);
      std::vector<double> v = LinePoints(n, dir, 3);
      ASSERT_TRUE(d.AddEpisode(v, n, {}).ok());
      Json j = FinishOk(d);
      const Json& pca = j.at("pca");
      EXPECT_EQ(pca.at("num_vectors"), n);
      EXPECT_EQ(pca.at("num_points"), n);  // min(500, 2000)
      ASSERT_EQ(pca.at("explained_variance_ratio").size(), 2u);
      EXPECT_GT(pca.at("explained_variance_ratio")[0].get<double>(), 0.99);
      EXPECT_LT(pca.at("explained_variance_ratio")[1].get<double>(), 1e-4);
      const Json& pts = pca.at("points");
      ASSERT_EQ(pts.size(), static_cast<size_t>(n));
      ASSERT_EQ(pts[0].size(), 2u);
      if (!standardize) {
        // Sign convention: PC1's largest-magnitude component is positive, so pc1 grows with the
        // coordinate the line moves most in. (Standardised, all three components of this line
        // have the same magnitude and noise decides; only determinism is checked there.)
        int dominant = 0;
        dir.cwiseAbs().maxCoeff(&dominant);
        const double first = v[dominant], last = v[3 * (n - 1) + dominant];
        const double first_pc = pts[0][0].get<double>(), last_pc = pts[n - 1][0].get<double>();
        EXPECT_EQ(first_pc < last_pc, first < last) << dir.transpose();
      }
      // Deterministic: the same input gives the same bytes.
      StrideDiagnostics again(3, o);
      ASSERT_TRUE(again.AddEpisode(v, n, {}).ok());
      EXPECT_EQ(FinishOk(again).dump(), j.dump());
    }
  }
  // Subsample capped at max_pca_points.
  DiagnosticsOptions o;
  o.max_pca_points = 100;
  StrideDiagnostics d(3, o);
  std::vector<double> v = LinePoints(n, Eigen::Vector3d(1, 2, -0.5), 3);
  ASSERT_TRUE(d.AddEpisode(v, n, {}).ok());
  Json j = FinishOk(d);
  EXPECT_EQ(j.at("pca").at("num_points"), 100);
  EXPECT_EQ(j.at("pca").at("points").size(), 100u);
  EXPECT_EQ(j.at("pca").at("num_vectors"), n);
}

TEST(StrideDiagnostics, PcaMatchesADirectCovarianceAcrossBlocks) {
  // More vectors than one covariance block, correlated dims, standardised.
  const int dims = 4, n = 3 * StrideDiagnostics::kCovarianceBlockRows + 17;
  TestRng rng(11);
  std::vector<double> v(n * dims);
  Eigen::MatrixXd x(n, dims);
  for (int i = 0; i < n; ++i) {
    const double a = rng.Next(), b = rng.Next();
    const double row[dims] = {100 + 5 * a, 0.01 * (a + b), b + 0.1 * rng.Next(), 3 * rng.Next()};
    for (int j = 0; j < dims; ++j) v[i * dims + j] = x(i, j) = row[j];
  }
  DiagnosticsOptions o;
  o.pca_components = 4;
  StrideDiagnostics d(dims, o);
  ASSERT_TRUE(d.AddEpisode(v, n, {}).ok());
  Json j = FinishOk(d);

  Eigen::MatrixXd centered = x.rowwise() - x.colwise().mean();
  Eigen::MatrixXd cov = centered.transpose() * centered / n;
  Eigen::VectorXd inv = cov.diagonal().cwiseSqrt().cwiseInverse();
  Eigen::MatrixXd corr = inv.asDiagonal() * cov * inv.asDiagonal();
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(corr);
  const Json& ratios = j.at("pca").at("explained_variance_ratio");
  ASSERT_EQ(ratios.size(), 4u);
  for (int c = 0; c < 4; ++c) {
    EXPECT_NEAR(ratios[c].get<double>(), es.eigenvalues()[3 - c] / dims, 1e-10) << c;
  }
}

TEST(StrideDiagnostics, EpisodeSplitDoesNotChangePcaAndPairsNeverCrossEpisodes) {
  const int dims = 3, n = 700;  // spans covariance blocks
  TestRng rng(5);
  std::vector<double> v(n * dims);
  for (double& x : v) x = rng.Next();
  DiagnosticsOptions o;
  o.max_pca_points = 50;
  StrideDiagnostics whole(dims, o), split(dims, o);
  ASSERT_TRUE(whole.AddEpisode(v, n, {}).ok());
  const std::vector<int64_t> cuts = {0, 100, 137, 400, 700};
  for (size_t c = 0; c + 1 < cuts.size(); ++c) {
    std::span<const double> part(v.data() + cuts[c] * dims, (cuts[c + 1] - cuts[c]) * dims);
    ASSERT_TRUE(split.AddEpisode(part, cuts[c + 1] - cuts[c], {}).ok());
  }
  Json jw = FinishOk(whole), js = FinishOk(split);
  EXPECT_EQ(jw.at("pca").dump(), js.at("pca").dump());  // bit for bit
  EXPECT_EQ(jw.at("independent_pair_rms"), js.at("independent_pair_rms"));
  EXPECT_EQ(js.at("num_episodes"), 4);
  // 4 episodes lose 3 stride-1 pairs at each k compared with one.
  EXPECT_EQ(RowOf(jw, "stride 1").at("pairs")[0].get<int64_t>() -
                RowOf(js, "stride 1").at("pairs")[0].get<int64_t>(),
            3);

  // Two ramps 0..9 and 100..109: concatenated there would be a jump of 91; split, every stride-1
  // distance is exactly 1 and there are 2 * 9 pairs.
  StrideDiagnostics d(1, Raw());
  std::vector<double> a = Ramp(10, 0), b = Ramp(10, 100);
  ASSERT_TRUE(d.AddEpisode(a, 10, {0, 9}).ok());
  ASSERT_TRUE(d.AddEpisode(b, 10, {0, 9}).ok());
  Json j = FinishOk(d);
  EXPECT_EQ(RowOf(j, "stride 1").at("pairs")[0], 18);
  EXPECT_DOUBLE_EQ(RowOf(j, "stride 1").at("rms_distance")[0].get<double>(), 1.0);
  EXPECT_DOUBLE_EQ(RowOf(j, "stride 1").at("mean_distance")[0].get<double>(), 1.0);
  // Keyframes: (0, 9) per episode only; never episode 1's 9 -> episode 2's 0.
  EXPECT_EQ(RowOf(j, "keyframes").at("pairs"), (Json{2, 0, 0, 0}));
  EXPECT_DOUBLE_EQ(RowOf(j, "keyframes").at("mean_distance")[0].get<double>(), 9.0);
}

TEST(StrideDiagnostics, TenThousandEpisodesStayBounded) {
  const int dims = 8, steps = 50, episodes = 10000;
  DiagnosticsOptions o;
  StrideDiagnostics d(dims, o);
  TestRng rng(1);
  std::vector<double> v(steps * dims);
  for (int e = 0; e < episodes; ++e) {
    for (int t = 0; t < steps; ++t) {
      for (int j = 0; j < dims; ++j) v[t * dims + j] = (j + 1) * rng.Next() + 0.05 * t;
    }
    ASSERT_TRUE(d.AddEpisode(v, steps, {0, 10, 20, 30, 49}).ok());
  }
  Json j = FinishOk(d);
  EXPECT_EQ(j.at("num_vectors"), int64_t{steps} * episodes);
  EXPECT_EQ(j.at("pca").at("num_points"), 2000);  // capped
  EXPECT_EQ(j.at("pca").at("points").size(), 2000u);
  EXPECT_EQ(RowOf(j, "stride 1").at("pairs")[0], int64_t{steps - 1} * episodes);
  EXPECT_EQ(RowOf(j, "keyframes").at("pairs")[3], episodes);
  // Larger strides move further along the 0.05 * t drift.
  const double r1 = RowOf(j, "stride 1").at("rms_distance")[0].get<double>();
  const double r16 = RowOf(j, "stride 16").at("rms_distance")[0].get<double>();
  EXPECT_GT(r16, r1);
}

// ---------------------------------------------------------------------------------------------
// Bad input

TEST(StrideDiagnostics, BadInputIsNamedAndLeavesTheStateUnchanged) {
  StrideDiagnostics d(3, DiagnosticsOptions());
  std::vector<double> v(5 * 3, 1.0);
  v[3 * 3 + 1] = std::nan("");
  Status nan = d.AddEpisode(v, 5, {});
  EXPECT_EQ(nan.code(), StatusCode::kInvalidData);
  EXPECT_EQ(nan.message(), "step 3: dim 1: value is NaN");
  v[3 * 3 + 1] = 1.0;
  v[4 * 3 + 2] = -INFINITY;
  EXPECT_EQ(d.AddEpisode(v, 5, {}).message(), "step 4: dim 2: value is -inf");
  v[4 * 3 + 2] = 1.0;

  Status size = d.AddEpisode(std::span<const double>(v.data(), 5), 2, {});
  EXPECT_EQ(size.code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(size.message(), "values has 5 doubles, expected steps (2) x dims (3) = 6");
  EXPECT_FALSE(d.AddEpisode(v, -1, {}).ok());

  Status range = d.AddEpisode(v, 5, {0, 5});
  EXPECT_NE(range.message().find("keyframes[1] = 5 is outside"), std::string::npos);
  Status order = d.AddEpisode(v, 5, {0, 3, 3});
  EXPECT_NE(order.message().find("keyframes[2] = 3 is not greater than keyframes[1] = 3"),
            std::string::npos);

  // None of the failed calls added anything.
  Json j = FinishOk(d);
  EXPECT_EQ(j.at("num_vectors"), 0);
  EXPECT_EQ(j.at("num_episodes"), 0);
}

TEST(StrideDiagnostics, SecondPassMustRepeatTheFirst) {
  std::vector<double> v = Ramp(20);
  StrideDiagnostics d(1, DiagnosticsOptions());
  ASSERT_TRUE(d.AddEpisode(v, 20, {0, 5, 19}).ok());
  ASSERT_TRUE(d.StartSecondPass().ok());
  EXPECT_FALSE(d.StartSecondPass().ok());
  // Nothing yet in pass 2.
  Result<Json> early = d.Finish();
  ASSERT_FALSE(early.ok());
  EXPECT_NE(early.status().message().find("second pass saw 0 vectors"), std::string::npos);
  // Same vectors, other keyframes: still refused.
  ASSERT_TRUE(d.AddEpisode(v, 20, {0, 19}).ok());
  Result<Json> other = d.Finish();
  ASSERT_FALSE(other.ok());
  EXPECT_NE(other.status().message().find("different pairs"), std::string::npos);

  StrideDiagnostics raw(1, Raw());
  EXPECT_FALSE(raw.StartSecondPass().ok());
}

}  // namespace
}  // namespace lastcot
