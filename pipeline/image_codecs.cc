// OpenCV's image codecs behind a C interface, built as the module liblastcot_codecs.so that
// pipeline/image.cc opens on the first image decoded or encoded (see image.h for why).
// Exceptions never cross the module boundary: they become an error message.
#include <opencv2/core/mat.hpp>
#include <opencv2/imgcodecs.hpp>

#include <string>
#include <vector>

extern "C" {

// Decodes `size` bytes with cv::imdecode(flags) into *out (empty when nothing decoded).
// Returns 0, or -1 with *error set when OpenCV threw.
__attribute__((visibility("default"))) int lastcot_codecs_decode(const void* data, size_t size,
                                                                 int flags, cv::Mat* out,
                                                                 std::string* error) {
  try {
    // imdecode only reads the buffer; the const_cast is for cv::Mat's constructor.
    *out = cv::imdecode(cv::Mat(1, static_cast<int>(size), CV_8UC1, const_cast<void*>(data)),
                        flags);
    return 0;
  } catch (const cv::Exception& e) {
    *error = e.what();
    return -1;
  }
}

// Encodes *img with cv::imencode(ext, params) into *out. Returns 0, or -1 with *error set.
__attribute__((visibility("default"))) int lastcot_codecs_encode(const char* ext,
                                                                 const cv::Mat* img,
                                                                 const std::vector<int>* params,
                                                                 std::vector<uchar>* out,
                                                                 std::string* error) {
  try {
    if (cv::imencode(ext, *img, *out, *params)) return 0;
    *error = "cv::imencode returned false";
  } catch (const cv::Exception& e) {
    *error = e.what();
  }
  return -1;
}

}  // extern "C"
