# LIBERO (Lifelong-Robot-Learning/LIBERO scripts/create_dataset.py HDF5, robomimic layout) as
# LaST0 uses it: slow camera agentview, fast camera wrist (eye_in_hand), every frame a slow step
# with futures t + 8k (stride 8, H = 4), 8-d state (eef_pos, axis-angle, 2 gripper joints) and
# action chunks of 16 (use 8 for LIBERO-Spatial: --set assemble.action.chunk=8); state latents
# in LaST0's token vocabulary (tokenize.tokenizer below).
# path: one <task>_demo.hdf5 file or a suite folder of them (libero_10/, libero_spatial/, ...).
name: libero
input:
  format: robomimic
  path: ../shared/data/libero/libero_10
  cameras:
    agentview: obs/agentview_rgb
    wrist: obs/eye_in_hand_rgb
  # LIBERO renders OpenGL-style (upside down, data@macros_image_convention "opengl"); OpenVLA and
  # LaST0 rotate 180 degrees. DreamVLA flips vertically only: flip_vertical.
  image_rotation: rot180
  state:
    - {key: obs/ee_pos, names: [x, y, z]}
    - {key: obs/ee_ori, names: [ax, ay, az]}
    - {key: obs/gripper_states, names: [gripper_qpos_0, gripper_qpos_1]}
  action:
    key: actions
    names: [dx, dy, dz, drx, dry, drz, gripper]
  # The instruction is data@problem_info's language_instruction (null = read it from the file).
  instruction: null
  # actions[6] is robosuite's gripper command: -1 = open, +1 = close.
  gripper_open: {key: actions, index: 6, threshold: 0.0, open_above: false}
  control_rate_hz: 20
  # OpenVLA's regenerated LIBERO drops no-op steps (||action[:6]|| < 1e-4, gripper unchanged);
  # LaST0 trains on that data.
  noop_filter: {threshold: 0.0001}
ingest:
  episodes_per_shard: 256
keyframes:
  policy: stride
  stride: 8
  horizon: 4
  # LaST0 pads past the end with a black image and a zero state, with no loss mask.
  padding: zeros
tokenize:
  # The default mask leaves the two gripper_qpos dims out (LaST0: 6 x True, 2 x False).
  state: {mode: bounds_q99}
  action: {mode: bounds_q99}
  # z^s as LaST0 embeds it: vocab last0 writes the k of LaST0's state token <action_k>,
  # k = 256 - d (OpenVLA's bin d; LaST0's id is len(tokenizer) - 3 - d). For LaST0's ids
  # themselves set action_token_offset to the id of <action_0> in the checkpoint's tokenizer
  # (len(tokenizer) - 259). The assemble schema's latents.state.mapping gives the OpenVLA ids.
  tokenizer: {n_bins: 256, vocab: last0, action_token_offset: 0}
assemble:
  # LIBERO has no point clouds: the CoT is [z^v_k, z^s_k].
  modalities: [visual, state]
  latent_dtype: float16
  padded_latents: encoder
  visual_camera: agentview
  cameras: [agentview, wrist]
  action: {mode: source, chunk: 16}
  ratios: [1, 2, 4]
  shard_max_samples: 1000
encode:
  # LaST0's visual target (see configs/rlbench.yaml): Janus-Pro-1B SigLIP + aligner, mean of the
  # 576 tokens, of the slow camera's future frames.
  frames: keyframes
  batch_size: 16
  dtype: fp32
  visual:
    model: models/janus_pro_1b_siglip_aligner.pt
    cameras: [agentview]
    dim: 2048
    num_tokens: 576
    preprocess: {mode: janus, image_size: 384, mean: [0.5, 0.5, 0.5], std: [0.5, 0.5, 0.5]}
