# RLBench demos exported in the layout LaST0's own training code reads (buaaplay/last0
# scripts/train.py, SftDataset): DIR/assemble/last0/last0_rlbench_train.json + PNGs + .npy clouds
# + last0_rlbench_train_statistics.json. As LaST0's released RLBench pipeline: LIFT3D's keyframe
# variant, front camera for the slow and the fast image, LIFT3D's crop and FPS to 1,024 points,
# 7-d state (xyz, Euler xyz wrapped to [0, 2 pi), gripper_open) and 7-d keyframe actions (delta
# xyz, absolute Euler, gripper); futures past the end are a black PNG, a zero cloud, a zero state.
# Train with: --data_path DIR/assemble/last0/last0_rlbench_train.json (docs/last0.md).
name: last0_rlbench
input:
  format: rlbench
  path: ../shared/data/rlbench/reach_target
  cameras: [front]
  depth: true
  state: last0
keyframes:
  policy: lift3d
  horizon: 4
  padding: zeros
tokenize:
  state: {mode: bounds_q99}
  action: {mode: bounds_q99}
  # z^s as LaST0 embeds it: vocab last0 writes the k of LaST0's state token <action_k>,
  # k = 256 - d (OpenVLA's bin d; LaST0's id is len(tokenizer) - 3 - d). For LaST0's ids
  # themselves set action_token_offset to the id of <action_0> in the checkpoint's tokenizer
  # (len(tokenizer) - 259). The assemble schema's latents.state.mapping gives the OpenVLA ids.
  # The export carries raw output_state (LaST0 tokenizes online); the ids are z_state.npy
  # with --set 'assemble.writers=[webdataset, last0]'.
  tokenizer: {n_bins: 256, vocab: last0, action_token_offset: 0}
pointcloud:
  cameras: [front]
  frames: keyframes
  crop: {min: [-1.5, -1.5, 0.76], max: [1.5, 1.5, 3.0], bounds: open}
  num_points: 1024
  padding: zeros
assemble:
  # LaST0 computes its latent targets online from the exported images and clouds; add an encode:
  # section, visual/geometric here and last0.latents: true to export precomputed ones too.
  modalities: [state]
  cameras: [front]
  action: {mode: keyframe_delta, chunk: 1, delta_dims: [0, 1, 2]}
  writers: [last0]
  last0:
    slow_camera: front
    fast_camera: front
    ratios: [1, 2, 4]
    pointclouds: required
