#include "pipeline/image.h"

#include <string>

namespace lastcot {

Result<cv::Mat> DecodeImage(std::string_view bytes, int flags) {
  if (bytes.empty()) return DataLoss("image is empty");
  cv::Mat img;
  try {
    // imdecode only reads the buffer; the const_cast is for cv::Mat's constructor.
    img = cv::imdecode(
        cv::Mat(1, static_cast<int>(bytes.size()), CV_8UC1, const_cast<char*>(bytes.data())),
        flags);
  } catch (const cv::Exception& e) {
    return DataLoss(std::string("image decode failed: ") + e.what());
  }
  if (img.empty()) return DataLoss("image decode failed (not a readable PNG/JPEG/TIFF)");
  return img;
}

}  // namespace lastcot
