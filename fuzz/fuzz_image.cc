// fuzz_image: the image decode path (pipeline/image.h): InspectEncodedImage (lastcot's own
// header/trailer parser) and DecodeImage (OpenCV imdecode behind a Result) with the flags the
// readers and stages use. OpenCV, libpng and libjpeg-turbo are Debian's uninstrumented builds:
// only lastcot's code gives coverage, but crashes and huge allocations inside them still show.
#include <cstdint>
#include <cstdlib>
#include <string>

#include <opencv2/imgcodecs.hpp>

#include "pipeline/image.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string bytes(reinterpret_cast<const char*>(data), size);
  auto info = lastcot::InspectEncodedImage(bytes);
  if (info.ok()) {
    if (info->width <= 0 || info->height <= 0) std::abort();
    if (info->encoding != "png" && info->encoding != "jpeg") std::abort();
  }
  for (int flags : {int{cv::IMREAD_COLOR}, int{cv::IMREAD_UNCHANGED}, int{cv::IMREAD_GRAYSCALE},
                    int{cv::IMREAD_ANYDEPTH | cv::IMREAD_ANYCOLOR}}) {
    auto img = lastcot::DecodeImage(bytes, flags);
    if (img.ok() && img->empty()) std::abort();  // DecodeImage never returns an empty Mat
  }
  return 0;
}
