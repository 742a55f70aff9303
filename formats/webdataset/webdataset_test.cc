#include <gtest/gtest.h>
#include <unistd.h>

#include <bit>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "formats/webdataset/npy.h"
#include "formats/webdataset/tar_writer.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;
constexpr const char* kPython = "/usr/bin/python3";

bool PythonWithNumpy() {
  static const bool ok = [] {
    std::string cmd = std::string(kPython) + " -c 'import numpy' >/dev/null 2>&1";
    return access(kPython, X_OK) == 0 && std::system(cmd.c_str()) == 0;
  }();
  return ok;
}

#define SKIP_WITHOUT_NUMPY()                                                                   \
  do {                                                                                         \
    if (!PythonWithNumpy()) {                                                                  \
      GTEST_SKIP() << kPython << " with numpy is not available; skipping the numpy comparison"; \
    }                                                                                          \
  } while (0)

std::string ReadFile(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  EXPECT_TRUE(in.good()) << "cannot read " << p;
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

void WriteFile(const fs::path& p, std::string_view bytes) {
  std::ofstream out(p, std::ios::binary);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  ASSERT_TRUE(out.good()) << "cannot write " << p;
}

template <typename T>
std::string Bytes(const std::vector<T>& v) {
  return std::string(reinterpret_cast<const char*>(v.data()), v.size() * sizeof(T));
}

class WebDatasetTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() /
           ("lastcot_wds_" + std::to_string(getpid()) + "_" + info->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override {
    if (!HasFailure() && std::getenv("LASTCOT_KEEP_TMP") == nullptr) fs::remove_all(dir_);
  }

  // Runs a Python script with `args`; returns its exit status, stdout in *out.
  int RunPython(const std::string& script, const std::vector<std::string>& args,
                std::string* out = nullptr) {
    fs::path script_path = dir_ / "script.py";
    WriteFile(script_path, script);
    fs::path out_path = dir_ / "script.out";
    std::string cmd = std::string(kPython) + " " + script_path.string();
    for (const auto& a : args) cmd += " '" + a + "'";
    cmd += " > " + out_path.string();
    int rc = std::system(cmd.c_str());
    if (out != nullptr) *out = ReadFile(out_path);
    return rc;
  }

  fs::path dir_;
};

// ---------------------------------------------------------------------------------------------
// .npy

struct NpyCase {
  std::string dtype;
  std::vector<int64_t> shape;
};

TEST_F(WebDatasetTest, NpyHeaderBasics) {
  Result<std::string> h = EncodeNpyHeader("<f4", {3, 4});
  ASSERT_TRUE(h.ok()) << h.status().ToString();
  EXPECT_EQ(h->size() % 64, 0u);
  EXPECT_EQ(h->substr(0, 8), std::string("\x93NUMPY\x01\x00", 8));
  EXPECT_NE(h->find("{'descr': '<f4', 'fortran_order': False, 'shape': (3, 4), }"),
            std::string::npos);
  EXPECT_EQ(h->back(), '\n');
  EXPECT_NE(EncodeNpyHeader("<f4", {3})->find("'shape': (3,), }"), std::string::npos);
  EXPECT_NE(EncodeNpyHeader("<f4", {})->find("'shape': (), }"), std::string::npos);

  EXPECT_EQ(EncodeNpyHeader("f4", {1}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(EncodeNpyHeader("<u1", {1}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(EncodeNpyHeader("|f4", {1}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(EncodeNpyHeader("<f3", {1}).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(EncodeNpyHeader("<f4", {2, -1}).status().code(), StatusCode::kInvalidArgument);
  float x[3] = {1, 2, 3};
  Result<std::string> wrong = EncodeNpy("<f4", {4}, x, sizeof(x));
  EXPECT_EQ(wrong.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(wrong.status().message().find("needs 16 bytes but 12"), std::string::npos)
      << wrong.status().message();
  EXPECT_EQ(EncodeNpyF32(std::vector<float>{1, 2}, {3}).status().code(),
            StatusCode::kInvalidArgument);
  EXPECT_EQ(EncodeNpyF32(std::vector<float>{1, 2}, {std::numeric_limits<int64_t>::max(), 2})
                .status()
                .code(),
            StatusCode::kInvalidArgument);
}

// Byte identity against np.save for many dtypes and shapes (covering every header-padding case).
TEST_F(WebDatasetTest, NpyMatchesNumpySave) {
  SKIP_WITHOUT_NUMPY();
  std::vector<NpyCase> cases = {
      {"<f4", {3, 4}}, {"<f4", {3}},       {"<f4", {}},         {"<f2", {5, 2}},
      {"<i4", {7}},    {"|u1", {2, 3, 4}}, {"|b1", {4, 1}},     {"<f8", {2, 2}},
      {"<i8", {3}},    {"<f4", {0}},       {"<f8", {0, 7}},     {"|u1", {1, 1, 1, 1, 1, 1}},
      {"<i4", {1, 0}}, {"<f4", {123456789012345, 0}},           {"<f4", {0, 123456789012345}},
      {">f4", {2}},    {"<u2", {3}},       {"<c8", {2}},        {"<u8", {1}},
  };
  // Shapes of 0..20 dimensions with 1- to 4-digit sizes, to hit every header length mod 64.
  for (int ndim = 0; ndim <= 20; ++ndim) {
    for (int64_t d : {int64_t{1}, int64_t{10}, int64_t{0}, int64_t{1000}}) {
      std::vector<int64_t> shape(static_cast<size_t>(ndim), 1);
      if (ndim > 0) shape[0] = d;
      if (ndim > 1) shape[ndim - 1] = (d == 1000 ? 0 : 2);
      cases.push_back({"<f4", shape});
    }
  }
  std::mt19937 rng(42);
  nlohmann::json manifest = nlohmann::json::array();
  std::vector<std::string> ours;
  for (size_t i = 0; i < cases.size(); ++i) {
    const NpyCase& c = cases[i];
    size_t item = NpyItemSize(c.dtype).value();
    size_t n = static_cast<size_t>(NpyNumElements(c.shape).value());
    std::string data(n * item, '\0');
    for (auto& ch : data) ch = static_cast<char>(rng() & 0xff);
    if (c.dtype == "|b1") {
      for (auto& ch : data) ch = static_cast<char>(ch & 1);
    }
    if (c.dtype[1] == 'f' || c.dtype[1] == 'c') {
      // Random bytes may form NaNs, which numpy copies bit-exactly anyway; keep them finite-ish.
      for (size_t k = item - 1; k < data.size(); k += item) data[k] &= 0x3f;
      if (c.dtype[0] == '>') {
        for (size_t k = 0; k < data.size(); k += item) data[k] &= 0x3f;
      }
    }
    WriteFile(dir_ / ("raw" + std::to_string(i)), data);
    Result<std::string> npy = EncodeNpy(c.dtype, c.shape, data.data(), data.size());
    ASSERT_TRUE(npy.ok()) << npy.status().ToString();
    ours.push_back(*npy);
    manifest.push_back({{"dtype", c.dtype}, {"shape", c.shape}});
  }
  WriteFile(dir_ / "manifest.json", manifest.dump());
  const char* script = R"PY(
import json, sys, numpy as np
d = sys.argv[1]
cases = json.load(open(d + '/manifest.json'))
for i, c in enumerate(cases):
    raw = open('%s/raw%d' % (d, i), 'rb').read()
    a = np.frombuffer(raw, dtype=np.dtype(c['dtype'])).reshape(tuple(c['shape']))
    np.save('%s/np%d.npy' % (d, i), a)
)PY";
  ASSERT_EQ(RunPython(script, {dir_.string()}), 0);
  for (size_t i = 0; i < cases.size(); ++i) {
    std::string theirs = ReadFile(dir_ / ("np" + std::to_string(i) + ".npy"));
    std::string shape;
    for (auto d : cases[i].shape) shape += std::to_string(d) + ",";
    EXPECT_EQ(ours[i], theirs) << "dtype " << cases[i].dtype << " shape (" << shape << ")"
                               << "\nours:   " << ours[i].substr(0, 200)
                               << "\ntheirs: " << theirs.substr(0, 200);
    // And our decoder reads numpy's file back.
    Result<NpyArray> dec = DecodeNpy(theirs);
    ASSERT_TRUE(dec.ok()) << dec.status().ToString();
    EXPECT_EQ(dec->dtype, cases[i].dtype);
    EXPECT_EQ(dec->shape, cases[i].shape);
    EXPECT_EQ(dec->data, ours[i].substr(ours[i].size() - dec->data.size()));
  }
}

TEST_F(WebDatasetTest, TypedHelpersMatchNumpy) {
  SKIP_WITHOUT_NUMPY();
  std::vector<float> f32 = {0.f, -1.5f, 3.25f, 1e-8f, 65504.f, 70000.f, -0.f,
                            std::numeric_limits<float>::infinity(), 1.0009765625f, 0.1f,
                            5.96e-8f, 2.98e-8f};
  std::vector<int32_t> i32 = {0, -1, 2147483647, -2147483647 - 1, 42, 7};
  std::vector<uint8_t> u8 = {0, 1, 127, 128, 255, 3};
  std::vector<bool> b = {true, false, false, true, true, false};
  std::vector<int64_t> i64 = {int64_t{1} << 40, -3};
  std::vector<double> f64 = {M_PI, -1e300};
  struct Case {
    std::string name;
    Result<std::string> npy;
  };
  std::vector<Case> cases;
  cases.push_back({"f32", EncodeNpyF32(f32, {3, 4})});
  cases.push_back({"f16", EncodeNpyF16(f32, {12})});
  cases.push_back({"i32", EncodeNpyI32(i32, {2, 3})});
  cases.push_back({"u8", EncodeNpyU8(u8, {6, 1})});
  cases.push_back({"bool", EncodeNpyBool(b, {2, 3})});
  cases.push_back({"i64", EncodeNpyI64(i64, {2})});
  cases.push_back({"f64", EncodeNpyF64(f64, {2})});
  cases.push_back({"f32scalar", EncodeNpyF32(std::vector<float>{2.5f}, {})});
  for (auto& c : cases) ASSERT_TRUE(c.npy.ok()) << c.name << ": " << c.npy.status().ToString();
  const char* script = R"PY(
import sys, math, numpy as np
d = sys.argv[1]
f32 = np.array([0., -1.5, 3.25, 1e-8, 65504., 70000., -0., np.inf, 1.0009765625, 0.1,
                5.96e-8, 2.98e-8], dtype=np.float32)
with np.errstate(all='ignore'):
    arrs = {
        'f32': f32.reshape(3, 4),
        'f16': f32.astype(np.float16),
        'i32': np.array([0, -1, 2147483647, -2147483648, 42, 7], np.int32).reshape(2, 3),
        'u8': np.array([0, 1, 127, 128, 255, 3], np.uint8).reshape(6, 1),
        'bool': np.array([True, False, False, True, True, False]).reshape(2, 3),
        'i64': np.array([1 << 40, -3], np.int64),
        'f64': np.array([math.pi, -1e300]),
        'f32scalar': np.array(2.5, np.float32),
    }
for k, a in arrs.items():
    np.save('%s/%s.npy' % (d, k), a)
)PY";
  ASSERT_EQ(RunPython(script, {dir_.string()}), 0);
  for (auto& c : cases) {
    EXPECT_EQ(*c.npy, ReadFile(dir_ / (c.name + ".npy"))) << c.name;
  }
}

TEST_F(WebDatasetTest, HalfRoundTripsEveryHalf) {
  for (uint32_t h = 0; h < 65536; ++h) {
    float f = HalfBitsToFloat(static_cast<uint16_t>(h));
    ASSERT_EQ(FloatToHalfBits(f), h) << "half 0x" << std::hex << h << " -> " << f;
  }
  EXPECT_EQ(HalfBitsToFloat(0x3c00), 1.0f);
  EXPECT_EQ(HalfBitsToFloat(0x0001), std::ldexp(1.0f, -24));
  EXPECT_EQ(HalfBitsToFloat(0x7bff), 65504.0f);
  EXPECT_EQ(FloatToHalfBits(65519.99f), 0x7bff);
  EXPECT_EQ(FloatToHalfBits(65520.0f), 0x7c00);  // tie rounds to even = inf
  EXPECT_EQ(FloatToHalfBits(std::ldexp(1.0f, -25)), 0x0000);  // tie to even (zero)
  EXPECT_EQ(FloatToHalfBits(std::ldexp(1.5f, -25)), 0x0001);
  EXPECT_EQ(FloatToHalfBits(std::ldexp(3.0f, -25)), 0x0002);  // 1.5 * 2^-24 ties to even (2)
  EXPECT_EQ(FloatToHalfBits(1.0f + std::ldexp(1.0f, -11)), 0x3c00);  // tie -> even
  EXPECT_EQ(FloatToHalfBits(1.0f + std::ldexp(3.0f, -11)), 0x3c02);  // tie -> even (up)
}

// float32 -> float16 equals numpy's astype for every half boundary, tie, subnormal, special
// value, NaN payloads and a million random bit patterns.
TEST_F(WebDatasetTest, Float16MatchesNumpy) {
  SKIP_WITHOUT_NUMPY();
  std::vector<uint32_t> bits;
  for (uint32_t h = 0; h < 65536; ++h) {
    uint32_t f = std::bit_cast<uint32_t>(HalfBitsToFloat(static_cast<uint16_t>(h)));
    float next = HalfBitsToFloat(static_cast<uint16_t>(h + 1));
    for (int64_t delta : {-2, -1, 0, 1, 2}) bits.push_back(static_cast<uint32_t>(f + delta));
    if ((h & 0x7c00) != 0x7c00 && ((h + 1) & 0x7c00) != 0x7c00 && (h & 0x7fff) != 0x7fff) {
      // The exact midpoint to the next half (computed in double, exact in float32) and neighbours.
      float mid = static_cast<float>(
          (static_cast<double>(HalfBitsToFloat(static_cast<uint16_t>(h))) + next) / 2.0);
      uint32_t m = std::bit_cast<uint32_t>(mid);
      for (int64_t delta : {-1, 0, 1}) bits.push_back(static_cast<uint32_t>(m + delta));
    }
  }
  // Every float32 exponent with a few significands, for tiny/huge magnitudes.
  for (uint32_t e = 0; e < 256; ++e) {
    for (uint32_t sig : {0u, 1u, 0x1000u, 0x1001u, 0x2000u, 0x3000u, 0x400000u, 0x7fffffu}) {
      bits.push_back((e << 23) | sig);
      bits.push_back(0x80000000u | (e << 23) | sig);
    }
  }
  // NaN payloads: quiet, signalling, low-bits-only (must stay NaN), negative.
  for (uint32_t sig : {1u, 0x1fffu, 0x2000u, 0x400000u, 0x400001u, 0x7fffffu, 0x12345u}) {
    bits.push_back(0x7f800000u | sig);
    bits.push_back(0xff800000u | sig);
  }
  std::mt19937 rng(7);
  for (int i = 0; i < 1000000; ++i) bits.push_back(rng());
  WriteFile(dir_ / "f32.bin", Bytes(bits));
  const char* script = R"PY(
import sys, numpy as np
d = sys.argv[1]
a = np.fromfile(d + '/f32.bin', dtype='<u4').view('<f4')
with np.errstate(all='ignore'):
    a.astype('<f2').tofile(d + '/f16.bin')
)PY";
  ASSERT_EQ(RunPython(script, {dir_.string()}), 0);
  std::string theirs = ReadFile(dir_ / "f16.bin");
  ASSERT_EQ(theirs.size(), bits.size() * 2);
  int mismatches = 0;
  for (size_t i = 0; i < bits.size(); ++i) {
    uint16_t want;
    std::memcpy(&want, theirs.data() + 2 * i, 2);
    uint16_t got = FloatToHalfBits(std::bit_cast<float>(bits[i]));
    if (got != want && ++mismatches <= 20) {
      ADD_FAILURE() << "float bits 0x" << std::hex << bits[i] << " ("
                    << std::bit_cast<float>(bits[i]) << "): ours 0x" << got << ", numpy 0x"
                    << want;
    }
  }
  EXPECT_EQ(mismatches, 0) << "of " << bits.size();
}

TEST_F(WebDatasetTest, DecodeNpyRoundTripAndErrors) {
  std::vector<int32_t> v = {1, 2, 3, 4, 5, 6};
  std::string npy = EncodeNpyI32(v, {2, 3}).value();
  Result<NpyArray> a = DecodeNpy(npy);
  ASSERT_TRUE(a.ok()) << a.status().ToString();
  EXPECT_EQ(a->dtype, "<i4");
  EXPECT_EQ(a->shape, (std::vector<int64_t>{2, 3}));
  EXPECT_FALSE(a->fortran_order);
  EXPECT_EQ(a->data, Bytes(v));

  Result<NpyArray> s = DecodeNpy(EncodeNpyF32(std::vector<float>{1.5f}, {}).value());
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_TRUE(s->shape.empty());

  auto expect_error = [](std::string_view bytes, StatusCode code, const std::string& needle) {
    Result<NpyArray> r = DecodeNpy(bytes);
    ASSERT_FALSE(r.ok()) << "accepted malformed input containing " << needle;
    EXPECT_EQ(r.status().code(), code) << r.status().ToString();
    EXPECT_NE(r.status().message().find(needle), std::string::npos) << r.status().ToString();
  };
  expect_error("", StatusCode::kDataLoss, "magic");
  expect_error("PK\x03\x04 not npy", StatusCode::kDataLoss, "magic");
  expect_error(npy.substr(0, 9), StatusCode::kDataLoss, "header length");
  expect_error(npy.substr(0, 40), StatusCode::kDataLoss, "header says");
  expect_error(npy.substr(0, npy.size() - 1), StatusCode::kDataLoss, "truncated data");
  expect_error(npy + "x", StatusCode::kInvalidData, "trailing bytes");
  std::string v9 = npy;
  v9[6] = 9;
  expect_error(v9, StatusCode::kInvalidData, "version 9.0");

  auto with_dict = [](const std::string& dict) {
    std::string h = dict;
    h += '\n';
    std::string out("\x93NUMPY\x01\x00", 8);
    out.push_back(static_cast<char>(h.size() & 0xff));
    out.push_back(static_cast<char>(h.size() >> 8));
    return out + h;
  };
  expect_error(with_dict("{'descr': '<f4', 'fortran_order': False}"), StatusCode::kInvalidData,
               "missing 'shape'");
  expect_error(with_dict("{'descr': [('a', '<f4')], 'fortran_order': False, 'shape': (1,)}"),
               StatusCode::kInvalidData, "structured");
  expect_error(with_dict("{'descr': '|O', 'fortran_order': False, 'shape': (1,)}"),
               StatusCode::kInvalidData, "dtype '|O'");
  expect_error(with_dict("{'descr': '<f4', 'fortran_order': Maybe, 'shape': (1,)}"),
               StatusCode::kInvalidData, "fortran_order");
  expect_error(with_dict("{'descr': '<f4', 'fortran_order': False, 'shape': (-1,)}"),
               StatusCode::kInvalidData, "non-negative");
  expect_error(with_dict("{'descr': '<f4', 'fortran_order': False, 'shape': (1,), 'x': 1}"),
               StatusCode::kInvalidData, "unexpected key 'x'");
  expect_error(with_dict("{'descr': '<f4', 'fortran_order': False, 'shape': (1,)} junk"),
               StatusCode::kInvalidData, "trailing characters");
  // Key order and spacing are free; an empty array needs no data.
  Result<NpyArray> ok = DecodeNpy(with_dict("{\"shape\":(0,2),'fortran_order':True,'descr':'<f8'}"));
  ASSERT_TRUE(ok.ok()) << ok.status().ToString();
  EXPECT_TRUE(ok->fortran_order);
  EXPECT_EQ(ok->shape, (std::vector<int64_t>{0, 2}));
}

// ---------------------------------------------------------------------------------------------
// Tar shards

struct Sample {
  std::string key;
  std::vector<std::pair<std::string, std::string>> files;
};

std::vector<Sample> MakeSamples() {
  std::vector<Sample> samples;
  std::string all_bytes;
  for (int i = 0; i < 256; ++i) all_bytes.push_back(static_cast<char>(i));
  for (int i = 0; i < 5; ++i) {
    Sample s;
    s.key = "ep" + std::to_string(1000 + i);
    std::vector<float> actions(static_cast<size_t>(7 * (i + 1)));
    for (size_t k = 0; k < actions.size(); ++k) actions[k] = 0.25f * static_cast<float>(k) - i;
    s.files.push_back({"actions.npy", EncodeNpyF32(actions, {i + 1, 7}).value()});
    std::vector<uint8_t> img(4 * 5 * 3, static_cast<uint8_t>(i * 40));
    s.files.push_back({"image.npy", EncodeNpyU8(img, {4, 5, 3}).value()});
    s.files.push_back({"txt", "instruction " + std::to_string(i) + "\n"});
    s.files.push_back({"bin", i == 2 ? std::string() : all_bytes + std::string(1000 * i, 'z')});
    samples.push_back(std::move(s));
  }
  // Names longer than 100 bytes: one splittable into ustar prefix/name, one needing pax.
  Sample deep;
  deep.key = std::string(120, 'd') + "/" + "sub/" + "x";
  deep.files.push_back({"txt", "deep"});
  samples.push_back(deep);
  Sample longbase;
  longbase.key = "dir/" + std::string(150, 'k');
  longbase.files.push_back({"seg.png", std::string(513, 'p')});
  samples.push_back(longbase);
  return samples;
}

Result<ShardInfo> WriteShard(const fs::path& path, const std::vector<Sample>& samples) {
  LASTCOT_ASSIGN_OR_RETURN(auto shard, TarShardWriter::Create(path.string()));
  WebDatasetSampleWriter w(shard.get());
  for (const Sample& s : samples) LASTCOT_RETURN_IF_ERROR(w.AddSample(s.key, s.files));
  EXPECT_EQ(w.num_samples(), samples.size());
  uint64_t estimate = shard->estimated_size();
  LASTCOT_ASSIGN_OR_RETURN(ShardInfo info, shard->Finish());
  // The estimate ignores pax headers (one entry here needs one), so allow one record of slack.
  EXPECT_LE(estimate, info.num_bytes);
  EXPECT_LE(info.num_bytes, estimate + 10240);
  return info;
}

std::string Sha256Sum(const fs::path& p) {
  std::string cmd = "sha256sum '" + p.string() + "'";
  FILE* f = popen(cmd.c_str(), "r");
  if (f == nullptr) return "";
  char buf[65] = {};
  size_t n = fread(buf, 1, 64, f);
  pclose(f);
  return std::string(buf, n);
}

TEST_F(WebDatasetTest, ShardIsDeterministicAndHashed) {
  std::vector<Sample> samples = MakeSamples();
  Result<ShardInfo> a = WriteShard(dir_ / "a.tar", samples);
  ASSERT_TRUE(a.ok()) << a.status().ToString();
  Result<ShardInfo> b = WriteShard(dir_ / "b.tar", samples);
  ASSERT_TRUE(b.ok()) << b.status().ToString();
  std::string bytes_a = ReadFile(dir_ / "a.tar");
  std::string bytes_b = ReadFile(dir_ / "b.tar");
  EXPECT_EQ(bytes_a, bytes_b) << "same inputs gave different tar bytes";
  EXPECT_EQ(a->sha256, b->sha256);
  EXPECT_EQ(a->path, (dir_ / "a.tar").string());
  EXPECT_EQ(a->num_bytes, bytes_a.size());
  EXPECT_EQ(bytes_a.size() % 10240, 0u);
  EXPECT_EQ(a->num_entries, 5u * 4 + 2);
  EXPECT_EQ(a->sha256.size(), 64u);
  EXPECT_EQ(a->sha256, Sha256Sum(dir_ / "a.tar"));
  EXPECT_FALSE(fs::exists(dir_ / "a.tar.tmp"));
  // No pid, time or user leaks into the bytes.
  EXPECT_EQ(bytes_a.find(std::to_string(getpid())), std::string::npos);
}

TEST_F(WebDatasetTest, PythonReadsShard) {
  SKIP_WITHOUT_NUMPY();
  std::vector<Sample> samples = MakeSamples();
  Result<ShardInfo> info = WriteShard(dir_ / "shard.tar", samples);
  ASSERT_TRUE(info.ok()) << info.status().ToString();
  const char* script = R"PY(
import hashlib, io, json, sys, tarfile, numpy as np
path = sys.argv[1]
data = open(path, 'rb').read()
out = {'sha256': hashlib.sha256(data).hexdigest(), 'size': len(data), 'members': []}
with tarfile.open(path, mode='r:') as tf:
    for m in tf:
        e = {'name': m.name, 'size': m.size, 'mode': m.mode, 'mtime': m.mtime, 'uid': m.uid,
             'gid': m.gid, 'uname': m.uname, 'gname': m.gname, 'isreg': m.isreg(),
             'pax': m.pax_headers}
        body = tf.extractfile(m).read()
        e['sha256'] = hashlib.sha256(body).hexdigest()
        if m.name.endswith('.npy'):
            a = np.load(io.BytesIO(body), allow_pickle=False)
            e['dtype'] = a.dtype.str
            e['shape'] = list(a.shape)
            e['values'] = a.ravel().tolist()
        out['members'].append(e)
print(json.dumps(out))
)PY";
  std::string out;
  ASSERT_EQ(RunPython(script, {(dir_ / "shard.tar").string()}, &out), 0);
  nlohmann::json j = nlohmann::json::parse(out);
  EXPECT_EQ(j["sha256"], info->sha256);
  EXPECT_EQ(j["size"], info->num_bytes);
  const auto& members = j["members"];
  size_t m = 0;
  auto sha = [&](const std::string& bytes) {
    fs::path p = dir_ / "member.bin";
    WriteFile(p, bytes);
    return Sha256Sum(p);
  };
  for (const Sample& s : samples) {
    for (const auto& [ext, bytes] : s.files) {
      ASSERT_LT(m, members.size());
      const auto& e = members[m++];
      EXPECT_EQ(e["name"], s.key + "." + ext);
      EXPECT_EQ(e["size"], bytes.size());
      EXPECT_EQ(e["mode"], 0644);
      EXPECT_EQ(e["mtime"], 0);
      EXPECT_EQ(e["uid"], 0);
      EXPECT_EQ(e["gid"], 0);
      EXPECT_EQ(e["uname"], "");
      EXPECT_EQ(e["gname"], "");
      EXPECT_EQ(e["isreg"], true);
      EXPECT_EQ(e["sha256"], sha(bytes)) << s.key << "." << ext;
      if (ext == "actions.npy") {
        Result<NpyArray> a = DecodeNpy(bytes);
        ASSERT_TRUE(a.ok());
        EXPECT_EQ(e["dtype"], "<f4");
        EXPECT_EQ(e["shape"], a->shape);
        std::vector<float> want(a->data.size() / 4);
        std::memcpy(want.data(), a->data.data(), a->data.size());
        std::vector<float> got;
        for (const auto& v : e["values"]) got.push_back(v.get<float>());
        EXPECT_EQ(got, want);
      }
      if (ext == "image.npy") {
        EXPECT_EQ(e["dtype"], "|u1");
        EXPECT_EQ(e["shape"], (std::vector<int64_t>{4, 5, 3}));
      }
    }
  }
  EXPECT_EQ(m, members.size()) << "extra members in the tar";
}

TEST_F(WebDatasetTest, EmptyShardIsAValidTar) {
  auto shard = TarShardWriter::Create((dir_ / "empty.tar").string());
  ASSERT_TRUE(shard.ok()) << shard.status().ToString();
  Result<ShardInfo> info = (*shard)->Finish();
  ASSERT_TRUE(info.ok()) << info.status().ToString();
  EXPECT_EQ(info->num_entries, 0u);
  std::string bytes = ReadFile(dir_ / "empty.tar");
  EXPECT_EQ(bytes, std::string(10240, '\0'));
  EXPECT_EQ(info->sha256, Sha256Sum(dir_ / "empty.tar"));
}

TEST_F(WebDatasetTest, AbandonedWriterLeavesNoFile) {
  fs::path final_path = dir_ / "partial.tar";
  {
    auto shard = TarShardWriter::Create(final_path.string());
    ASSERT_TRUE(shard.ok()) << shard.status().ToString();
    ASSERT_TRUE((*shard)->AddFile("a.txt", std::string(50000, 'a')).ok());
    EXPECT_TRUE(fs::exists((*shard)->temp_path()));
    EXPECT_EQ((*shard)->temp_path(), final_path.string() + ".tmp");
    EXPECT_FALSE(fs::exists(final_path));
  }
  EXPECT_FALSE(fs::exists(final_path));
  EXPECT_FALSE(fs::exists(final_path.string() + ".tmp"));
  EXPECT_TRUE(fs::is_empty(dir_));

  // A missing directory is an IoError naming the path, and leaves nothing behind.
  auto bad = TarShardWriter::Create((dir_ / "no/such/dir/x.tar").string());
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.status().code(), StatusCode::kIoError);
  EXPECT_NE(bad.status().message().find("no/such/dir/x.tar.tmp"), std::string::npos)
      << bad.status().ToString();

  // A stale temp file from a crashed run is overwritten, and an existing shard replaced.
  WriteFile(final_path.string() + ".tmp", "stale");
  WriteFile(final_path, "old");
  auto shard = TarShardWriter::Create(final_path.string());
  ASSERT_TRUE(shard.ok());
  ASSERT_TRUE((*shard)->AddFile("b.txt", "b").ok());
  ASSERT_TRUE((*shard)->Finish().ok());
  EXPECT_EQ(fs::file_size(final_path), 10240u);
  EXPECT_FALSE(fs::exists(final_path.string() + ".tmp"));
}

TEST_F(WebDatasetTest, InvalidNamesRejected) {
  auto shard_r = TarShardWriter::Create((dir_ / "names.tar").string());
  ASSERT_TRUE(shard_r.ok());
  TarShardWriter& shard = **shard_r;
  for (std::string bad : {std::string(""), std::string("/abs.txt"), std::string(".."),
                          std::string("a/../b.txt"), std::string("../b.txt"),
                          std::string("a//b.txt"), std::string("a/"), std::string("./a.txt"),
                          std::string("a/./b"), std::string("a\0b", 3), std::string("a\nb"),
                          std::string("a\\b")}) {
    Status st = shard.AddFile(bad, "x");
    EXPECT_EQ(st.code(), StatusCode::kInvalidArgument) << "accepted \"" << bad << "\"";
    EXPECT_NE(st.message().find("invalid tar entry name"), std::string::npos) << st.ToString();
  }
  EXPECT_NE(ValidateTarEntryName("a/../b").message().find("\"..\""), std::string::npos);
  EXPECT_NE(ValidateTarEntryName("/x").message().find("absolute"), std::string::npos);
  EXPECT_NE(ValidateTarEntryName("a//b").message().find("empty path component"),
            std::string::npos);
  ASSERT_TRUE(shard.AddFile("ok/name.txt", "x").ok());
  EXPECT_EQ(shard.AddFile("ok/name.txt", "y").code(), StatusCode::kInvalidArgument);
  EXPECT_TRUE(shard.AddFile("...a", "x").ok());  // only whole "." / ".." components are special

  WebDatasetSampleWriter w(&shard);
  using Files = std::vector<std::pair<std::string, std::string>>;
  EXPECT_EQ(w.AddSample("a.b", Files{{"txt", "x"}}).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(w.AddSample("", Files{{"txt", "x"}}).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(w.AddSample("/abs", Files{{"txt", "x"}}).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(w.AddSample("k", Files{}).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(w.AddSample("k", Files{{"", "x"}}).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(w.AddSample("k", Files{{".png", "x"}}).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(w.AddSample("k", Files{{"a..b", "x"}}).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(w.AddSample("k", Files{{"a/b", "x"}}).code(), StatusCode::kInvalidArgument);
  // A bad file later in the sample means nothing of the sample is written.
  uint64_t before = shard.num_entries();
  Status dup = w.AddSample("k", Files{{"jpg", "x"}, {"txt", "y"}, {"jpg", "z"}});
  EXPECT_EQ(dup.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(dup.message().find("given twice"), std::string::npos) << dup.ToString();
  EXPECT_EQ(w.AddSample("k", Files{{"jpg", "x"}, {"", "y"}}).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(shard.num_entries(), before);
  EXPECT_EQ(w.num_samples(), 0u);

  ASSERT_TRUE(w.AddSample("k", Files{{"jpg", "x"}, {"seg.png", "y"}}).ok());
  ASSERT_TRUE(w.AddSample("dir/k2", Files{{"jpg", "x"}}).ok());
  Status reused = w.AddSample("k", Files{{"cls", "1"}});
  EXPECT_EQ(reused.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(reused.message().find("already used"), std::string::npos) << reused.ToString();
  EXPECT_EQ(w.num_samples(), 2u);

  Result<ShardInfo> info = shard.Finish();
  ASSERT_TRUE(info.ok()) << info.status().ToString();
  EXPECT_EQ(info->num_entries, 5u);
  EXPECT_EQ(shard.AddFile("late.txt", "x").code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(shard.Finish().status().code(), StatusCode::kInvalidArgument);
}

TEST_F(WebDatasetTest, NonAsciiNamesRejected) {
  auto shard = TarShardWriter::Create((dir_ / "utf8.tar").string());
  ASSERT_TRUE(shard.ok());
  Status st = (*shard)->AddFile("caf\xc3\xa9/\xe6\x97\xa5.txt", "hi");
  EXPECT_EQ(st.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(st.message().find("non-ASCII"), std::string::npos) << st.ToString();
  WebDatasetSampleWriter w(shard->get());
  EXPECT_EQ(w.AddSample("caf\xc3\xa9", {{"txt", "x"}}).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(w.AddSample("k", {{"t\xc3\xa9", "x"}}).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ((*shard)->num_entries(), 0u);
  ASSERT_TRUE((*shard)->Finish().ok());
}

}  // namespace
}  // namespace lastcot
