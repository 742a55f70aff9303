#include "stages/keyframes/keyframes.h"

#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include <gtest/gtest.h>

namespace lastcot::keyframes {
namespace {

using Indices = std::vector<int64_t>;

NamedMatrix Velocities(const std::vector<std::vector<double>>& rows) {
  const size_t cols = rows.empty() ? 0 : rows[0].size();
  std::vector<std::string> names;
  for (size_t c = 0; c < cols; ++c) names.push_back("j" + std::to_string(c));
  NamedMatrix m(names, static_cast<int64_t>(rows.size()));
  for (size_t r = 0; r < rows.size(); ++r) {
    for (size_t c = 0; c < cols; ++c) m.at(r, c) = rows[r][c];
  }
  return m;
}

// n x 7 velocities: `moving` (0.5 rad/s on one joint) except at the listed stopped frames (0).
std::vector<std::vector<double>> VelStoppedAt(int n, const std::vector<int>& stopped) {
  std::vector<std::vector<double>> v(n, std::vector<double>(7, 0.0));
  for (int i = 0; i < n; ++i) v[i][3] = 0.5;
  for (int s : stopped) v[s][3] = 0.0;
  return v;
}

Indices IndicesOf(const std::vector<Keyframe>& k) {
  Indices out;
  for (const Keyframe& f : k) out.push_back(f.index);
  return out;
}

Options WithPolicy(Policy p) {
  Options o;
  o.policy = p;
  return o;
}

Indices Discover(const std::vector<double>& g, const std::vector<std::vector<double>>& v,
                 Policy p, double delta = 0.1) {
  Options o = WithPolicy(p);
  o.stopped_velocity_atol = delta;
  auto r = DiscoverKeyframes(g, Velocities(v), NamedMatrix(), o);
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  return r.ok() ? IndicesOf(*r) : Indices{};
}

const char* VariantName(Policy p) {
  switch (p) {
    case Policy::kPerAct: return "peract";
    case Policy::kPerActClamped: return "clamped";
    case Policy::kLift3d: return "lift3d";
    default: return "?";
  }
}

// ---------------------------------------------------------------------------------------------
// Python reference

struct Reference {
  bool available = false;
  std::string why;  // when not available
  nlohmann::json results;
};

Reference RunReference(const nlohmann::json& request) {
  Reference ref;
  if (access("/usr/bin/python3", X_OK) != 0) {
    ref.why = "/usr/bin/python3 is not available";
    return ref;
  }
  static int counter = 0;
  const std::filesystem::path tmp =
      std::filesystem::temp_directory_path() /
      ("lastcot_keyframes_ref_" + std::to_string(getpid()) + "_" + std::to_string(counter++) +
       ".json");
  {
    std::ofstream f(tmp);
    f << request.dump();
  }
  const std::string cmd = "/usr/bin/python3 '" LASTCOT_SOURCE_DIR
                          "/stages/keyframes/peract_reference.py' < '" + tmp.string() + "'";
  FILE* p = popen(cmd.c_str(), "r");
  if (!p) {
    std::filesystem::remove(tmp);
    ref.why = "popen failed";
    ADD_FAILURE() << "popen(" << cmd << ") failed";
    return ref;
  }
  std::string out;
  char buf[65536];
  size_t got;
  while ((got = fread(buf, 1, sizeof buf, p)) > 0) out.append(buf, got);
  const int rc = pclose(p);
  std::filesystem::remove(tmp);
  if (WIFEXITED(rc) && WEXITSTATUS(rc) == 3) {
    ref.why = "numpy is not installed for /usr/bin/python3";
    return ref;
  }
  if (!WIFEXITED(rc) || WEXITSTATUS(rc) != 0) {
    ref.why = "reference failed";
    ADD_FAILURE() << cmd << " exited with status " << rc;
    return ref;
  }
  ref.results = nlohmann::json::parse(out)["results"];
  ref.available = true;
  return ref;
}

nlohmann::json Case(const char* variant, const std::vector<double>& g,
                    const std::vector<std::vector<double>>& v, double delta = 0.1) {
  return {{"variant", variant}, {"gripper_open", g}, {"joint_velocities", v},
          {"stopping_delta", delta}, {"min_gap", 5}};
}

std::string Describe(const std::vector<double>& g, const std::vector<std::vector<double>>& v) {
  std::ostringstream os;
  os.precision(17);
  os << "n=" << g.size() << "\n";
  for (size_t i = 0; i < g.size(); ++i) {
    os << "  " << i << ": g=" << g[i] << " v=[";
    for (double x : v[i]) os << x << " ";
    os << "]\n";
  }
  return os.str();
}

struct Seq {
  std::vector<double> g;
  std::vector<std::vector<double>> v;
};

// Synthetic demos with gripper toggles, stop segments (often at the very start so the i < 2 wrap
// matters), velocities on and just past the tolerance, odd gripper values, and short lengths.
Seq RandomSeq(std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  auto chance = [&](double p) { return u01(rng) < p; };
  auto pick = [&](int lo, int hi) { return std::uniform_int_distribution<int>(lo, hi)(rng); };

  Seq s;
  const int n = chance(0.3) ? pick(1, 6) : pick(7, 70);
  const int joints = chance(0.2) ? pick(1, 2) : 7;
  const double toggle_p = std::vector<double>{0.03, 0.1, 0.25}[pick(0, 2)];
  double g = chance(0.8) ? 1.0 : 0.0;
  for (int i = 0; i < n; ++i) {
    if (i > 0 && chance(toggle_p)) g = (g == 1.0) ? 0.0 : 1.0;
    double value = g;
    if (chance(0.03)) value = chance(0.5) ? 0.5 : 1.0 - 1e-12;  // exact comparison matters
    s.g.push_back(value);
  }
  // Often make the end's gripper state differ from the start's: that is when the wrap differs.
  if (n >= 3 && chance(0.4)) {
    const double end = (s.g[0] == 1.0) ? 0.0 : 1.0;
    const int tail = pick(1, std::min(4, n - 1));
    for (int i = n - tail; i < n; ++i) s.g[i] = end;
  }

  bool stopped = chance(0.6);  // stops at the start
  const double switch_p = std::vector<double>{0.1, 0.3, 0.5}[pick(0, 2)];
  for (int i = 0; i < n; ++i) {
    if (i > 0 && chance(switch_p)) stopped = !stopped;
    std::vector<double> row(joints);
    for (int j = 0; j < joints; ++j) {
      if (stopped) {
        const double r = u01(rng);
        if (r < 0.08) row[j] = 0.1;
        else if (r < 0.16) row[j] = -0.1;
        else row[j] = (u01(rng) * 2 - 1) * 0.1;
      } else {
        row[j] = (u01(rng) * 2 - 1) * 0.08;
      }
    }
    if (!stopped) {
      // One joint over the tolerance: sometimes only by one ulp.
      const int j = pick(0, joints - 1);
      const double sign = chance(0.5) ? 1.0 : -1.0;
      row[j] = sign * (chance(0.2) ? std::nextafter(0.1, 1.0) : 0.1 + u01(rng));
    }
    s.v.push_back(row);
  }
  return s;
}

TEST(KeyframesReference, RandomSequencesMatchPython) {
  std::mt19937_64 rng(20240611);
  std::vector<Seq> seqs;
  for (int k = 0; k < 1500; ++k) seqs.push_back(RandomSeq(rng));
  // ExhaustiveShortEpisodes covers every pattern up to length 6; add a few lengths 1..3 here too.
  for (int n = 1; n <= 3; ++n) {
    seqs.push_back({std::vector<double>(n, 1.0), std::vector<std::vector<double>>(n, {0.0})});
    Seq t{std::vector<double>(n, 1.0), std::vector<std::vector<double>>(n, {0.0})};
    t.g.back() = 0.0;
    seqs.push_back(t);
  }
  const Policy policies[] = {Policy::kPerAct, Policy::kPerActClamped, Policy::kLift3d};
  nlohmann::json cases = nlohmann::json::array();
  for (const Seq& s : seqs) {
    for (Policy p : policies) cases.push_back(Case(VariantName(p), s.g, s.v));
  }
  Reference ref = RunReference({{"cases", cases}});
  if (!ref.available) GTEST_SKIP() << "PerAct Python reference not run: " << ref.why;
  ASSERT_EQ(ref.results.size(), cases.size());

  int wrap_differs = 0, lift3d_differs = 0, failures = 0;
  size_t c = 0;
  for (const Seq& s : seqs) {
    Indices got[3];
    for (int pi = 0; pi < 3; ++pi, ++c) {
      got[pi] = Discover(s.g, s.v, policies[pi]);
      const Indices want = ref.results[c].get<Indices>();
      if (got[pi] != want && failures++ < 5) {
        ADD_FAILURE() << VariantName(policies[pi]) << " differs from the Python reference:\n"
                      << Describe(s.g, s.v) << "C++: " << nlohmann::json(got[pi]).dump()
                      << "\nPython: " << nlohmann::json(want).dump();
      }
    }
    wrap_differs += got[0] != got[1];
    lift3d_differs += got[0] != got[2];
  }
  EXPECT_EQ(failures, 0);
  // The generator must actually exercise the differences (else the comparison proves little).
  EXPECT_GT(wrap_differs, 10) << "random cases where the i<2 wrap changes PerAct's result";
  EXPECT_GT(lift3d_differs, 100);
  std::printf("[ info ] %zu sequences x 3 variants matched; wrap changed %d, lift3d changed %d\n",
              seqs.size(), wrap_differs, lift3d_differs);
}

// Hand-built cases where the wrap (demo[-1], demo[-2] at i = 0, 1) and the clamp disagree. The
// gripper starts open and ends closed, so demo[-1] (closed) != demo[0] (open).
TEST(KeyframesReference, WrapVersusClampHandCases) {
  const std::vector<double> g = {1, 1, 1, 1, 1, 1, 1, 0, 0, 0};
  // (a) Stopped at frame 1 only. Wrap: demo[-1] = 0 != demo[0] = 1 -> not stopped. Clamp: stopped.
  const auto va = VelStoppedAt(10, {1});
  // (b) Stopped at 0 and 2. Clamp: stop at 0 arms the buffer (4), so 2 is suppressed. Wrap: no
  // stop at 0 (demo[-1] differs), so 2 is a stop keyframe.
  const auto vb = VelStoppedAt(10, {0, 2});
  EXPECT_EQ(Discover(g, va, Policy::kPerAct), (Indices{7, 9}));
  EXPECT_EQ(Discover(g, va, Policy::kPerActClamped), (Indices{1, 7, 9}));
  EXPECT_EQ(Discover(g, vb, Policy::kPerAct), (Indices{2, 7, 9}));
  EXPECT_EQ(Discover(g, vb, Policy::kPerActClamped), (Indices{7, 9}));
  EXPECT_NE(Discover(g, va, Policy::kPerAct), Discover(g, va, Policy::kPerActClamped));
  EXPECT_NE(Discover(g, vb, Policy::kPerAct), Discover(g, vb, Policy::kPerActClamped));

  // When the gripper ends as it started, wrap and clamp agree on the same velocities.
  const std::vector<double> same(10, 1.0);
  EXPECT_EQ(Discover(same, va, Policy::kPerAct), Discover(same, va, Policy::kPerActClamped));

  nlohmann::json cases = nlohmann::json::array(
      {Case("peract", g, va), Case("clamped", g, va), Case("peract", g, vb), Case("clamped", g, vb)});
  Reference ref = RunReference({{"cases", cases}});
  if (!ref.available) GTEST_SKIP() << "PerAct Python reference not run: " << ref.why;
  EXPECT_EQ(ref.results[0].get<Indices>(), (Indices{7, 9}));
  EXPECT_EQ(ref.results[1].get<Indices>(), (Indices{1, 7, 9}));
  EXPECT_EQ(ref.results[2].get<Indices>(), (Indices{2, 7, 9}));
  EXPECT_EQ(ref.results[3].get<Indices>(), (Indices{7, 9}));
}

// Exhaustive short episodes: every gripper pattern and stop pattern for lengths 1..6.
TEST(KeyframesReference, ExhaustiveShortEpisodes) {
  std::vector<Seq> seqs;
  for (int n = 1; n <= 6; ++n) {
    for (int gm = 0; gm < (1 << n); ++gm) {
      for (int vm = 0; vm < (1 << n); ++vm) {
        Seq s;
        for (int i = 0; i < n; ++i) {
          s.g.push_back((gm >> i) & 1 ? 1.0 : 0.0);
          s.v.push_back({(vm >> i) & 1 ? 0.0 : 0.7, 0.05});
        }
        seqs.push_back(s);
      }
    }
  }
  const Policy policies[] = {Policy::kPerAct, Policy::kPerActClamped, Policy::kLift3d};
  nlohmann::json cases = nlohmann::json::array();
  for (const Seq& s : seqs) {
    for (Policy p : policies) cases.push_back(Case(VariantName(p), s.g, s.v));
  }
  Reference ref = RunReference({{"cases", cases}});
  if (!ref.available) GTEST_SKIP() << "PerAct Python reference not run: " << ref.why;
  ASSERT_EQ(ref.results.size(), cases.size());
  size_t c = 0;
  int failures = 0, wrap_differs = 0;
  for (const Seq& s : seqs) {
    Indices got[3];
    for (int pi = 0; pi < 3; ++pi, ++c) {
      got[pi] = Discover(s.g, s.v, policies[pi]);
      if (got[pi] != ref.results[c].get<Indices>() && failures++ < 5) {
        ADD_FAILURE() << VariantName(policies[pi]) << ":\n" << Describe(s.g, s.v);
      }
    }
    wrap_differs += got[0] != got[1];
  }
  EXPECT_EQ(failures, 0);
  EXPECT_GT(wrap_differs, 0);
}

// ---------------------------------------------------------------------------------------------
// Hand-checked keyframes

TEST(Keyframes, HandCheckedPerAct) {
  // Open until 9, closed from 10; stopped at 5..8. Stop at 5 (buffer then 4, so 6, 7, 8 are
  // suppressed), gripper change at 10, last at 19.
  std::vector<double> g(20, 1.0);
  for (int i = 10; i < 20; ++i) g[i] = 0.0;
  const auto v = VelStoppedAt(20, {5, 6, 7, 8});
  Options o;
  auto r = DiscoverKeyframes(g, Velocities(v), NamedMatrix(), o);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  ASSERT_EQ(IndicesOf(*r), (Indices{5, 10, 19}));
  EXPECT_EQ((*r)[0].reasons, static_cast<uint32_t>(Reason::kStopped));
  EXPECT_EQ((*r)[1].reasons, static_cast<uint32_t>(Reason::kGripperChange));
  EXPECT_EQ((*r)[2].reasons, static_cast<uint32_t>(Reason::kLast));
  EXPECT_EQ(ReasonsToString((*r)[0].reasons), "stopped");

  // A longer stop (5..11): the buffer is set to 4 at 5 and counts down after frames 6..9 (the
  // tests there see 4, 3, 2, 1), so frame 10 sees 0 and is the next stop.
  std::vector<double> open(20, 1.0);
  EXPECT_EQ(Discover(open, VelStoppedAt(20, {5, 6, 7, 8, 9, 10, 11}), Policy::kPerAct),
            (Indices{5, 10, 19}));
  // stopped_buffer = 2: stops every third frame.
  o.stopped_buffer = 2;
  r = DiscoverKeyframes(open, Velocities(VelStoppedAt(20, {5, 6, 7, 8, 9, 10, 11})), NamedMatrix(),
                        o);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(IndicesOf(*r), (Indices{5, 8, 11, 19}));

  // No stop at n-2 (next_is_not_final) nor n-1 (i < n-2); a stop at n-3 is kept.
  EXPECT_EQ(Discover(open, VelStoppedAt(20, {18}), Policy::kPerAct), (Indices{19}));
  EXPECT_EQ(Discover(open, VelStoppedAt(20, {17}), Policy::kPerAct), (Indices{17, 19}));
  // Gripper changes block stops within the +-1/-2 window.
  std::vector<double> g2(20, 1.0);
  g2[12] = g2[13] = 0.0;  // change at 12 (close) and 14 (open)
  EXPECT_EQ(Discover(g2, VelStoppedAt(20, {11, 13, 15}), Policy::kPerAct), (Indices{12, 14, 19}));
  EXPECT_EQ(Discover(g2, VelStoppedAt(20, {16}), Policy::kPerAct), (Indices{12, 14, 16, 19}));

  // The velocity test is |v| <= atol for every joint, inclusive.
  auto v3 = VelStoppedAt(20, {});
  v3[5] = {0.1, -0.1, 0, 0, 0, 0, 0};
  EXPECT_EQ(Discover(open, v3, Policy::kPerAct), (Indices{5, 19}));
  v3[5][1] = -std::nextafter(0.1, 1.0);
  EXPECT_EQ(Discover(open, v3, Policy::kPerAct), (Indices{19}));
  // stopping delta 0.6 makes everything "small": stops at 0 (silent, arms the buffer), 5, 10, 15.
  EXPECT_EQ(Discover(open, VelStoppedAt(20, {}), Policy::kPerAct, 0.6), (Indices{5, 10, 15, 19}));
}

TEST(Keyframes, GripperValuesComparedExactly) {
  std::vector<double> g(10, 1.0);
  g[4] = 1.0 - 1e-12;  // a change at 4 and back at 5
  EXPECT_EQ(Discover(g, VelStoppedAt(10, {}), Policy::kPerAct), (Indices{4, 5, 9}));
}

TEST(Keyframes, AdjacentLastKeyframesPostPass) {
  // Gripper closes at 8, last frame 9: the keyframes 8, 9 are adjacent -> 8 is dropped.
  std::vector<double> g = {1, 1, 1, 1, 1, 1, 1, 1, 0, 0};
  auto r = DiscoverKeyframes(g, Velocities(VelStoppedAt(10, {})), NamedMatrix(), Options());
  ASSERT_TRUE(r.ok());
  ASSERT_EQ(IndicesOf(*r), (Indices{9}));
  EXPECT_EQ(r->back().reasons, static_cast<uint32_t>(Reason::kLast));
  // Gripper closes at the last frame: one keyframe with two reasons.
  g = {1, 1, 1, 1, 1, 1, 1, 1, 1, 0};
  r = DiscoverKeyframes(g, Velocities(VelStoppedAt(10, {})), NamedMatrix(), Options());
  ASSERT_TRUE(r.ok());
  ASSERT_EQ(IndicesOf(*r), (Indices{9}));
  EXPECT_TRUE(r->back().has(Reason::kLast));
  EXPECT_TRUE(r->back().has(Reason::kGripperChange));
  EXPECT_FALSE(r->back().has(Reason::kStopped));
  EXPECT_EQ(ReasonsToString(r->back().reasons), "gripper_change|last");
  // Only the LAST pair is merged: earlier adjacent keyframes stay.
  g = {1, 1, 1, 0, 1, 1, 1, 1, 1, 1};
  EXPECT_EQ(Discover(g, VelStoppedAt(10, {}), Policy::kPerAct), (Indices{3, 4, 9}));
}

TEST(Keyframes, ShortEpisodes) {
  for (Policy p : {Policy::kPerAct, Policy::kPerActClamped, Policy::kLift3d}) {
    SCOPED_TRACE(PolicyName(p));
    EXPECT_EQ(Discover({1}, {{0}}, p), (Indices{}));
    EXPECT_EQ(Discover({1, 1}, {{0}, {0}}, p), (Indices{1}));
    EXPECT_EQ(Discover({1, 0}, {{0}, {0}}, p), (Indices{1}));
    EXPECT_EQ(Discover({1, 1, 1}, {{0}, {0}, {0}}, p), (Indices{2}));
    EXPECT_EQ(Discover({1, 0, 0}, {{0}, {0}, {0}}, p), (Indices{2}));  // 1, 2 adjacent -> 2
  }
  EXPECT_FALSE(DiscoverKeyframes({}, NamedMatrix(), NamedMatrix(), Options()).ok());
}

TEST(Keyframes, Lift3dMergesCloseKeyframes) {
  std::vector<double> g(20, 1.0);
  for (int i = 10; i < 20; ++i) g[i] = 0.0;
  // PerAct gives 5, 10, 19; 10 - 5 = 5 <= 5 -> 5 dropped.
  EXPECT_EQ(Discover(g, VelStoppedAt(20, {5}), Policy::kLift3d), (Indices{10, 19}));
  // A stop at 4: 10 - 4 = 6 > 5 -> kept.
  EXPECT_EQ(Discover(g, VelStoppedAt(20, {4}), Policy::kLift3d), (Indices{4, 10, 19}));
  // A stop at 13 (3 after the change at 10): the change is dropped, the stop kept.
  EXPECT_EQ(Discover(g, VelStoppedAt(20, {13}), Policy::kPerAct), (Indices{10, 13, 19}));
  EXPECT_EQ(Discover(g, VelStoppedAt(20, {13}), Policy::kLift3d), (Indices{13, 19}));
  // A stop at 15: 15 replaces 10, then the last frame 19 (4 later) replaces 15. Not adjacent, so
  // PerAct keeps all three.
  EXPECT_EQ(Discover(g, VelStoppedAt(20, {15}), Policy::kPerAct), (Indices{10, 15, 19}));
  EXPECT_EQ(Discover(g, VelStoppedAt(20, {15}), Policy::kLift3d), (Indices{19}));
  // Custom gap.
  Options o = WithPolicy(Policy::kLift3d);
  o.lift3d_min_gap = 4;
  auto r = DiscoverKeyframes(g, Velocities(VelStoppedAt(20, {5})), NamedMatrix(), o);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(IndicesOf(*r), (Indices{5, 10, 19}));
}

TEST(Keyframes, EndEffectorSpeedFallback) {
  // x moves 0.01 per step except frames 5..9, where it holds still.
  const int n = 20;
  NamedMatrix state({"x", "y", "z", "gripper"}, n);
  double x = 0;
  for (int i = 0; i < n; ++i) {
    if (i >= 1 && !(i >= 6 && i <= 9)) x += 0.01;
    state.at(i, 0) = x;
    state.at(i, 1) = 0.2;
    state.at(i, 2) = 0.9;
  }
  // Positions equal at 5..9; central differences: 5 -> 0.005, 6, 7, 8 -> 0, 9 -> 0.005.
  std::vector<double> g(n, 1.0);
  bool fallback = false;
  Options o;
  auto r = DiscoverKeyframes(g, NamedMatrix(), state, o, &fallback);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_TRUE(fallback);
  EXPECT_EQ(IndicesOf(*r), (Indices{6, 19}));
  EXPECT_EQ((*r)[0].reasons, static_cast<uint32_t>(Reason::kStopped));
  // A threshold of 0.006 per step includes 5 (speed 0.005); 7, 8 are then buffered and 9 sees 1.
  o.ee_speed_threshold = 0.006;
  r = DiscoverKeyframes(g, NamedMatrix(), state, o, &fallback);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(IndicesOf(*r), (Indices{5, 19}));
  // Only y, z as the EE position: never moving -> stops every 5th frame from 0.
  o.ee_speed_threshold = 0.0025;
  o.ee_position_dims = {1, 2};
  r = DiscoverKeyframes(g, NamedMatrix(), state, o, &fallback);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(IndicesOf(*r), (Indices{5, 10, 15, 19}));
  // Joint velocities win over the state when both exist.
  r = DiscoverKeyframes(g, Velocities(VelStoppedAt(n, {})), state, o, &fallback);
  ASSERT_TRUE(r.ok());
  EXPECT_FALSE(fallback);
  EXPECT_EQ(IndicesOf(*r), (Indices{19}));
  // Errors: EE dim outside the state; neither source.
  o.ee_position_dims = {0, 4};
  r = DiscoverKeyframes(g, NamedMatrix(), state, o, &fallback);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("ee_position_dims"), std::string::npos);
  r = DiscoverKeyframes(g, NamedMatrix(), NamedMatrix(), Options(), &fallback);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kNotFound);
  // One-frame episode: speed 0, no keyframes.
  NamedMatrix one({"x", "y", "z"}, 1);
  r = DiscoverKeyframes({1.0}, NamedMatrix(), one, Options(), &fallback);
  ASSERT_TRUE(r.ok());
  EXPECT_TRUE(r->empty());
}

// ---------------------------------------------------------------------------------------------
// Samples

struct Expect {
  int64_t slow;
  std::vector<std::pair<int64_t, bool>> future;
};

void ExpectSamples(const std::vector<Sample>& got, const std::vector<Expect>& want) {
  ASSERT_EQ(got.size(), want.size());
  for (size_t i = 0; i < got.size(); ++i) {
    SCOPED_TRACE("sample " + std::to_string(i));
    EXPECT_EQ(got[i].slow_step, want[i].slow);
    ASSERT_EQ(got[i].future.size(), want[i].future.size());
    for (size_t k = 0; k < got[i].future.size(); ++k) {
      EXPECT_EQ(got[i].future[k].index, want[i].future[k].first) << "future " << k;
      EXPECT_EQ(got[i].future[k].valid, want[i].future[k].second) << "future " << k;
    }
  }
}

std::vector<Keyframe> Kf(const Indices& idx) {
  std::vector<Keyframe> k;
  for (int64_t i : idx) k.push_back({i, static_cast<uint32_t>(Reason::kStopped)});
  return k;
}

TEST(KeyframesSamples, KeyframeFuturesAndPadding) {
  const auto kf = Kf({5, 10, 19});
  Options o;  // PerAct, H = 4, repeat_last, default slow steps
  ExpectSamples(MakeSamples(20, kf, o),
                {{0, {{5, true}, {10, true}, {19, true}, {19, false}}},
                 {5, {{10, true}, {19, true}, {19, false}, {19, false}}},
                 {10, {{19, true}, {19, false}, {19, false}, {19, false}}}});
  o.padding = FuturePadding::kZeros;
  ExpectSamples(MakeSamples(20, kf, o),
                {{0, {{5, true}, {10, true}, {19, true}, {-1, false}}},
                 {5, {{10, true}, {19, true}, {-1, false}, {-1, false}}},
                 {10, {{19, true}, {-1, false}, {-1, false}, {-1, false}}}});
  o.padding = FuturePadding::kDrop;
  EXPECT_TRUE(MakeSamples(20, kf, o).empty());
  o.horizon = 2;
  ExpectSamples(MakeSamples(20, kf, o), {{0, {{5, true}, {10, true}}}, {5, {{10, true}, {19, true}}}});
  o.slow_steps = SlowSteps::kKeyframes;  // same as default for keyframe policies
  ExpectSamples(MakeSamples(20, kf, o), {{0, {{5, true}, {10, true}}}, {5, {{10, true}, {19, true}}}});
  o.horizon = 1;
  ExpectSamples(MakeSamples(20, kf, o), {{0, {{5, true}}}, {5, {{10, true}}}, {10, {{19, true}}}});
}

TEST(KeyframesSamples, AllFramesSlowSteps) {
  const auto kf = Kf({5, 10, 19});
  Options o;
  o.slow_steps = SlowSteps::kAllFrames;
  o.horizon = 2;
  auto s = MakeSamples(20, kf, o);
  ASSERT_EQ(s.size(), 20u);
  ExpectSamples({s[0], s[4], s[5], s[9], s[10], s[18], s[19]},
                {{0, {{5, true}, {10, true}}},
                 {4, {{5, true}, {10, true}}},
                 {5, {{10, true}, {19, true}}},
                 {9, {{10, true}, {19, true}}},
                 {10, {{19, true}, {19, false}}},
                 {18, {{19, true}, {19, false}}},
                 {19, {{19, false}, {19, false}}}});  // nothing left: the episode's last frame
  o.padding = FuturePadding::kZeros;
  s = MakeSamples(20, kf, o);
  ExpectSamples({s[19]}, {{19, {{-1, false}, {-1, false}}}});
  o.padding = FuturePadding::kDrop;
  s = MakeSamples(20, kf, o);
  ASSERT_EQ(s.size(), 10u);  // 0..9 have two keyframes after them
  EXPECT_EQ(s.back().slow_step, 9);
}

TEST(KeyframesSamples, OneStepEpisode) {
  Options o;
  ExpectSamples(MakeSamples(1, {}, o), {{0, {{0, false}, {0, false}, {0, false}, {0, false}}}});
  o.padding = FuturePadding::kDrop;
  EXPECT_TRUE(MakeSamples(1, {}, o).empty());
  EXPECT_TRUE(MakeSamples(0, {}, Options()).empty());
}

TEST(KeyframesSamples, StrideFutures) {
  Options o = WithPolicy(Policy::kStride);  // stride 8, H 4
  auto s = MakeSamples(20, Kf({5}), o);  // keyframes are ignored
  ASSERT_EQ(s.size(), 20u);
  ExpectSamples({s[0], s[3], s[4], s[11], s[12], s[19]},
                {{0, {{8, true}, {16, true}, {16, false}, {16, false}}},
                 {3, {{11, true}, {19, true}, {19, false}, {19, false}}},
                 {4, {{12, true}, {12, false}, {12, false}, {12, false}}},
                 {11, {{19, true}, {19, false}, {19, false}, {19, false}}},
                 {12, {{19, false}, {19, false}, {19, false}, {19, false}}},
                 {19, {{19, false}, {19, false}, {19, false}, {19, false}}}});
  o.padding = FuturePadding::kZeros;
  s = MakeSamples(20, {}, o);
  ExpectSamples({s[3], s[12]}, {{3, {{11, true}, {19, true}, {-1, false}, {-1, false}}},
                                {12, {{-1, false}, {-1, false}, {-1, false}, {-1, false}}}});
  o.padding = FuturePadding::kDrop;
  o.horizon = 2;
  s = MakeSamples(20, {}, o);
  ASSERT_EQ(s.size(), 4u);  // s + 16 <= 19
  ExpectSamples({s[3]}, {{3, {{11, true}, {19, true}}}});
  o.stride = 1;
  o.horizon = 3;
  o.padding = FuturePadding::kRepeatLast;
  s = MakeSamples(5, {}, o);
  ExpectSamples(s, {{0, {{1, true}, {2, true}, {3, true}}},
                    {1, {{2, true}, {3, true}, {4, true}}},
                    {2, {{3, true}, {4, true}, {4, false}}},
                    {3, {{4, true}, {4, false}, {4, false}}},
                    {4, {{4, false}, {4, false}, {4, false}}}});
}

// ---------------------------------------------------------------------------------------------
// Episode level

Episode MakeEpisode(int n) {
  Episode ep;
  ep.id = "test/0";
  for (int i = 0; i < n; ++i) ep.timestamps_s.push_back(i * 0.05);
  ep.state = NamedMatrix({"x", "y", "z"}, n);
  for (int i = 0; i < n; ++i) ep.state.at(i, 0) = 0.01 * i;
  ep.gripper_open.assign(n, 1.0);
  for (int i = n / 2; i < n; ++i) ep.gripper_open[i] = 0.0;
  ep.joint_velocities = Velocities(VelStoppedAt(n, {}));
  return ep;
}

TEST(KeyframesEpisode, ComputeEpisodeKeyframes) {
  Episode ep = MakeEpisode(20);
  auto r = ComputeEpisodeKeyframes(ep, Options());
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(IndicesOf(r->keyframes), (Indices{10, 19}));
  EXPECT_FALSE(r->used_velocity_fallback);
  ExpectSamples(r->samples, {{0, {{10, true}, {19, true}, {19, false}, {19, false}}},
                             {10, {{19, true}, {19, false}, {19, false}, {19, false}}}});
  const nlohmann::json j = ToJson(*r);
  EXPECT_EQ(j["keyframes"][0]["index"], 10);
  EXPECT_EQ(j["keyframes"][0]["reasons"], nlohmann::json::array({"gripper_change"}));
  EXPECT_EQ(j["samples"][1]["future"], nlohmann::json::array({19, 19, 19, 19}));
  EXPECT_EQ(j["samples"][1]["valid"], nlohmann::json::array({true, false, false, false}));
  EXPECT_EQ(j["used_velocity_fallback"], false);

  // Fallback from the state when joint velocities are missing.
  Episode nov = ep;
  nov.joint_velocities = NamedMatrix();
  r = ComputeEpisodeKeyframes(nov, Options());
  ASSERT_TRUE(r.ok());
  EXPECT_TRUE(r->used_velocity_fallback);

  // Stride needs neither gripper nor velocities.
  Episode bare = ep;
  bare.gripper_open.clear();
  bare.joint_velocities = NamedMatrix();
  r = ComputeEpisodeKeyframes(bare, WithPolicy(Policy::kStride));
  ASSERT_TRUE(r.ok());
  EXPECT_TRUE(r->keyframes.empty());
  EXPECT_EQ(r->samples.size(), 20u);
}

TEST(KeyframesEpisode, MissingGripper) {
  Episode ep = MakeEpisode(20);
  ep.gripper_open.clear();
  auto r = ComputeEpisodeKeyframes(ep, Options());
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kNotFound);
  EXPECT_NE(r.status().message().find("gripper_open"), std::string::npos);
  EXPECT_NE(r.status().message().find("allow_missing_gripper"), std::string::npos);
  Options o;
  o.allow_missing_gripper = true;
  r = ComputeEpisodeKeyframes(ep, o);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(IndicesOf(r->keyframes), (Indices{19}));  // constant gripper, no stops: only the last
}

TEST(KeyframesEpisode, BadInputs) {
  auto fails = [](const Episode& ep, const std::string& needle) {
    auto r = ComputeEpisodeKeyframes(ep, Options());
    ASSERT_FALSE(r.ok());
    EXPECT_NE(r.status().message().find(needle), std::string::npos) << r.status().message();
  };
  fails(Episode(), "no steps");
  Episode ep = MakeEpisode(20);
  ep.gripper_open.pop_back();
  fails(ep, "gripper_open has 19");
  ep = MakeEpisode(20);
  ep.gripper_open[3] = std::nan("");
  fails(ep, "step 3: gripper_open");
  ep = MakeEpisode(20);
  ep.joint_velocities.at(7, 2) = INFINITY;
  fails(ep, "step 7: joint_velocities[j2]");
  ep = MakeEpisode(20);
  ep.joint_velocities = Velocities(VelStoppedAt(19, {}));
  fails(ep, "joint_velocities has 19 rows");
  ep = MakeEpisode(20);
  ep.joint_velocities = NamedMatrix();
  ep.state.at(4, 1) = NAN;
  fails(ep, "step 4: state[y]");
  ep.state = NamedMatrix();
  fails(ep, "neither joint_velocities nor a state");
  Options bad;
  bad.horizon = 0;
  auto r = ComputeEpisodeKeyframes(MakeEpisode(20), bad);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("horizon"), std::string::npos);
}

// ---------------------------------------------------------------------------------------------
// Options

TEST(KeyframesOptions, DefaultsAreValid) {
  Options o;
  EXPECT_TRUE(o.Validate().ok()) << o.Validate().ToString();
  EXPECT_EQ(o.policy, Policy::kPerAct);
  EXPECT_EQ(o.stopped_velocity_atol, 0.1);
  EXPECT_EQ(o.stopped_buffer, 4);
  EXPECT_EQ(o.lift3d_min_gap, 5);
  EXPECT_EQ(o.stride, 8);
  EXPECT_EQ(o.horizon, 4);
  EXPECT_EQ(o.padding, FuturePadding::kRepeatLast);
  EXPECT_EQ(o.slow_steps, SlowSteps::kDefault);
  EXPECT_EQ(o.ee_position_dims, (std::vector<int>{0, 1, 2}));
  for (Policy p : {Policy::kPerActClamped, Policy::kLift3d, Policy::kStride}) {
    EXPECT_TRUE(WithPolicy(p).Validate().ok()) << PolicyName(p);
  }
}

TEST(KeyframesOptions, ValidateNamesTheField) {
  auto check = [](Options o, const std::string& field) {
    Status st = o.Validate();
    ASSERT_FALSE(st.ok()) << field;
    EXPECT_EQ(st.code(), StatusCode::kInvalidArgument);
    EXPECT_NE(st.message().find(field), std::string::npos) << st.message();
  };
  Options o;
  o.stopped_velocity_atol = -1; check(o, "stopped_velocity_atol");
  o = Options(); o.stopped_velocity_atol = NAN; check(o, "stopped_velocity_atol");
  o = Options(); o.stopped_buffer = -1; check(o, "stopped_buffer");
  o = Options(); o.lift3d_min_gap = 0; check(o, "lift3d_min_gap");
  o = Options(); o.stride = 0; check(o, "stride");
  o = Options(); o.horizon = 0; check(o, "horizon");
  o = Options(); o.horizon = 100000; check(o, "horizon");
  o = Options(); o.ee_position_dims = {}; check(o, "ee_position_dims");
  o = Options(); o.ee_position_dims = {0, -1}; check(o, "ee_position_dims");
  o = Options(); o.ee_position_dims = {1, 1}; check(o, "ee_position_dims");
  o = Options(); o.ee_speed_threshold = -0.1; check(o, "ee_speed_threshold");
  o = Options(); o.policy = static_cast<Policy>(42); check(o, "policy");
  o = Options(); o.padding = static_cast<FuturePadding>(42); check(o, "padding");
  o = Options(); o.slow_steps = static_cast<SlowSteps>(42); check(o, "slow_steps");
  o = WithPolicy(Policy::kStride); o.slow_steps = SlowSteps::kKeyframes; check(o, "slow_steps");
}

TEST(KeyframesOptions, JsonRoundTrip) {
  Options o;
  o.policy = Policy::kLift3d;
  o.stopped_velocity_atol = 0.05;
  o.stopped_buffer = 3;
  o.lift3d_min_gap = 7;
  o.stride = 2;
  o.horizon = 6;
  o.padding = FuturePadding::kZeros;
  o.slow_steps = SlowSteps::kAllFrames;
  o.ee_position_dims = {3, 4, 5};
  o.ee_speed_threshold = 0.01;
  o.allow_missing_gripper = true;
  const nlohmann::json j = o.ToJson();
  EXPECT_EQ(j["policy"], "lift3d");
  EXPECT_EQ(j["padding"], "zeros");
  EXPECT_EQ(j["slow_steps"], "all_frames");
  auto back = Options::FromJson(j);
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->ToJson(), j);
  EXPECT_EQ(back->policy, o.policy);
  EXPECT_EQ(back->ee_position_dims, o.ee_position_dims);
  EXPECT_EQ(back->ee_speed_threshold, o.ee_speed_threshold);
  EXPECT_TRUE(back->allow_missing_gripper);
  // Defaults round trip too, and an empty object gives the defaults.
  EXPECT_EQ(Options::FromJson(Options().ToJson())->ToJson(), Options().ToJson());
  EXPECT_EQ(Options::FromJson(nlohmann::json::object())->ToJson(), Options().ToJson());
  // Every name parses.
  for (const char* p : {"peract", "peract_clamped", "lift3d", "stride"}) {
    EXPECT_TRUE(Options::FromJson({{"policy", p}}).ok()) << p;
  }
  for (const char* p : {"repeat_last", "drop", "zeros"}) {
    EXPECT_TRUE(Options::FromJson({{"padding", p}}).ok()) << p;
  }
}

TEST(KeyframesOptions, FromJsonErrors) {
  auto fails = [](const nlohmann::json& j, const std::string& needle) {
    auto r = Options::FromJson(j);
    ASSERT_FALSE(r.ok()) << j.dump();
    EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
    EXPECT_NE(r.status().message().find(needle), std::string::npos) << r.status().message();
  };
  fails({{"horizon", 4}, {"horizn", 4}, {"strde", 1}}, "horizn, strde");
  fails({{"policy", "keyframes"}}, "policy");
  fails({{"padding", "repeat"}}, "padding");
  fails({{"slow_steps", "every"}}, "slow_steps");
  fails({{"horizon", "4"}}, "horizon");
  fails({{"horizon", 4.5}}, "horizon");
  fails({{"stopped_velocity_atol", true}}, "stopped_velocity_atol");
  fails({{"ee_position_dims", {0, "y"}}}, "ee_position_dims");
  fails({{"allow_missing_gripper", 1}}, "allow_missing_gripper");
  fails({{"stride", 0}}, "stride");  // validation runs
  fails(nlohmann::json::array(), "object");
}

}  // namespace
}  // namespace lastcot::keyframes
