// Tests for statistics / normalisation / the OpenVLA bin tokenizer and its LaST0 / bin-index ids.
// The numpy comparisons write the test data to a temporary folder, run /usr/bin/python3 with numpy
// on it, and compare; they skip (with a message) when python3 or numpy is missing.
#include <gtest/gtest.h>
#include <stdlib.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "stages/tokenize/normalize.h"
#include "pipeline/statistics.h"
#include "stages/tokenize/tokenizer.h"

namespace lastcot::tokenize {
namespace {

namespace fs = std::filesystem;

constexpr const char* kPython = "/usr/bin/python3";

bool HaveNumpy() {
  static const bool have = std::system("/usr/bin/python3 -c 'import numpy' >/dev/null 2>&1") == 0;
  return have;
}

#define REQUIRE_NUMPY()                                                                    \
  do {                                                                                     \
    if (!HaveNumpy()) {                                                                    \
      GTEST_SKIP() << kPython << " with numpy is not available: numpy comparison skipped"; \
    }                                                                                      \
  } while (0)

class TempDir {
 public:
  TempDir() {
    std::string t = (fs::temp_directory_path() / "lastcot_tokenize_test_XXXXXX").string();
    std::vector<char> buf(t.begin(), t.end());
    buf.push_back('\0');
    if (::mkdtemp(buf.data()) == nullptr) {
      ADD_FAILURE() << "mkdtemp failed";
      return;
    }
    path_ = buf.data();
  }
  ~TempDir() {
    std::error_code ec;
    if (!path_.empty()) fs::remove_all(path_, ec);
  }
  const std::string& path() const { return path_; }
  std::string file(const std::string& name) const { return path_ + "/" + name; }

 private:
  std::string path_;
};

template <typename T>
void WriteRaw(const std::string& path, const std::vector<T>& v) {
  std::ofstream f(path, std::ios::binary);
  f.write(reinterpret_cast<const char*>(v.data()),
          static_cast<std::streamsize>(v.size() * sizeof(T)));
  ASSERT_TRUE(f.good()) << path;
}

template <typename T>
std::vector<T> ReadRaw(const std::string& path) {
  std::ifstream f(path, std::ios::binary | std::ios::ate);
  if (!f) return {};
  const auto size = static_cast<size_t>(f.tellg());
  std::vector<T> v(size / sizeof(T));
  f.seekg(0);
  f.read(reinterpret_cast<char*>(v.data()), static_cast<std::streamsize>(v.size() * sizeof(T)));
  return v;
}

// Runs `script` (written into dir) with `args`; returns false (and records the output) on failure.
bool RunPython(const TempDir& dir, const std::string& script, const std::string& args) {
  const std::string py = dir.file("script.py");
  {
    std::ofstream f(py);
    f << script;
  }
  const std::string cmd = std::string(kPython) + " " + py + " " + args + " 2>&1";
  FILE* p = ::popen(cmd.c_str(), "r");
  if (p == nullptr) {
    ADD_FAILURE() << "popen failed: " << cmd;
    return false;
  }
  std::string out;
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof(buf), p)) > 0) out.append(buf, n);
  const int rc = ::pclose(p);
  if (rc != 0) {
    ADD_FAILURE() << "python failed (" << rc << "): " << cmd << "\n" << out;
    return false;
  }
  return true;
}

// ---------------------------------------------------------------------------------------------
// Test data: one column per kind of difficulty.

struct Dataset {
  std::vector<std::string> names;
  int64_t rows = 0;
  std::vector<double> values;  // row-major
  int dims() const { return static_cast<int>(names.size()); }
};

Dataset MakeDataset(int64_t rows, uint64_t seed) {
  Dataset ds;
  ds.names = {"normal", "uniform", "ties",        "gripper_open", "constant",
              "offset", "narrow",  "mostly_zero", "wide"};
  ds.rows = rows;
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> normal(0.3, 2.0);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  std::discrete_distribution<int> tie_pick({1, 5, 3, 1});
  const double tie_values[4] = {-0.5, 0.0, 0.25, 0.5};
  std::bernoulli_distribution open(0.9), zero(0.97), sign(0.5);
  std::normal_distribution<double> tiny(0.0, 1e-3), wide(0.0, 8.0), unit(0.0, 1.0);
  std::uniform_int_distribution<int> ulps(0, 999);
  for (int64_t r = 0; r < rows; ++r) {
    ds.values.push_back(normal(rng));
    ds.values.push_back(uniform(rng));
    ds.values.push_back(tie_values[tie_pick(rng)]);
    ds.values.push_back(open(rng) ? 1.0 : 0.0);
    ds.values.push_back(0.1);
    ds.values.push_back(1e6 + tiny(rng));
    ds.values.push_back(1.0 + ulps(rng) * std::ldexp(1.0, -52));
    ds.values.push_back(zero(rng) ? 0.0 : (sign(rng) ? 1 : -1) * std::exp(unit(rng)));
    ds.values.push_back((sign(rng) ? 1 : -1) * std::exp(wide(rng)));
  }
  return ds;
}

constexpr const char* kStatsScript = R"PY(
import sys
import numpy as np
path, rows, dims, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
a = np.fromfile(path, dtype='<f8').reshape(rows, dims)
mean = np.array([np.mean(np.ascontiguousarray(a[:, d])) for d in range(dims)])
std = np.array([np.std(np.ascontiguousarray(a[:, d])) for d in range(dims)])
res = np.stack([mean, std, a.min(axis=0), a.max(axis=0),
                np.quantile(a, 0.01, axis=0), np.quantile(a, 0.99, axis=0)], axis=1)
res.astype('<f8').tofile(out)
)PY";

// numpy's mean/std/min/max/q01/q99 per dim (dims x 6), or empty on failure.
std::vector<double> NumpyStats(const TempDir& dir, const Dataset& ds) {
  WriteRaw(dir.file("data.f64"), ds.values);
  const std::string out = dir.file("ref.f64");
  std::ostringstream args;
  args << dir.file("data.f64") << " " << ds.rows << " " << ds.dims() << " " << out;
  if (!RunPython(dir, kStatsScript, args.str())) return {};
  std::vector<double> ref = ReadRaw<double>(out);
  EXPECT_EQ(ref.size(), static_cast<size_t>(ds.dims() * 6));
  return ref;
}

Result<std::vector<DimStats>> RunStats(const Dataset& ds, const std::string& spill_dir,
                                       StatsLimits limits, bool* spilled, int* passes) {
  StatsAccumulator acc(ds.dims(), ds.names, spill_dir, limits);
  for (int64_t r = 0; r < ds.rows; ++r) {
    LASTCOT_RETURN_IF_ERROR(acc.Add(ds.values.data() + r * ds.dims()));
  }
  auto res = acc.Finish();
  *spilled = acc.spilled();
  *passes = acc.passes();
  if (acc.spilled()) {
    EXPECT_EQ(fs::path(acc.spill_path()).extension(), ".tmp");
    EXPECT_EQ(fs::path(acc.spill_path()).parent_path(), fs::path(spill_dir));
    EXPECT_FALSE(fs::exists(acc.spill_path())) << "spill file not deleted";
  }
  return res;
}

void ExpectMatchesNumpy(const std::vector<DimStats>& s, const std::vector<double>& ref,
                        const Dataset& ds, const std::string& label) {
  ASSERT_EQ(s.size(), static_cast<size_t>(ds.dims()));
  ASSERT_EQ(ref.size(), s.size() * 6);
  for (int d = 0; d < ds.dims(); ++d) {
    double mean_abs = 0.0, max_abs = 0.0;
    for (int64_t r = 0; r < ds.rows; ++r) {
      const double v = std::fabs(ds.values[r * ds.dims() + d]);
      mean_abs += v / ds.rows;
      max_abs = std::max(max_abs, v);
    }
    const double* e = &ref[d * 6];
    const std::string where = label + " dim " + ds.names[d] + " rows " + std::to_string(ds.rows);
    EXPECT_EQ(s[d].name, ds.names[d]);
    EXPECT_NEAR(s[d].mean, e[0], 1e-12 * std::max(std::fabs(e[0]), mean_abs)) << where;
    EXPECT_NEAR(s[d].std, e[1], 1e-12 * e[1] + 1e-15 * max_abs) << where;
    // Order statistics and numpy's interpolation are reproduced exactly.
    EXPECT_EQ(s[d].min, e[2]) << where;
    EXPECT_EQ(s[d].max, e[3]) << where;
    EXPECT_EQ(s[d].q01, e[4]) << where;
    EXPECT_EQ(s[d].q99, e[5]) << where;
  }
}

void ExpectIdentical(const std::vector<DimStats>& a, const std::vector<DimStats>& b,
                     const std::string& label) {
  ASSERT_EQ(a.size(), b.size());
  for (size_t d = 0; d < a.size(); ++d) {
    const std::string where = label + " dim " + a[d].name;
    EXPECT_EQ(a[d].mean, b[d].mean) << where;
    EXPECT_EQ(a[d].std, b[d].std) << where;
    EXPECT_EQ(a[d].min, b[d].min) << where;
    EXPECT_EQ(a[d].max, b[d].max) << where;
    EXPECT_EQ(a[d].q01, b[d].q01) << where;
    EXPECT_EQ(a[d].q99, b[d].q99) << where;
  }
}

// ---------------------------------------------------------------------------------------------
// Statistics

TEST(QuantilePlan, MatchesNumpyIndexing) {
  QuantilePlan p = PlanQuantile(101, 0.01);  // (101-1)*0.01 == 1.0 exactly
  EXPECT_EQ(p.lower_rank, 1);
  EXPECT_EQ(p.upper_rank, 2);
  EXPECT_EQ(p.gamma, 0.0);
  p = PlanQuantile(1, 0.99);
  EXPECT_EQ(p.lower_rank, 0);
  EXPECT_EQ(p.upper_rank, 0);
  p = PlanQuantile(2, 0.99);
  EXPECT_EQ(p.lower_rank, 0);
  EXPECT_EQ(p.upper_rank, 1);
  EXPECT_EQ(p.gamma, 0.99);
  EXPECT_EQ(NumpyLerp(0.0, 1.0, 0.99), 1.0 - 1.0 * (1.0 - 0.99));
  EXPECT_EQ(NumpyLerp(2.0, 2.0, 0.7), 2.0);
}

TEST(Statistics, MatchesNumpySmallAndMedium) {
  REQUIRE_NUMPY();
  for (int64_t rows : {1, 2, 3, 100, 101, 1000, 20000}) {
    TempDir dir, spill;
    const Dataset ds = MakeDataset(rows, 1000 + rows);
    const std::vector<double> ref = NumpyStats(dir, ds);
    ASSERT_FALSE(ref.empty());
    bool spilled = false;
    int passes = 0;
    auto mem = RunStats(ds, spill.path(), StatsLimits{}, &spilled, &passes);
    ASSERT_TRUE(mem.ok()) << mem.status().ToString();
    EXPECT_FALSE(spilled);
    ExpectMatchesNumpy(*mem, ref, ds, "in-memory");
    // Spill paths: cap 1 forces the file and histogram narrowing down to single values or ties.
    for (StatsLimits lim :
         {StatsLimits{1, 1 << 16, 64 << 20}, StatsLimits{1, 2, 64 << 20}, StatsLimits{16, 3, 1}}) {
      auto sp = RunStats(ds, spill.path(), lim, &spilled, &passes);
      ASSERT_TRUE(sp.ok()) << sp.status().ToString();
      EXPECT_EQ(spilled, rows * ds.dims() > lim.in_memory_cap);
      const std::string label = "spill cap " + std::to_string(lim.in_memory_cap) + " bins " +
                                std::to_string(lim.histogram_bins);
      ExpectMatchesNumpy(*sp, ref, ds, label);
      ExpectIdentical(*sp, *mem, label);
    }
    EXPECT_TRUE(fs::is_empty(spill.path()));
  }
}

TEST(Statistics, LargeSpillMatchesNumpyAndInMemory) {
  REQUIRE_NUMPY();
  TempDir dir, spill;
  const Dataset ds = MakeDataset(300000, 7);
  const std::vector<double> ref = NumpyStats(dir, ds);
  ASSERT_FALSE(ref.empty());
  bool spilled = false;
  int passes = 0;
  StatsLimits big;
  big.in_memory_cap = int64_t{1} << 23;
  auto mem = RunStats(ds, spill.path(), big, &spilled, &passes);
  ASSERT_TRUE(mem.ok()) << mem.status().ToString();
  EXPECT_FALSE(spilled);
  ExpectMatchesNumpy(*mem, ref, ds, "in-memory");

  StatsLimits lim;
  lim.in_memory_cap = 4096;
  auto sp = RunStats(ds, spill.path(), lim, &spilled, &passes);
  ASSERT_TRUE(sp.ok()) << sp.status().ToString();
  EXPECT_TRUE(spilled);
  EXPECT_GE(passes, 2);  // at least one histogram pass, then nth_element on the candidates
  ExpectMatchesNumpy(*sp, ref, ds, "spill cap 4096");
  ExpectIdentical(*sp, *mem, "spill cap 4096");

  // Coarse histograms: many narrowing passes, and tiny pass memory: one target per pass.
  for (StatsLimits l : {StatsLimits{64, 16, 64 << 20}, StatsLimits{64, 2, 1}}) {
    auto c = RunStats(ds, spill.path(), l, &spilled, &passes);
    ASSERT_TRUE(c.ok()) << c.status().ToString();
    const std::string label = "spill cap 64 bins " + std::to_string(l.histogram_bins);
    EXPECT_GT(passes, 5) << label;
    ExpectMatchesNumpy(*c, ref, ds, label);
    ExpectIdentical(*c, *mem, label);
  }
  EXPECT_TRUE(fs::is_empty(spill.path()));
}

// Sharded statistics: each shard's partial (exact sums, min, max, a file of its values) merged by
// MergeStats must give exactly the single accumulator's statistics (and numpy's order statistics),
// however the rows are split, whichever partials spilled, whatever the merge's limits.
TEST(Statistics, MergedPartialsEqualOneAccumulatorExactly) {
  REQUIRE_NUMPY();
  TempDir dir, spill;
  const Dataset ds = MakeDataset(40000, 11);
  const std::vector<double> ref = NumpyStats(dir, ds);
  ASSERT_FALSE(ref.empty());
  bool spilled = false;
  int passes = 0;
  auto whole = RunStats(ds, spill.path(), StatsLimits{}, &spilled, &passes);
  ASSERT_TRUE(whole.ok()) << whole.status().ToString();
  ExpectMatchesNumpy(*whole, ref, ds, "whole");

  std::mt19937_64 rng(5);
  for (int parts : {1, 2, 3, 7, 16}) {
    // Random cut points; some shards may be empty.
    std::vector<int64_t> cuts = {0, ds.rows};
    std::uniform_int_distribution<int64_t> at(0, ds.rows);
    for (int i = 1; i < parts; ++i) cuts.push_back(at(rng));
    std::sort(cuts.begin(), cuts.end());
    std::vector<StatsPartial> partials;
    for (int i = 0; i < parts; ++i) {
      // Alternate in-memory and spilled shards.
      StatsLimits lim;
      if (i % 2 == 1) lim.in_memory_cap = 1000;
      StatsAccumulator acc(ds.dims(), ds.names, dir.path(), lim);
      for (int64_t r = cuts[i]; r < cuts[i + 1]; ++r) {
        ASSERT_TRUE(acc.Add(ds.values.data() + r * ds.dims()).ok());
      }
      const std::string file = dir.file("part" + std::to_string(i) + ".f64");
      auto p = acc.FinishPartial(file);
      ASSERT_TRUE(p.ok()) << p.status().ToString();
      EXPECT_EQ(fs::file_size(file), static_cast<uintmax_t>((cuts[i + 1] - cuts[i]) * ds.dims() * 8));
      // Through the part manifest's JSON and back, as the reduce reads it.
      auto back = StatsPartial::FromJson(nlohmann::json::parse(p->ToJson().dump()), ds.dims(), file);
      ASSERT_TRUE(back.ok()) << back.status().ToString();
      partials.push_back(*back);
    }
    for (StatsLimits lim : {StatsLimits{}, StatsLimits{64, 16, 64 << 20}, StatsLimits{1, 2, 1}}) {
      const std::string label = std::to_string(parts) + " partials, merge cap " +
                                std::to_string(lim.in_memory_cap);
      auto merged = MergeStats(ds.names, partials, lim, &passes);
      ASSERT_TRUE(merged.ok()) << label << ": " << merged.status().ToString();
      ExpectIdentical(*merged, *whole, label);
      ExpectMatchesNumpy(*merged, ref, ds, label);
    }
    for (int i = 0; i < parts; ++i) fs::remove(dir.file("part" + std::to_string(i) + ".f64"));
  }
  // Only the named value files remain: no spill file is left behind.
  for (const auto& e : fs::directory_iterator(dir.path())) {
    EXPECT_NE(e.path().extension(), ".tmp") << e.path();
  }
}

TEST(Statistics, MergeRefusesDamagedPartials) {
  TempDir dir;
  StatsAccumulator acc(2, {"a", "b"}, dir.path());
  const double row[2] = {1.0, 2.0};
  for (int i = 0; i < 10; ++i) ASSERT_TRUE(acc.Add(row).ok());
  auto p = acc.FinishPartial(dir.file("v.f64"));
  ASSERT_TRUE(p.ok());
  fs::resize_file(dir.file("v.f64"), 100);  // truncated
  auto m = MergeStats({"a", "b"}, {*p});
  ASSERT_FALSE(m.ok());
  EXPECT_NE(m.status().message().find("v.f64"), std::string::npos) << m.status().ToString();
  EXPECT_FALSE(MergeStats({"a"}, {*p}).ok());  // wrong dims
  nlohmann::json j = p->ToJson();
  j["sum"][0] = "+1:zz";
  EXPECT_FALSE(StatsPartial::FromJson(j, 2, "x").ok());
  EXPECT_FALSE(StatsPartial::FromJson(p->ToJson(), 3, "x").ok());
  StatsPartial empty;
  empty.sum.resize(2);
  empty.min.resize(2);
  empty.max.resize(2);
  EXPECT_FALSE(MergeStats({"a", "b"}, {empty}).ok());  // no rows at all
}

TEST(Statistics, SpillFileExistsWhileAdding) {
  TempDir spill;
  StatsLimits lim;
  lim.in_memory_cap = 4;
  StatsAccumulator acc(2, {"a", "b"}, spill.path(), lim);
  const double row[2] = {1.0, 2.0};
  ASSERT_TRUE(acc.Add(row).ok());
  ASSERT_TRUE(acc.Add(row).ok());
  EXPECT_FALSE(acc.spilled());  // 4 values still fit
  EXPECT_TRUE(fs::is_empty(spill.path()));
  ASSERT_TRUE(acc.Add(row).ok());
  EXPECT_TRUE(acc.spilled());
  EXPECT_TRUE(fs::exists(acc.spill_path()));
  auto s = acc.Finish();
  ASSERT_TRUE(s.ok());
  EXPECT_EQ((*s)[0].q99, 1.0);
  EXPECT_EQ((*s)[1].std, 0.0);
  EXPECT_FALSE(fs::exists(acc.spill_path()));
  EXPECT_FALSE(acc.Finish().ok());  // twice
}

TEST(Statistics, Errors) {
  {
    StatsAccumulator acc(2, {"x", "gripper"}, "/nonexistent/lastcot_dir", StatsLimits{2, 16, 1});
    const double row[2] = {1.0, 0.0};
    Status st = acc.Add(row);
    EXPECT_TRUE(st.ok());
    st = acc.Add(row);
    EXPECT_EQ(st.code(), StatusCode::kIoError) << st.ToString();
    EXPECT_NE(st.message().find("/nonexistent/lastcot_dir"), std::string::npos) << st.ToString();
    EXPECT_FALSE(acc.Finish().ok());
  }
  {
    StatsAccumulator acc(2, {"x", "gripper"}, "/tmp");
    const double row[2] = {1.0, std::nan("")};
    Status st = acc.Add(row);
    EXPECT_EQ(st.code(), StatusCode::kInvalidData);
    EXPECT_NE(st.message().find("gripper"), std::string::npos) << st.ToString();
  }
  {
    StatsAccumulator acc(3, {"x"}, "/tmp");
    auto r = acc.Finish();
    EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
  }
}

TEST(Statistics, JsonLayout) {
  std::vector<DimStats> a = {{"x", 0.5, 0.1, -1, 1, -0.9, 0.9}, {"gripper", 0.7, 0.4, 0, 1, 0, 1}};
  std::vector<DimStats> s = {{"z", 1.0, 0.0, 1, 1, 1, 1}};
  nlohmann::json j = MakeDatasetStatisticsJson("bridge", a, {true, false}, s, {true}, 1234, 17);
  ASSERT_TRUE(j.contains("bridge"));
  ASSERT_EQ(j.size(), 1u);
  const nlohmann::json& b = j["bridge"];
  EXPECT_EQ(b["num_transitions"], 1234);
  EXPECT_EQ(b["num_trajectories"], 17);
  for (const char* block : {"action", "proprio"}) {
    ASSERT_TRUE(b.contains(block)) << block;
    for (const char* k :
         {"mean", "std", "max", "min", "q01", "q99", "p01", "p99", "mask", "names"}) {
      EXPECT_TRUE(b[block].contains(k)) << block << "." << k;
    }
    EXPECT_EQ(b[block].size(), 10u);
    EXPECT_EQ(b[block]["p01"], b[block]["q01"]);
    EXPECT_EQ(b[block]["p99"], b[block]["q99"]);
  }
  EXPECT_EQ(b["action"]["mask"], nlohmann::json({true, false}));
  EXPECT_TRUE(b["action"]["mask"][1].is_boolean());
  EXPECT_EQ(b["action"]["names"], nlohmann::json({"x", "gripper"}));
  EXPECT_EQ(b["action"]["q01"][0].get<double>(), -0.9);
  EXPECT_EQ(b["action"]["max"][1].get<double>(), 1.0);
  EXPECT_EQ(b["action"]["mean"][0].get<double>(), 0.5);
  EXPECT_EQ(b["proprio"]["std"][0].get<double>(), 0.0);
  // Round trip through text keeps doubles exact.
  const double third = 1.0 / 3.0;
  a[0].mean = third;
  nlohmann::json k = nlohmann::json::parse(
      MakeDatasetStatisticsJson("d", a, {true, true}, s, {true}, 1, 1, "state").dump());
  EXPECT_EQ(k["d"]["action"]["mean"][0].get<double>(), third);
  EXPECT_TRUE(k["d"].contains("state"));
  EXPECT_FALSE(k["d"].contains("proprio"));
}

// ---------------------------------------------------------------------------------------------
// Normalisation

TEST(NormalizeOptions, Json) {
  auto d = NormalizeOptions::FromJson(nlohmann::json::object());
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(d->mode, Mode::kBoundsQ99);
  EXPECT_TRUE(d->mask.empty());
  EXPECT_EQ(d->ResolveMask({"x", "y", "gripper_open", "Gripper2"}),
            (std::vector<bool>{true, true, false, false}));

  auto o = NormalizeOptions::FromJson(
      nlohmann::json::parse(R"({"mode": "normal", "mask": [true, false]})"));
  ASSERT_TRUE(o.ok()) << o.status().ToString();
  EXPECT_EQ(o->mode, Mode::kNormal);
  EXPECT_EQ(o->mask, (std::vector<bool>{true, false}));
  auto back = NormalizeOptions::FromJson(o->ToJson());
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->mode, Mode::kNormal);
  EXPECT_EQ(back->mask, o->mask);
  EXPECT_EQ(NormalizeOptions{}.ToJson()["mode"], "bounds_q99");

  auto bad = NormalizeOptions::FromJson(nlohmann::json::parse(R"({"mode": "bounds", "x": 1})"));
  EXPECT_EQ(bad.status().code(), StatusCode::kInvalidArgument);
  bad = NormalizeOptions::FromJson(nlohmann::json::parse(R"({"modee": "normal", "clip": 1})"));
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("modee"), std::string::npos) << bad.status().ToString();
  EXPECT_NE(bad.status().message().find("clip"), std::string::npos) << bad.status().ToString();
  bad = NormalizeOptions::FromJson(nlohmann::json::parse(R"({"mode": "q99"})"));
  EXPECT_NE(bad.status().message().find("q99"), std::string::npos);
  EXPECT_FALSE(NormalizeOptions::FromJson(nlohmann::json::parse(R"({"mask": [1]})")).ok());
  EXPECT_FALSE(NormalizeOptions::FromJson(nlohmann::json::parse(R"({"mode": 3})")).ok());
}

TEST(Normalizer, FormulasAndInverse) {
  std::vector<DimStats> st = {{"x", 1.0, 2.0, -5, 5, -3, 3},
                              {"gripper_open", 0.5, 0.5, 0, 1, 0, 1},
                              {"unused", 7.0, 0.0, 7, 7, 7, 7}};
  auto n = Normalizer::Create(NormalizeOptions{}, st);
  ASSERT_TRUE(n.ok()) << n.status().ToString();
  EXPECT_EQ(n->mask(), (std::vector<bool>{true, false, true}));
  EXPECT_EQ(n->NormalizeValue(0, 0.0), 2.0 * (0.0 + 3.0) / (6.0 + 1e-8) - 1.0);
  EXPECT_EQ(n->NormalizeValue(0, 4.0), 1.0);    // clipped
  EXPECT_EQ(n->NormalizeValue(0, -4.0), -1.0);  // clipped
  EXPECT_EQ(n->NormalizeValue(1, 0.25), 0.25);  // pass-through
  EXPECT_EQ(n->NormalizeValue(2, 7.0), 0.0);    // min == max
  EXPECT_EQ(n->UnnormalizeValue(2, 0.0), 7.0);
  EXPECT_NEAR(n->UnnormalizeValue(0, n->NormalizeValue(0, 1.234)), 1.234, 1e-14);
  double row[3] = {2.0, 1.0, 7.0}, out[3];
  n->Normalize(row, out);
  EXPECT_EQ(out[1], 1.0);
  EXPECT_EQ(out[2], 0.0);

  NormalizeOptions normal;
  normal.mode = Mode::kNormal;
  auto m = Normalizer::Create(normal, st);
  ASSERT_TRUE(m.ok());
  EXPECT_EQ(m->NormalizeValue(0, 4.0), (4.0 - 1.0) / (2.0 + 1e-8));
  EXPECT_NEAR(m->UnnormalizeValue(0, m->NormalizeValue(0, 4.0)), 4.0, 1e-14);
  EXPECT_EQ(m->NormalizeValue(2, 8.0), 0.0);

  NormalizeOptions openvla;
  openvla.zero_constant_unmasked = true;
  openvla.mask = {true, true, false};
  auto z = Normalizer::Create(openvla, st);
  ASSERT_TRUE(z.ok());
  EXPECT_EQ(z->NormalizeValue(2, 7.0), 0.0);
  openvla.zero_constant_unmasked = false;
  z = Normalizer::Create(openvla, st);
  EXPECT_EQ(z->NormalizeValue(2, 7.0), 7.0);

  NormalizeOptions wrong;
  wrong.mask = {true};
  EXPECT_EQ(Normalizer::Create(wrong, st).status().code(), StatusCode::kInvalidArgument);
  st[0].q99 = -4;
  EXPECT_EQ(Normalizer::Create(NormalizeOptions{}, st).status().code(), StatusCode::kInvalidData);
}

constexpr const char* kNormalizeScript = R"PY(
import sys
import numpy as np
x_path, st_path, rows, dims, mask_s, nb, vocab, out = sys.argv[1:9]
rows, dims, nb, vocab = int(rows), int(dims), int(nb), int(vocab)
x = np.fromfile(x_path, '<f8').reshape(rows, dims)
mean, std, mn, mx, q01, q99 = np.fromfile(st_path, '<f8').reshape(dims, 6).T
mask = np.array([c == '1' for c in mask_s])
zero = mask & (mn == mx)
b = np.where(mask, np.clip(2 * (x - q01) / (q99 - q01 + 1e-8) - 1, -1, 1), x)
b = np.where(zero, 0.0, b)
n = np.where(mask, (x - mean) / (std + 1e-8), x)
n = np.where(zero, 0.0, n)
bins = np.linspace(-1, 1, nb)
centers = (bins[:-1] + bins[1:]) / 2.0
d = np.digitize(np.clip(b, a_min=-1.0, a_max=1.0), bins)
dec = centers[np.clip(vocab - (vocab - d) - 1, a_min=0, a_max=centers.shape[0] - 1)]
err = np.abs(b - dec)
b.astype('<f8').tofile(out + '.bounds')
n.astype('<f8').tofile(out + '.normal')
d.astype('<i8').tofile(out + '.d')
np.stack([err.max(axis=0), err.mean(axis=0)]).astype('<f8').tofile(out + '.err')
)PY";

TEST(Normalizer, MatchesNumpyAndTokensRoundTrip) {
  REQUIRE_NUMPY();
  TempDir dir, spill;
  Dataset ds = MakeDataset(5000, 99);
  bool spilled;
  int passes;
  auto st = RunStats(ds, spill.path(), StatsLimits{}, &spilled, &passes);
  ASSERT_TRUE(st.ok());
  // Values beyond the quantiles and the extremes, so clipping is exercised.
  Dataset x = MakeDataset(3000, 5);
  for (int d = 0; d < ds.dims(); ++d) {
    for (double v : {(*st)[d].min, (*st)[d].max, (*st)[d].q01, (*st)[d].q99, (*st)[d].q99 * 3 + 1,
                     (*st)[d].q01 * 3 - 1}) {
      std::vector<double> row(x.values.end() - x.dims(), x.values.end());
      row[d] = v;
      x.values.insert(x.values.end(), row.begin(), row.end());
      ++x.rows;
    }
  }
  std::vector<double> flat;
  for (const DimStats& s : *st) {
    for (double v : {s.mean, s.std, s.min, s.max, s.q01, s.q99}) flat.push_back(v);
  }
  WriteRaw(dir.file("x.f64"), x.values);
  WriteRaw(dir.file("st.f64"), flat);
  const std::vector<bool> mask = DefaultMask(ds.names);
  std::string mask_s;
  for (bool b : mask) mask_s += b ? '1' : '0';
  EXPECT_EQ(mask_s, "111011111");
  std::ostringstream args;
  args << dir.file("x.f64") << " " << dir.file("st.f64") << " " << x.rows << " " << x.dims() << " "
       << mask_s << " 256 32000 " << dir.file("out");
  ASSERT_TRUE(RunPython(dir, kNormalizeScript, args.str()));
  const auto bounds = ReadRaw<double>(dir.file("out.bounds"));
  const auto normal = ReadRaw<double>(dir.file("out.normal"));
  const auto digit = ReadRaw<int64_t>(dir.file("out.d"));
  const auto err = ReadRaw<double>(dir.file("out.err"));
  ASSERT_EQ(bounds.size(), x.values.size());
  ASSERT_EQ(normal.size(), x.values.size());
  ASSERT_EQ(digit.size(), x.values.size());
  ASSERT_EQ(err.size(), static_cast<size_t>(2 * x.dims()));

  auto nb = Normalizer::Create(NormalizeOptions{}, *st);
  NormalizeOptions no;
  no.mode = Mode::kNormal;
  auto nn = Normalizer::Create(no, *st);
  auto tok = ActionTokenizer::Create(TokenizerOptions{});
  ASSERT_TRUE(nb.ok() && nn.ok() && tok.ok());
  std::vector<double> yb(x.values.size()), yn(x.values.size());
  int mismatches = 0;
  for (int64_t r = 0; r < x.rows; ++r) {
    nb->Normalize(x.values.data() + r * x.dims(), yb.data() + r * x.dims());
    nn->Normalize(x.values.data() + r * x.dims(), yn.data() + r * x.dims());
  }
  for (size_t i = 0; i < x.values.size(); ++i) {
    const bool ok = yb[i] == bounds[i] && yn[i] == normal[i] && tok->EncodeBin(yb[i]) == digit[i];
    if (!ok && ++mismatches <= 10) {
      ADD_FAILURE() << "value " << i << " (dim " << ds.names[i % x.dims()] << ") x=" << x.values[i]
                    << ": bounds " << yb[i] << " vs numpy " << bounds[i] << ", normal " << yn[i]
                    << " vs " << normal[i] << ", bin " << tok->EncodeBin(yb[i]) << " vs "
                    << digit[i];
    }
  }
  EXPECT_EQ(mismatches, 0);
  // Unnormalize inverts the unclipped map on values inside [q01, q99].
  for (int d = 0; d < ds.dims(); ++d) {
    const DimStats& s = (*st)[d];
    const double v = 0.5 * (s.q01 + s.q99);
    const double tol = 1e-12 * std::max(1.0, std::fabs(v));
    EXPECT_NEAR(nb->UnnormalizeValue(d, nb->NormalizeValue(d, v)), v, tol) << s.name;
    EXPECT_NEAR(nn->UnnormalizeValue(d, nn->NormalizeValue(d, v)), v, tol) << s.name;
  }
  // Round-trip error of the bounds-normalised values equals numpy's.
  const std::vector<RoundTripError> rt = ComputeRoundTripError(*tok, yb.data(), x.rows, x.dims());
  ASSERT_EQ(rt.size(), static_cast<size_t>(x.dims()));
  for (int d = 0; d < x.dims(); ++d) {
    EXPECT_EQ(rt[d].max_abs, err[d]) << ds.names[d];
    EXPECT_NEAR(rt[d].mean_abs, err[x.dims() + d], 1e-12 * std::max(err[x.dims() + d], 1e-3))
        << ds.names[d];
    EXPECT_EQ(rt[d].count, x.rows);
    if (mask[d]) {
      EXPECT_LE(rt[d].max_abs, 1.0 / 255 + 1e-15) << ds.names[d];
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Tokenizer

TEST(TokenizerOptions, Json) {
  auto d = TokenizerOptions::FromJson(nlohmann::json::object());
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(d->n_bins, 256);
  EXPECT_EQ(d->vocab_size, 32000);
  EXPECT_EQ(d->vocab, Vocab::kOpenVla);
  EXPECT_EQ(d->action_token_offset, 0);
  auto o =
      TokenizerOptions::FromJson(nlohmann::json::parse(R"({"n_bins": 64, "vocab_size": 1000})"));
  ASSERT_TRUE(o.ok());
  EXPECT_EQ(o->ToJson(), nlohmann::json::parse(R"({"n_bins": 64, "vocab": "openvla",
                                                    "vocab_size": 1000, "action_token_offset": 0})"));
  auto l = TokenizerOptions::FromJson(
      nlohmann::json::parse(R"({"vocab": "last0", "action_token_offset": 100000})"));
  ASSERT_TRUE(l.ok()) << l.status().ToString();
  EXPECT_EQ(l->vocab, Vocab::kLast0);
  EXPECT_EQ(l->action_token_offset, 100000);
  auto back = TokenizerOptions::FromJson(l->ToJson());
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->ToJson(), l->ToJson());
  auto bins = TokenizerOptions::FromJson(nlohmann::json::parse(R"({"vocab": "bins"})"));
  ASSERT_TRUE(bins.ok());
  EXPECT_EQ(bins->vocab, Vocab::kBins);
  auto bad = TokenizerOptions::FromJson(nlohmann::json::parse(R"({"bins": 64})"));
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("bins"), std::string::npos);
  EXPECT_FALSE(TokenizerOptions::FromJson(nlohmann::json::parse(R"({"n_bins": 1})")).ok());
  EXPECT_FALSE(TokenizerOptions::FromJson(nlohmann::json::parse(R"({"n_bins": 2.5})")).ok());
  EXPECT_FALSE(
      TokenizerOptions::FromJson(nlohmann::json::parse(R"({"n_bins": 300, "vocab_size": 299})"))
          .ok());
  // Every rejected field is named.
  for (const auto& [text, field] : std::vector<std::pair<std::string, std::string>>{
           {R"({"vocab": "llama"})", "llama"},
           {R"({"vocab": 3})", "vocab"},
           {R"({"vocab": "last0", "n_bins": 300, "vocab_size": 400})", "n_bins"},
           {R"({"action_token_offset": -1})", "action_token_offset"},
           {R"({"action_token_offset": 2147483647})", "action_token_offset"}}) {
    auto r = TokenizerOptions::FromJson(nlohmann::json::parse(text));
    ASSERT_FALSE(r.ok()) << text;
    EXPECT_NE(r.status().message().find(field), std::string::npos) << r.status().message();
  }
  // 300 bins are fine for OpenVLA ids; only LaST0's 256 action tokens limit them.
  EXPECT_TRUE(
      TokenizerOptions::FromJson(nlohmann::json::parse(R"({"n_bins": 300, "vocab_size": 400})"))
          .ok());
}

// LaST0's ids by hand (buaaplay/last0 janus/models/action_tokenizer.py: my_vocab_size - d,
// my_vocab_size = len(tokenizer) - 3; processing_vlm.py: <action_i> has id base + i where base =
// len(tokenizer) before its 256 + 3 tokens). bins[i] = -1 + 2 i / 255, so 0.5 lies in
// [bins[191], bins[192]) = [0.498, 0.506): d = 192, k = 256 - 192 = 64.
TEST(ActionTokenizer, Last0HandTable) {
  TokenizerOptions o;
  o.vocab = Vocab::kLast0;
  auto k = ActionTokenizer::Create(o);  // offset 0: k of <action_k>
  ASSERT_TRUE(k.ok());
  struct Row {
    double x;
    int32_t d, action_k;
  };
  for (const Row& r : {Row{-1.0, 1, 255}, Row{-7.0, 1, 255}, Row{-0.5, 64, 192}, Row{0.0, 128, 128},
                       Row{0.5, 192, 64}, Row{std::nextafter(1.0, 0.0), 255, 1}, Row{1.0, 256, 0},
                       Row{7.0, 256, 0}}) {
    SCOPED_TRACE("x = " + std::to_string(r.x));
    EXPECT_EQ(k->EncodeBin(r.x), r.d);
    EXPECT_EQ(k->EncodeToken(r.x), r.action_k);
    // A tokenizer of length L (here a made-up 100000 + 259; the ids follow whatever L is):
    // LaST0's id L - 3 - d is <action_0>'s id L - 259 plus k.
    const int32_t len = 100000 + 259;
    TokenizerOptions ol = o;
    ol.action_token_offset = len - 3 - 256;
    auto t = ActionTokenizer::Create(ol);
    ASSERT_TRUE(t.ok());
    EXPECT_EQ(t->EncodeToken(r.x), len - 3 - r.d);
    EXPECT_EQ(t->EncodeToken(r.x), ol.action_token_offset + r.action_k);
    // The same bin as OpenVLA's id, and the same decoded value.
    auto ov = ActionTokenizer::Create(TokenizerOptions{});
    EXPECT_EQ(ov->EncodeToken(r.x), 32000 - r.d);
    EXPECT_EQ(t->DecodeToken(t->EncodeToken(r.x)), ov->DecodeToken(ov->EncodeToken(r.x)));
    EXPECT_EQ(k->DecodeToken(k->EncodeToken(r.x)), ov->DecodeToken(ov->EncodeToken(r.x)));
  }
  // decode clips ids outside the 256 action tokens like decode_token_ids_to_actions.
  EXPECT_EQ(k->DecodeToken(-5), k->bin_centers()[254]);
  EXPECT_EQ(k->DecodeToken(300), k->bin_centers()[0]);
}

TEST(ActionTokenizer, BinsAndMapping) {
  TokenizerOptions o;
  o.vocab = Vocab::kBins;
  o.action_token_offset = 7;
  auto t = ActionTokenizer::Create(o);
  ASSERT_TRUE(t.ok());
  EXPECT_EQ(t->EncodeToken(-1.0), 1);
  EXPECT_EQ(t->EncodeToken(1.0), 256);
  EXPECT_EQ(t->DecodeToken(1), t->bin_centers()[0]);
  EXPECT_EQ(t->DecodeToken(256), t->bin_centers()[254]);
  const nlohmann::json m = t->MappingJson();
  EXPECT_EQ(m["vocab"], "bins");
  EXPECT_EQ(m["written"], "d");
  EXPECT_EQ(m["openvla"]["vocab_size"], 32000);
  EXPECT_EQ(m["last0"]["action_token_offset"], 7);
  ASSERT_EQ(m["ids"]["bin"].size(), 256u);
  for (int32_t d = 1; d <= 256; ++d) {
    EXPECT_EQ(m["ids"]["bin"][d - 1], d);
    EXPECT_EQ(m["ids"]["openvla"][d - 1], 32000 - d);
    EXPECT_EQ(m["ids"]["last0"][d - 1], 7 + 256 - d);
    for (Vocab v : {Vocab::kOpenVla, Vocab::kLast0, Vocab::kBins}) {
      EXPECT_EQ(t->BinOfId(v, t->IdOfBin(v, d)), d) << VocabName(v);
    }
  }
  // More bins than LaST0 has tokens: no LaST0 column.
  auto wide = ActionTokenizer::Create(TokenizerOptions{300, 400});
  ASSERT_TRUE(wide.ok());
  EXPECT_FALSE(wide->MappingJson().contains("last0"));
  EXPECT_FALSE(wide->MappingJson()["ids"].contains("last0"));
}

// LaST0's tokenizer path reimplemented in numpy from its code (tests/python/last0_reference.py,
// shared with the LaST0 conformance test): a tokenizer of length L whose last 259 tokens are
// <action_0>..<action_255> and the 3 latent tokens (processing_vlm.py, train.py),
// ActionTokenizer(tokenizer, need_to_sub=3).__call__ (clip, np.digitize, tokenizer.decode of
// my_vocab_size - d), then collate_fn's tokenizer.encode of that string back to ids.
constexpr const char* kLast0Script = R"PY(
import re
import sys
import numpy as np
base, x_path, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]

sys.path.insert(0, sys.argv[4])
from last0_reference import JanusLikeTokenizer, Last0ActionTokenizer as ActionTokenizer

tok = JanusLikeTokenizer(base)
at = ActionTokenizer(tok, need_to_sub=3)
x = np.fromfile(x_path, '<f8')
text = at(x)
ids = np.array(tok.encode(text, add_special_tokens=False), dtype='<i8')
assert len(ids) == len(x)
k = np.array([int(re.match(r"<action_(\d+)>", tok.names[int(i)]).group(1)) for i in ids], '<i8')
ids.tofile(out + '.ids')
k.tofile(out + '.k')
)PY";

TEST(ActionTokenizer, Last0MatchesLast0Code) {
  REQUIRE_NUMPY();
  std::vector<double> x = {
      -1.0, 1.0, 0.0, -1.5, 1.5, std::nextafter(1.0, 0.0), std::nextafter(-1.0, 0.0)};
  {
    auto t = ActionTokenizer::Create(TokenizerOptions{});
    for (double b : t->bins()) {
      x.push_back(b);
      x.push_back(std::nextafter(b, -2.0));
      x.push_back(std::nextafter(b, 2.0));
    }
  }
  std::mt19937_64 rng(256);
  std::uniform_real_distribution<double> u(-1.2, 1.2);
  for (int i = 0; i < 20000; ++i) x.push_back(u(rng));
  // Base lengths (the tokenizer before LaST0's tokens): made up, including 0, where <action_k>'s
  // id is k itself.
  for (int32_t base : {0, 32000, 100000}) {
    SCOPED_TRACE("base " + std::to_string(base));
    TempDir dir;
    WriteRaw(dir.file("x.f64"), x);
    ASSERT_TRUE(RunPython(dir, kLast0Script,
                          std::to_string(base) + " " + dir.file("x.f64") + " " + dir.file("out") + " " +
                              LASTCOT_SOURCE_DIR "/tests/python"));
    const auto ids = ReadRaw<int64_t>(dir.file("out.ids"));
    const auto k = ReadRaw<int64_t>(dir.file("out.k"));
    ASSERT_EQ(ids.size(), x.size());
    ASSERT_EQ(k.size(), x.size());
    TokenizerOptions o;
    o.vocab = Vocab::kLast0;
    auto tk = ActionTokenizer::Create(o);
    o.action_token_offset = base;  // the id of <action_0>
    auto tid = ActionTokenizer::Create(o);
    ASSERT_TRUE(tk.ok() && tid.ok());
    auto got_k = tk->Encode(x);
    auto got_ids = tid->Encode(x);
    ASSERT_TRUE(got_k.ok() && got_ids.ok());
    int bad = 0;
    for (size_t i = 0; i < x.size(); ++i) {
      if (((*got_k)[i] != k[i] || (*got_ids)[i] != ids[i]) && ++bad <= 10) {
        ADD_FAILURE() << "x=" << x[i] << ": k " << (*got_k)[i] << " vs LaST0 <action_" << k[i]
                      << ">, id " << (*got_ids)[i] << " vs " << ids[i];
      }
    }
    EXPECT_EQ(bad, 0);
  }
}

TEST(ActionTokenizer, OpenVlaEdges) {
  auto t = ActionTokenizer::Create(TokenizerOptions{});
  ASSERT_TRUE(t.ok());
  EXPECT_EQ(t->bins().size(), 256u);
  EXPECT_EQ(t->bin_centers().size(), 255u);
  EXPECT_EQ(t->bins().front(), -1.0);
  EXPECT_EQ(t->bins().back(), 1.0);
  EXPECT_EQ(t->EncodeBin(-1.0), 1);
  EXPECT_EQ(t->EncodeBin(-7.0), 1);
  EXPECT_EQ(t->EncodeBin(1.0), 256);
  EXPECT_EQ(t->EncodeBin(7.0), 256);
  EXPECT_EQ(t->EncodeBin(std::nextafter(1.0, 0.0)), 255);
  EXPECT_EQ(t->EncodeToken(1.0), 32000 - 256);
  EXPECT_EQ(t->EncodeToken(-1.0), 31999);
  EXPECT_EQ(t->DecodeToken(31999), t->bin_centers()[0]);
  EXPECT_EQ(t->DecodeToken(32000 - 256), t->bin_centers()[254]);
  EXPECT_EQ(t->DecodeToken(32000 - 255), t->bin_centers()[254]);
  EXPECT_EQ(t->DecodeToken(5), t->bin_centers()[254]);
  EXPECT_EQ(t->DecodeToken(40000), t->bin_centers()[0]);
  EXPECT_FALSE(t->Encode({0.0, std::nan("")}).ok());
  auto e = t->Encode({-1.0, 0.0, 1.0});
  ASSERT_TRUE(e.ok());
  EXPECT_EQ(*e, (std::vector<int32_t>{31999, 32000 - 128, 31744}));
  EXPECT_EQ(NumpyLinspace(0, 1, 1), std::vector<double>{0.0});
  EXPECT_TRUE(NumpyLinspace(0, 1, 0).empty());
}

constexpr const char* kTokenizerScript = R"PY(
import sys
import numpy as np
nb, vocab, x_path, id_path, out = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5]
bins = np.linspace(-1, 1, nb)
centers = (bins[:-1] + bins[1:]) / 2.0
x = np.fromfile(x_path, '<f8')
d = np.digitize(np.clip(x, a_min=-1.0, a_max=1.0), bins)
tok = vocab - d
dec = centers[np.clip(vocab - tok - 1, a_min=0, a_max=centers.shape[0] - 1)]
ids = np.fromfile(id_path, '<i8')
dec_ids = centers[np.clip(vocab - ids - 1, a_min=0, a_max=centers.shape[0] - 1)]
bins.astype('<f8').tofile(out + '.bins')
centers.astype('<f8').tofile(out + '.centers')
d.astype('<i8').tofile(out + '.d')
tok.astype('<i8').tofile(out + '.tok')
dec.astype('<f8').tofile(out + '.dec')
dec_ids.astype('<f8').tofile(out + '.decids')
)PY";

TEST(ActionTokenizer, MatchesNumpy) {
  REQUIRE_NUMPY();
  for (TokenizerOptions opt : {TokenizerOptions{}, TokenizerOptions{7, 100}, TokenizerOptions{2, 2},
                               TokenizerOptions{1000, 151643}}) {
    SCOPED_TRACE("n_bins " + std::to_string(opt.n_bins) + " vocab " +
                 std::to_string(opt.vocab_size));
    TempDir dir;
    auto t = ActionTokenizer::Create(opt);
    ASSERT_TRUE(t.ok());
    std::vector<double> x = {-1.0,
                             1.0,
                             0.0,
                             -0.0,
                             -1.5,
                             1.5,
                             -1e300,
                             1e300,
                             std::nextafter(1.0, 2.0),
                             std::nextafter(-1.0, -2.0),
                             std::nextafter(1.0, 0.0),
                             std::nextafter(-1.0, 0.0),
                             std::numeric_limits<double>::denorm_min()};
    for (double b : t->bins()) {
      x.push_back(b);
      x.push_back(std::nextafter(b, -2.0));
      x.push_back(std::nextafter(b, 2.0));
    }
    for (double c : t->bin_centers()) x.push_back(c);
    for (int k = 0; k < opt.n_bins; ++k) {  // edges computed another way (may differ by an ulp)
      x.push_back(-1.0 + 2.0 * k / (opt.n_bins - 1));
      x.push_back(2.0 * k / (opt.n_bins - 1) - 1.0);
    }
    std::mt19937_64 rng(opt.n_bins);
    std::uniform_real_distribution<double> u(-1.2, 1.2);
    for (int i = 0; i < 100000; ++i) x.push_back(u(rng));
    std::vector<int64_t> ids;
    for (int64_t id = opt.vocab_size - opt.n_bins - 20; id < opt.vocab_size + 20; ++id) {
      ids.push_back(id);
    }
    WriteRaw(dir.file("x.f64"), x);
    WriteRaw(dir.file("ids.i64"), ids);
    std::ostringstream args;
    args << opt.n_bins << " " << opt.vocab_size << " " << dir.file("x.f64") << " "
         << dir.file("ids.i64") << " " << dir.file("out");
    ASSERT_TRUE(RunPython(dir, kTokenizerScript, args.str()));
    EXPECT_EQ(t->bins(), ReadRaw<double>(dir.file("out.bins")));
    EXPECT_EQ(t->bin_centers(), ReadRaw<double>(dir.file("out.centers")));
    const auto d = ReadRaw<int64_t>(dir.file("out.d"));
    const auto tok = ReadRaw<int64_t>(dir.file("out.tok"));
    const auto dec = ReadRaw<double>(dir.file("out.dec"));
    const auto dec_ids = ReadRaw<double>(dir.file("out.decids"));
    ASSERT_EQ(d.size(), x.size());
    ASSERT_EQ(tok.size(), x.size());
    ASSERT_EQ(dec.size(), x.size());
    ASSERT_EQ(dec_ids.size(), ids.size());
    auto bins = t->EncodeBins(x);
    auto toks = t->Encode(x);
    ASSERT_TRUE(bins.ok() && toks.ok());
    const std::vector<double> back = t->Decode(*toks);
    int bad = 0;
    for (size_t i = 0; i < x.size(); ++i) {
      const bool ok = (*bins)[i] == d[i] && (*toks)[i] == tok[i] && back[i] == dec[i] &&
                      t->EncodeToken(x[i]) == tok[i];
      if (!ok && ++bad <= 10) {
        ADD_FAILURE() << "x=" << x[i] << " bin " << (*bins)[i] << " vs " << d[i] << " token "
                      << (*toks)[i] << " vs " << tok[i] << " decoded " << back[i] << " vs "
                      << dec[i];
      }
    }
    EXPECT_EQ(bad, 0);
    for (size_t i = 0; i < ids.size(); ++i) {
      EXPECT_EQ(t->DecodeToken(static_cast<int32_t>(ids[i])), dec_ids[i]) << "token " << ids[i];
    }
  }
}

}  // namespace
}  // namespace lastcot::tokenize
