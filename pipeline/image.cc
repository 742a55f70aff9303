#include "pipeline/image.h"

#include <dlfcn.h>

#include <cstdlib>
#include <string>

namespace lastcot {
namespace {

// liblastcot_codecs.so (image_codecs.cc), opened once, on first use.
struct Codecs {
  int (*decode)(const void*, size_t, int, cv::Mat*, std::string*) = nullptr;
  int (*encode)(const char*, const cv::Mat*, const std::vector<int>*, std::vector<uchar>*,
                std::string*) = nullptr;
  std::string error;  // why they could not be loaded
};

const Codecs& LoadCodecs() {
  static const Codecs codecs = [] {
    Codecs c;
    const char* env = std::getenv("LASTCOT_CODECS_MODULE");
    const std::string path = env != nullptr && *env != '\0' ? env : LASTCOT_CODECS_MODULE;
    // RTLD_LOCAL: OpenCV's codecs and what they pull in stay out of the global symbol scope.
    void* h = ::dlopen(path.c_str(), RTLD_NOW | RTLD_LOCAL);
    if (h == nullptr) {
      const char* why = ::dlerror();
      c.error = "cannot load the image codecs module " + path + ": " + (why ? why : "?") +
                " (set LASTCOT_CODECS_MODULE to liblastcot_codecs.so of this build)";
      return c;
    }
    c.decode = reinterpret_cast<decltype(c.decode)>(::dlsym(h, "lastcot_codecs_decode"));
    c.encode = reinterpret_cast<decltype(c.encode)>(::dlsym(h, "lastcot_codecs_encode"));
    if (c.decode == nullptr || c.encode == nullptr) {
      c.decode = nullptr;
      c.encode = nullptr;
      c.error = "the image codecs module " + path + " lacks lastcot_codecs_decode/_encode";
    }
    return c;
  }();
  return codecs;
}

}  // namespace

Result<cv::Mat> DecodeImage(std::string_view bytes, int flags) {
  if (bytes.empty()) return DataLoss("image is empty");
  // Only the formats lastcot reads reach imdecode: it picks a decoder by signature among all
  // OpenCV was built with, and Debian's DICOM one (GDCM) aborts the process on a malformed file
  // (found by fuzz_image: a non-JPEG buffer with "DICM" at byte 128).
  const bool png = bytes.substr(0, 8) == std::string_view("\x89PNG\r\n\x1a\n", 8);
  const bool jpeg = bytes.substr(0, 3) == std::string_view("\xff\xd8\xff", 3);
  const bool tiff = bytes.substr(0, 4) == std::string_view("II*\0", 4) ||
                    bytes.substr(0, 4) == std::string_view("MM\0*", 4);
  if (!png && !jpeg && !tiff) return DataLoss("image is not a PNG, JPEG or TIFF (no signature)");
  const Codecs& codecs = LoadCodecs();
  if (codecs.decode == nullptr) return Internal(codecs.error);
  cv::Mat img;
  std::string error;
  if (codecs.decode(bytes.data(), bytes.size(), flags, &img, &error) != 0) {
    return DataLoss("image decode failed: " + error);
  }
  if (img.empty()) return DataLoss("image decode failed (not a readable PNG/JPEG/TIFF)");
  return img;
}

Result<std::string> EncodeImage(const std::string& ext, const cv::Mat& img,
                                const std::vector<int>& params) {
  const Codecs& codecs = LoadCodecs();
  if (codecs.encode == nullptr) return Internal(codecs.error);
  std::vector<uchar> out;
  std::string error;
  if (codecs.encode(ext.c_str(), &img, &params, &out, &error) != 0) {
    return Internal(ext + " encoding failed: " + error);
  }
  return std::string(out.begin(), out.end());
}

namespace {

uint32_t Be16(const std::string& s, size_t at) {
  return (static_cast<uint8_t>(s[at]) << 8) | static_cast<uint8_t>(s[at + 1]);
}
uint32_t Be32(const std::string& s, size_t at) {
  return (Be16(s, at) << 16) | Be16(s, at + 2);
}

Result<EncodedImageInfo> InspectPng(const std::string& png) {
  static const char kIend[] = "\0\0\0\0IEND\xae\x42\x60\x82";
  if (png.size() < 33 + 12 || png.compare(12, 4, "IHDR") != 0) {
    return DataLoss("PNG is truncated or has no IHDR");
  }
  const uint32_t w = Be32(png, 16), h = Be32(png, 20);
  if (w == 0 || h == 0 || w > 0x7fffffff || h > 0x7fffffff) return DataLoss("bad PNG header");
  if (png.compare(png.size() - 12, 12, kIend, 12) != 0) {
    return DataLoss("PNG is truncated (no IEND)");
  }
  return EncodedImageInfo{"png", static_cast<int32_t>(w), static_cast<int32_t>(h)};
}

Result<EncodedImageInfo> InspectJpeg(const std::string& jpg) {
  // The trailer: EOI, allowing NUL padding some writers add.
  size_t end = jpg.size();
  while (end > 2 && jpg[end - 1] == '\0') --end;
  if (end < 4 || static_cast<uint8_t>(jpg[end - 2]) != 0xFF ||
      static_cast<uint8_t>(jpg[end - 1]) != 0xD9) {
    return DataLoss("JPEG is truncated (no EOI marker)");
  }
  size_t at = 2;
  while (at + 4 <= jpg.size()) {
    if (static_cast<uint8_t>(jpg[at]) != 0xFF) return DataLoss("JPEG: bad marker structure");
    uint8_t marker = static_cast<uint8_t>(jpg[at + 1]);
    if (marker == 0xFF) {  // fill byte
      ++at;
      continue;
    }
    if (marker == 0xD8 || marker == 0x01 || (marker >= 0xD0 && marker <= 0xD7)) {
      at += 2;
      continue;
    }
    if (marker == 0xD9 || marker == 0xDA) break;  // EOI / start of scan before any frame header
    const uint32_t len = Be16(jpg, at + 2);
    if (len < 2 || at + 2 + len > jpg.size()) return DataLoss("JPEG: truncated segment");
    const bool sof = (marker >= 0xC0 && marker <= 0xCF) && marker != 0xC4 && marker != 0xC8 &&
                     marker != 0xCC;
    if (sof) {
      if (len < 7) return DataLoss("JPEG: short frame header");
      const uint32_t h = Be16(jpg, at + 5), w = Be16(jpg, at + 7);
      if (w == 0 || h == 0) return DataLoss("JPEG: zero image size in the frame header");
      return EncodedImageInfo{"jpeg", static_cast<int32_t>(w), static_cast<int32_t>(h)};
    }
    at += 2 + len;
  }
  return DataLoss("JPEG: no frame header (SOF) before the image data");
}

}  // namespace

Result<EncodedImageInfo> InspectEncodedImage(const std::string& bytes) {
  if (bytes.size() >= 8 && bytes.compare(0, 8, "\x89PNG\r\n\x1a\n", 8) == 0) {
    return InspectPng(bytes);
  }
  if (bytes.size() >= 3 && static_cast<uint8_t>(bytes[0]) == 0xFF &&
      static_cast<uint8_t>(bytes[1]) == 0xD8 && static_cast<uint8_t>(bytes[2]) == 0xFF) {
    return InspectJpeg(bytes);
  }
  if (bytes.empty()) return DataLoss("empty file");
  return InvalidData("not a PNG or JPEG file (colour is kept as the source's PNG/JPEG bytes)");
}

}  // namespace lastcot
