// preprocess.h against Pillow 9.4 and the Janus / SigLIP reference processors: the fixtures in
// tests/data/pil/ (tools/fixtures/make_pil_fixtures.py, run with Debian's python3-pil) must be
// reproduced bit for bit (uint8) and to 1e-6 (float32 tensors).
#include "stages/encode/preprocess.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "pipeline/image.h"

namespace lastcot::encode {
namespace {

const std::string kDir = std::string(LASTCOT_SOURCE_DIR) + "/tests/data/pil/";

std::string ReadFile(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

const nlohmann::json& Index() {
  static const nlohmann::json index = nlohmann::json::parse(ReadFile(kDir + "index.json"));
  return index;
}

// The way callers must decode: no EXIF rotation (PIL's Image.open does not rotate either).
Rgb8 LoadRgb(const std::string& rel) {
  const std::string bytes = ReadFile(kDir + rel);
  Result<cv::Mat> mat = DecodeImage(bytes, cv::IMREAD_COLOR | cv::IMREAD_IGNORE_ORIENTATION);
  EXPECT_TRUE(mat.ok()) << rel << ": " << mat.status().ToString();
  if (!mat.ok()) return {};
  Result<Rgb8> rgb = RgbFromDecoded(*mat);
  EXPECT_TRUE(rgb.ok()) << rel << ": " << rgb.status().ToString();
  return rgb.ok() ? std::move(rgb).value() : Rgb8{};
}

Rgb8 LoadInput(const std::string& name) {
  for (const auto& in : Index()["inputs"]) {
    if (in["name"] == name) return LoadRgb(in["file"].get<std::string>());
  }
  ADD_FAILURE() << "no input " << name << " in index.json";
  return {};
}

std::string Fnv1a64(const std::vector<uint8_t>& data) {
  uint64_t h = 0xCBF29CE484222325ull;
  for (uint8_t b : data) h = (h ^ b) * 0x100000001B3ull;
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(h));
  return buf;
}

// "" when equal, else the size mismatch or the first differing value and how many differ.
std::string Diff(const Rgb8& got, const Rgb8& want) {
  std::ostringstream os;
  if (got.width != want.width || got.height != want.height || got.data.size() != want.data.size()) {
    os << "size " << got.width << "x" << got.height << " (" << got.data.size() << " bytes), want "
       << want.width << "x" << want.height;
    return os.str();
  }
  size_t first = got.data.size(), count = 0;
  for (size_t i = 0; i < got.data.size(); ++i) {
    if (got.data[i] != want.data[i]) {
      if (count++ == 0) first = i;
    }
  }
  if (count == 0) return "";
  const size_t px = first / 3;
  os << count << " of " << got.data.size() << " values differ; first at x=" << px % got.width
     << " y=" << px / got.width << " channel " << "RGB"[first % 3] << ": got "
     << int{got.data[first]} << ", Pillow " << int{want.data[first]};
  return os.str();
}

// A little-endian float32 C-order .npy (format 1.0 / 2.0) with the given shape.
std::vector<float> ReadNpyFloat32(const std::string& rel, const std::vector<int>& shape) {
  const std::string bytes = ReadFile(kDir + rel);
  if (bytes.size() < 12 || bytes.compare(0, 6, "\x93NUMPY") != 0) {
    ADD_FAILURE() << rel << ": not a .npy file";
    return {};
  }
  const int major = static_cast<uint8_t>(bytes[6]);
  size_t header_len, at;
  if (major == 1) {
    header_len = static_cast<uint8_t>(bytes[8]) | (static_cast<uint8_t>(bytes[9]) << 8);
    at = 10;
  } else {
    header_len = 0;
    for (int i = 3; i >= 0; --i) header_len = (header_len << 8) | static_cast<uint8_t>(bytes[8 + i]);
    at = 12;
  }
  const std::string header = bytes.substr(at, header_len);
  std::string want_shape = "(";
  for (size_t i = 0; i < shape.size(); ++i) {
    want_shape += (i ? ", " : "") + std::to_string(shape[i]);
  }
  want_shape += ")";
  EXPECT_NE(header.find("'descr': '<f4'"), std::string::npos) << rel << ": " << header;
  EXPECT_NE(header.find("'fortran_order': False"), std::string::npos) << rel << ": " << header;
  EXPECT_NE(header.find("'shape': " + want_shape), std::string::npos) << rel << ": " << header;
  size_t n = 1;
  for (int d : shape) n *= d;
  at += header_len;
  if (bytes.size() != at + n * 4) {
    ADD_FAILURE() << rel << ": " << bytes.size() - at << " data bytes, want " << n * 4;
    return {};
  }
  std::vector<float> out(n);
  std::memcpy(out.data(), bytes.data() + at, n * 4);
  return out;
}

PilFilter FilterNamed(const std::string& name) {
  if (name == "nearest") return PilFilter::kNearest;
  if (name == "bilinear") return PilFilter::kBilinear;
  if (name == "lanczos") return PilFilter::kLanczos;
  EXPECT_EQ(name, "bicubic");
  return PilFilter::kBicubic;
}

PreprocessOptions OptionsOf(const nlohmann::json& c) {
  PreprocessOptions o;
  o.mode = c["mode"].get<std::string>();
  o.image_size = c["image_size"].get<int>();
  o.min_size = c["min_size"].get<int>();
  for (int i = 0; i < 3; ++i) {
    // Python's floats, narrowed as numpy's np.array(mean, dtype=float32) does.
    o.mean[i] = static_cast<float>(c["mean"][i].get<double>());
    o.std[i] = static_cast<float>(c["std"][i].get<double>());
  }
  return o;
}

TEST(PilFixtures, DecodedInputsEqualPillows) {
  // Everything below assumes OpenCV decodes the fixtures' JPEGs and PNGs to Pillow's pixels.
  ASSERT_FALSE(Index()["inputs"].empty());
  for (const auto& in : Index()["inputs"]) {
    const Rgb8 rgb = LoadRgb(in["file"].get<std::string>());
    EXPECT_EQ(rgb.width, in["width"].get<int>()) << in["name"];
    EXPECT_EQ(rgb.height, in["height"].get<int>()) << in["name"];
    EXPECT_EQ(Fnv1a64(rgb.data), in["rgb_fnv1a64"].get<std::string>())
        << in["name"] << ": OpenCV's decode differs from Pillow's";
  }
}

TEST(PilResize, MatchesPillowBitExact) {
  int checked = 0;
  for (const auto& c : Index()["resize"]) {
    const std::string what = c["output"].get<std::string>();
    const Rgb8 in = LoadInput(c["input"].get<std::string>());
    const Rgb8 want = LoadRgb(what);
    const Rgb8 got = PilResize(in, c["width"].get<int>(), c["height"].get<int>(),
                               FilterNamed(c["filter"].get<std::string>()));
    const std::string diff = Diff(got, want);
    EXPECT_EQ(diff, "") << what;
    ++checked;
  }
  EXPECT_GE(checked, 50);
}

TEST(Preprocess, MatchesJanusAndSiglipReferences) {
  int floats = 0;
  for (const auto& c : Index()["preprocess"]) {
    const std::string what = c["uint8"].get<std::string>();
    const PreprocessOptions o = OptionsOf(c);
    ASSERT_TRUE(o.Validate().ok()) << what << ": " << o.Validate().ToString();
    const Rgb8 in = LoadInput(c["input"].get<std::string>());
    EXPECT_EQ(Diff(ResizeAndPad(in, o), LoadRgb(what)), "") << what;

    if (!c.contains("float32")) continue;
    const std::string npy = c["float32"].get<std::string>();
    const int s = o.image_size;
    const std::vector<float> want = ReadNpyFloat32(npy, {3, s, s});
    std::vector<float> got(3 * s * s, NAN);
    ASSERT_TRUE(Preprocess(in, o, got.data()).ok()) << npy;
    ASSERT_EQ(want.size(), got.size()) << npy;
    double max_err = 0;
    size_t worst = 0, inexact = 0;
    for (size_t i = 0; i < got.size(); ++i) {
      const double e = std::fabs(static_cast<double>(got[i]) - want[i]);
      if (!(e <= max_err)) {  // also catches NaN
        max_err = std::isnan(e) ? INFINITY : e;
        worst = i;
      }
      if (std::memcmp(&got[i], &want[i], sizeof(float)) != 0) ++inexact;
    }
    EXPECT_LE(max_err, 1e-6) << npy << ": worst at CHW index " << worst << ": " << got[worst]
                             << " vs " << want[worst];
    // Stricter than the 1e-6 contract: the arithmetic is the reference's, in the same order, so
    // every value should be the same float (1 ulp off, e.g. x / 255.0f or * (1 / std), means the
    // order was changed, which 1e-6 alone would not notice).
    EXPECT_EQ(inexact, 0u) << npy << ": values not bit-identical to numpy's";
    ++floats;
  }
  EXPECT_GE(floats, 5);
}

// The comparison above means something: OpenCV's cubic (no antialiasing, other rounding) gives
// different pixels, and so would an implementation that only approximates Pillow.
TEST(PilResize, FixturesDifferFromOpenCvInterCubic) {
  int compared = 0, differing = 0;
  for (const auto& c : Index()["resize"]) {
    const int w = c["width"].get<int>(), h = c["height"].get<int>();
    const Rgb8 in = LoadInput(c["input"].get<std::string>());
    if (c["filter"] != "bicubic" || (w == in.width && h == in.height)) continue;
    cv::Mat src(in.height, in.width, CV_8UC3, const_cast<uint8_t*>(in.data.data()));
    cv::Mat dst;
    cv::resize(src, dst, cv::Size(w, h), 0, 0, cv::INTER_CUBIC);
    Rgb8 cv_out{w, h, std::vector<uint8_t>(dst.data, dst.data + dst.total() * 3)};
    ++compared;
    if (!Diff(cv_out, LoadRgb(c["output"].get<std::string>())).empty()) ++differing;
  }
  ASSERT_GT(compared, 0);
  EXPECT_GT(differing, 0) << "cv::resize INTER_CUBIC reproduces every bicubic fixture";
}

TEST(PilResize, SameSizeIsACopyAndBadSizesAreEmpty) {
  Rgb8 in{3, 2, {1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18}};
  for (PilFilter f : {PilFilter::kNearest, PilFilter::kBilinear, PilFilter::kBicubic,
                      PilFilter::kLanczos}) {
    EXPECT_EQ(PilResize(in, 3, 2, f).data, in.data);
    EXPECT_TRUE(PilResize(in, 0, 2, f).data.empty());
    EXPECT_TRUE(PilResize(in, 3, -1, f).data.empty());
    EXPECT_TRUE(PilResize(Rgb8{}, 3, 2, f).data.empty());
    EXPECT_TRUE(PilResize(Rgb8{3, 2, {1, 2, 3}}, 4, 4, f).data.empty());  // inconsistent
  }
}

TEST(Preprocess, JanusPadsWithTheMeanColourCentred) {
  // 20x10 of constant 200 -> 20x10 (no resize), pasted at y = (20 - 10) // 2 = 5.
  Rgb8 in{20, 10, std::vector<uint8_t>(20 * 10 * 3, 200)};
  PreprocessOptions o;
  o.image_size = 20;
  o.min_size = 2;  // the default 14 would stretch the 10 rows to 14
  o.mean = {0.48145466f, 0.4578275f, 0.40821073f};
  const Rgb8 out = ResizeAndPad(in, o);
  ASSERT_EQ(out.width, 20);
  ASSERT_EQ(out.height, 20);
  auto at = [&](int x, int y, int c) { return int{out.data[(y * 20 + x) * 3 + c]}; };
  EXPECT_EQ(at(7, 4, 0), 122);  // int(0.48145466 * 255)
  EXPECT_EQ(at(7, 4, 1), 116);
  EXPECT_EQ(at(7, 4, 2), 104);
  EXPECT_EQ(at(7, 5, 0), 200);
  EXPECT_EQ(at(7, 14, 2), 200);
  EXPECT_EQ(at(7, 15, 0), 122);
}

TEST(PreprocessOptions, ValidateRejectsBadOptions) {
  EXPECT_TRUE(PreprocessOptions{}.Validate().ok());
  auto bad = [](auto edit) {
    PreprocessOptions o;
    edit(o);
    const Status st = o.Validate();
    EXPECT_EQ(st.code(), StatusCode::kInvalidArgument) << st.ToString();
    std::vector<float> out(3 * 4 * 4);
    EXPECT_FALSE(Preprocess(Rgb8{4, 4, std::vector<uint8_t>(48)}, o, out.data()).ok());
    EXPECT_TRUE(ResizeAndPad(Rgb8{4, 4, std::vector<uint8_t>(48)}, o).data.empty());
  };
  bad([](PreprocessOptions& o) { o.mode = "clip"; });
  bad([](PreprocessOptions& o) { o.mode = ""; });
  bad([](PreprocessOptions& o) { o.image_size = 0; });
  bad([](PreprocessOptions& o) { o.image_size = -384; });
  bad([](PreprocessOptions& o) { o.min_size = 0; });
  bad([](PreprocessOptions& o) { o.min_size = 385; });
  bad([](PreprocessOptions& o) { o.std[1] = 0.0f; });
  bad([](PreprocessOptions& o) { o.mean[2] = NAN; });
  bad([](PreprocessOptions& o) { o.std[0] = INFINITY; });
}

TEST(Preprocess, RejectsBadImages) {
  PreprocessOptions o;
  o.image_size = 8;
  o.min_size = 2;
  std::vector<float> out(3 * 8 * 8);
  EXPECT_EQ(Preprocess(Rgb8{}, o, out.data()).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(Preprocess(Rgb8{0, 5, {}}, o, out.data()).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(Preprocess(Rgb8{2, 2, std::vector<uint8_t>(11)}, o, out.data()).code(),
            StatusCode::kInvalidArgument);
  EXPECT_TRUE(Preprocess(Rgb8{2, 2, std::vector<uint8_t>(12)}, o, out.data()).ok());
}

TEST(RgbFromDecoded, ConvertsGreyBgrBgraAndRois) {
  cv::Mat bgr(2, 3, CV_8UC3);
  for (int i = 0; i < 18; ++i) bgr.data[i] = static_cast<uint8_t>(i);
  Result<Rgb8> rgb = RgbFromDecoded(bgr);
  ASSERT_TRUE(rgb.ok());
  EXPECT_EQ(rgb->width, 3);
  EXPECT_EQ(rgb->height, 2);
  EXPECT_EQ(rgb->data[0], 2);
  EXPECT_EQ(rgb->data[2], 0);
  EXPECT_EQ(rgb->data[17], 15);

  cv::Mat grey(1, 2, CV_8UC1);
  grey.at<uint8_t>(0, 0) = 7;
  grey.at<uint8_t>(0, 1) = 9;
  EXPECT_EQ(RgbFromDecoded(grey)->data, (std::vector<uint8_t>{7, 7, 7, 9, 9, 9}));

  cv::Mat bgra(1, 1, CV_8UC4, cv::Scalar(1, 2, 3, 0));  // alpha dropped, not composited
  EXPECT_EQ(RgbFromDecoded(bgra)->data, (std::vector<uint8_t>{3, 2, 1}));

  // A strided ROI: column 1 of the 2x3 BGR image.
  Result<Rgb8> roi = RgbFromDecoded(bgr(cv::Rect(1, 0, 1, 2)));
  ASSERT_TRUE(roi.ok());
  EXPECT_EQ(roi->data, (std::vector<uint8_t>{5, 4, 3, 14, 13, 12}));

  EXPECT_EQ(RgbFromDecoded(cv::Mat()).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(RgbFromDecoded(cv::Mat(2, 2, CV_16UC3)).status().code(), StatusCode::kInvalidData);
  EXPECT_EQ(RgbFromDecoded(cv::Mat(2, 2, CV_8UC2)).status().code(), StatusCode::kInvalidData);
}

}  // namespace
}  // namespace lastcot::encode
