# configs/rlbench.yaml plus LaST0's frozen-encoder latents: every sample carries, per future
# step, [z^v_k, z^p_k, z^s_k] (visual, geometric, state). The encode section names model files
# that exist only after an export (tools/export_encoders.py, docs/encoders.md); to run every
# code path without them, point it at the random-weight fixtures:
#   --set encode.visual.model=tests/data/encoders/tiny_random_siglip_aligner.pt
#   --set encode.visual.dim=128
#   --set encode.geometric.model=tests/data/encoders/tiny_random_uni3d_xyz.pt
#   --set encode.geometric.dim=96
name: rlbench
input:
  format: rlbench
  path: ../shared/data/rlbench/reach_target
  cameras: [front]
  depth: true
  state: last0
keyframes:
  policy: peract
  horizon: 4
  padding: repeat_last
tokenize:
  # mask defaults to every dimension but gripper_open (LaST0: 6 x True, then False)
  state: {mode: bounds_q99}
  action: {mode: bounds_q99}
  # z^s as LaST0 embeds it: vocab last0 writes the k of LaST0's state token <action_k>,
  # k = 256 - d (OpenVLA's bin d; LaST0's id is len(tokenizer) - 3 - d). For LaST0's ids
  # themselves set action_token_offset to the id of <action_0> in the checkpoint's tokenizer
  # (len(tokenizer) - 259). The assemble schema's latents.state.mapping gives the OpenVLA ids.
  tokenizer: {n_bins: 256, vocab: last0, action_token_offset: 0}
assemble:
  # LaST0's interleaving per future step: [z^v_k, z^p_k, z^s_k].
  modalities: [visual, geometric, state]
  latent_dtype: float16
  cameras: [front]
  action: {mode: keyframe_delta, chunk: 1, delta_dims: [0, 1, 2]}
  ratios: [1, 2, 4]
pointcloud:
  # LaST0's clouds (LIFT3D's RLBench env): front camera, crop x, y in (-1.5, 1.5), z in
  # (0.76, 3.0) with strict bounds, FPS to 1,024 points, zero padding when fewer remain.
  cameras: [front]
  frames: keyframes
  crop: {min: [-1.5, -1.5, 0.76], max: [1.5, 1.5, 3.0], bounds: open}
  num_points: 1024
  padding: zeros
encode:
  # LaST0's frozen targets: Janus-Pro-1B's SigLIP-L/16-384 (final layer after the final
  # LayerNorm) + Janus' aligner MLP, mean of the 576 tokens -> 2048-d; Uni3D-B group tokens of the
  # 1,024-point cloud (xyz only, raw coordinates, 512 FPS centres x 64 neighbours) -> mean 1024-d,
  # all 512 tokens kept too (float16) for LaST0's trainable projector. Export the model files
  # once with tools/export_encoders.py --janus DIR --uni3d FILE --out models (docs/encoders.md);
  # the tests point these at the random-weight fixtures in tests/data/encoders.
  frames: keyframes
  batch_size: 16
  dtype: fp32            # LaST0 computes its targets in bf16: --set encode.dtype=bf16
  visual:
    model: models/janus_pro_1b_siglip_aligner.pt
    cameras: [front]
    dim: 2048
    num_tokens: 576
    preprocess: {mode: janus, image_size: 384, mean: [0.5, 0.5, 0.5], std: [0.5, 0.5, 0.5]}
  geometric:
    model: models/uni3d_b_xyz.pt
    dim: 1024
    num_group: 512
    group_size: 64
    input: xyz
    store_tokens: true
