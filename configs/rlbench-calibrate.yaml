# configs/rlbench.yaml's episode with every camera with depth registered to the Panda from the
# robot itself (the calibrate stage, docs/calibrate.md): franka_description's meshes
# (../shared/data/robots/panda) posed by the recorded joint positions, the overhead camera as the
# anchor whose extrinsic defines the world (RLBench's Panda stands on a table, not at the world
# origin), the front camera registered and, with verdict ok, used by pointcloud.
name: rlbench-calibrate
input:
  format: rlbench
  path: ../shared/data/rlbench/reach_target
  cameras: [front, overhead]
  depth: true
  state: joint_positions
keyframes:
  policy: peract
  horizon: 4
  padding: repeat_last
calibrate:
  robot:
    urdf: ../shared/data/robots/panda/panda.urdf
    base_link: panda_link0
    # RLBench's state columns -> the URDF's joints. CoppeliaSim's Panda reads joints 2-6 a little
    # off franka_description's convention (joint 4 by 4.03 degrees): offsets in radians, fitted
    # from RLBench's own gripper_pose against forward kinematics (docs/calibrate.md#rlbench).
    joints:
      panda_joint1: joint_0
      panda_joint2: {column: joint_1, offset: 0.0074351}
      panda_joint3: {column: joint_2, offset: -0.0003665}
      panda_joint4: {column: joint_3, offset: 0.0704066}
      panda_joint5: {column: joint_4, offset: -0.0001222}
      panda_joint6: {column: joint_5, offset: 0.0048520}
      panda_joint7: joint_6
      # RLBench records open (1) / closed (0), not the finger travel: open is 0.04 m.
      panda_finger_joint1: {column: gripper_open, scale: 0.04}
    world_from_base: {anchor: overhead}
  cameras: [front, overhead]
pointcloud:
  cameras: [front]
  frames: keyframes
  crop: {min: [-1.5, -1.5, 0.76], max: [1.5, 1.5, 3.0], bounds: open}
  num_points: 1024
  padding: zeros
tokenize:
  state: {mode: bounds_q99}
  action: {mode: bounds_q99}
  tokenizer: {n_bins: 256, vocab: last0, action_token_offset: 0}
assemble:
  modalities: [state]
  latent_dtype: float16
  cameras: [front]
  action: {mode: keyframe_delta, chunk: 1, delta_dims: [0, 1, 2]}
