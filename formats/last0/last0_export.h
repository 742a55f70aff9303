// LaST0 drop-in export: the layout LaST0's released training code reads (buaaplay/last0,
// scripts/train.py, SftDataset / collate_fn), written by the assemble stage from the same samples
// its WebDataset writer gets (`assemble.writers: [webdataset, last0]`):
//
//   DIR/assemble/last0/<name>_<split>.json               one JSON list of samples (SftDataset's
//                                                        config.data_path)
//   DIR/assemble/last0/<name>_<split>.jsonl              the same samples, one per line
//   DIR/assemble/last0/<name>_<split>_statistics.json    {"<dataset>": {"action": {mean, std, max,
//                                                        min, q01, q99, mask, ...}, "state": {...},
//                                                        "num_transitions", "num_trajectories"}}
//                                                        (train.py: data_path.replace(".json",
//                                                        "_statistics.json"))
//   DIR/assemble/last0/images/<ordinal>/<camera>_<step>.png   each frame once, 3-channel 8-bit
//   DIR/assemble/last0/images/black_<W>x<H>.png          LaST0's padding image
//   DIR/assemble/last0/clouds/<ordinal>/<step>.npy       N x 3 float32 (the pointcloud stage's
//                                                        crop + FPS), when clouds are exported
//   DIR/assemble/last0/clouds/zero_<N>.npy               LaST0's padding cloud
//   DIR/assemble/last0/latents/<ordinal>/<key>.<m>.npy   optional precomputed latents (H, D)
//   DIR/assemble/last0/latents/encoders.json             their encoder identities
//
// Every path in a sample is relative to the folder of the JSON list (SftDataset's img_dir).
// Per sample (one per lastcot sample i and ratio r, all ratios in one merged list, ratio 1's
// samples first, as LaST0's authors concatenated per-ratio lists):
//   input_prompt       the instruction through `prompt` ("{instruction}" by default)
//   input_image_slow   [PNG of the slow camera at the anchor step]   anchor a = (i // r) * r
//   input_image_fast   [PNG of the fast camera at sample i's step]
//   input_pointcloud   .npy of the anchor step's cloud (when clouds are exported)
//   output_image       H PNGs of the slow camera at the anchor's future steps (black past the end)
//   output_pointcloud  H .npy clouds at those steps (zero cloud past the end)
//   output_state       H x D future states of the anchor (zeros past the end)
//   action             sample i's action: a D_a list when the chunk is 1, else chunk x D_a
//   state, state_fast  sample i's state (D);  state_slow  the anchor's state
//   ratio, episode_id, key, fast_step, slow_step, future_steps (-1 = padded), slow_sample_index
//   output_latent_<m>  (with latents) the anchor sample's (H, D) float32 latents of modality m
// Statistics are computed over the merged list, as LaST0's authors recomputed them for mixed
// ratios: every row of every sample's action, and every sample's `state`.
#pragma once

#include <map>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "pipeline/cloud.pb.h"
#include "pipeline/episode.h"
#include "pipeline/json_util.h"
#include "pipeline/statistics.h"
#include "pipeline/status.h"

namespace lastcot {

struct Last0ExportOptions {
  std::string split = "train";  // file names <name>_<split>.json
  // Cameras. slow: input_image_slow and output_image (LaST0: LIBERO agentview, RLBench front);
  // fast: input_image_fast (LIBERO wrist; RLBench front). Empty slow = the episode's first colour
  // camera; empty fast = the slow camera.
  std::string slow_camera;
  std::string fast_camera;
  // fast:slow ratios written into the merged list (LaST0 trained with 1:1, 1:2, 1:4).
  std::vector<int> ratios = {1, 2, 4};
  // "auto" (default): input/output_pointcloud when the pointcloud stage ran; "none": never;
  // "required": an error when it did not run.
  std::string pointclouds = "auto";
  // zlib level of the written PNGs (OpenCV's default, 1, is the fastest that compresses: on
  // camera frames levels 3-9 were slower for < 0.5 % fewer bytes, level 0 ~20 % more bytes;
  // docs/benchmarks.md). PNG sources that are already 8-bit RGB are copied unchanged.
  int png_compression = 1;
  bool latents = false;  // also write the precomputed latents (output_latent_<m>)
  std::string prompt = "{instruction}";  // input_prompt; "{instruction}" is replaced

  Status Validate() const;
  Json ToJson() const;
  static Result<Last0ExportOptions> FromJson(const Json& j);
};

// One lastcot sample (a slow step of the keyframes stage) as assemble built it.
struct Last0SampleIn {
  std::string key;
  int64_t step = 0;
  std::vector<int64_t> future;  // H steps, -1 = padded
  std::vector<float> action;    // chunk x action_dims, row-major
  std::map<std::string, std::vector<float>> latents;  // modality -> H x dim (with latents)
};

struct Last0EpisodeIn {
  const Episode* episode = nullptr;
  int64_t ordinal = 0;
  int horizon = 0;
  int action_dims = 0;
  int chunk = 1;
  std::vector<Last0SampleIn> samples;
  const pb::pointcloud::EpisodeClouds* clouds = nullptr;  // null = no clouds exported
};

// What one episode adds to the export: files to write (path relative to the export folder ->
// bytes), the sample lines per ratio, and the rows for the statistics.
struct Last0EpisodeOut {
  std::vector<std::pair<std::string, std::string>> files;
  std::vector<std::pair<std::string, std::string>> shared_files;  // padding image/cloud: once
  std::vector<std::vector<std::string>> lines;  // [ratio index][sample]: one JSON object each
  std::vector<double> action_rows;              // rows x action_dims
  std::vector<double> state_rows;               // samples x state dims
  int64_t bytes = 0;
};

// Builds an episode's part of the export (decodes and PNG-encodes its frames). Pure function of
// its inputs: runs on worker threads. Errors name the episode, step and camera.
Result<Last0EpisodeOut> BuildLast0Episode(const Last0EpisodeIn& in, const Last0ExportOptions& o);

// The serial sink. Writes into a temporary folder beside `final_dir` and replaces `final_dir`
// with it in Finish(), so a killed run never leaves a half-written export.
class Last0ExportWriter {
 public:
  static Result<std::unique_ptr<Last0ExportWriter>> Create(
      const std::string& final_dir, const std::string& name, const std::string& dataset,
      const Last0ExportOptions& options, std::vector<std::string> state_names,
      std::vector<bool> state_mask, std::vector<std::string> action_names,
      std::vector<bool> action_mask);
  ~Last0ExportWriter();

  Status Add(Last0EpisodeOut&& part);
  // Writes the list, the .jsonl and the statistics, swaps the folder in; returns the manifest
  // section (files, counts, statistics).
  Result<Json> Finish(const Json& encoders);

 private:
  Last0ExportWriter() = default;
  std::string final_dir_, tmp_dir_, name_, dataset_;
  Last0ExportOptions options_;
  std::vector<std::string> state_names_, action_names_;
  std::vector<bool> state_mask_, action_mask_;
  std::unique_ptr<StatsAccumulator> action_stats_, state_stats_;
  std::vector<std::FILE*> ratio_files_;  // per ratio: the sample lines so far
  std::set<std::string> shared_written_;
  int64_t samples_ = 0, episodes_ = 0, files_ = 0, bytes_ = 0;
  bool finished_ = false;
};

}  // namespace lastcot
