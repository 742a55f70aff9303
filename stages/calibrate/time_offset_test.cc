#include "stages/calibrate/time_offset.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

namespace lastcot::calibrate {
namespace {

// splitmix64: a fixed algorithm, so every machine draws the same signals.
class Rng {
 public:
  explicit Rng(uint64_t seed) : s_(seed) {}
  double Uniform(double lo, double hi) {
    uint64_t z = (s_ += 0x9e3779b97f4a7c15ULL);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
    z ^= z >> 31;
    return lo + (hi - lo) * static_cast<double>(z >> 11) * 0x1.0p-53;
  }

 private:
  uint64_t s_;
};

// A motion-speed-like signal: a sum of Gaussian bumps (reaches of 0.2-0.8 s) at random times, not
// periodic, so the correlation has one peak. Position() is its integral (a joint angle).
struct Motion {
  std::vector<double> centre, width, height;
  explicit Motion(uint64_t seed, double duration_s) {
    Rng rng(seed);
    for (double t = 0.5; t < duration_s - 0.5; t += rng.Uniform(0.6, 1.6)) {
      centre.push_back(t);
      width.push_back(rng.Uniform(0.2, 0.8) / 2.5);
      height.push_back(rng.Uniform(0.3, 1.5));
    }
  }
  double Speed(double t) const {
    double s = 0;
    for (size_t i = 0; i < centre.size(); ++i) {
      const double u = (t - centre[i]) / width[i];
      s += height[i] * std::exp(-0.5 * u * u);
    }
    return s;
  }
  double Position(double t) const {
    double p = 0;
    for (size_t i = 0; i < centre.size(); ++i) {
      p += height[i] * width[i] * std::sqrt(M_PI / 2) *
           (1 + std::erf((t - centre[i]) / (width[i] * std::sqrt(2.0))));
    }
    return p;
  }
};

std::vector<double> Times(double hz, double duration_s) {
  std::vector<double> t;
  for (int k = 0; k / hz <= duration_s; ++k) t.push_back(k / hz);
  return t;
}

// The stated precision: within 0.1 of the native sample period, at 10-30 Hz, for lags of 0-150
// ms, on a 100 Hz grid.
TEST(EstimateLag, RecoversDelaysAt10To30Hz) {
  const double duration = 20;
  double worst_fraction = 0;
  for (double hz : {10.0, 15.0, 20.0, 30.0}) {
    for (int seed = 1; seed <= 3; ++seed) {
      const Motion m(seed, duration);
      const std::vector<double> t = Times(hz, duration);
      std::vector<double> ref(t.size());
      for (size_t k = 0; k < t.size(); ++k) ref[k] = m.Speed(t[k]);
      for (int lag_ms = 0; lag_ms <= 150; lag_ms += 10) {
        const double lag = lag_ms / 1000.0;
        std::vector<double> del(t.size());
        for (size_t k = 0; k < t.size(); ++k) del[k] = m.Speed(t[k] - lag);
        Result<LagEstimate> e = EstimateLag(t, ref, del, 0.3, 100);
        ASSERT_TRUE(e.ok()) << e.status().ToString();
        const double fraction = std::abs(e->lag_s - lag) * hz;
        worst_fraction = std::max(worst_fraction, fraction);
        EXPECT_LT(fraction, 0.1) << hz << " Hz, seed " << seed << ", lag " << lag_ms
                                 << " ms: estimated " << e->lag_s;
        EXPECT_GT(e->peak_correlation, 0.98);
        EXPECT_EQ(e->samples, static_cast<int>(std::floor(duration * 100 + 1e-9)) + 1);
      }
    }
  }
  std::printf("worst error: %.4f sample periods\n", worst_fraction);
}

TEST(EstimateLag, SignConvention) {
  const Motion m(7, 15);
  const std::vector<double> t = Times(20, 15);
  std::vector<double> ref(t.size()), del(t.size());
  for (size_t k = 0; k < t.size(); ++k) {
    ref[k] = m.Speed(t[k]);
    del[k] = m.Speed(t[k] - 0.1);  // delayed(t) = reference(t - 0.1): later by 0.1 s
  }
  Result<LagEstimate> e = EstimateLag(t, ref, del, 0.3, 100);
  ASSERT_TRUE(e.ok()) << e.status().ToString();
  EXPECT_NEAR(e->lag_s, 0.1, 0.005);
  Result<LagEstimate> back = EstimateLag(t, del, ref, 0.3, 100);
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_NEAR(back->lag_s, -0.1, 0.005);
}

// Irregular timestamps (jitter of +-20 % of the period) and measurement noise: still within a
// quarter of the period.
TEST(EstimateLag, JitteredTimesAndNoise) {
  const Motion m(11, 20);
  Rng rng(99);
  std::vector<double> t;
  for (double x = 0; x <= 20; x += 0.05) t.push_back(x + rng.Uniform(-0.01, 0.01));
  for (int lag_ms : {0, 40, 90, 150}) {
    std::vector<double> ref(t.size()), del(t.size());
    for (size_t k = 0; k < t.size(); ++k) {
      ref[k] = m.Speed(t[k]) + rng.Uniform(-0.03, 0.03);
      del[k] = m.Speed(t[k] - lag_ms / 1000.0) + rng.Uniform(-0.03, 0.03);
    }
    Result<LagEstimate> e = EstimateLag(t, ref, del, 0.3, 100);
    ASSERT_TRUE(e.ok()) << e.status().ToString();
    EXPECT_LT(std::abs(e->lag_s - lag_ms / 1000.0), 0.25 * 0.05) << lag_ms << " ms: " << e->lag_s;
  }
}

// Joint speed of a trajectory against depth motion energy of frames rendered from the same
// trajectory 70 ms later: the motion-magnitude functions and the estimator together.
TEST(EstimateLag, JointSpeedAgainstDepthMotionEnergy) {
  const Motion m(5, 20);
  const double lag = 0.07, hz = 15;
  const std::vector<double> t = Times(hz, 20);
  std::vector<std::vector<double>> q;
  for (double x : t) q.push_back({0.4 * m.Position(x), -0.3 * m.Position(x), 0.1});
  // Depth of each pixel moves linearly with the delayed joint angle; every 7th pixel is invalid.
  Rng rng(3);
  std::vector<double> gain(64 * 48);
  for (double& g : gain) g = rng.Uniform(0.01, 0.05);
  std::vector<std::vector<float>> frames;
  for (double x : t) {
    std::vector<float> f(gain.size());
    for (size_t i = 0; i < f.size(); ++i) {
      f[i] = i % 7 == 3 ? 0.0f : static_cast<float>(1.0 + gain[i] * m.Position(x - lag));
    }
    frames.push_back(std::move(f));
  }
  std::vector<std::span<const float>> spans(frames.begin(), frames.end());
  const std::vector<double> speed = JointSpeed(t, q);
  const std::vector<double> energy = DepthMotionEnergy(spans);
  ASSERT_EQ(speed.size(), t.size());
  ASSERT_EQ(energy.size(), t.size());
  Result<LagEstimate> e = EstimateLag(t, speed, energy, 0.3, 100);
  ASSERT_TRUE(e.ok()) << e.status().ToString();
  EXPECT_LT(std::abs(e->lag_s - lag), 0.1 / hz) << e->lag_s;
}

TEST(MotionMagnitude, HandComputed) {
  const std::vector<double> t = {0, 0.5, 1.0, 1.25};
  const std::vector<std::vector<double>> q = {{0, 0}, {3, 4}, {3, 4}, {3, 5}};
  EXPECT_EQ(JointSpeed(t, q), (std::vector<double>{10, 10, 0, 4}));
  EXPECT_TRUE(JointSpeed(std::vector<double>{0}, {{1.0}}).empty());
  EXPECT_TRUE(JointSpeed(std::vector<double>{0, 1}, {{1.0}, {1.0, 2.0}}).empty());
  EXPECT_TRUE(JointSpeed(std::vector<double>{0, 1, 2}, {{1.0}, {2.0}}).empty());

  const float nan = std::numeric_limits<float>::quiet_NaN();
  const std::vector<float> a = {1.0f, 2.0f, 0.0f, 3.0f};
  const std::vector<float> b = {1.5f, 1.0f, 5.0f, nan};  // pixels 2 and 3 invalid in one frame
  const std::vector<float> c = {0.0f, 0.0f, 0.0f, 0.0f};
  std::vector<double> e = DepthMotionEnergy({a, b, a});
  ASSERT_EQ(e.size(), 3u);
  EXPECT_DOUBLE_EQ(e[1], (0.5 + 1.0) / 2);
  EXPECT_DOUBLE_EQ(e[0], e[1]);
  EXPECT_DOUBLE_EQ(e[2], (0.5 + 1.0) / 2);
  e = DepthMotionEnergy({a, c});
  EXPECT_TRUE(std::isnan(e[1]));
  EXPECT_TRUE(DepthMotionEnergy({a}).empty());
  const std::vector<float> shorter = {1.0f};
  EXPECT_TRUE(DepthMotionEnergy({a, shorter}).empty());
}

class EstimateLagErrors : public ::testing::Test {
 protected:
  void SetUp() override {
    const Motion m(2, 10);
    t_ = Times(20, 10);
    for (double x : t_) {
      ref_.push_back(m.Speed(x));
      del_.push_back(m.Speed(x - 0.05));
    }
  }
  static std::string Error(const Result<LagEstimate>& r) {
    return r.ok() ? "ok: " + std::to_string(r->lag_s) : r.status().message();
  }
  std::vector<double> t_, ref_, del_;
};

TEST_F(EstimateLagErrors, SizeMismatch) {
  std::vector<double> shorter(del_.begin(), del_.end() - 1);
  Result<LagEstimate> r = EstimateLag(t_, ref_, shorter, 0.3, 100);
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(Error(r), "time offset: 201 times, 201 reference and 200 delayed samples: one of each "
                      "per time");
}

TEST_F(EstimateLagErrors, TooShort) {
  // 0.5 s at 100 Hz = 51 samples; a search to +-0.3 s needs 64.
  std::vector<double> t(t_.begin(), t_.begin() + 11), r(ref_.begin(), ref_.begin() + 11),
      d(del_.begin(), del_.begin() + 11);
  Result<LagEstimate> e = EstimateLag(t, r, d, 0.3, 100);
  EXPECT_EQ(e.status().code(), StatusCode::kInvalidData);
  EXPECT_EQ(Error(e), "time offset: the signals span 0.5 s = 51 samples at 100 Hz; a lag search "
                      "up to 0.3 s needs at least 64 (2 * max_lag_s * resample_hz + 4): too short");
  EXPECT_NE(Error(EstimateLag(std::vector<double>{0}, std::vector<double>{1},
                              std::vector<double>{1}, 0.3, 100))
                .find("too short"),
            std::string::npos);
}

TEST_F(EstimateLagErrors, ConstantSignalIsAnErrorNotANumber) {
  const std::vector<double> still(t_.size(), 0.25);
  Result<LagEstimate> e = EstimateLag(t_, ref_, still, 0.3, 100);
  EXPECT_EQ(e.status().code(), StatusCode::kInvalidData);
  EXPECT_EQ(Error(e), "time offset: the delayed signal is constant (no motion): no lag is defined");
  const std::vector<double> zeros(t_.size(), 0.0);
  EXPECT_EQ(Error(EstimateLag(t_, zeros, del_, 0.3, 100)),
            "time offset: the reference signal is constant (no motion): no lag is defined");
}

TEST_F(EstimateLagErrors, BadTimesValuesAndArguments) {
  std::vector<double> t = t_;
  t[5] = t[4];
  EXPECT_EQ(Error(EstimateLag(t, ref_, del_, 0.3, 100)),
            "time offset: times_s[5] = 0.2: times must be finite and strictly increasing");
  std::vector<double> d = del_;
  d[9] = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(Error(EstimateLag(t_, ref_, d, 0.3, 100)), "time offset: delayed[9] is not finite");
  EXPECT_EQ(EstimateLag(t_, ref_, del_, 0, 100).status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(Error(EstimateLag(t_, ref_, del_, 0.3, -1)).find("resample_hz"), std::string::npos);
  EXPECT_NE(Error(EstimateLag(t_, ref_, del_, 0.005, 100)).find("no lag to search"),
            std::string::npos);
}

TEST_F(EstimateLagErrors, PeakOnTheEdgeOfTheRange) {
  const Motion m(2, 10);
  std::vector<double> late(t_.size());
  for (size_t k = 0; k < t_.size(); ++k) late[k] = m.Speed(t_[k] - 0.5);
  Result<LagEstimate> e = EstimateLag(t_, ref_, late, 0.2, 100);
  EXPECT_EQ(e.status().code(), StatusCode::kInvalidData);
  EXPECT_NE(Error(e).find("peaks at the edge of the search range (lag 0.2 s)"), std::string::npos)
      << Error(e);
  Result<LagEstimate> wide = EstimateLag(t_, ref_, late, 0.8, 100);
  ASSERT_TRUE(wide.ok()) << wide.status().ToString();
  EXPECT_NEAR(wide->lag_s, 0.5, 0.005);
}

}  // namespace
}  // namespace lastcot::calibrate
