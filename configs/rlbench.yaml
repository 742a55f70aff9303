# RLBench demos as LaST0 prepares them: front camera, PerAct keyframes, H = 4, 7-d state
# (gripper xyz, Euler xyz of the gripper quaternion wrapped to [0, 2 pi), gripper_open), the
# 7-d keyframe action (delta xyz, absolute Euler, gripper) and LaST0's point clouds. Runs on the
# shipped data alone: the samples carry the state latents z^s, in LaST0's token vocabulary
# (tokenize.tokenizer below); configs/rlbench-encode.yaml adds the frozen-encoder latents z^v and
# z^p (it needs exported encoder models).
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
  # Only the state latents: z^v and z^p need the encode stage (configs/rlbench-encode.yaml).
  modalities: [state]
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
