#include "formats/hdf5/teleop_reader.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <memory>
#include <mutex>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <utility>

#include "pipeline/image.h"
#include "pipeline/json_util.h"
#ifdef LASTCOT_HAVE_KINEMATICS
#include "formats/urdf/kinematics.h"
#endif

namespace lastcot {
namespace {

namespace fs = std::filesystem;
using hdf5::Array;
using hdf5::Hdf5Mutex;
using hdf5::Key;

// Layout presets: what a recording rig writes, so a recipe only names its cameras. Keys the
// recipe sets win; everything here is visible in the effective options.
const Json& AlohaDefaults() {
  static const Json j = {
      {"state", {"observations/qpos"}},
      {"joint_velocities", "observations/qvel"},
      {"action", "action"},
      {"control_rate_hz", 50.0},  // ALOHA's DT = 0.02 s
      {"camera_rgb_prefix", "observations/images/"},
  };
  return j;
}
const Json& RobomindDefaults() {
  static const Json j = {
      {"state", {"puppet/joint_position"}},
      {"action", "master/joint_position"},
      {"camera_rgb_prefix", "observations/rgb_images/"},
      {"camera_depth_prefix", "observations/depth_images/"},
  };
  return j;
}

// The episode files: the input itself, or every .hdf5/.h5 below the folder, sorted by relative
// path (a generic string sort, the same on every machine). `missing` gets the names below the
// folder that are symbolic links to nothing (a partial copy, git-annex content not fetched):
// episodes the folder lists but lacks, each an episode error, never silently left out nor an
// input that "vanished".
Result<std::vector<std::string>> EpisodeFiles(const std::string& input,
                                              std::vector<std::string>* missing = nullptr) {
  const fs::path root = hdf5::NormalisedInput(input);
  std::error_code ec;
  if (fs::is_regular_file(root, ec)) return std::vector<std::string>{root.string()};
  if (!fs::is_directory(root, ec)) return NotFound(input + ": no such file or folder");
  std::vector<std::string> out, dangling;
  fs::recursive_directory_iterator it(root, fs::directory_options::skip_permission_denied, ec);
  for (fs::recursive_directory_iterator end; !ec && it != end; it.increment(ec)) {
    if (!hdf5::HasHdf5Extension(it->path().string())) continue;
    std::error_code entry_ec;  // not `ec`: a dangling link must not end the listing
    if (it->is_regular_file(entry_ec)) {
      out.push_back(it->path().string());
    } else if (it->is_symlink(entry_ec) && !fs::exists(it->path(), entry_ec)) {
      dangling.push_back(it->path().string());
    }
  }
  if (ec) return IoError("cannot list " + root.string() + ": " + ec.message());
  std::sort(out.begin(), out.end());
  std::sort(dangling.begin(), dangling.end());
  if (out.empty() && dangling.empty()) return NotFound(input + ": no .hdf5 / .h5 files");
  if (missing != nullptr) *missing = std::move(dangling);
  return out;
}

std::string EpisodeId(const fs::path& root, const std::string& file) {
  fs::path rel = fs::path(file).lexically_relative(root);
  if (rel.empty() || rel == ".") rel = fs::path(file).filename();
  return rel.replace_extension().generic_string();
}

// Everything read from one file under the HDF5 lock, except colour frames stored as arrays,
// which are read a block of steps at a time (see DecodeCameraArrays).
struct RawEpisode {
  std::map<std::string, Array> arrays;  // by key
  std::optional<std::string> instruction;
  struct Camera {
    bool rgb_is_array = false;
    std::vector<hsize_t> rgb_dims;
    std::vector<std::string> rgb_encoded;
    hdf5::DepthFrames depth;
    std::vector<std::string> depth_encoded;
    std::vector<Mat3> intrinsics;  // 1 (fixed) or T
  };
  std::map<std::string, Camera> cameras;
};

Result<std::vector<Mat3>> IntrinsicsFrom(const std::vector<double>& v, const std::string& what) {
  if (v.size() == 4) return std::vector<Mat3>{{v[0], 0, v[2], 0, v[1], v[3], 0, 0, 1}};
  if (v.size() == 9) {
    Mat3 k;
    std::copy(v.begin(), v.end(), k.begin());
    return std::vector<Mat3>{k};
  }
  if (!v.empty() && v.size() % 9 == 0) {
    std::vector<Mat3> out(v.size() / 9);
    for (size_t t = 0; t < out.size(); ++t) std::copy_n(v.begin() + 9 * t, 9, out[t].begin());
    return out;
  }
  return InvalidData(what + ": " + std::to_string(v.size()) +
                     " numbers, expected [fx, fy, cx, cy], 9 (K) or 9 per step");
}

class TeleopReader : public EpisodeReader {
 public:
  explicit TeleopReader(TeleopOptions options) : options_(std::move(options)) {}

  std::string name() const override { return "teleop"; }
  nlohmann::json EffectiveOptions() const override { return options_.ToJson(); }

  Result<std::vector<std::string>> InputFiles(const std::string& input) const override {
    return EpisodeFiles(input);
  }

  Status Init() {
#ifdef LASTCOT_HAVE_KINEMATICS
    if (options_.kinematics) {
      for (const TeleopArmOptions& arm : options_.kinematics->arms) {
        const std::string& urdf = arm.urdf.empty() ? options_.kinematics->urdf : arm.urdf;
        Result<KinematicChain> chain =
            KinematicChain::FromUrdfFile(urdf, arm.base_link, arm.tip_link);
        if (!chain.ok()) return chain.status().WithContext("kinematics arm " + arm.name);
        if (!arm.joint_columns.empty() &&
            static_cast<int>(arm.joint_columns.size()) != chain->num_joints()) {
          return InvalidArgument("kinematics arm " + arm.name + ": joint_columns names " +
                                 std::to_string(arm.joint_columns.size()) + " columns, the chain " +
                                 arm.base_link + " -> " + arm.tip_link + " has " +
                                 std::to_string(chain->num_joints()) + " joints");
        }
        chains_.push_back(std::make_shared<KinematicChain>(std::move(chain).value()));
      }
    }
    return Status::Ok();
#else
    if (options_.kinematics) {
      return InvalidArgument("kinematics: this build has no formats/urdf component (liburdfdom, "
                           "orocos-KDL)");
    }
    return Status::Ok();
#endif
  }

  Result<std::unique_ptr<ItemCursor>> Open(const std::string& input) const override {
    std::vector<std::string> missing;
    LASTCOT_ASSIGN_OR_RETURN(std::vector<std::string> files, EpisodeFiles(input, &missing));
    const fs::path root = hdf5::NormalisedInput(input);
    const bool single = files.size() == 1 && missing.empty() && fs::path(files[0]) == root;
    std::vector<std::string> all = files;
    all.insert(all.end(), missing.begin(), missing.end());
    std::sort(all.begin(), all.end());
    std::vector<RawItem> items;
    for (const std::string& file : all) {
      RawItem item;
      item.ordinal = static_cast<int64_t>(items.size());
      item.source_file = file;
      item.record_index = 0;
      item.episode_hint = single ? fs::path(file).stem().string() : EpisodeId(root, file);
      if (std::binary_search(missing.begin(), missing.end(), file)) {
        std::error_code ec;
        const fs::path target = fs::read_symlink(file, ec);
        item.read_status =
            NotFound(fs::path(file).filename().string() + ": episode " + item.episode_hint + ": " +
                     file + " is a symbolic link to " + (ec ? std::string("?") : target.string()) +
                     ", which does not exist (a partial copy, or git-annex content not fetched?)");
      }
      items.push_back(std::move(item));
    }
    dataset_default_ = single ? root.parent_path().filename().string() : root.filename().string();
    return std::unique_ptr<ItemCursor>(new ListCursor(std::move(items)));
  }

  Result<Episode> Decode(const RawItem& item) const override {
    if (!item.read_status.ok()) return item.read_status;
    Result<Episode> ep = DecodeFile(item);
    if (!ep.ok()) {
      return ep.status().WithContext(fs::path(item.source_file).filename().string() +
                                     ": episode " + item.episode_hint);
    }
    LASTCOT_RETURN_IF_ERROR(ep->ValidateStructure());
    return ep;
  }

 private:
  std::vector<std::string> NumericKeys() const {
    std::vector<std::string> keys;
    auto add = [&](const std::string& k) { hdf5::AddUniqueKey(&keys, k); };
    add(options_.action.key);
    for (const Key& s : options_.state) {
      add(s.key);
      add(s.quaternion);
    }
    add(options_.joint_velocities.key);
    if (options_.gripper_open) add(options_.gripper_open->key);
    add(options_.timestamps_key);
    for (const auto& [name, cam] : options_.cameras) add(cam.lengths_key);
    if (options_.kinematics) {
      add(options_.kinematics->commanded_key);
      for (const TeleopArmOptions& arm : options_.kinematics->arms) {
        add(arm.joints_key);
        add(arm.gripper_key);
      }
    }
    return keys;
  }

  Result<RawEpisode> ReadFile(const std::string& file) const {
    std::lock_guard<std::mutex> lock(Hdf5Mutex());
    LASTCOT_ASSIGN_OR_RETURN(H5::H5File f, hdf5::OpenFile(file));
    RawEpisode raw;
    try {
      for (const std::string& key : NumericKeys()) {
        LASTCOT_ASSIGN_OR_RETURN(Array a, hdf5::ReadNumeric(f, key));
        raw.arrays.emplace(key, std::move(a));
      }
      if (!options_.instruction && !options_.instruction_key.empty()) {
        const std::string& k = options_.instruction_key;
        if (k[0] == '@') {
          LASTCOT_ASSIGN_OR_RETURN(raw.instruction, hdf5::StringAttr(f, k.substr(1)));
          if (!raw.instruction) return NotFound("root attribute " + k + ": missing");
        } else {
          LASTCOT_ASSIGN_OR_RETURN(std::string s, hdf5::ReadString(f, k));
          raw.instruction = s;
        }
      }
      for (const auto& [name, cam] : options_.cameras) {
        RawEpisode::Camera& rc = raw.cameras[name];
        if (!cam.rgb.empty()) {
          LASTCOT_ASSIGN_OR_RETURN(rc.rgb_is_array, hdf5::IsRawImageDataset(f, cam.rgb));
          if (rc.rgb_is_array) {
            LASTCOT_ASSIGN_OR_RETURN(rc.rgb_dims, hdf5::DatasetDims(f, cam.rgb));
          } else {
            std::vector<double> lengths;
            if (!cam.lengths_key.empty()) {
              const Array& l = raw.arrays.at(cam.lengths_key);
              const int64_t rows = l.dims.size() == 2 ? static_cast<int64_t>(l.dims[0]) : 1;
              const int64_t cols = l.dims.empty() ? 0 : static_cast<int64_t>(l.dims.back());
              if (l.dims.empty() || l.dims.size() > 2 || cam.lengths_row >= rows) {
                return InvalidData(cam.lengths_key + ": shape " + hdf5::ShapeString(l.dims) +
                                   " has no row " + std::to_string(cam.lengths_row));
              }
              lengths.assign(l.values.begin() + cam.lengths_row * cols,
                             l.values.begin() + (cam.lengths_row + 1) * cols);
            }
            LASTCOT_ASSIGN_OR_RETURN(
                rc.rgb_encoded,
                hdf5::ReadEncoded(f, cam.rgb, cam.lengths_key.empty() ? nullptr : &lengths));
          }
        }
        if (!cam.depth.empty()) {
          LASTCOT_ASSIGN_OR_RETURN(std::vector<hsize_t> dd, hdf5::DatasetDims(f, cam.depth));
          if (dd.size() >= 3) {
            LASTCOT_ASSIGN_OR_RETURN(rc.depth, hdf5::ReadDepth(f, cam.depth, cam.depth_scale_m));
          } else {
            LASTCOT_ASSIGN_OR_RETURN(rc.depth_encoded, hdf5::ReadEncoded(f, cam.depth, nullptr));
          }
          LASTCOT_ASSIGN_OR_RETURN(rc.intrinsics, ReadIntrinsics(f, cam));
        }
      }
    } catch (const H5::Exception& e) {
      return DataLoss(hdf5::H5Message(e));
    }
    return raw;
  }

  static Result<std::vector<Mat3>> ReadIntrinsics(const H5::H5File& f,
                                                  const TeleopCameraOptions& cam) {
    if (!cam.intrinsics.empty()) return IntrinsicsFrom(cam.intrinsics, "intrinsics");
    const std::string& k = cam.intrinsics_key;
    if (k[0] == '@') {
      for (const std::string& ds : {cam.depth, cam.rgb}) {
        if (ds.empty()) continue;
        H5::DataSet d = f.openDataSet(ds);
        LASTCOT_ASSIGN_OR_RETURN(std::optional<std::vector<double>> v,
                                 hdf5::NumbersAttr(d, k.substr(1)));
        if (v) return IntrinsicsFrom(*v, ds + k);
      }
      return NotFound(cam.depth + k + ": missing (intrinsics)");
    }
    LASTCOT_ASSIGN_OR_RETURN(Array a, hdf5::ReadNumeric(f, k));
    return IntrinsicsFrom(a.values, k);
  }

  // Colour arrays, a block of steps at a time: the lock is held for the read only, the PNG
  // coding runs outside it, and at most one block of raw pixels is in memory per camera (a
  // 1,000-step ALOHA camera is 920 MB raw).
  Result<std::vector<std::string>> DecodeCameraArrays(const std::string& file,
                                                      const TeleopCameraOptions& cam,
                                                      int64_t steps) const {
    constexpr int64_t kBlock = 32;
    std::vector<std::string> out;
    out.reserve(steps);
    const bool bgr = cam.channel_order == "bgr";
    for (int64_t first = 0; first < steps; first += kBlock) {
      const int64_t count = std::min(kBlock, steps - first);
      Result<hdf5::Images> block = [&]() -> Result<hdf5::Images> {
        std::lock_guard<std::mutex> lock(Hdf5Mutex());
        LASTCOT_ASSIGN_OR_RETURN(H5::H5File f, hdf5::OpenFile(file));
        return hdf5::ReadImages(f, cam.rgb, first, count);
      }();
      if (!block.ok()) return block.status();
      for (int64_t i = 0; i < count; ++i) {
        Result<std::string> png = hdf5::EncodePng(*block, i, false, false, bgr);
        if (!png.ok()) return png.status().WithContext(cam.rgb + ": step " + std::to_string(first + i));
        out.push_back(std::move(png).value());
      }
    }
    return out;
  }

  Result<Episode> DecodeFile(const RawItem& item) const {
    const std::string& file = item.source_file;
    LASTCOT_ASSIGN_OR_RETURN(RawEpisode raw, ReadFile(file));

    // Number of steps: the action's, else the first state key's, else a camera's.
    int64_t steps = -1;
    std::string steps_from;
    auto first_rows = [&](const std::string& key) {
      const Array& a = raw.arrays.at(key);
      if (!a.dims.empty()) {
        steps = static_cast<int64_t>(a.dims[0]);
        steps_from = key;
      }
    };
    if (!options_.action.key.empty()) {
      first_rows(options_.action.key);
    } else if (!options_.state.empty()) {
      first_rows(options_.state[0].key);
    } else if (!raw.cameras.empty()) {
      const RawEpisode::Camera& c = raw.cameras.begin()->second;
      steps = c.rgb_is_array ? static_cast<int64_t>(c.rgb_dims[0])
                             : static_cast<int64_t>(c.rgb_encoded.size());
    }
    if (steps < 0) return InvalidArgument("nothing to read: the recipe names no per-step dataset");
    if (steps == 0) return InvalidData("no steps");

    Episode ep;
    ep.id = item.episode_hint;
    ep.dataset = options_.dataset.value_or(dataset_default_.empty() ? "teleop" : dataset_default_);
    ep.provenance = {"teleop", file, 0};
    if (options_.instruction) {
      ep.instruction = *options_.instruction;
    } else if (raw.instruction) {
      ep.instruction = *raw.instruction;
    }

    auto matrix = [&](const std::vector<const Key*>& keys) {
      return hdf5::ConcatColumns(keys, raw.arrays, steps);
    };
    std::vector<const Key*> state_keys;
    for (const Key& k : options_.state) state_keys.push_back(&k);
    LASTCOT_ASSIGN_OR_RETURN(ep.state, matrix(state_keys));
    if (ep.state.names.empty()) ep.state.rows = steps;
    if (!options_.action.key.empty()) {
      LASTCOT_ASSIGN_OR_RETURN(ep.action, matrix({&options_.action}));
    }
    if (!options_.joint_velocities.key.empty()) {
      LASTCOT_ASSIGN_OR_RETURN(ep.joint_velocities, matrix({&options_.joint_velocities}));
    }
    if (options_.gripper_open) {
      LASTCOT_ASSIGN_OR_RETURN(ep.gripper_open,
                               hdf5::GripperOpenSignal(*options_.gripper_open,
                                                       raw.arrays.at(options_.gripper_open->key), steps));
    }

    // Time.
    ep.control_rate_hz = options_.control_rate_hz;
    ep.timestamps_s.resize(steps);
    if (!options_.timestamps_key.empty()) {
      const Array& a = raw.arrays.at(options_.timestamps_key);
      LASTCOT_ASSIGN_OR_RETURN(int64_t w, hdf5::Width(options_.timestamps_key, a, steps));
      if (w != 1) return InvalidData(options_.timestamps_key + ": expected one time per step");
      for (int64_t t = 0; t < steps; ++t) {
        ep.timestamps_s[t] = a.values[t] * options_.timestamps_scale_s;
      }
      ep.timestamps_synthetic = false;
    } else {
      for (int64_t t = 0; t < steps; ++t) {
        ep.timestamps_s[t] = options_.control_rate_hz > 0 ? t / options_.control_rate_hz : t;
      }
      ep.timestamps_synthetic = true;
    }

    if (options_.kinematics) LASTCOT_RETURN_IF_ERROR(ApplyKinematics(raw, steps, &ep));

    // Cameras, outside the lock.
    for (const auto& [name, cam] : options_.cameras) {
      const RawEpisode::Camera& rc = raw.cameras.at(name);
      CameraStream s;
      s.name = name;
      s.source_key = !cam.rgb.empty() ? cam.rgb : cam.depth;
      if (!cam.rgb.empty()) {
        if (rc.rgb_is_array) {
          if (rc.rgb_dims.size() < 3 || static_cast<int64_t>(rc.rgb_dims[0]) != steps) {
            return InvalidData(cam.rgb + ": shape " + hdf5::ShapeString(rc.rgb_dims) +
                               ", expected " + std::to_string(steps) + " steps");
          }
          LASTCOT_ASSIGN_OR_RETURN(s.rgb, DecodeCameraArrays(file, cam, steps));
          s.rgb_encoding = "png";
          s.height = static_cast<int32_t>(rc.rgb_dims[1]);
          s.width = static_cast<int32_t>(rc.rgb_dims[2]);
        } else {
          if (static_cast<int64_t>(rc.rgb_encoded.size()) != steps) {
            return InvalidData(cam.rgb + ": has " + std::to_string(rc.rgb_encoded.size()) +
                               " frames, expected " + std::to_string(steps) + " (from " +
                               steps_from + ")");
          }
          LASTCOT_RETURN_IF_ERROR(TakeEncoded(cam, rc.rgb_encoded, &s));
        }
      }
      if (!cam.depth.empty()) LASTCOT_RETURN_IF_ERROR(TakeDepth(cam, rc, steps, &s));
      ep.cameras.push_back(std::move(s));
    }
    return ep;
  }

  // Encoded colour frames: checked (format, size, trailer), kept as recorded, or, for a BGR
  // recording, decoded, swapped and stored as PNG.
  static Status TakeEncoded(const TeleopCameraOptions& cam, const std::vector<std::string>& frames,
                            CameraStream* s) {
    const bool bgr = cam.channel_order == "bgr";
    s->rgb.reserve(frames.size());
    for (size_t t = 0; t < frames.size(); ++t) {
      const std::string where = cam.rgb + ": step " + std::to_string(t);
      Result<EncodedImageInfo> info = InspectEncodedImage(frames[t]);
      if (!info.ok()) return info.status().WithContext(where);
      if (t == 0) {
        s->width = info->width;
        s->height = info->height;
      } else if (info->width != s->width || info->height != s->height) {
        return InvalidData(where + ": " + std::to_string(info->width) + "x" +
                           std::to_string(info->height) + ", earlier frames are " +
                           std::to_string(s->width) + "x" + std::to_string(s->height));
      }
      if (!bgr) {
        if (t == 0) {
          s->rgb_encoding = info->encoding;
        } else if (info->encoding != s->rgb_encoding) {
          return InvalidData(where + ": " + info->encoding + " after " + s->rgb_encoding +
                             " frames (one encoding per camera)");
        }
        s->rgb.push_back(frames[t]);
        continue;
      }
      Result<cv::Mat> img = DecodeImage(frames[t], cv::IMREAD_COLOR);
      if (!img.ok()) return img.status().WithContext(where);
      cv::Mat swapped(img->size(), img->type());
      const int from_to[] = {0, 2, 1, 1, 2, 0};  // B <-> R (core, no imgproc needed)
      cv::mixChannels(&*img, 1, &swapped, 1, from_to, 3);
      Result<std::string> png = EncodeImage(".png", swapped);
      if (!png.ok()) return png.status().WithContext(where);
      s->rgb.push_back(std::move(*png));
      s->rgb_encoding = "png";
    }
    return Status::Ok();
  }

  static Status TakeDepth(const TeleopCameraOptions& cam, const RawEpisode::Camera& rc,
                          int64_t steps, CameraStream* s) {
    if (!rc.depth_encoded.empty()) {
      if (static_cast<int64_t>(rc.depth_encoded.size()) != steps) {
        return InvalidData(cam.depth + ": has " + std::to_string(rc.depth_encoded.size()) +
                           " frames, expected " + std::to_string(steps));
      }
      for (int64_t t = 0; t < steps; ++t) {
        const std::string where = cam.depth + ": step " + std::to_string(t);
        Result<cv::Mat> d = DecodeImage(rc.depth_encoded[t], cv::IMREAD_UNCHANGED);
        if (!d.ok()) return d.status().WithContext(where);
        if (d->channels() != 1 || (d->depth() != CV_16U && d->depth() != CV_32F)) {
          return InvalidData(where + ": depth image must be one-channel 16-bit or float");
        }
        if (t == 0) {
          s->depth_height = d->rows;
          s->depth_width = d->cols;
        } else if (d->rows != s->depth_height || d->cols != s->depth_width) {
          return InvalidData(where + ": size differs from step 0");
        }
        cv::Mat m;
        d->convertTo(m, CV_32F, cam.depth_scale_m);
        std::vector<float> v(static_cast<size_t>(m.rows) * m.cols);
        for (int y = 0; y < m.rows; ++y) {
          std::copy_n(m.ptr<float>(y), m.cols, v.data() + static_cast<size_t>(y) * m.cols);
        }
        s->depth_m.push_back(std::move(v));
      }
    } else {
      if (static_cast<int64_t>(rc.depth.depth_m.size()) != steps) {
        return InvalidData(cam.depth + ": has " + std::to_string(rc.depth.depth_m.size()) +
                           " frames, expected " + std::to_string(steps));
      }
      s->depth_height = rc.depth.height;
      s->depth_width = rc.depth.width;
      s->depth_m = rc.depth.depth_m;
    }
    if (rc.intrinsics.size() != 1 && static_cast<int64_t>(rc.intrinsics.size()) != steps) {
      return InvalidData(cam.depth + ": " + std::to_string(rc.intrinsics.size()) +
                         " intrinsics for " + std::to_string(steps) + " steps");
    }
    s->intrinsics.resize(steps);
    for (int64_t t = 0; t < steps; ++t) {
      s->intrinsics[t] = rc.intrinsics.size() == 1 ? rc.intrinsics[0] : rc.intrinsics[t];
    }
    if (!cam.world_from_camera.empty()) {
      Mat4 m;
      std::copy(cam.world_from_camera.begin(), cam.world_from_camera.end(), m.begin());
      s->world_from_camera.assign(steps, m);
    }
    return Status::Ok();
  }

  Status ApplyKinematics(const RawEpisode& raw, int64_t steps, Episode* ep) const;

  TeleopOptions options_;
#ifdef LASTCOT_HAVE_KINEMATICS
  std::vector<std::shared_ptr<const KinematicChain>> chains_;
#endif
  // Set by Open() (the input's folder name), read by Decode(); Open runs before any Decode.
  mutable std::string dataset_default_;
};

Status TeleopReader::ApplyKinematics(const RawEpisode& raw, int64_t steps, Episode* ep) const {
#ifdef LASTCOT_HAVE_KINEMATICS
  const TeleopKinematicsOptions& k = *options_.kinematics;
  const bool commanded = k.action_from == "commanded";
  const bool tool_frame = k.delta_frame == "tool";
  std::vector<std::string> state_names, action_names;
  std::vector<std::vector<double>> state_cols, action_cols;  // column-major while building

  // Poses of `key`'s joint columns for every step.
  auto poses = [&](const TeleopArmOptions& arm, const KinematicChain& chain,
                   const std::string& key) -> Result<std::vector<Mat4>> {
    const Array& a = raw.arrays.at(key);
    LASTCOT_ASSIGN_OR_RETURN(int64_t w, hdf5::Width(key, a, steps));
    std::vector<int64_t> cols = arm.joint_columns;
    if (cols.empty()) {
      for (int i = 0; i < chain.num_joints(); ++i) cols.push_back(i);
    }
    for (int64_t c : cols) {
      if (c >= w) {
        return InvalidData(key + ": has " + std::to_string(w) + " values per step, arm " +
                           arm.name + " reads column " + std::to_string(c));
      }
    }
    std::vector<Mat4> out(steps);
    std::vector<double> q(cols.size());
    for (int64_t t = 0; t < steps; ++t) {
      for (size_t i = 0; i < cols.size(); ++i) q[i] = a.values[t * w + cols[i]];
      Result<Mat4> p = chain.Forward(q);
      if (!p.ok()) return p.status().WithContext(key + ": step " + std::to_string(t));
      out[t] = *p;
    }
    return out;
  };
  auto gripper = [&](const TeleopArmOptions& arm, const std::string& key)
      -> Result<std::vector<double>> {
    const Array& a = raw.arrays.at(key);
    LASTCOT_ASSIGN_OR_RETURN(int64_t w, hdf5::Width(key, a, steps));
    if (arm.gripper_column >= w) {
      return InvalidData(key + ": has " + std::to_string(w) + " values per step, arm " +
                         arm.name + " reads gripper column " + std::to_string(arm.gripper_column));
    }
    std::vector<double> g(steps);
    for (int64_t t = 0; t < steps; ++t) {
      const double v = a.values[t * w + arm.gripper_column];
      g[t] = !arm.gripper_threshold ? v
             : arm.gripper_open_above ? (v > *arm.gripper_threshold ? 1.0 : 0.0)
                                      : (v < *arm.gripper_threshold ? 1.0 : 0.0);
    }
    return g;
  };

  for (size_t i = 0; i < k.arms.size(); ++i) {
    const TeleopArmOptions& arm = k.arms[i];
    const KinematicChain& chain = *chains_[i];
    LASTCOT_ASSIGN_OR_RETURN(std::vector<Mat4> pose, poses(arm, chain, arm.joints_key));
    std::vector<Mat4> target;
    if (commanded) {
      LASTCOT_ASSIGN_OR_RETURN(target, poses(arm, chain, k.commanded_key));
    }
    std::vector<double> grip, grip_target;
    const bool has_gripper = arm.gripper_column >= 0;
    if (has_gripper) {
      LASTCOT_ASSIGN_OR_RETURN(grip, gripper(arm, arm.gripper_key));
      if (commanded) {
        LASTCOT_ASSIGN_OR_RETURN(grip_target, gripper(arm, k.commanded_key));
      }
    }
    // State: position and Euler angles of base_from_tip, then the gripper.
    static const char* kState[] = {"x", "y", "z", "roll", "pitch", "yaw"};
    static const char* kAction[] = {"dx", "dy", "dz", "droll", "dpitch", "dyaw"};
    std::vector<std::vector<double>> sc(6, std::vector<double>(steps));
    std::vector<std::vector<double>> ac(6, std::vector<double>(steps, 0.0));
    for (int64_t t = 0; t < steps; ++t) {
      const Mat4& p = pose[t];
      const std::array<double, 3> e = EulerXyzFromRotation(RotationOfPose(p));
      sc[0][t] = p[3];
      sc[1][t] = p[7];
      sc[2][t] = p[11];
      for (int c = 0; c < 3; ++c) sc[3 + c][t] = e[c];
      // Action: from this step's pose to the next observed one (or to the commanded one). The
      // last observed step has no next pose: zero motion.
      const Mat4* next = commanded ? &target[t] : (t + 1 < steps ? &pose[t + 1] : nullptr);
      if (next != nullptr) {
        const std::array<double, 6> d =
            ComputeEePoseDelta(p, *next, tool_frame ? DeltaFrame::kTool : DeltaFrame::kBase)
                .AsArray();
        for (int c = 0; c < 6; ++c) ac[c][t] = d[c];
      }
    }
    for (int c = 0; c < 6; ++c) {
      state_names.push_back(arm.name + "_" + kState[c]);
      state_cols.push_back(std::move(sc[c]));
      action_names.push_back(arm.name + "_" + kAction[c]);
      action_cols.push_back(std::move(ac[c]));
    }
    if (has_gripper) {
      // The gripper action is the gripper's target: the next observed value (the last step
      // keeps its own), or the commanded value.
      std::vector<double> ga(steps);
      for (int64_t t = 0; t < steps; ++t) {
        ga[t] = commanded ? grip_target[t] : grip[std::min(t + 1, steps - 1)];
      }
      state_names.push_back(arm.name + "_gripper");
      state_cols.push_back(std::move(grip));
      action_names.push_back(arm.name + "_gripper");
      action_cols.push_back(std::move(ga));
    }
  }
  auto fill = [&](const std::vector<std::string>& names,
                  const std::vector<std::vector<double>>& cols) {
    NamedMatrix m(names, steps);
    for (size_t c = 0; c < cols.size(); ++c) {
      for (int64_t t = 0; t < steps; ++t) m.at(t, static_cast<int64_t>(c)) = cols[c][t];
    }
    return m;
  };
  ep->state = fill(state_names, state_cols);
  ep->action = fill(action_names, action_cols);
  return Status::Ok();
#else
  return InvalidArgument("kinematics: this build has no formats/urdf component");
#endif
}

}  // namespace

namespace {

Result<TeleopCameraOptions> ParseCamera(const std::string& name, const Json& v,
                                        const Json& preset, const std::string& where) {
  TeleopCameraOptions c;
  const std::string rgb_prefix = preset.value("camera_rgb_prefix", std::string());
  const std::string depth_prefix = preset.value("camera_depth_prefix", std::string());
  if (v.is_null()) {  // listed by name only: the preset's colour dataset
    if (rgb_prefix.empty()) return InvalidArgument(where + ": needs a dataset key (layout custom)");
    c.rgb = rgb_prefix + name;
    return c;
  }
  if (v.is_string()) {
    c.rgb = v.get<std::string>();
    if (c.rgb.empty()) return InvalidArgument(where + ": empty key");
    return c;
  }
  if (!v.is_object()) return InvalidArgument(where + ": expected a dataset key or a mapping");
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(v,
                                         {"rgb", "depth", "depth_scale_m", "intrinsics",
                                          "world_from_camera", "channel_order", "lengths"},
                                         where));
  if (v.contains("rgb") && v["rgb"].is_boolean()) {
    if (v["rgb"].get<bool>()) c.rgb = rgb_prefix + name;
  } else if (v.contains("rgb")) {
    LASTCOT_RETURN_IF_ERROR(GetOptional(v, "rgb", &c.rgb, where));
  } else if (!rgb_prefix.empty()) {
    c.rgb = rgb_prefix + name;
  }
  if (v.contains("depth") && v["depth"].is_boolean()) {
    if (v["depth"].get<bool>()) {
      if (depth_prefix.empty()) return InvalidArgument(where + ".depth: needs a dataset key");
      c.depth = depth_prefix + name;
    }
  } else {
    LASTCOT_RETURN_IF_ERROR(GetOptional(v, "depth", &c.depth, where));
  }
  LASTCOT_RETURN_IF_ERROR(GetOptional(v, "depth_scale_m", &c.depth_scale_m, where));
  if (!(c.depth_scale_m > 0) || !std::isfinite(c.depth_scale_m)) {
    return InvalidArgument(where + ".depth_scale_m: must be > 0");
  }
  if (v.contains("intrinsics") && v["intrinsics"].is_string()) {
    LASTCOT_RETURN_IF_ERROR(GetOptional(v, "intrinsics", &c.intrinsics_key, where));
  } else {
    LASTCOT_RETURN_IF_ERROR(GetOptional(v, "intrinsics", &c.intrinsics, where));
    if (!c.intrinsics.empty() && c.intrinsics.size() != 4 && c.intrinsics.size() != 9) {
      return InvalidArgument(where + ".intrinsics: expected [fx, fy, cx, cy] or 9 numbers");
    }
  }
  if (!c.depth.empty() && c.intrinsics.empty() && c.intrinsics_key.empty()) {
    return InvalidArgument(where + ".intrinsics: required with depth (numbers, \"@attribute\" "
                           "or a dataset key)");
  }
  if (c.intrinsics_key == "@") return InvalidArgument(where + ".intrinsics: empty attribute name");
  LASTCOT_RETURN_IF_ERROR(GetOptional(v, "world_from_camera", &c.world_from_camera, where));
  if (!c.world_from_camera.empty() && c.world_from_camera.size() != 16) {
    return InvalidArgument(where + ".world_from_camera: expected 16 numbers (row-major 4x4)");
  }
  LASTCOT_RETURN_IF_ERROR(GetOptional(v, "channel_order", &c.channel_order, where));
  if (c.channel_order != "rgb" && c.channel_order != "bgr") {
    return InvalidArgument(where + ".channel_order: '" + c.channel_order +
                           "' is not one of rgb, bgr");
  }
  if (v.contains("lengths") && !v["lengths"].is_null()) {
    const Json& l = v["lengths"];
    LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(l, {"key", "row"}, where + ".lengths"));
    LASTCOT_RETURN_IF_ERROR(GetOptional(l, "key", &c.lengths_key, where + ".lengths"));
    LASTCOT_RETURN_IF_ERROR(GetOptional(l, "row", &c.lengths_row, where + ".lengths"));
    if (c.lengths_key.empty() || c.lengths_row < 0) {
      return InvalidArgument(where + ".lengths: needs a key and a row >= 0");
    }
  }
  if (c.rgb.empty() && c.depth.empty()) return InvalidArgument(where + ": neither rgb nor depth");
  return c;
}

Json CameraJson(const TeleopCameraOptions& c) {
  Json j;
  j["rgb"] = c.rgb;
  j["depth"] = c.depth;
  j["depth_scale_m"] = c.depth_scale_m;
  j["intrinsics"] = c.intrinsics_key.empty() ? Json(c.intrinsics) : Json(c.intrinsics_key);
  j["world_from_camera"] = c.world_from_camera;
  j["channel_order"] = c.channel_order;
  j["lengths"] = c.lengths_key.empty() ? Json(nullptr)
                                       : Json{{"key", c.lengths_key}, {"row", c.lengths_row}};
  return j;
}

Result<TeleopKinematicsOptions> ParseKinematics(const Json& k, const std::string& w) {
  LASTCOT_RETURN_IF_ERROR(
      CheckKnownKeys(k, {"urdf", "arms", "action_from", "commanded_key", "delta_frame"}, w));
  TeleopKinematicsOptions o;
  LASTCOT_RETURN_IF_ERROR(GetOptional(k, "urdf", &o.urdf, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(k, "action_from", &o.action_from, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(k, "commanded_key", &o.commanded_key, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(k, "delta_frame", &o.delta_frame, w));
  if (o.action_from != "observed" && o.action_from != "commanded") {
    return InvalidArgument(w + ".action_from: '" + o.action_from +
                           "' is not one of observed, commanded");
  }
  if (o.action_from == "commanded" && o.commanded_key.empty()) {
    return InvalidArgument(w + ".commanded_key: required with action_from: commanded");
  }
  if (o.delta_frame != "base" && o.delta_frame != "tool") {
    return InvalidArgument(w + ".delta_frame: '" + o.delta_frame + "' is not one of base, tool");
  }
  if (!k.contains("arms") || !k["arms"].is_array() || k["arms"].empty()) {
    return InvalidArgument(w + ".arms: expected a list of one or two arms");
  }
  for (size_t i = 0; i < k["arms"].size(); ++i) {
    const Json& a = k["arms"][i];
    const std::string aw = w + ".arms[" + std::to_string(i) + "]";
    LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(
        a,
        {"name", "urdf", "base_link", "tip_link", "joints_key", "joint_columns", "gripper_key",
         "gripper_column", "gripper_threshold", "gripper_open_above"},
        aw));
    TeleopArmOptions arm;
    arm.name = k["arms"].size() == 1 ? "ee" : "arm" + std::to_string(i);
    LASTCOT_RETURN_IF_ERROR(GetOptional(a, "name", &arm.name, aw));
    LASTCOT_RETURN_IF_ERROR(GetOptional(a, "urdf", &arm.urdf, aw));
    LASTCOT_RETURN_IF_ERROR(GetOptional(a, "base_link", &arm.base_link, aw));
    LASTCOT_RETURN_IF_ERROR(GetOptional(a, "tip_link", &arm.tip_link, aw));
    LASTCOT_RETURN_IF_ERROR(GetOptional(a, "joints_key", &arm.joints_key, aw));
    LASTCOT_RETURN_IF_ERROR(GetOptional(a, "joint_columns", &arm.joint_columns, aw));
    LASTCOT_RETURN_IF_ERROR(GetOptional(a, "gripper_key", &arm.gripper_key, aw));
    LASTCOT_RETURN_IF_ERROR(GetOptional(a, "gripper_column", &arm.gripper_column, aw));
    if (a.contains("gripper_threshold") && !a["gripper_threshold"].is_null()) {
      double th = 0;
      LASTCOT_RETURN_IF_ERROR(GetOptional(a, "gripper_threshold", &th, aw));
      arm.gripper_threshold = th;
    }
    LASTCOT_RETURN_IF_ERROR(GetOptional(a, "gripper_open_above", &arm.gripper_open_above, aw));
    if (arm.urdf.empty()) arm.urdf = o.urdf;
    if (arm.urdf.empty()) return InvalidArgument(aw + ".urdf: required (or kinematics.urdf)");
    if (arm.base_link.empty() || arm.tip_link.empty()) {
      return InvalidArgument(aw + ": base_link and tip_link are required");
    }
    if (arm.joints_key.empty()) return InvalidArgument(aw + ".joints_key: required");
    for (int64_t c : arm.joint_columns) {
      if (c < 0) return InvalidArgument(aw + ".joint_columns: must be >= 0");
    }
    if (arm.gripper_key.empty() && arm.gripper_column >= 0) arm.gripper_key = arm.joints_key;
    if (arm.gripper_column < -1) return InvalidArgument(aw + ".gripper_column: -1 = none");
    if (arm.name.empty()) return InvalidArgument(aw + ".name: must not be empty");
    o.arms.push_back(std::move(arm));
  }
  if (o.arms.size() > 2) return InvalidArgument(w + ".arms: at most two arms (14-DoF)");
  return o;
}

}  // namespace

Result<TeleopOptions> TeleopOptions::FromJson(const nlohmann::json& j_in) {
  const std::string w = "teleop options";
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(
      j_in,
      {"layout", "dataset", "cameras", "state", "action", "joint_velocities", "gripper_open",
       "instruction", "instruction_key", "timestamps", "control_rate_hz", "kinematics", "format",
       "path"},
      w));
  TeleopOptions o;
  const Json j = j_in.is_object() ? j_in : Json::object();
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "layout", &o.layout, w));
  static const Json kNone = Json::object();
  const Json& preset = o.layout == "aloha"      ? AlohaDefaults()
                       : o.layout == "robomind" ? RobomindDefaults()
                       : o.layout == "custom"   ? kNone
                                                : Json(nullptr);
  if (preset.is_null()) {
    return InvalidArgument(w + ".layout: '" + o.layout + "' is not one of aloha, robomind, custom");
  }
  // The recipe's value, else the preset's.
  auto get = [&](const std::string& key) -> const Json& {
    if (j.contains(key) && !j[key].is_null()) return j[key];
    if (preset.contains(key)) return preset[key];
    static const Json kNull;
    return kNull;
  };
  if (j.contains("dataset") && !j["dataset"].is_null()) {
    std::string d;
    LASTCOT_RETURN_IF_ERROR(GetOptional(j, "dataset", &d, w));
    if (d.empty()) return InvalidArgument(w + ".dataset: must not be empty");
    o.dataset = d;
  }
  if (const Json& cams = j.value("cameras", Json()); !cams.is_null()) {
    if (cams.is_array()) {
      for (const Json& n : cams) {
        if (!n.is_string()) return InvalidArgument(w + ".cameras: a list of names must hold strings");
        LASTCOT_ASSIGN_OR_RETURN(o.cameras[n.get<std::string>()],
                                 ParseCamera(n.get<std::string>(), Json(nullptr), preset,
                                             w + ".cameras." + n.get<std::string>()));
      }
    } else if (cams.is_object()) {
      for (const auto& [name, v] : cams.items()) {
        LASTCOT_ASSIGN_OR_RETURN(o.cameras[name],
                                 ParseCamera(name, v, preset, w + ".cameras." + name));
      }
    } else {
      return InvalidArgument(w + ".cameras: expected a list of names or a mapping");
    }
  }
  if (const Json& s = get("state"); !s.is_null()) {
    if (!s.is_array()) return InvalidArgument(w + ".state: expected a list of dataset keys");
    for (size_t i = 0; i < s.size(); ++i) {
      const std::string where = w + ".state[" + std::to_string(i) + "]";
      LASTCOT_ASSIGN_OR_RETURN(Key k, hdf5::ParseKey(s[i], where));
      if (k.key.empty()) return InvalidArgument(where + ": empty key");
      o.state.push_back(std::move(k));
    }
  }
  if (const Json& a = get("action"); !a.is_null()) {
    LASTCOT_ASSIGN_OR_RETURN(o.action, hdf5::ParseNonStateKey(a, w + ".action"));
  }
  if (const Json& a = get("joint_velocities"); !a.is_null()) {
    LASTCOT_ASSIGN_OR_RETURN(o.joint_velocities, hdf5::ParseNonStateKey(a, w + ".joint_velocities"));
  }
  if (j.contains("gripper_open") && !j["gripper_open"].is_null()) {
    LASTCOT_ASSIGN_OR_RETURN(o.gripper_open, hdf5::ParseGripperOpen(j["gripper_open"], w + ".gripper_open"));
  }
  if (j.contains("instruction") && !j["instruction"].is_null()) {
    std::string s;
    LASTCOT_RETURN_IF_ERROR(GetOptional(j, "instruction", &s, w));
    o.instruction = s;
  }
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "instruction_key", &o.instruction_key, w));
  if (o.instruction_key == "@") return InvalidArgument(w + ".instruction_key: empty attribute");
  if (j.contains("timestamps") && !j["timestamps"].is_null()) {
    const Json& t = j["timestamps"];
    const std::string tw = w + ".timestamps";
    if (t.is_string()) {
      o.timestamps_key = t.get<std::string>();
    } else {
      LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(t, {"key", "scale_s"}, tw));
      LASTCOT_RETURN_IF_ERROR(GetOptional(t, "key", &o.timestamps_key, tw));
      LASTCOT_RETURN_IF_ERROR(GetOptional(t, "scale_s", &o.timestamps_scale_s, tw));
    }
    if (o.timestamps_key.empty()) return InvalidArgument(tw + ".key: required");
    if (!(o.timestamps_scale_s > 0) || !std::isfinite(o.timestamps_scale_s)) {
      return InvalidArgument(tw + ".scale_s: must be > 0");
    }
  }
  if (const Json& r = get("control_rate_hz"); !r.is_null()) {
    if (!r.is_number()) return InvalidArgument(w + ".control_rate_hz: expected a number");
    o.control_rate_hz = r.get<double>();
  }
  if (!std::isfinite(o.control_rate_hz) || o.control_rate_hz < 0) {
    return InvalidArgument(w + ".control_rate_hz: must be >= 0 (0 = unknown)");
  }
  if (j.contains("kinematics") && !j["kinematics"].is_null()) {
    LASTCOT_ASSIGN_OR_RETURN(o.kinematics, ParseKinematics(j["kinematics"], w + ".kinematics"));
  }
  return o;
}

nlohmann::json TeleopOptions::ToJson() const {
  Json j;
  j["layout"] = layout;
  j["dataset"] = dataset ? Json(*dataset) : Json(nullptr);
  Json cams = Json::object();
  for (const auto& [name, c] : cameras) cams[name] = CameraJson(c);
  j["cameras"] = cams;
  Json s = Json::array();
  for (const Key& k : state) s.push_back(hdf5::KeyJson(k));
  j["state"] = s;
  j["action"] = hdf5::KeyJson(action);
  j["joint_velocities"] = hdf5::KeyJson(joint_velocities);
  j["gripper_open"] = gripper_open ? hdf5::GripperOpenJson(*gripper_open) : Json(nullptr);
  j["instruction"] = instruction ? Json(*instruction) : Json(nullptr);
  j["instruction_key"] = instruction_key;
  j["timestamps"] = timestamps_key.empty()
                        ? Json(nullptr)
                        : Json{{"key", timestamps_key}, {"scale_s", timestamps_scale_s}};
  j["control_rate_hz"] = control_rate_hz;
  if (kinematics) {
    Json k;
    k["urdf"] = kinematics->urdf;
    k["action_from"] = kinematics->action_from;
    k["commanded_key"] = kinematics->commanded_key;
    k["delta_frame"] = kinematics->delta_frame;
    k["euler"] = "xyz extrinsic (R = Rz(yaw) Ry(pitch) Rx(roll)), radians";
    Json arms = Json::array();
    for (const TeleopArmOptions& a : kinematics->arms) {
      arms.push_back({{"name", a.name},
                      {"urdf", a.urdf},
                      {"base_link", a.base_link},
                      {"tip_link", a.tip_link},
                      {"joints_key", a.joints_key},
                      {"joint_columns", a.joint_columns},
                      {"gripper_key", a.gripper_key},
                      {"gripper_column", a.gripper_column},
                      {"gripper_threshold", a.gripper_threshold ? Json(*a.gripper_threshold)
                                                                : Json(nullptr)},
                      {"gripper_open_above", a.gripper_open_above}});
    }
    k["arms"] = arms;
    j["kinematics"] = k;
  } else {
    j["kinematics"] = Json(nullptr);
  }
  return j;
}

ReaderRegistration TeleopReaderRegistration() {
  return ReaderRegistration{
      "teleop",
      "teleop HDF5, one episode per file (ALOHA, RoboMIND, or a recipe key map)",
      // Never guessed: teleop files have no marker that tells them apart; the recipe names it.
      [](const std::string&) { return false; },
      [](const nlohmann::json& options) -> Result<std::unique_ptr<EpisodeReader>> {
        LASTCOT_ASSIGN_OR_RETURN(TeleopOptions o, TeleopOptions::FromJson(options));
        auto reader = std::make_unique<TeleopReader>(std::move(o));
        LASTCOT_RETURN_IF_ERROR(reader->Init());
        return std::unique_ptr<EpisodeReader>(std::move(reader));
      }};
}

}  // namespace lastcot
