// Shared parts of the RGB-D folder readers (tum, open3d_rgbd, pcl_grabber): the options every one
// of them takes, the folder-per-episode cursor, image and depth decoding, text-line parsing and
// pose helpers. Each reader is one source file (tum_reader.cc, open3d_reader.cc,
// pcl_grabber_reader.cc) that fills a FolderFrames from its layout; FinishEpisode() turns that
// into a canonical Episode the same way for all three.
//
// Options shared by the three readers (the recipe's `input` mapping; each reader adds its own):
//   dataset:           Episode::dataset. Default null = the episode folder's name.
//   camera:            the canonical camera name. Default "rgbd".
//   instruction:       Episode::instruction. Default null = none (empty): these folders carry none.
//   state:             "camera_pose" (default): cam_x, cam_y, cam_z, cam_qx, cam_qy, cam_qz, cam_qw,
//                          the camera position and orientation from world_from_camera (quaternion
//                          scalar last, sign chosen so that cam_qw >= 0). The camera pose is the
//                          only "state" an RGB-D folder has. Needs poses (from the folder or from
//                          `world_from_camera`); without them Decode() fails and says so.
//                      "timestamp": a 1-d state time_s = timestamps_s - timestamps_s[0] (seconds
//                          since the first step). Must be asked for explicitly: there is no silent
//                          placeholder state.
//   intrinsics:        {fx, fy, cx, cy}: overrides the folder's K for every step (pinhole, no skew).
//                      Default null = the reader's own source (file, or a documented default).
//   world_from_camera: 4x4 (nested rows or 16 numbers, row-major) static camera pose for every step,
//                      for folders without poses. An error when the folder has its own poses.
//                      Default null.
//   color_from_depth:  4x4 rigid transform depth camera -> colour camera, for colour that is not
//                      registered to depth. Default null = colour is registered to depth (what the
//                      TUM, Open3D and PCL grabber layouts store), so colour and depth must have the
//                      same size at every step.
//   color_intrinsics:  {fx, fy, cx, cy} of the colour camera; only with color_from_depth (which it
//                      then requires, unless the reader has colour intrinsics of its own).
//   missing_frames:    "error" (default) | "drop". A frame the folder's index lists (rgb.txt,
//                      depth.txt, associations.txt, rgbd.match) or implies (a PCL frame's colour,
//                      depth or XML) but whose file the folder lacks, as in a sequence copied in
//                      part: "error" fails that episode (naming the index file, its line and the
//                      frame; the other episodes convert); "drop" leaves such steps out and counts
//                      them in the ingest manifest (counts.reader.missing_frames_dropped,
//                      episodes_with_missing_frames). Use drop for partial copies you want anyway.
//   format, path:      accepted and ignored: they belong to ingest's part of the `input` mapping.
//
// Errors name the episode, the step and the file: "episode tum/fr1_xyz: step 3: depth/1.2.png: ...".
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "pipeline/episode.h"
#include "pipeline/geometry.h"
#include "pipeline/image.h"
#include "pipeline/reader.h"
#include "pipeline/status.h"

namespace lastcot::rgbd {

namespace fs = std::filesystem;

struct CommonOptions {
  std::optional<std::string> dataset;      // nullopt = folder name
  std::string camera = "rgbd";
  std::optional<std::string> instruction;  // nullopt = none
  std::string state = "camera_pose";       // "camera_pose" | "timestamp"
  std::optional<Mat3> intrinsics;
  std::optional<Mat4> world_from_camera;
  std::optional<Mat4> color_from_depth;
  std::optional<Mat3> color_intrinsics;
  std::string missing_frames = "error";    // "error" | "drop"

  bool drop_missing_frames() const { return missing_frames == "drop"; }
  // The keys above plus "format" and "path".
  static const std::vector<std::string>& Keys();
  // Parses the shared keys of `j` (unknown keys are the caller's CheckKnownKeys); errors name
  // `where` and the key.
  static Result<CommonOptions> FromJson(const nlohmann::json& j, const std::string& where);
  void AddToJson(nlohmann::json* j) const;
};

// ---- options helpers ----

// {fx, fy, cx, cy} -> K; errors name where.key.
Result<Mat3> IntrinsicsFromJson(const nlohmann::json& v, const std::string& what);
nlohmann::json IntrinsicsToJson(const Mat3& k);
// 4x4 as 4 rows of 4 or 16 numbers, row-major; must be rigid.
Result<Mat4> Matrix4FromJson(const nlohmann::json& v, const std::string& what);
nlohmann::json Matrix4ToJson(const Mat4& m);
Result<std::optional<std::string>> OptionalString(const nlohmann::json& j, const char* key,
                                                  const std::string& where);
Status CheckPositiveFinite(double v, const std::string& what);

// ---- folders ----

// The episode folders of `input`: `input` itself when it is one, else its sub-folders that are,
// sorted by name. Errors: `input` is not a folder; no episode folder (the message describes
// `layout`).
Result<std::vector<fs::path>> EpisodeFolders(const std::string& input,
                                             const std::function<bool(const fs::path&)>& is_episode,
                                             const std::string& layout);
// `input` is an episode folder or holds one.
bool SniffFolders(const std::string& input,
                  const std::function<bool(const fs::path&)>& is_episode);
bool IsDir(const fs::path& p);
bool IsFile(const fs::path& p);
// Regular files directly in `dir`, sorted by name. Error when `dir` cannot be listed.
Result<std::vector<fs::path>> FilesIn(const fs::path& dir);
// `name` relative to `dir` (no absolute paths, no "..": the folder is the unit of input).
Result<fs::path> FileInFolder(const fs::path& dir, const std::string& name, const std::string& what);

// A frame file an index of the folder names: where, and which file.
struct ListedFile {
  std::string index;  // the index file ("depth.txt"), or what implies the file ("frame <time>")
  int64_t line = 0;   // 1-based line of the index; 0 = none
  std::string file;   // relative to the folder
};
// The episode error for frames the index lists but the folder lacks (input.missing_frames:
// error): names the first such frame (`first`, at step `step` of the listed steps), its index
// and line, its full path, and how many of the `total` listed steps have a file missing. The
// message is distinct from ingest's "vanished" (a file that was there when the input was listed).
Status MissingFramesError(const fs::path& dir, int64_t step, const ListedFile& first,
                          int64_t missing, int64_t total);

// ---- text files ----

struct TextLine {
  int64_t line = 0;  // 1-based
  std::vector<std::string> fields;
};
// Splits each line on whitespace (and on ',' too when `commas` is set, as TUM's associate.py
// does); drops blank lines and lines starting with '#'. Error: unreadable file.
Result<std::vector<TextLine>> ReadTextLines(const fs::path& path, bool commas);
// Strict: the whole string is a finite number. Errors name `what`.
Result<double> ParseDouble(const std::string& s, const std::string& what);
Result<int64_t> ParseInt(const std::string& s, const std::string& what);

// ---- images ----

// Encoded colour images are inspected with pipeline/image.h (InspectEncodedImage).
using ::lastcot::EncodedImageInfo;
using ::lastcot::InspectEncodedImage;
// Decodes a 16-bit single-channel depth image (PNG, TIFF) with OpenCV. Errors: undecodable, or not
// 16-bit single-channel.
Result<cv::Mat> DecodeDepth16(const std::string& bytes);
// metres = raw / units_per_metre (TUM 5000, Open3D 1000), as float; raw 0 stays 0.
std::vector<float> DepthDivided(const cv::Mat& raw16, double units_per_metre);
// metres = float(raw * factor) with the factor in double (PCL's z_multiplication_factor, 0.001), as
// PCL's LZFDepth16ImageReader computes it. (PCL's OpenNI grabber clouds use float(raw) * 0.001f,
// which can differ by 1 ulp.)
std::vector<float> DepthMultiplied(const cv::Mat& raw16, double factor);

// ---- poses ----

// Shared rigid-transform check (pipeline/geometry.h).
using ::lastcot::CheckRigid;
// Pose from a translation and a quaternion (x, y, z, w; normalised here, must not be zero).
Result<Mat4> PoseFromQuaternion(double tx, double ty, double tz, double qx, double qy, double qz,
                                double qw);
// Unit quaternion (x, y, z, w) of the rotation part of a rigid transform, w >= 0.
std::array<double, 4> QuaternionFromPose(const Mat4& t);
Mat3 PinholeK(double fx, double fy, double cx, double cy);

// ---- episode assembly ----

// What a reader collects from one folder.
struct FolderFrames {
  std::vector<double> timestamps_s;
  bool timestamps_synthetic = false;
  double control_rate_hz = 0.0;
  CameraStream camera;         // name/source_key/rgb/depth/intrinsics filled by the reader
  bool has_poses = false;      // camera.world_from_camera came from the folder
  std::string pose_source;     // for error messages: "trajectory.log", "groundtruth.txt"
  std::string no_pose_hint;    // what would give poses, for the error when state needs them
};

// Fills `ep` from the frames and the shared options: id "<format>/<folder name>", dataset,
// instruction, static pose, colour registration, state; then Episode::Validate().
Result<Episode> FinishEpisode(const std::string& format, const fs::path& dir,
                              const CommonOptions& options, FolderFrames frames);

// Colour registered to depth (no color_from_depth) needs equal sizes; the error names both files.
Status CheckRegisteredSize(const CommonOptions& options, int32_t rgb_w, int32_t rgb_h,
                           int32_t depth_w, int32_t depth_h, const std::string& rgb_name,
                           const std::string& depth_name);
// Every step's size equals the first step's.
Status SameSize(const std::string& name, int32_t w, int32_t h, int32_t* width, int32_t* height);

// ---- the reader skeleton ----

// One episode per folder: Open() lists episode folders, Decode() reads one (in parallel across
// folders). A reader implements the layout.
//
// One bad folder never stops the others: when FilesOf() fails for a folder (a malformed index,
// frames missing under missing_frames: error), InputFiles() lists every file under that folder
// instead (so mending it re-runs ingest), and Decode() fails that episode with the error.
class FolderReader : public EpisodeReader {
 public:
  Result<std::vector<std::string>> InputFiles(const std::string& input) const override;
  Result<std::unique_ptr<ItemCursor>> Open(const std::string& input) const override;
  Result<Episode> Decode(const RawItem& item) const override;
  // With missing_frames: drop, the steps dropped and the episodes that had any (successfully
  // decoded episodes only, so the sums do not depend on threads or shards).
  nlohmann::json Counts() const override;

 protected:
  virtual bool IsEpisodeFolder(const fs::path& dir) const = 0;
  virtual std::string LayoutDescription() const = 0;
  virtual const CommonOptions& Common() const = 0;
  // The files Decode() reads in `dir` (sorted by InputFiles()): only files that exist, so that a
  // frame the folder lacks is the episode's error (or dropped), never ingest's "vanished".
  virtual Result<std::vector<std::string>> FilesOf(const fs::path& dir) const = 0;
  // Reads one folder; errors need not name the episode (Decode adds it). Sets *missing_dropped
  // to the steps left out by missing_frames: drop.
  virtual Result<Episode> DecodeFolder(const fs::path& dir, int64_t* missing_dropped) const = 0;
  std::string EpisodeId(const fs::path& dir) const;

 private:
  mutable std::atomic<int64_t> missing_dropped_{0};
  mutable std::atomic<int64_t> episodes_with_missing_{0};
};

}  // namespace lastcot::rgbd
