#include "formats/last0/last0_export.h"

#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "formats/webdataset/npy.h"
#include "pipeline/files.h"
#include "pipeline/image.h"

namespace lastcot {

namespace fs = std::filesystem;

Status Last0ExportOptions::Validate() const {
  const std::string w = "assemble.last0";
  if (split.empty() || split.find_first_of("/.\\ ") != std::string::npos) {
    return InvalidArgument(w + ".split must be a plain name without '/', '.' or spaces");
  }
  if (ratios.empty()) return InvalidArgument(w + ".ratios: at least one ratio (1 = fast is slow)");
  for (int r : ratios) {
    if (r < 1) return InvalidArgument(w + ".ratios: every ratio must be >= 1");
    if (std::count(ratios.begin(), ratios.end(), r) > 1) {
      return InvalidArgument(w + ".ratios lists " + std::to_string(r) + " twice");
    }
  }
  if (pointclouds != "auto" && pointclouds != "none" && pointclouds != "required") {
    return InvalidArgument(w + ".pointclouds must be auto, none or required");
  }
  if (png_compression < 0 || png_compression > 9) {
    return InvalidArgument(w + ".png_compression must be a zlib level 0-9");
  }
  return Status::Ok();
}

Json Last0ExportOptions::ToJson() const {
  return {{"split", split},           {"slow_camera", slow_camera},
          {"fast_camera", fast_camera}, {"ratios", ratios},
          {"pointclouds", pointclouds}, {"png_compression", png_compression},
          {"latents", latents},       {"prompt", prompt}};
}

Result<Last0ExportOptions> Last0ExportOptions::FromJson(const Json& j) {
  Last0ExportOptions o;
  const std::string w = "assemble.last0";
  LASTCOT_RETURN_IF_ERROR(CheckKnownKeys(j,
                                         {"split", "slow_camera", "fast_camera", "ratios",
                                          "pointclouds", "png_compression", "latents", "prompt"},
                                         w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "split", &o.split, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "slow_camera", &o.slow_camera, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "fast_camera", &o.fast_camera, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "ratios", &o.ratios, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "pointclouds", &o.pointclouds, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "png_compression", &o.png_compression, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "latents", &o.latents, w));
  LASTCOT_RETURN_IF_ERROR(GetOptional(j, "prompt", &o.prompt, w));
  LASTCOT_RETURN_IF_ERROR(o.Validate());
  return o;
}

namespace {

std::string Padded(int64_t v, int width) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%0*lld", width, static_cast<long long>(v));
  return buf;
}

std::string ImagePath(int64_t ordinal, const std::string& camera, int64_t step) {
  return "images/" + Padded(ordinal, 8) + "/" + camera + "_" + Padded(step, 6) + ".png";
}
std::string CloudPath(int64_t ordinal, int64_t step) {
  return "clouds/" + Padded(ordinal, 8) + "/" + Padded(step, 6) + ".npy";
}

// An 8-bit RGB PNG already (IHDR bit depth 8, colour type 2): LaST0's loader gets exactly what
// decoding and re-encoding would give, so the bytes are copied.
bool IsRgb8Png(const std::string& b) {
  static const char kSig[] = "\x89PNG\r\n\x1a\n";
  return b.size() > 26 && std::memcmp(b.data(), kSig, 8) == 0 &&
         std::memcmp(b.data() + 12, "IHDR", 4) == 0 && static_cast<uint8_t>(b[24]) == 8 &&
         static_cast<uint8_t>(b[25]) == 2;
}

Result<std::string> EncodePng(const cv::Mat& bgr, int level) {
  return EncodeImage(".png", bgr, {cv::IMWRITE_PNG_COMPRESSION, level});
}

// The frame as a 3-channel 8-bit PNG (JPEG, grey, RGBA or 16-bit sources are decoded first).
Result<std::string> FramePng(const std::string& bytes, int level) {
  if (IsRgb8Png(bytes)) return bytes;
  LASTCOT_ASSIGN_OR_RETURN(cv::Mat bgr, DecodeImage(bytes, cv::IMREAD_COLOR));
  return EncodePng(bgr, level);
}

std::string Substitute(std::string text, const std::string& what, const std::string& with) {
  for (size_t p = text.find(what); p != std::string::npos; p = text.find(what, p + with.size())) {
    text.replace(p, what.size(), with);
  }
  return text;
}

}  // namespace

Result<Last0EpisodeOut> BuildLast0Episode(const Last0EpisodeIn& in, const Last0ExportOptions& o) {
  const Episode& ep = *in.episode;
  const int64_t d = ep.state.cols();
  const int h = in.horizon;
  Last0EpisodeOut out;
  out.lines.resize(o.ratios.size());

  // Cameras.
  auto camera = [&](const std::string& name) -> const CameraStream* {
    for (const CameraStream& c : ep.cameras) {
      if (!c.rgb.empty() && (name.empty() || c.name == name)) return &c;
    }
    return nullptr;
  };
  const CameraStream* slow = camera(o.slow_camera);
  if (slow == nullptr) {
    return NotFound(o.slow_camera.empty()
                        ? std::string("the episode has no colour camera for input_image_slow")
                        : "assemble.last0.slow_camera '" + o.slow_camera +
                              "': the episode has no colour stream of that name");
  }
  const CameraStream* fast = o.fast_camera.empty() ? slow : camera(o.fast_camera);
  if (fast == nullptr) {
    return NotFound("assemble.last0.fast_camera '" + o.fast_camera +
                    "': the episode has no colour stream of that name");
  }

  // Frames (camera, step) and clouds (step) the samples use, each written once.
  std::set<std::pair<const CameraStream*, int64_t>> frames;
  std::set<int64_t> cloud_steps;
  const int64_t num = static_cast<int64_t>(in.samples.size());
  bool padded = false;
  for (const Last0SampleIn& s : in.samples) {
    frames.insert({fast, s.step});
    frames.insert({slow, s.step});
    cloud_steps.insert(s.step);
    for (int64_t f : s.future) {
      if (f < 0) {
        padded = true;
        continue;
      }
      frames.insert({slow, f});
      cloud_steps.insert(f);
    }
  }
  for (const auto& [cam, step] : frames) {
    if (step < 0 || step >= static_cast<int64_t>(cam->rgb.size())) {
      return Internal("step " + std::to_string(step) + " is not a frame of camera " + cam->name);
    }
    Result<std::string> png = FramePng(cam->rgb[step], o.png_compression);
    if (!png.ok()) {
      return png.status().WithContext("step " + std::to_string(step) + ": camera " + cam->name);
    }
    out.bytes += static_cast<int64_t>(png->size());
    out.files.emplace_back(ImagePath(in.ordinal, cam->name, step), std::move(png).value());
  }
  // LaST0 pads past-the-end futures with a black image of the frame's size.
  std::string black_path;
  if (padded) {
    LASTCOT_ASSIGN_OR_RETURN(cv::Mat first, DecodeImage(slow->rgb[0], cv::IMREAD_COLOR));
    black_path = "images/black_" + std::to_string(first.cols) + "x" + std::to_string(first.rows) +
                 ".png";
    LASTCOT_ASSIGN_OR_RETURN(
        std::string png, EncodePng(cv::Mat::zeros(first.rows, first.cols, CV_8UC3), o.png_compression));
    out.shared_files.emplace_back(black_path, std::move(png));
  }
  std::string zero_cloud_path;
  if (in.clouds != nullptr) {
    std::map<int64_t, const pb::pointcloud::Frame*> by_step;
    for (const pb::pointcloud::Frame& f : in.clouds->frames()) by_step[f.step()] = &f;
    for (int64_t step : cloud_steps) {
      const std::string where = "step " + std::to_string(step) + ": cloud";
      auto it = by_step.find(step);
      if (it == by_step.end()) {
        return NotFound(where + ": the pointcloud stage has no cloud for this step (its frames "
                               "must cover the keyframes: pointcloud.frames: keyframes)");
      }
      const pb::pointcloud::Frame& f = *it->second;
      if (!f.valid()) return InvalidData(where + " is invalid: " + f.reason());
      if (f.xyz().size() != static_cast<size_t>(f.num_points()) * 12) {
        return DataLoss(where + ": xyz does not hold num_points x 3 floats");
      }
      std::vector<float> xyz(static_cast<size_t>(f.num_points()) * 3);
      std::memcpy(xyz.data(), f.xyz().data(), f.xyz().size());
      LASTCOT_ASSIGN_OR_RETURN(std::string npy, EncodeNpyF32(xyz, {f.num_points(), 3}));
      out.bytes += static_cast<int64_t>(npy.size());
      out.files.emplace_back(CloudPath(in.ordinal, step), std::move(npy));
    }
    if (padded) {
      const int32_t np = in.clouds->num_points();
      zero_cloud_path = "clouds/zero_" + std::to_string(np) + ".npy";
      std::vector<float> zeros(static_cast<size_t>(np) * 3, 0.0f);
      LASTCOT_ASSIGN_OR_RETURN(std::string npy, EncodeNpyF32(zeros, {np, 3}));
      out.shared_files.emplace_back(zero_cloud_path, std::move(npy));
    }
  }
  // Precomputed latents of each lastcot sample (the anchors' files).
  std::vector<std::map<std::string, std::string>> latent_paths(num);
  for (int64_t i = 0; i < num && o.latents; ++i) {
    for (const auto& [m, z] : in.samples[i].latents) {
      const int64_t dim = static_cast<int64_t>(z.size()) / std::max(h, 1);
      LASTCOT_ASSIGN_OR_RETURN(std::string npy, EncodeNpyF32(z, {h, dim}));
      const std::string path =
          "latents/" + Padded(in.ordinal, 8) + "/" + in.samples[i].key + "." + m + ".npy";
      out.bytes += static_cast<int64_t>(npy.size());
      out.files.emplace_back(path, std::move(npy));
      latent_paths[i][m] = path;
    }
  }

  auto state_row = [&](int64_t step) {
    Json r = Json::array();
    for (int64_t c = 0; c < d; ++c) r.push_back(step < 0 ? 0.0 : static_cast<float>(ep.state.at(step, c)));
    return r;
  };
  const std::string prompt = Substitute(o.prompt, "{instruction}", ep.instruction);
  for (size_t ri = 0; ri < o.ratios.size(); ++ri) {
    const int r = o.ratios[ri];
    for (int64_t i = 0; i < num; ++i) {
      const Last0SampleIn& s = in.samples[i];
      const int64_t a = (i / r) * r;
      const Last0SampleIn& anchor = in.samples[a];
      Json j;
      j["key"] = s.key;
      j["episode_id"] = ep.id;
      j["ratio"] = r;
      j["fast_step"] = s.step;
      j["slow_step"] = anchor.step;
      j["slow_sample_index"] = a;
      j["future_steps"] = anchor.future;
      j["input_prompt"] = prompt;
      j["input_image_slow"] = Json::array({ImagePath(in.ordinal, slow->name, anchor.step)});
      j["input_image_fast"] = Json::array({ImagePath(in.ordinal, fast->name, s.step)});
      Json out_images = Json::array(), out_clouds = Json::array(), out_states = Json::array();
      for (int64_t f : anchor.future) {
        out_images.push_back(f < 0 ? black_path : ImagePath(in.ordinal, slow->name, f));
        if (in.clouds != nullptr) out_clouds.push_back(f < 0 ? zero_cloud_path : CloudPath(in.ordinal, f));
        out_states.push_back(state_row(f));
      }
      j["output_image"] = out_images;
      j["output_state"] = out_states;
      if (in.clouds != nullptr) {
        j["input_pointcloud"] = CloudPath(in.ordinal, anchor.step);
        j["output_pointcloud"] = out_clouds;
      }
      // The action expert acts at the fast rate: sample i's own action.
      Json action = Json::array();
      const int64_t rows = static_cast<int64_t>(s.action.size()) / std::max(in.action_dims, 1);
      for (int64_t row = 0; row < rows; ++row) {
        Json v = Json::array();
        for (int c = 0; c < in.action_dims; ++c) v.push_back(s.action[row * in.action_dims + c]);
        if (in.chunk == 1) {
          action = v;
        } else {
          action.push_back(v);
        }
        for (int c = 0; c < in.action_dims; ++c) {
          out.action_rows.push_back(s.action[row * in.action_dims + c]);
        }
      }
      j["action"] = action;
      j["state"] = state_row(s.step);
      j["state_fast"] = j["state"];
      j["state_slow"] = state_row(anchor.step);
      for (int64_t c = 0; c < d; ++c) out.state_rows.push_back(static_cast<float>(ep.state.at(s.step, c)));
      for (const auto& [m, path] : latent_paths[a]) j["output_latent_" + m] = path;
      out.lines[ri].push_back(DumpLine(j));
    }
  }
  return out;
}

// ---- the writer ----

Result<std::unique_ptr<Last0ExportWriter>> Last0ExportWriter::Create(
    const std::string& final_dir, const std::string& name, const std::string& dataset,
    const Last0ExportOptions& options, std::vector<std::string> state_names,
    std::vector<bool> state_mask, std::vector<std::string> action_names,
    std::vector<bool> action_mask) {
  // `name` starts the list's file name (<name>_<split>.json): a plain name only.
  if (name.empty() || name[0] == '.' ||
      name.find_first_of("/\\") != std::string::npos || name.find('\0') != std::string::npos) {
    return InvalidArgument("LaST0 export: name '" + name + "' is not a plain file name");
  }
  std::unique_ptr<Last0ExportWriter> w(new Last0ExportWriter());
  w->final_dir_ = final_dir;
  w->name_ = name;
  w->dataset_ = dataset;
  w->options_ = options;
  w->state_names_ = std::move(state_names);
  w->state_mask_ = std::move(state_mask);
  w->action_names_ = std::move(action_names);
  w->action_mask_ = std::move(action_mask);
  // Folders of killed runs ("<final>.tmp.<pid>") go first.
  const fs::path final_path(final_dir);
  std::error_code ec;
  const std::string stale_prefix = final_path.filename().string() + ".tmp.";
  for (fs::directory_iterator it(final_path.parent_path(), ec), end; !ec && it != end;
       it.increment(ec)) {
    if (it->path().filename().string().rfind(stale_prefix, 0) == 0) fs::remove_all(it->path(), ec);
  }
  w->tmp_dir_ = final_dir + ".tmp." + std::to_string(::getpid());
  fs::remove_all(w->tmp_dir_, ec);
  LASTCOT_RETURN_IF_ERROR(MakeDirs(w->tmp_dir_));
  w->action_stats_ = std::make_unique<StatsAccumulator>(
      static_cast<int>(w->action_names_.size()), w->action_names_, w->tmp_dir_);
  w->state_stats_ = std::make_unique<StatsAccumulator>(static_cast<int>(w->state_names_.size()),
                                                       w->state_names_, w->tmp_dir_);
  for (size_t r = 0; r < options.ratios.size(); ++r) {
    const std::string p = w->tmp_dir_ + "/.ratio_" + std::to_string(options.ratios[r]) + ".jsonl";
    std::FILE* f = std::fopen(p.c_str(), "w+b");
    if (f == nullptr) return IoError(p + ": cannot create: " + std::strerror(errno));
    w->ratio_files_.push_back(f);
  }
  return w;
}

Last0ExportWriter::~Last0ExportWriter() {
  for (std::FILE* f : ratio_files_) {
    if (f != nullptr) std::fclose(f);
  }
  if (!finished_ && !tmp_dir_.empty()) {
    std::error_code ec;
    fs::remove_all(tmp_dir_, ec);
  }
}

namespace {
Status WritePlain(const std::string& path, const std::string& bytes) {
  std::error_code ec;
  fs::create_directories(fs::path(path).parent_path(), ec);
  if (ec) return IoError(path + ": cannot create its folder: " + ec.message());
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (f == nullptr) return IoError(path + ": cannot create: " + std::strerror(errno));
  const bool ok = std::fwrite(bytes.data(), 1, bytes.size(), f) == bytes.size();
  const bool closed = std::fclose(f) == 0;
  if (!ok || !closed) return IoError(path + ": write failed (disk full?)");
  return Status::Ok();
}
}  // namespace

Status Last0ExportWriter::Add(Last0EpisodeOut&& part) {
  for (const auto& [rel, bytes] : part.files) {
    LASTCOT_RETURN_IF_ERROR(WritePlain(tmp_dir_ + "/" + rel, bytes));
    ++files_;
  }
  for (const auto& [rel, bytes] : part.shared_files) {
    if (!shared_written_.insert(rel).second) continue;
    LASTCOT_RETURN_IF_ERROR(WritePlain(tmp_dir_ + "/" + rel, bytes));
    ++files_;
  }
  bytes_ += part.bytes;
  for (size_t r = 0; r < part.lines.size(); ++r) {
    for (const std::string& line : part.lines[r]) {
      if (std::fputs(line.c_str(), ratio_files_[r]) < 0 || std::fputc('\n', ratio_files_[r]) < 0) {
        return IoError(tmp_dir_ + ": write failed (disk full?)");
      }
      ++samples_;
    }
  }
  const size_t ad = action_names_.size(), sd = state_names_.size();
  for (size_t i = 0; ad > 0 && i + ad <= part.action_rows.size(); i += ad) {
    LASTCOT_RETURN_IF_ERROR(action_stats_->Add(part.action_rows.data() + i));
  }
  for (size_t i = 0; sd > 0 && i + sd <= part.state_rows.size(); i += sd) {
    LASTCOT_RETURN_IF_ERROR(state_stats_->Add(part.state_rows.data() + i));
  }
  ++episodes_;
  return Status::Ok();
}

Result<Json> Last0ExportWriter::Finish(const Json& encoders) {
  const std::string base = name_ + "_" + options_.split;
  LASTCOT_ASSIGN_OR_RETURN(auto list, AtomicFile::Create(tmp_dir_ + "/" + base + ".json"));
  LASTCOT_ASSIGN_OR_RETURN(auto lines, AtomicFile::Create(tmp_dir_ + "/" + base + ".jsonl"));
  LASTCOT_RETURN_IF_ERROR(list->Write("["));
  bool first = true;
  std::string line;
  for (std::FILE* f : ratio_files_) {
    std::rewind(f);
    char buf[1 << 16];
    line.clear();
    while (std::fgets(buf, sizeof(buf), f) != nullptr) {
      line += buf;
      if (line.empty() || line.back() != '\n') continue;
      line.pop_back();
      LASTCOT_RETURN_IF_ERROR(list->Write(first ? "\n" : ",\n"));
      LASTCOT_RETURN_IF_ERROR(list->Write(line));
      LASTCOT_RETURN_IF_ERROR(lines->Write(line + "\n"));
      first = false;
      line.clear();
    }
    if (std::ferror(f)) return IoError(tmp_dir_ + ": cannot read back the sample lines");
  }
  LASTCOT_RETURN_IF_ERROR(list->Write("\n]\n"));
  LASTCOT_ASSIGN_OR_RETURN(FileInfo list_info, list->Commit());
  LASTCOT_ASSIGN_OR_RETURN(FileInfo lines_info, lines->Commit());
  for (size_t r = 0; r < ratio_files_.size(); ++r) {
    std::fclose(ratio_files_[r]);
    ratio_files_[r] = nullptr;
    std::error_code ec;
    fs::remove(tmp_dir_ + "/.ratio_" + std::to_string(options_.ratios[r]) + ".jsonl", ec);
  }

  std::vector<DimStats> action, state;
  if (action_stats_->rows() > 0) {
    LASTCOT_ASSIGN_OR_RETURN(action, action_stats_->Finish());
  }
  if (state_stats_->rows() > 0) {
    LASTCOT_ASSIGN_OR_RETURN(state, state_stats_->Finish());
  }
  Json stats = MakeDatasetStatisticsJson(dataset_, action, action_mask_, state, state_mask_,
                                         samples_, episodes_, "state");
  FileInfo stats_info;
  LASTCOT_RETURN_IF_ERROR(WriteFileAtomic(tmp_dir_ + "/" + base + "_statistics.json",
                                          DumpJson(stats), &stats_info));
  if (options_.latents && !encoders.empty()) {
    LASTCOT_RETURN_IF_ERROR(WriteFileAtomic(tmp_dir_ + "/latents/encoders.json", DumpJson(encoders)));
  }

  // Swap the folder in: the previous export is removed only once this one is complete.
  std::error_code ec;
  fs::remove_all(final_dir_, ec);
  if (ec) return IoError(final_dir_ + ": cannot remove the previous export: " + ec.message());
  fs::rename(tmp_dir_, final_dir_, ec);
  if (ec) return IoError(tmp_dir_ + " -> " + final_dir_ + ": rename failed: " + ec.message());
  finished_ = true;

  Json m;
  m["folder"] = fs::path(final_dir_).filename().string();
  m["list"] = {{"file", base + ".json"}, {"bytes", list_info.num_bytes}, {"sha256", list_info.sha256}};
  m["jsonl"] = {{"file", base + ".jsonl"}, {"bytes", lines_info.num_bytes}, {"sha256", lines_info.sha256}};
  m["statistics"] = {{"file", base + "_statistics.json"}, {"sha256", stats_info.sha256}};
  m["counts"] = {{"samples", samples_}, {"episodes", episodes_}, {"files", files_ + 3},
                 {"bytes", bytes_}};
  m["options"] = options_.ToJson();
  return m;
}

}  // namespace lastcot
