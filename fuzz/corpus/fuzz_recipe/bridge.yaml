# BridgeData V2 (WidowX) in Open-X-Embodiment RLDS form, e.g. the debug split shipped in
# tests/data/bridge_debug/1.0.0 or a full bridge_dataset/1.0.0 download.
name: bridge
input:
  format: rlds
  path: tests/data/bridge_debug/1.0.0
  split: train
  cameras:
    primary: steps/observation/image_0
    secondary: steps/observation/image_1
  state:
    key: steps/observation/state
    # Octo's bridge proprio: end-effector xyz, roll/pitch/yaw, gripper opening.
    names: [x, y, z, roll, pitch, yaw, gripper]
  action:
    key: steps/action
    names: [dx, dy, dz, droll, dpitch, dyaw, gripper]
  language: steps/language_instruction
  # action[6] is the commanded gripper: 1 = open, 0 = closed.
  gripper_open: {source: action, index: 6, threshold: 0.5, open_above: true}
  control_rate_hz: 5
ingest:
  episodes_per_shard: 256
keyframes:
  # Dense teleop data: every frame is a slow step, its futures are t + 8k (LaST0's LIBERO
  # stride; change with --set keyframes.stride=4).
  policy: stride
  stride: 8
  horizon: 4
  padding: repeat_last
tokenize:
  state: {mode: bounds_q99}
  action: {mode: bounds_q99}
  tokenizer: {n_bins: 256, vocab_size: 32000}
assemble:
  modalities: [state]
  cameras: [primary]
  action: {mode: source, chunk: 4}
  ratios: [1, 2, 4]
  shard_max_samples: 1000
