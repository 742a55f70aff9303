// Options of the encode stage: recipe["encode"]. Defaults are LaST0's targets (field notes,
// "What LaST0's released code actually does"); each option's comment says what it changes.
//
//   encode:
//     batch_size: 16
//     visual:    {model: models/janus_pro_1b_siglip_aligner.pt, cameras: [front]}
//     geometric: {model: models/uni3d_b_xyz.pt}
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "pipeline/json_util.h"
#include "pipeline/status.h"
#include "stages/encode/group.h"
#include "stages/encode/preprocess.h"

namespace lastcot::encode {

// One frozen encoder. The descriptive fields (architecture, layer, projection) say what the
// exported TorchScript module computes (tools/export_encoders.py writes them into its encoders.json
// and prints them); they cannot be read back from a traced file, so the recipe states them and
// they become part of the encoder identity: two recipes that differ in any of them never share
// cached latents.
struct EncoderOptions {
  std::string model;         // TorchScript file; empty = this modality is not encoded
  std::string sha256;        // expected sha256 of the file; empty = not checked (still recorded)
  std::string architecture;  // visual "siglip_vit+janus_aligner", geometric "uni3d_pointcloud_encoder"
  std::string layer = "final";
  std::string projection;    // visual "janus_aligner" | "none" | "map"; geometric "trans2embed"
  // Pooling of the module's T tokens into `tokens_per_modality` contiguous chunks, each averaged
  // (float64 sums): LaST0 uses 1 (one 2048-d vector per visual step). "none" keeps all tokens
  // (needs store_tokens).
  std::string pooling = "mean";
  int tokens_per_modality = 1;
  int64_t dim = 0;          // expected width D of each token (the output-shape check)
  int64_t num_tokens = 0;   // expected T; 0 = any
  // Also keep every token (float16) in the cache and the samples: Uni3D's 512 group tokens, so a
  // trainer can apply LaST0's trainable projector before pooling.
  bool store_tokens = false;
  bool enabled() const { return !model.empty(); }
};

struct VisualOptions : EncoderOptions {
  VisualOptions();
  std::vector<std::string> cameras;  // cameras to encode; empty = every camera with colour
  PreprocessOptions preprocess;      // Janus' VLMImageProcessor by default
};

struct GeometricOptions : EncoderOptions {
  GeometricOptions();
  GroupOptions group;            // FPS 512 centres, kNN 64, xyz only, raw coordinates
  std::string output = "groups"; // "groups": the G group tokens (CLS dropped); "cls": the CLS token
};

struct EncodeOptions {
  // "keyframes": the slow steps and future steps of DIR/keyframes/keyframes.jsonl; "all": every
  // step (visual) / every cloud frame (geometric).
  std::string frames = "keyframes";
  int batch_size = 16;           // frames per forward call, across episodes
  std::string device = "cpu";    // "cpu", "cuda", "cuda:N"
  std::string dtype = "fp32";    // compute dtype: fp32 | bf16 | fp16 (CUDA); LaST0 trains with bf16
  VisualOptions visual;
  GeometricOptions geometric;

  Status Validate() const;
  Json ToJson() const;
  static Result<EncodeOptions> FromJson(const Json& j);
};

}  // namespace lastcot::encode
