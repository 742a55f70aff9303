// Assemble stage: writes the sharded, interleaved CoT dataset as WebDataset tar shards, one
// sample per slow step, readable with Python's tarfile + numpy alone.
//
//   DIR/assemble/<dataset>-<split>-NNNNNN.tar   samples, an episode's samples never split
//   DIR/assemble/episodes.jsonl                 episode -> shard, first key, sample count
//   DIR/assemble/dataset_statistics.json        copy of the tokenize stage's statistics
//   DIR/assemble/manifest.json                  shards (samples, bytes, sha256), schema,
//                                               modality order, statistics, effective recipe
//
// A sample with key K (= "<episode ordinal:08d>_<slow step:06d>") holds
//   K.meta.json        episode id, step, future steps + validity, instruction, modality order,
//                      anchors for fast:slow ratios
//   K.<camera>.jpg|png the current images, the source's bytes
//   K.state.npy        float32 (D,)     current proprio state, raw units
//   K.action.npy       float32 (C, A)   the action chunk (C = assemble.action.chunk)
//   K.future_state.npy float32 (H, D)   raw future states (zeros where padded with zeros)
//   K.future_valid.npy bool (H,)        false where the future step was padded
//   K.z_state.npy      int32 (H, D)     the state latent targets: tokens of the future states
//                                       in the vocabulary of tokenize.tokenizer.vocab (OpenVLA,
//                                       LaST0's <action_i> or bin indices); the schema's
//                                       latents.state.mapping converts between them
//   K.z_visual.npy     float16 (H, Dv)  visual latents of the future frames (encode stage;
//                                       (H, chunks, Dv) with tokens_per_modality > 1)
//   K.z_geometric.npy  float16 (H, Dg)  geometric latents of the future clouds
//   K.z_<m>_tokens.npy float16 (H, T, D) every token, when encode stored them (store_tokens)
// A padded future step (future_valid false) holds, in every array, what the repeated step holds
// (keyframes.padding: repeat_last), or, at index -1 (padding: zeros), a zero state, the tokens of
// the zero state, and zero latents or the encoder's latent of a black image / zero cloud
// (padded_latents: encoder). docs/output.md, "Padded futures". Latents float32 by option.
// The CoT sequence is, for k in 0..H-1, for m in manifest["schema"]["modality_order"]: z_m[k].
//
// Episodes the validate stage found errors in are left out when its recipe has
// `validate.quarantine: true`; the manifest lists them with the reasons (counts.quarantined).
//
// With `writers: [..., last0]` the same samples are also written in the layout LaST0's own
// training code reads, under DIR/assemble/last0/ (formats/last0/last0_export.h).
#pragma once

#include <string>
#include <vector>

#include "formats/last0/last0_export.h"
#include "pipeline/json_util.h"
#include "pipeline/stage.h"

namespace lastcot {

struct AssembleOptions {
  std::string split = "train";  // used in shard names
  // Latent modalities in CoT order. Known: "visual", "geometric" (from the encode stage, which
  // must have the matching encoder) and "state" (always).
  std::vector<std::string> modalities = {"state"};
  // dtype of z_visual / z_geometric: "float16" (LaST0's bf16 targets fit in it with room to
  // spare; half the bytes of float32) or "float32".
  std::string latent_dtype = "float16";
  // Latents of zero-padded future steps (index -1, future_valid false): "zeros", or "encoder":
  // the encoder's latent of a black image / an all-zero cloud, which is what LaST0 pads with and
  // trains on (with keyframes.padding: zeros). No effect with padding repeat_last (a padded step
  // repeats a real frame and gets its latent) or drop.
  std::string padded_latents = "zeros";
  // The camera whose visual latents fill z_visual; empty = the one camera encode encoded.
  std::string visual_camera;
  std::vector<std::string> cameras;  // current images to include; empty = all cameras
  // Action per sample. "source": the source's actions [t, t + chunk), end-padded with the last
  // action. "keyframe_delta": LaST0's RLBench keyframe action computed from states: the state of
  // the first future step with `delta_dims` replaced by their change since the slow step
  // (delta xyz, absolute Euler, gripper for LaST0's 7-d state); chunk must be 1.
  std::string action_mode = "source";
  int chunk = 1;
  std::vector<int> delta_dims = {0, 1, 2};
  // fast:slow ratios a loader may train with; each sample lists the key of its anchor sample
  // (sample index (i // r) * r of the same episode) for each r.
  std::vector<int> ratios = {1, 2, 4};
  // Output writers: "webdataset" (the tar shards above) and/or "last0" (LaST0's JSON list,
  // PNGs, .npy clouds and statistics, options in `last0`).
  std::vector<std::string> writers = {"webdataset"};
  Last0ExportOptions last0;
  int64_t shard_max_samples = 1000;         // samples per tar shard
  int64_t shard_max_bytes = int64_t{1} << 30;  // bytes per tar shard (an episode is never split)

  Status Validate() const;
  Json ToJson() const;
  static Result<AssembleOptions> FromJson(const Json& j);
};

Result<StageOutcome> RunAssemble(const CommonOptions& common, const Json& recipe);

}  // namespace lastcot
