# LIBERO HDF5 exported in the layout LaST0's own training code reads (buaaplay/last0
# scripts/train.py, SftDataset): DIR/assemble/last0/last0_libero_train.json + PNGs +
# last0_libero_train_statistics.json. As LaST0 trains on LIBERO: agentview is the slow camera
# (input_image_slow, output_image), the wrist camera the fast one, every frame a sample with
# futures t + 8k (LATENT_STRIDE 8, H = 4), 8-d state (eef_pos, axis-angle, 2 gripper joints),
# action chunks of 16 end-padded with the last action (8 for LIBERO-Spatial:
# --set assemble.action.chunk=8), OpenVLA's no-op filter and 180-degree rotation; no clouds.
name: last0_libero
input:
  format: robomimic
  path: ../shared/data/libero/libero_10
  cameras:
    agentview: obs/agentview_rgb
    wrist: obs/eye_in_hand_rgb
  image_rotation: rot180
  state:
    - {key: obs/ee_pos, names: [x, y, z]}
    - {key: obs/ee_ori, names: [ax, ay, az]}
    - {key: obs/gripper_states, names: [gripper_qpos_0, gripper_qpos_1]}
  action:
    key: actions
    names: [dx, dy, dz, drx, dry, drz, gripper]
  instruction: null
  gripper_open: {key: actions, index: 6, threshold: 0.0, open_above: false}
  control_rate_hz: 20
  noop_filter: {threshold: 0.0001}
keyframes:
  policy: stride
  stride: 8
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
assemble:
  modalities: [state]
  cameras: [agentview, wrist]
  action: {mode: source, chunk: 16}
  writers: [last0]
  last0:
    slow_camera: agentview
    fast_camera: wrist
    ratios: [1, 2, 4]
    pointclouds: none
