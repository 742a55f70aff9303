// Image decoding and encoding shared by readers and stages: OpenCV's codecs (libpng,
// libjpeg-turbo, libtiff) behind a Result, so a corrupt image is an error with a message, never
// an exception or an empty matrix passed on.
//
//   LASTCOT_ASSIGN_OR_RETURN(cv::Mat bgr, DecodeImage(ep.cameras[0].rgb[t], cv::IMREAD_COLOR));
//   LASTCOT_ASSIGN_OR_RETURN(std::string png, EncodeImage(".png", bgr, {cv::IMWRITE_PNG_COMPRESSION, 3}));
//
// The codecs live in a module (liblastcot_codecs.so, image_codecs.cc) opened on the first call:
// Debian's libopencv-imgcodecs links GDAL and GDCM, ~130 shared libraries that cost every process
// that links it ~0.15-0.25 s of start-up, though lastcot only ever decodes PNG, JPEG and TIFF. So
// `lastcot-<stage> --help` and a stage that is up to date never load them. Only this file may
// call cv::imdecode / cv::imencode (code that does links the codecs back into the executable).
// The module is found at the path this build put it (LASTCOT_CODECS_MODULE at compile time), or
// where the environment variable LASTCOT_CODECS_MODULE says.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include <opencv2/core/mat.hpp>
#include <opencv2/imgcodecs.hpp>

#include "pipeline/status.h"

namespace lastcot {

// `flags` as for cv::imdecode (IMREAD_COLOR gives 8-bit BGR, IMREAD_UNCHANGED keeps depth and
// channels). Errors: empty input, a decoder exception, or nothing decoded (DataLoss).
Result<cv::Mat> DecodeImage(std::string_view bytes, int flags);

// cv::imencode(ext, img, params) into bytes, e.g. ext ".png" or ".jpg".
Result<std::string> EncodeImage(const std::string& ext, const cv::Mat& img,
                                const std::vector<int>& params = {});

// Encoding ("png" / "jpeg") and size from the header of encoded colour bytes, without decoding;
// also requires the format's trailer (PNG IEND, JPEG EOI), which catches truncated copies.
struct EncodedImageInfo {
  std::string encoding;
  int32_t width = 0;
  int32_t height = 0;
};
Result<EncodedImageInfo> InspectEncodedImage(const std::string& bytes);

}  // namespace lastcot
