#include "formats/hdf5/hdf5_access.h"

#include <gtest/gtest.h>
#include <hdf5.h>
#include <unistd.h>

#include <cstring>
#include <opencv2/imgcodecs.hpp>
#include <filesystem>
#include <mutex>
#include <string>
#include <vector>

namespace lastcot::hdf5 {
namespace {

namespace fs = std::filesystem;

fs::path TempDir() {
  fs::path d = fs::temp_directory_path() /
               ("lastcot_hdf5_access_test_" + std::to_string(getpid()) + "_" +
                ::testing::UnitTest::GetInstance()->current_test_info()->name());
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

// The pool is process-wide and other tests of this binary may have left blocks in it: the tests
// assert only on blocks they freed themselves.

TEST(ReadBufferPool, RecyclesAFreedLargeBufferForTheNextThatFits) {
  if (!ReadBufferPoolEnabled()) GTEST_SKIP() << "no read buffer pool in AddressSanitizer builds";
  constexpr size_t kMiB = size_t{1} << 20;
  void* a = AllocateReadBuffer(15 * kMiB);
  std::memset(a, 0xAB, 15 * kMiB);  // faulted in once
  const size_t before = PooledReadBufferBytes();
  FreeReadBuffer(a);
  EXPECT_EQ(PooledReadBufferBytes(), before + 16 * kMiB);  // rounded up to 2 MiB pages
  // The next buffer of (about) that size is the same memory, not a fresh mapping.
  void* b = AllocateReadBuffer(15 * kMiB - 100);
  EXPECT_EQ(b, a);
  EXPECT_EQ(PooledReadBufferBytes(), before);
  FreeReadBuffer(b);
}

TEST(ReadBufferPool, NeitherTooSmallNorMoreThanTwiceTheSizeIsTaken) {
  if (!ReadBufferPoolEnabled()) GTEST_SKIP() << "no read buffer pool in AddressSanitizer builds";
  constexpr size_t kMiB = size_t{1} << 20;
  void* big = AllocateReadBuffer(40 * kMiB);
  FreeReadBuffer(big);
  // 40 MiB is more than twice 8 MiB: a fresh block, the big one stays pooled.
  void* small = AllocateReadBuffer(8 * kMiB);
  EXPECT_NE(small, big);
  // Larger than the pooled block: fresh.
  void* larger = AllocateReadBuffer(41 * kMiB);
  EXPECT_NE(larger, big);
  // Exactly half still fits (2 x 20 MiB = 40 MiB).
  void* half = AllocateReadBuffer(20 * kMiB);
  EXPECT_EQ(half, big);
  FreeReadBuffer(small);
  FreeReadBuffer(larger);
  FreeReadBuffer(half);
}

TEST(ReadBufferPool, SmallBuffersBypassThePool) {
  const size_t before = PooledReadBufferBytes();
  void* p = AllocateReadBuffer(1000);
  FreeReadBuffer(p);
  void* z = AllocateReadBuffer(0);  // a valid, freeable pointer
  EXPECT_NE(z, nullptr);
  FreeReadBuffer(z);
  EXPECT_EQ(PooledReadBufferBytes(), before);
}

TEST(ReadBufferPool, StaysWithinItsBounds) {
  constexpr size_t kMiB = size_t{1} << 20;
  std::vector<void*> held;
  for (int i = 0; i < 12; ++i) held.push_back(AllocateReadBuffer(30 * kMiB));
  for (void* p : held) FreeReadBuffer(p);
  EXPECT_LE(PooledReadBufferBytes(), kReadBufferPoolBytes);
  // 12 blocks of 32 MiB (30 rounded up) are 384 MiB: the pool keeps 8.
  // A block larger than the whole pool is never kept.
  const size_t before = PooledReadBufferBytes();
  void* huge = AllocateReadBuffer(kReadBufferPoolBytes + kMiB);
  FreeReadBuffer(huge);
  EXPECT_EQ(PooledReadBufferBytes(), before);
}

// The stored pixel (t, y, x, c) of image dataset `which`.
uint8_t Pixel(int which, hsize_t t, hsize_t y, hsize_t x, hsize_t c) {
  return static_cast<uint8_t>(which * 101 + t * 7 + y * 13 + x * 3 + c * 59);
}

enum class Layout { kContiguous, kChunked, kGzip };

// An image dataset (T, H, W, 3) uint8 under `name`, with chunks of `chunk_steps` steps (chunked
// and gzip layouts), and an independent expected copy of its pixels.
std::vector<uint8_t> WriteImages(hid_t file, const std::string& name, int which, Layout layout,
                                 hsize_t steps, hsize_t h, hsize_t w, hsize_t chunk_steps) {
  const hsize_t dims[4] = {steps, h, w, 3};
  std::vector<uint8_t> px(steps * h * w * 3);
  size_t i = 0;
  for (hsize_t t = 0; t < steps; ++t)
    for (hsize_t y = 0; y < h; ++y)
      for (hsize_t x = 0; x < w; ++x)
        for (hsize_t c = 0; c < 3; ++c) px[i++] = Pixel(which, t, y, x, c);
  hid_t space = H5Screate_simple(4, dims, nullptr);
  hid_t dcpl = H5Pcreate(H5P_DATASET_CREATE);
  if (layout != Layout::kContiguous) {
    const hsize_t chunk[4] = {chunk_steps, h, w, 3};
    H5Pset_chunk(dcpl, 4, chunk);
    if (layout == Layout::kGzip) H5Pset_deflate(dcpl, 4);
  }
  hid_t ds = H5Dcreate2(file, name.c_str(), H5T_STD_U8LE, space, H5P_DEFAULT, dcpl, H5P_DEFAULT);
  EXPECT_GE(ds, 0);
  EXPECT_GE(H5Dwrite(ds, H5T_NATIVE_UINT8, H5S_ALL, H5S_ALL, H5P_DEFAULT, px.data()), 0);
  H5Dclose(ds);
  H5Pclose(dcpl);
  H5Sclose(space);
  return px;
}

// Whole and partial reads of contiguous, chunked and gzip datasets whose chunks (7 steps) do not
// align with the step ranges read, one after another so that each read lands in a buffer the
// previous one freed (a larger one, for the partial reads): every byte must be the dataset's.
TEST(ReadImages, EveryLayoutAndStepRangeIntoRecycledBuffers) {
  const fs::path dir = TempDir();
  const std::string path = (dir / "images.h5").string();
  // 96 x 96 x 3 x 200 steps = 5.5 MB: above the pool's 4 MiB threshold.
  constexpr hsize_t kSteps = 200, kH = 96, kW = 96, kChunk = 7;
  const size_t frame = kH * kW * 3;
  std::vector<std::vector<uint8_t>> expected;
  const std::vector<std::string> names = {"contiguous", "chunked", "gzip"};
  {
    hid_t f = H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
    ASSERT_GE(f, 0);
    expected.push_back(WriteImages(f, names[0], 0, Layout::kContiguous, kSteps, kH, kW, kChunk));
    expected.push_back(WriteImages(f, names[1], 1, Layout::kChunked, kSteps, kH, kW, kChunk));
    expected.push_back(WriteImages(f, names[2], 2, Layout::kGzip, kSteps, kH, kW, kChunk));
    H5Fclose(f);
  }
  std::lock_guard<std::mutex> lock(Hdf5Mutex());
  Result<H5::H5File> file = OpenFile(path);
  ASSERT_TRUE(file.ok()) << file.status().ToString();
  const H5::Group root = file->openGroup("/");
  struct Range {
    int64_t first, count;
  };
  // Whole, then ranges that start and end inside chunks, span several, or are one step.
  const std::vector<Range> ranges = {{0, -1}, {5, 32}, {3, 190}, {199, 1}, {100, 100}, {0, 150}};
  for (int round = 0; round < 2; ++round) {
    for (size_t d = 0; d < names.size(); ++d) {
      for (const Range& r : ranges) {
        Result<Images> im = ReadImages(root, names[d], r.first, r.count);
        ASSERT_TRUE(im.ok()) << im.status().ToString();
        const int64_t count = r.count < 0 ? static_cast<int64_t>(kSteps) - r.first : r.count;
        ASSERT_EQ(im->dims, (std::vector<hsize_t>{static_cast<hsize_t>(count), kH, kW, 3}));
        ASSERT_EQ(im->pixels.size(), count * frame);
        const uint8_t* want = expected[d].data() + r.first * frame;
        EXPECT_EQ(std::memcmp(im->pixels.data(), want, count * frame), 0)
            << names[d] << " steps [" << r.first << ", " << r.first + count << ")";
      }
    }
  }
  fs::remove_all(dir);
}

// Numeric datasets whose file type differs from the double they are read as (HDF5's conversion
// path: float32, big-endian int16, uint8) and the no-conversion float64 read give the same values.
TEST(ReadNumeric, ConvertedAndUnconvertedFileTypes) {
  const fs::path dir = TempDir();
  const std::string path = (dir / "numbers.h5").string();
  const hsize_t dims[2] = {50, 3};
  std::vector<double> values(150);
  for (size_t i = 0; i < values.size(); ++i) values[i] = static_cast<double>(i % 97) - 20.0;
  const std::vector<std::pair<std::string, hid_t>> types = {
      {"f64", H5T_IEEE_F64LE}, {"f32", H5T_IEEE_F32LE}, {"i16be", H5T_STD_I16BE}};
  {
    hid_t f = H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
    ASSERT_GE(f, 0);
    hid_t space = H5Screate_simple(2, dims, nullptr);
    for (const auto& [name, type] : types) {
      hid_t ds = H5Dcreate2(f, name.c_str(), type, space, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
      ASSERT_GE(H5Dwrite(ds, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, values.data()), 0);
      H5Dclose(ds);
    }
    H5Sclose(space);
    H5Fclose(f);
  }
  std::lock_guard<std::mutex> lock(Hdf5Mutex());
  Result<H5::H5File> file = OpenFile(path);
  ASSERT_TRUE(file.ok()) << file.status().ToString();
  const H5::Group root = file->openGroup("/");
  for (const auto& [name, type] : types) {
    Result<Array> a = ReadNumeric(root, name);
    ASSERT_TRUE(a.ok()) << a.status().ToString();
    EXPECT_EQ(a->dims, (std::vector<hsize_t>{50, 3})) << name;
    EXPECT_EQ(a->values, values) << name;
  }
  fs::remove_all(dir);
}

// EncodePng against a per-pixel computation of the same frame: every flip, 1, 3 and 4 channels,
// RGB and BGR sources; decoded losslessly (OpenCV hands back B, G, R[, A]).
TEST(EncodePng, FlipsAndChannelOrderPixelForPixel) {
  constexpr int kH = 5, kW = 7, kSteps = 3;
  for (int c : {1, 3, 4}) {
    Images im;
    im.dims = c == 1 ? std::vector<hsize_t>{kSteps, kH, kW} : std::vector<hsize_t>{kSteps, kH, kW,
                                                                                  hsize_t(c)};
    im.pixels.resize(static_cast<size_t>(kSteps) * kH * kW * c);
    for (size_t i = 0; i < im.pixels.size(); ++i) im.pixels[i] = static_cast<uint8_t>(i * 37 + 11);
    const PixelBuffer before = im.pixels;
    for (int flips = 0; flips < 4; ++flips) {
      const bool flip_x = flips & 1, flip_y = flips & 2;
      for (bool bgr : {false, true}) {
        const int64_t t = 1;
        Result<std::string> png = EncodePng(im, t, flip_x, flip_y, bgr);
        ASSERT_TRUE(png.ok()) << png.status().ToString();
        const cv::Mat got = cv::imdecode(
            cv::Mat(1, static_cast<int>(png->size()), CV_8U, png->data()), cv::IMREAD_UNCHANGED);
        ASSERT_EQ(got.rows, kH);
        ASSERT_EQ(got.cols, kW);
        ASSERT_EQ(got.channels(), c);
        for (int y = 0; y < kH; ++y) {
          for (int x = 0; x < kW; ++x) {
            const int sy = flip_y ? kH - 1 - y : y, sx = flip_x ? kW - 1 - x : x;
            const uint8_t* p = im.pixels.data() + ((t * kH + sy) * kW + sx) * c;
            const uint8_t* q = got.ptr<uint8_t>(y) + x * c;
            for (int k = 0; k < c; ++k) {
              // Stored channel k lands at BGR position k for a BGR source; RGB's R and B swap.
              const int want = (c >= 3 && !bgr && k < 3) ? 2 - k : k;
              ASSERT_EQ(q[want], p[k]) << "c=" << c << " flip_x=" << flip_x << " flip_y="
                                       << flip_y << " bgr=" << bgr << " (" << x << ", " << y
                                       << ") channel " << k;
            }
          }
        }
      }
    }
    EXPECT_TRUE(im.pixels == before) << "the source frame was modified";
  }
}

}  // namespace
}  // namespace lastcot::hdf5
