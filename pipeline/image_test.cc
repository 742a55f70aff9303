#include "pipeline/image.h"

#include <gtest/gtest.h>

#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "pipeline/files.h"

namespace lastcot {
namespace {

TEST(DecodeImage, OnlyPngJpegTiffReachOpenCv) {
  cv::Mat m(4, 5, CV_8UC3, cv::Scalar(10, 20, 30));
  for (const char* ext : {".png", ".jpg", ".tiff"}) {
    std::vector<uchar> buf;
    ASSERT_TRUE(cv::imencode(ext, m, buf));
    auto img = DecodeImage(std::string_view(reinterpret_cast<const char*>(buf.data()), buf.size()),
                           cv::IMREAD_COLOR);
    ASSERT_TRUE(img.ok()) << ext << ": " << img.status().ToString();
    EXPECT_EQ(img->cols, 5);
  }
  // fuzz_image found it: not a JPEG (FF D8 00) but "DICM" at byte 128, which made imdecode pick
  // Debian's GDCM decoder, whose assertion aborted the process. Now an error.
  const std::string dicm =
      ReadFileToString(std::string(LASTCOT_SOURCE_DIR) + "/fuzz/regressions/fuzz_image/gdcm_dicm_abort")
          .value();
  auto r = DecodeImage(dicm, cv::IMREAD_COLOR);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("not a PNG, JPEG or TIFF"), std::string::npos);
  EXPECT_FALSE(DecodeImage("BM\x10\x00", cv::IMREAD_COLOR).ok());  // BMP: not a format we read
}

}  // namespace
}  // namespace lastcot
