# ALOHA bimanual teleop episodes (tonyzhaozh/aloha record_episodes.py: one episode_<N>.hdf5 per
# episode, 50 Hz) to LaST0's dual-arm form: 14-DoF, per arm the end-effector delta pose (dx, dy,
# dz in the arm's base frame, droll, dpitch, dyaw of R_target * R_now^T, Euler xyz) and the gripper,
# concatenated left then right (the paper's "14 DoF by concatenating"). ALOHA records joints only:
# the end-effector poses come from forward kinematics of the ViperX 300 URDF.
# path: the folder of episode_<N>.hdf5 files of one task.
name: aloha
input:
  format: teleop
  layout: aloha  # state observations/qpos (14), joint_velocities observations/qvel, 50 Hz
  path: data/aloha/aloha_transfer_cube
  # cam_high is the slow (third-person) camera; raw (T, 480, 640, 3) arrays or compress=True JPEG
  # rows are both read. compress_len's row order is the recorder's camera_names, which the file
  # does not store: without `lengths` the zero padding is cut, which is exact for JPEG.
  cameras: [cam_high, cam_left_wrist, cam_right_wrist]
  instruction: "transfer the cube"
  kinematics:
    # Not shipped: the xacro-expanded vx300s.urdf of interbotix_xsarm_descriptions (robot_name
    # vx300s). The tests use formats/urdf/testdata/sixdof_test_arm.urdf (same link names, made-up
    # lengths).
    urdf: robots/vx300s.urdf
    # ALOHA's /action is the leader arms' joint positions: the delta from the follower's pose to
    # the pose the leader commands. action_from: observed uses the next step's follower pose.
    action_from: commanded
    commanded_key: action
    delta_frame: base
    arms:
      # qpos / action columns: left waist..wrist_rotate (0-5), left gripper (6), right (7-12, 13).
      # The gripper columns are ALOHA's normalised positions (0 closed .. 1 open).
      - {name: left, base_link: vx300s/base_link, tip_link: vx300s/ee_gripper_link,
         joints_key: observations/qpos, joint_columns: [0, 1, 2, 3, 4, 5],
         gripper_column: 6, gripper_threshold: 0.5, gripper_open_above: true}
      - {name: right, base_link: vx300s/base_link, tip_link: vx300s/ee_gripper_link,
         joints_key: observations/qpos, joint_columns: [7, 8, 9, 10, 11, 12],
         gripper_column: 13, gripper_threshold: 0.5, gripper_open_above: true}
  # Keyframes' gripper signal (PerAct's heuristic is not used here: dense data, stride policy).
  gripper_open: {key: observations/qpos, index: 6, threshold: 0.5, open_above: true}
ingest:
  episodes_per_shard: 64
keyframes:
  # Dense 50 Hz data: every frame a slow step, futures t + 8k (LaST0's LIBERO stride), H = 4.
  policy: stride
  stride: 8
  horizon: 4
  padding: zeros
tokenize:
  # The default masks leave the two gripper dims out (names containing "gripper").
  state: {mode: bounds_q99}
  action: {mode: bounds_q99}
assemble:
  # No depth on ALOHA: the CoT is [z^v_k, z^s_k].
  modalities: [visual, state]
  latent_dtype: float16
  padded_latents: encoder
  visual_camera: cam_high
  cameras: [cam_high, cam_left_wrist, cam_right_wrist]
  action: {mode: source, chunk: 16}
  ratios: [1, 2, 4]
  shard_max_samples: 1000
encode:
  # LaST0's visual target (see configs/rlbench.yaml) of the slow camera's future frames.
  frames: keyframes
  batch_size: 16
  dtype: fp32
  visual:
    model: models/janus_pro_1b_siglip_aligner.pt
    cameras: [cam_high]
    dim: 2048
    num_tokens: 576
    preprocess: {mode: janus, image_size: 384, mean: [0.5, 0.5, 0.5], std: [0.5, 0.5, 0.5]}
