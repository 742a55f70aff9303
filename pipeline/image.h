// Image decoding shared by readers and stages: OpenCV's decoders (libpng, libjpeg-turbo,
// libtiff) behind a Result, so a corrupt image is an error with a message, never an exception
// or an empty matrix passed on.
//
//   LASTCOT_ASSIGN_OR_RETURN(cv::Mat bgr, DecodeImage(ep.cameras[0].rgb[t], cv::IMREAD_COLOR));
#pragma once

#include <string_view>

#include <opencv2/core/mat.hpp>
#include <opencv2/imgcodecs.hpp>

#include "pipeline/status.h"

namespace lastcot {

// `flags` as for cv::imdecode (IMREAD_COLOR gives 8-bit BGR, IMREAD_UNCHANGED keeps depth and
// channels). Errors: empty input, a decoder exception, or nothing decoded (DataLoss).
Result<cv::Mat> DecodeImage(std::string_view bytes, int flags);

}  // namespace lastcot
