#include "formats/rgbd/pcl_grabber_reader.h"

#include <tinyxml2.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <memory>
#include <opencv2/imgcodecs.hpp>
#include <utility>

#include "pipeline/files.h"
#include "pipeline/image.h"
#include "pipeline/json_util.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;

std::string Lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's days_from_civil).
int64_t DaysFromCivil(int64_t y, int64_t m, int64_t d) {
  y -= m <= 2;
  const int64_t era = (y >= 0 ? y : y - 399) / 400;
  const int64_t yoe = y - era * 400;
  const int64_t doy = (153 * (m + (m > 2 ? -3 : 9)) + 2) / 5 + d - 1;
  const int64_t doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
  return era * 146097 + doe - 719468;
}

struct FrameFiles {
  std::string stamp;   // the ISO part of the name
  double t = 0;
  std::string depth;   // relative to the episode folder
  std::string rgb;     // "" when the folder has no colour
  std::string xml;     // relative; may not exist
};

struct Plan {
  std::vector<FrameFiles> frames;  // in time order, every file the frame needs present
  int64_t missing_dropped = 0;     // frames left out (missing_frames: drop)
};

// "frame_<stamp>_<kind>.<ext>" -> (stamp, kind, ext); false when the name is not of that form.
bool SplitFrameName(const std::string& name, std::string* stamp, std::string* kind,
                    std::string* ext) {
  if (name.rfind("frame_", 0) != 0) return false;
  const size_t dot = name.rfind('.');
  if (dot == std::string::npos) return false;
  const std::string stem = name.substr(0, dot);
  const size_t us = stem.rfind('_');
  if (us == std::string::npos || us < 6) return false;
  *stamp = stem.substr(6, us - 6);
  *kind = stem.substr(us + 1);
  *ext = Lower(name.substr(dot));
  return true;
}

bool IsTiff(const std::string& bytes) {
  return bytes.size() >= 4 && (bytes.compare(0, 4, "II*\0", 4) == 0 ||
                               bytes.compare(0, 4, "MM\0*", 4) == 0);
}

fs::path ImageDir(const fs::path& dir) { return rgbd::IsDir(dir / "tiff") ? dir / "tiff" : dir; }
fs::path XmlDir(const fs::path& dir) { return rgbd::IsDir(dir / "xml") ? dir / "xml" : dir; }

bool IsPclFolder(const fs::path& dir) {
  const fs::path images = ImageDir(dir);
  std::error_code ec;
  for (fs::directory_iterator it(images, ec), end; !ec && it != end; it.increment(ec)) {
    std::string stamp, kind, ext;
    if (SplitFrameName(it->path().filename().string(), &stamp, &kind, &ext) && kind == "depth" &&
        (ext == ".tiff" || ext == ".tif" || ext == ".png")) {
      return true;
    }
  }
  return false;
}

// A frame is its depth image, its colour image when the folder has colour, and its XML when the
// options do not override both of its values (need_xml). A frame lacking one of them (a partial
// copy) is an error naming the frame and the file, or is left out (drop).
Result<Plan> MakePlan(const fs::path& dir, bool need_xml, bool drop) {
  const fs::path images = ImageDir(dir), xmls = XmlDir(dir);
  const std::string image_prefix = images == dir ? "" : "tiff/";
  const std::string xml_prefix = xmls == dir ? "" : "xml/";
  LASTCOT_ASSIGN_OR_RETURN(std::vector<fs::path> files, rgbd::FilesIn(images));
  std::map<std::string, std::string> depth, rgb;  // stamp -> relative name
  for (const fs::path& p : files) {
    const std::string name = p.filename().string();
    std::string stamp, kind, ext;
    if (!SplitFrameName(name, &stamp, &kind, &ext)) continue;
    std::map<std::string, std::string>* into = nullptr;
    if (kind == "depth" && (ext == ".tiff" || ext == ".tif" || ext == ".png")) into = &depth;
    if (kind == "rgb" &&
        (ext == ".tiff" || ext == ".tif" || ext == ".png" || ext == ".jpg" || ext == ".jpeg")) {
      into = &rgb;
    }
    if (into == nullptr) continue;
    const std::string rel = image_prefix + name;
    if (!ParsePclIsoTime(stamp)) {
      return InvalidData(rel + ": the time in the name is not YYYYMMDDTHHMMSS[.ffffff]");
    }
    auto [it, fresh] = into->emplace(stamp, rel);
    if (!fresh) return InvalidData(it->second + " and " + rel + " are the same frame");
  }
  if (depth.empty()) {
    return NotFound(image_prefix + ": no frame_<time>_depth.tiff files");
  }
  // Every frame any file names, in time order.
  std::vector<FrameFiles> listed;
  std::map<std::string, std::string> all = depth;
  all.insert(rgb.begin(), rgb.end());
  const std::string rgb_ext =
      rgb.empty() ? ".tiff" : fs::path(rgb.begin()->second).extension().string();
  for (const auto& [stamp, any] : all) {
    FrameFiles f;
    f.stamp = stamp;
    f.t = *ParsePclIsoTime(stamp);
    auto d = depth.find(stamp);
    f.depth = d != depth.end() ? d->second : image_prefix + "frame_" + stamp + "_depth.tiff";
    if (!rgb.empty()) {
      auto c = rgb.find(stamp);
      f.rgb = c != rgb.end() ? c->second : image_prefix + "frame_" + stamp + "_rgb" + rgb_ext;
    }
    f.xml = xml_prefix + "frame_" + stamp + ".xml";
    listed.push_back(std::move(f));
  }
  std::stable_sort(listed.begin(), listed.end(),
                   [](const FrameFiles& a, const FrameFiles& b) { return a.t < b.t; });
  Plan plan;
  std::optional<rgbd::ListedFile> first;
  int64_t first_step = 0, missing = 0;
  for (size_t i = 0; i < listed.size(); ++i) {
    const FrameFiles& f = listed[i];
    std::optional<std::string> absent;
    if (depth.count(f.stamp) == 0) {
      absent = f.depth;
    } else if (!f.rgb.empty() && rgb.count(f.stamp) == 0) {
      absent = f.rgb;
    } else if (need_xml && !rgbd::IsFile(dir / f.xml)) {
      absent = f.xml;
    }
    if (!absent) {
      plan.frames.push_back(f);
    } else if (missing++ == 0) {
      first = rgbd::ListedFile{"frame " + f.stamp, 0, *absent};
      first_step = static_cast<int64_t>(i);
    }
  }
  if (missing == 0) return plan;
  Status st = rgbd::MissingFramesError(dir, first_step, *first, missing,
                                       static_cast<int64_t>(listed.size()));
  if (!drop) return st;
  if (plan.frames.empty()) return st.WithContext("no step left (missing_frames: drop)");
  plan.missing_dropped = missing;
  return plan;
}

class PclGrabberReader : public rgbd::FolderReader {
 public:
  explicit PclGrabberReader(PclGrabberOptions options) : options_(std::move(options)) {}

  std::string name() const override { return "pcl_grabber"; }
  nlohmann::json EffectiveOptions() const override { return options_.ToJson(); }

 protected:
  bool IsEpisodeFolder(const fs::path& dir) const override { return IsPclFolder(dir); }
  std::string LayoutDescription() const override {
    return "PCL grabber frames (tiff/frame_<time>_depth.tiff, xml/frame_<time>.xml)";
  }

  const rgbd::CommonOptions& Common() const override { return options_.common; }

  Result<std::vector<std::string>> FilesOf(const fs::path& dir) const override {
    LASTCOT_ASSIGN_OR_RETURN(Plan plan, Planned(dir));
    std::vector<std::string> files;
    for (const FrameFiles& f : plan.frames) {
      files.push_back((dir / f.depth).string());
      if (!f.rgb.empty()) files.push_back((dir / f.rgb).string());
      if (rgbd::IsFile(dir / f.xml)) files.push_back((dir / f.xml).string());
    }
    return files;
  }

  Result<Episode> DecodeFolder(const fs::path& dir, int64_t* missing_dropped) const override {
    LASTCOT_ASSIGN_OR_RETURN(Plan plan, Planned(dir));
    *missing_dropped = plan.missing_dropped;
    const bool need_xml = NeedXml();
    rgbd::FolderFrames frames;
    frames.camera.source_key = "tiff+xml";
    frames.no_pose_hint = "PCL grabber frames carry no camera pose";
    CameraStream& cam = frames.camera;
    for (size_t i = 0; i < plan.frames.size(); ++i) {
      const FrameFiles& f = plan.frames[i];
      Status st = [&]() -> Status {
        // Camera parameters.
        PclCameraXml xml;
        if (rgbd::IsFile(dir / f.xml)) {
          Result<std::string> text = ReadFileToString((dir / f.xml).string());
          if (!text.ok()) return text.status().WithContext(f.xml);
          Result<PclCameraXml> parsed = ParsePclCameraXml(*text);
          if (!parsed.ok()) return parsed.status().WithContext(f.xml);
          xml = *parsed;
        } else if (need_xml) {  // MakePlan found it a moment ago
          return NotFound(f.xml +
                          ": vanished while it was read (it holds the frame's intrinsics "
                          "and depth factor)");
        }
        Mat3 k;
        if (options_.common.intrinsics) {
          k = *options_.common.intrinsics;
        } else {
          if (!xml.has_depth) return InvalidData(f.xml + ": has no <depth> intrinsics");
          k = rgbd::PinholeK(xml.depth_fx, xml.depth_fy, xml.depth_cx, xml.depth_cy);
        }
        double factor = 0;
        if (options_.z_multiplication_factor) {
          factor = *options_.z_multiplication_factor;
        } else if (xml.z_multiplication_factor) {
          factor = *xml.z_multiplication_factor;
        } else {
          return InvalidData(f.xml +
                             ": has no depth.z_multiplication_factor (give "
                             "input.z_multiplication_factor)");
        }

        // Depth.
        Result<std::string> depth_bytes = ReadFileToString((dir / f.depth).string());
        if (!depth_bytes.ok()) return depth_bytes.status().WithContext(f.depth);
        Result<cv::Mat> raw = rgbd::DecodeDepth16(*depth_bytes);
        if (!raw.ok()) return raw.status().WithContext(f.depth);
        LASTCOT_RETURN_IF_ERROR(
            rgbd::SameSize(f.depth, raw->cols, raw->rows, &cam.depth_width, &cam.depth_height));

        // Colour.
        if (!f.rgb.empty()) {
          if (!rgbd::IsFile(dir / f.rgb)) return NotFound(f.rgb + ": vanished while it was read");
          Result<std::string> rgb_bytes = ReadFileToString((dir / f.rgb).string());
          if (!rgb_bytes.ok()) return rgb_bytes.status().WithContext(f.rgb);
          std::string encoded;
          std::string encoding;
          int32_t w = 0, h = 0;
          if (IsTiff(*rgb_bytes)) {
            Result<std::string> png = TiffToPng(*rgb_bytes, &w, &h);
            if (!png.ok()) return png.status().WithContext(f.rgb);
            encoded = std::move(png).value();
            encoding = "png";
          } else {
            Result<rgbd::EncodedImageInfo> info = rgbd::InspectEncodedImage(*rgb_bytes);
            if (!info.ok()) return info.status().WithContext(f.rgb);
            encoded = std::move(rgb_bytes).value();
            encoding = info->encoding;
            w = info->width;
            h = info->height;
          }
          if (cam.rgb_encoding.empty()) cam.rgb_encoding = encoding;
          if (encoding != cam.rgb_encoding) {
            return InvalidData(f.rgb + ": is " + encoding + ", earlier steps are " +
                               cam.rgb_encoding);
          }
          LASTCOT_RETURN_IF_ERROR(rgbd::SameSize(f.rgb, w, h, &cam.width, &cam.height));
          LASTCOT_RETURN_IF_ERROR(rgbd::CheckRegisteredSize(options_.common, w, h, raw->cols,
                                                            raw->rows, f.rgb, f.depth));
          const bool rgb_differs = xml.has_rgb && xml.has_depth &&
                                   (xml.rgb_fx != xml.depth_fx || xml.rgb_fy != xml.depth_fy ||
                                    xml.rgb_cx != xml.depth_cx || xml.rgb_cy != xml.depth_cy);
          if (options_.common.color_from_depth) {
            if (options_.common.color_intrinsics) {
              cam.color_intrinsics.push_back(*options_.common.color_intrinsics);
            } else if (xml.has_rgb) {
              cam.color_intrinsics.push_back(
                  rgbd::PinholeK(xml.rgb_fx, xml.rgb_fy, xml.rgb_cx, xml.rgb_cy));
            } else {
              return InvalidData(f.xml + ": has no <rgb> intrinsics for the unregistered colour; "
                                         "give input.color_intrinsics");
            }
          } else if (rgb_differs) {
            return InvalidData(
                f.xml +
                ": its <rgb> and <depth> intrinsics differ, so colour is not registered to depth, "
                "and the frames have no depth-to-colour transform: give input.color_from_depth");
          }
          cam.rgb.push_back(std::move(encoded));
        }
        cam.depth_m.push_back(rgbd::DepthMultiplied(*raw, factor));
        cam.intrinsics.push_back(k);
        frames.timestamps_s.push_back(f.t);
        return Status::Ok();
      }();
      if (!st.ok()) return st.WithContext("step " + std::to_string(i));
    }
    return rgbd::FinishEpisode(name(), dir, options_.common, std::move(frames));
  }

 private:
  bool NeedXml() const { return !options_.common.intrinsics || !options_.z_multiplication_factor; }
  Result<Plan> Planned(const fs::path& dir) const {
    return MakePlan(dir, NeedXml(), options_.common.drop_missing_frames());
  }

  // Lossless: decoded with OpenCV (BGR order in memory), written as PNG (RGB in the file).
  static Result<std::string> TiffToPng(const std::string& tiff, int32_t* w, int32_t* h) {
    Result<cv::Mat> decoded = DecodeImage(tiff, cv::IMREAD_UNCHANGED);
    if (!decoded.ok()) return decoded.status().WithContext("TIFF");
    const cv::Mat& img = *decoded;
    if ((img.depth() != CV_8U && img.depth() != CV_16U) ||
        (img.channels() != 1 && img.channels() != 3 && img.channels() != 4)) {
      return InvalidData("colour TIFF with " + std::to_string(img.channels()) +
                         " channel(s) of a sample type PNG cannot hold losslessly");
    }
    *w = img.cols;
    *h = img.rows;
    return EncodeImage(".png", img, {cv::IMWRITE_PNG_COMPRESSION, 3});
  }

  PclGrabberOptions options_;
};

Result<double> XmlNumber(const tinyxml2::XMLElement* block, const char* key,
                         const std::string& where) {
  const tinyxml2::XMLElement* e = block->FirstChildElement(key);
  if (e == nullptr) return InvalidData(where + "." + key + ": missing");
  const char* text = e->GetText();
  std::string s = text == nullptr ? "" : text;
  // Trim surrounding whitespace (PCL's writer indents with tabs).
  const size_t b = s.find_first_not_of(" \t\r\n");
  const size_t en = s.find_last_not_of(" \t\r\n");
  s = b == std::string::npos ? "" : s.substr(b, en - b + 1);
  return rgbd::ParseDouble(s, where + "." + key);
}

}  // namespace

std::optional<double> ParsePclIsoTime(const std::string& iso) {
  // YYYYMMDDTHHMMSS[.f+]
  if (iso.size() < 15 || iso[8] != 'T') return std::nullopt;
  auto digits = [&](size_t at, size_t n, int64_t* out) {
    int64_t v = 0;
    for (size_t i = at; i < at + n; ++i) {
      if (iso[i] < '0' || iso[i] > '9') return false;
      v = v * 10 + (iso[i] - '0');
    }
    *out = v;
    return true;
  };
  int64_t y, mo, d, hh, mm, ss;
  if (!digits(0, 4, &y) || !digits(4, 2, &mo) || !digits(6, 2, &d) || !digits(9, 2, &hh) ||
      !digits(11, 2, &mm) || !digits(13, 2, &ss)) {
    return std::nullopt;
  }
  if (mo < 1 || mo > 12 || d < 1 || d > 31 || hh > 23 || mm > 59 || ss > 60) return std::nullopt;
  double frac = 0;
  if (iso.size() > 15) {
    if (iso[15] != '.' || iso.size() == 16 || iso.size() > 16 + 9) return std::nullopt;
    int64_t f;
    if (!digits(16, iso.size() - 16, &f)) return std::nullopt;
    frac = static_cast<double>(f) / std::pow(10.0, static_cast<double>(iso.size() - 16));
  }
  const int64_t secs = DaysFromCivil(y, mo, d) * 86400 + hh * 3600 + mm * 60 + ss;
  return static_cast<double>(secs) + frac;
}

Result<PclCameraXml> ParsePclCameraXml(const std::string& text) {
  tinyxml2::XMLDocument doc;
  if (doc.Parse(text.data(), text.size()) != tinyxml2::XML_SUCCESS) {
    return InvalidData(std::string("not readable XML: ") + doc.ErrorStr());
  }
  PclCameraXml out;
  if (const tinyxml2::XMLElement* d = doc.FirstChildElement("depth")) {
    out.has_depth = true;
    LASTCOT_ASSIGN_OR_RETURN(out.depth_fx, XmlNumber(d, "focal_length_x", "depth"));
    LASTCOT_ASSIGN_OR_RETURN(out.depth_fy, XmlNumber(d, "focal_length_y", "depth"));
    LASTCOT_ASSIGN_OR_RETURN(out.depth_cx, XmlNumber(d, "principal_point_x", "depth"));
    LASTCOT_ASSIGN_OR_RETURN(out.depth_cy, XmlNumber(d, "principal_point_y", "depth"));
    if (d->FirstChildElement("z_multiplication_factor") != nullptr) {
      LASTCOT_ASSIGN_OR_RETURN(double z, XmlNumber(d, "z_multiplication_factor", "depth"));
      if (!(z > 0)) return InvalidData("depth.z_multiplication_factor: must be positive");
      out.z_multiplication_factor = z;
    }
    if (out.depth_fx == 0 || out.depth_fy == 0) {
      return InvalidData("depth: focal length 0");
    }
  }
  if (const tinyxml2::XMLElement* r = doc.FirstChildElement("rgb")) {
    out.has_rgb = true;
    LASTCOT_ASSIGN_OR_RETURN(out.rgb_fx, XmlNumber(r, "focal_length_x", "rgb"));
    LASTCOT_ASSIGN_OR_RETURN(out.rgb_fy, XmlNumber(r, "focal_length_y", "rgb"));
    LASTCOT_ASSIGN_OR_RETURN(out.rgb_cx, XmlNumber(r, "principal_point_x", "rgb"));
    LASTCOT_ASSIGN_OR_RETURN(out.rgb_cy, XmlNumber(r, "principal_point_y", "rgb"));
  }
  return out;
}

Result<PclGrabberOptions> PclGrabberOptions::FromJson(const nlohmann::json& j) {
  const std::string where = "pcl_grabber options";
  std::vector<std::string> known = rgbd::CommonOptions::Keys();
  known.push_back("z_multiplication_factor");
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(j, known, where));
  PclGrabberOptions o;
  LASTCOT_ASSIGN_OR_RETURN(o.common, rgbd::CommonOptions::FromJson(j, where));
  if (j.is_object() && j.contains("z_multiplication_factor") &&
      !j.at("z_multiplication_factor").is_null()) {
    double z = 0;
    LASTCOT_RETURN_IF_ERROR(GetOptional(j, "z_multiplication_factor", &z, where));
    LASTCOT_RETURN_IF_ERROR(rgbd::CheckPositiveFinite(z, where + ".z_multiplication_factor"));
    o.z_multiplication_factor = z;
  }
  return o;
}

nlohmann::json PclGrabberOptions::ToJson() const {
  nlohmann::json j;
  common.AddToJson(&j);
  j["z_multiplication_factor"] =
      z_multiplication_factor ? nlohmann::json(*z_multiplication_factor) : nlohmann::json(nullptr);
  return j;
}

ReaderRegistration PclGrabberReaderRegistration() {
  return ReaderRegistration{
      "pcl_grabber",
      "PCL grabber frames: tiff/frame_<time>_depth.tiff (+ _rgb.tiff), xml/frame_<time>.xml "
      "intrinsics",
      [](const std::string& input) { return rgbd::SniffFolders(input, IsPclFolder); },
      [](const nlohmann::json& options) -> Result<std::unique_ptr<EpisodeReader>> {
        LASTCOT_ASSIGN_OR_RETURN(PclGrabberOptions o, PclGrabberOptions::FromJson(options));
        return std::unique_ptr<EpisodeReader>(new PclGrabberReader(std::move(o)));
      }};
}

}  // namespace lastcot
