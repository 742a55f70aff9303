// PCL grabber frames reader ("pcl_grabber"): one folder of frames saved by PCL's OpenNI grabber
// tools (the input of pcl::ImageGrabber) = one episode:
//
//   <dir>/tiff/frame_<ISO time>_depth.tiff   16-bit depth, metres = value * z_multiplication_factor
//                                            (0.001 in PCL's XML), 0 = no reading
//   <dir>/tiff/frame_<ISO time>_rgb.tiff     8-bit colour, optional (all frames or none)
//   <dir>/xml/frame_<ISO time>.xml           intrinsics, as PCL's LZF*ImageWriter::writeParameters
//                                            writes them: two top-level elements (not one root)
//                                            <rgb> and <depth>, each with focal_length_x/_y and
//                                            principal_point_x/_y, <depth> also with
//                                            z_multiplication_factor
// (or all of these directly in <dir>). Depth may also be PNG, colour PNG or JPEG.
//
// Input: such a folder or a folder of them. Episode id "pcl_grabber/<folder name>". Frames are in
// timestamp order; timestamps_s from the name, "YYYYMMDDTHHMMSS.ffffff" read as UTC seconds since
// 1970 (as PCL's ImageGrabber does with boost's from_iso_string; the name carries no time zone).
// K per step = the XML's <depth> block [fx 0 cx; 0 fy cy; 0 0 1] (PCL back-projects with
// (u - cx) z / fx, no half-pixel offset). Colour is registered to depth (pcl::ImageGrabber pairs
// pixel (u, v) of both); an XML whose <rgb> intrinsics differ from <depth> means colour that is not
// registered, which needs input.color_from_depth (the XML has no depth-to-colour transform); the
// <rgb> block then gives color_intrinsics.
//
// Colour re-encoding: TIFF is not an image encoding the pipeline keeps (CameraStream holds PNG or
// JPEG bytes), so TIFF colour is decoded with OpenCV and re-encoded losslessly as PNG (same pixels,
// RGB order, 8 or 16 bits as stored); PNG and JPEG colour files are kept as their bytes.
//
// XML parsing uses tinyxml2 (Debian libtinyxml2-dev), which accepts PCL's several top-level
// elements; values must be plain numbers.
//
// Options (unknown keys are an error naming them), besides the shared ones of
// formats/rgbd/rgbd_common.h (dataset, camera, instruction, state, intrinsics, world_from_camera,
// color_from_depth, color_intrinsics, missing_frames):
//   z_multiplication_factor: null (default) = each frame's XML; a number overrides it.
// `intrinsics` overrides the XML's <depth> intrinsics. The XML must exist for each frame unless both
// overrides are given. A frame is every time stamp any image names: one lacking its depth image,
// its colour image (when other frames have colour) or its needed XML fails the episode, naming
// the frame and the file (missing_frames: error), or is left out (missing_frames: drop). PCL
// frames carry no camera pose: `state: timestamp` (1-d time_s) or `world_from_camera` (a static
// camera) is required.
//
// Errors name the episode, step and file:
//   "episode pcl_grabber/desk: step 2: frame 20121214T142256.332395:
//    xml/frame_20121214T142256.332395.xml is not in the folder (...); 1 of the 3 listed steps
//    lack a file (a partial copy?): ..."
#pragma once

#include <nlohmann/json.hpp>
#include <optional>
#include <string>

#include "formats/rgbd/rgbd_common.h"
#include "pipeline/reader.h"
#include "pipeline/status.h"

namespace lastcot {

struct PclGrabberOptions {
  rgbd::CommonOptions common;
  std::optional<double> z_multiplication_factor;  // nullopt = from the XML

  static Result<PclGrabberOptions> FromJson(const nlohmann::json& j);
  nlohmann::json ToJson() const;
};

// "20121214T142255.814212" -> seconds since 1970-01-01 UTC; nullopt when malformed.
std::optional<double> ParsePclIsoTime(const std::string& iso);

// The intrinsics of one PCL XML file.
struct PclCameraXml {
  bool has_depth = false;
  double depth_fx = 0, depth_fy = 0, depth_cx = 0, depth_cy = 0;
  std::optional<double> z_multiplication_factor;
  bool has_rgb = false;
  double rgb_fx = 0, rgb_fy = 0, rgb_cx = 0, rgb_cy = 0;
};
Result<PclCameraXml> ParsePclCameraXml(const std::string& text);

ReaderRegistration PclGrabberReaderRegistration();

}  // namespace lastcot
