// Image decoding shared by readers and stages: OpenCV's decoders (libpng, libjpeg-turbo,
// libtiff) behind a Result, so a corrupt image is an error with a message, never an exception
// or an empty matrix passed on.
//
//   LASTCOT_ASSIGN_OR_RETURN(cv::Mat bgr, DecodeImage(ep.cameras[0].rgb[t], cv::IMREAD_COLOR));
#pragma once

#include <cstdint>
#include <string>
#include <string_view>

#include <opencv2/core/mat.hpp>
#include <opencv2/imgcodecs.hpp>

#include "pipeline/status.h"

namespace lastcot {

// `flags` as for cv::imdecode (IMREAD_COLOR gives 8-bit BGR, IMREAD_UNCHANGED keeps depth and
// channels). Errors: empty input, a decoder exception, or nothing decoded (DataLoss).
Result<cv::Mat> DecodeImage(std::string_view bytes, int flags);

// Encoding ("png" / "jpeg") and size from the header of encoded colour bytes, without decoding;
// also requires the format's trailer (PNG IEND, JPEG EOI), which catches truncated copies.
struct EncodedImageInfo {
  std::string encoding;
  int32_t width = 0;
  int32_t height = 0;
};
Result<EncodedImageInfo> InspectEncodedImage(const std::string& bytes);

}  // namespace lastcot
