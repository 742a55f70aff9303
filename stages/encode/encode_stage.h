// Encode stage: the frozen-encoder latents of every frame the samples need, per (episode, frame,
// camera, encoder), in a latent cache keyed by encoder identity.
//
// Reads DIR/ingest (colour images), DIR/keyframes/keyframes.jsonl (which frames, with
// frames: keyframes) and, for geometric latents, DIR/pointcloud (the sampled clouds). Writes
//   DIR/encode/cache/<modality>-<key>/encoder.json   the encoder identity (key = its sha256[:16])
//   DIR/encode/cache/<modality>-<key>/<xx>/<h>.pb    pb::encode::EpisodeLatents (latents.proto)
//                                                    per episode (h = sha256 of the episode id)
//   DIR/encode/latents.jsonl   per ingested episode, in ingest order: {"id", "<modality>": {"file",
//                              "sha256", "frames", "computed", "reused"}} or {"id", "error"}
//   DIR/encode/failed.jsonl    {"id", "error"} per failed episode
//   DIR/encode/manifest.json   options, encoder identities, counts
//
// Encoder identity = model file sha256, architecture, layer, projection, pooling, preprocessing
// (visual) or grouping (geometric), dtype. A different identity is a different cache folder, so
// latents of two encoders are never mixed; a cached frame is reused only when its input bytes
// hash the same. Changing keyframes or stride therefore computes only the frames it adds.
//
// Work flow: episodes are read in order; decoding, PIL-exact preprocessing and point grouping run
// on the thread pool; one in-order consumer fills batches of `batch_size` frames across episodes,
// runs the TorchScript module (libtorch intra-op threads, or CUDA), pools and writes each episode
// when all its frames are done. Batches are formed in input order, so their composition does not
// depend on the thread count. A frame that cannot be encoded (undecodable image, too few points)
// fails its episode with a message naming model, episode, step and camera; a model that is
// missing, not TorchScript, or returns the wrong shape stops the stage.
#pragma once

#include "pipeline/json_util.h"
#include "pipeline/stage.h"

namespace lastcot {

Result<StageOutcome> RunEncode(const CommonOptions& common, const Json& recipe);

}  // namespace lastcot
