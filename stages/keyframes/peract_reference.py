#!/usr/bin/python3
"""Reference keyframe discovery, used by keyframes_test.cc to check the C++ port exactly.

stdin:  {"cases": [{"variant": "peract" | "clamped" | "lift3d",
                    "gripper_open": [float, ...],            # one per step
                    "joint_velocities": [[float, ...], ...], # one row per step
                    "stopping_delta": 0.1,                   # optional
                    "min_gap": 5}, ...]}                     # optional, lift3d only
stdout: {"results": [[keyframe indices], ...]}               # one list per case
Exit status 3 (message on stderr) when numpy is missing, so the test can skip.

"peract" is PerAct's helpers/demo_loading_utils.py::keypoint_discovery as published (including
the Python negative-index wrap in _is_stopped at i = 0, 1). "clamped" is the 3D Diffuser Actor
variant (indices clamped with max(0, .)). "lift3d" is LIFT3D's RLBench fork: the same heuristic,
with the previous keyframe dropped whenever the newest one is within min_gap steps of it, checked
on every loop iteration and without PerAct's post-pass.
"""
import json
import sys
from types import SimpleNamespace

try:
    import numpy as np
except ImportError:
    sys.stderr.write("peract_reference.py: numpy is not installed\n")
    sys.exit(3)


# --- PerAct, verbatim -----------------------------------------------------------------------
def _is_stopped(demo, i, obs, stopped_buffer, delta=0.1):
    next_is_not_final = i == (len(demo) - 2)
    gripper_state_no_change = (
            i < (len(demo) - 2) and
            (obs.gripper_open == demo[i + 1].gripper_open and
             obs.gripper_open == demo[i - 1].gripper_open and
             demo[i - 2].gripper_open == demo[i - 1].gripper_open))
    small_delta = np.allclose(obs.joint_velocities, 0, atol=delta)
    stopped = (stopped_buffer <= 0 and small_delta and
               (not next_is_not_final) and gripper_state_no_change)
    return stopped


def keypoint_discovery(demo, stopping_delta=0.1):
    episode_keypoints = []
    prev_gripper_open = demo[0].gripper_open
    stopped_buffer = 0
    for i, obs in enumerate(demo):
        stopped = _is_stopped(demo, i, obs, stopped_buffer, stopping_delta)
        stopped_buffer = 4 if stopped else stopped_buffer - 1
        # If change in gripper, or end of episode.
        last = i == (len(demo) - 1)
        if i != 0 and (obs.gripper_open != prev_gripper_open or
                       last or stopped):
            episode_keypoints.append(i)
        prev_gripper_open = obs.gripper_open
    if len(episode_keypoints) > 1 and (episode_keypoints[-1] - 1) == \
            episode_keypoints[-2]:
        episode_keypoints.pop(-2)
    return episode_keypoints


# --- 3D Diffuser Actor: same, with demo[max(0, i - k)] ----------------------------------------
def _is_stopped_clamped(demo, i, obs, stopped_buffer, delta=0.1):
    next_is_not_final = i == (len(demo) - 2)
    gripper_state_no_change = i < (len(demo) - 2) and (
        obs.gripper_open == demo[i + 1].gripper_open
        and obs.gripper_open == demo[max(0, i - 1)].gripper_open
        and demo[max(0, i - 2)].gripper_open == demo[max(0, i - 1)].gripper_open
    )
    small_delta = np.allclose(obs.joint_velocities, 0, atol=delta)
    stopped = (
        stopped_buffer <= 0
        and small_delta
        and (not next_is_not_final)
        and gripper_state_no_change
    )
    return stopped


def keypoint_discovery_clamped(demo, stopping_delta=0.1):
    episode_keypoints = []
    prev_gripper_open = demo[0].gripper_open
    stopped_buffer = 0
    for i, obs in enumerate(demo):
        stopped = _is_stopped_clamped(demo, i, obs, stopped_buffer, stopping_delta)
        stopped_buffer = 4 if stopped else stopped_buffer - 1
        last = i == (len(demo) - 1)
        if i != 0 and (obs.gripper_open != prev_gripper_open or last or stopped):
            episode_keypoints.append(i)
        prev_gripper_open = obs.gripper_open
    if len(episode_keypoints) > 1 and (episode_keypoints[-1] - 1) == episode_keypoints[-2]:
        episode_keypoints.pop(-2)
    return episode_keypoints


# --- LIFT3D's fork: PerAct's _is_stopped (with the wrap) and an in-loop merge ------------------
def keypoint_discovery_lift3d(demo, stopping_delta=0.1, min_gap=5):
    keypoints = []
    prev_gripper_open = demo[0].gripper_open
    stopped_buffer = 0
    for i, obs in enumerate(demo):
        stopped = _is_stopped(demo, i, obs, stopped_buffer, stopping_delta)
        stopped_buffer = 4 if stopped else stopped_buffer - 1
        last = i == (len(demo) - 1)
        if i != 0 and (obs.gripper_open != prev_gripper_open or last or stopped):
            keypoints.append(i)
        prev_gripper_open = obs.gripper_open
        # Checked on every iteration (not only right after an append), as LIFT3D does.
        if len(keypoints) > 1 and keypoints[-1] - min_gap <= keypoints[-2]:
            keypoints.pop(-2)
    return keypoints


def main():
    request = json.load(sys.stdin)
    results = []
    for case in request["cases"]:
        gripper = case["gripper_open"]
        vel = case["joint_velocities"]
        if len(gripper) != len(vel):
            raise ValueError("gripper_open and joint_velocities lengths differ")
        demo = [SimpleNamespace(gripper_open=float(g), joint_velocities=np.asarray(v, dtype=np.float64))
                for g, v in zip(gripper, vel)]
        delta = case.get("stopping_delta", 0.1)
        variant = case["variant"]
        if variant == "peract":
            kp = keypoint_discovery(demo, delta)
        elif variant == "clamped":
            kp = keypoint_discovery_clamped(demo, delta)
        elif variant == "lift3d":
            kp = keypoint_discovery_lift3d(demo, delta, case.get("min_gap", 5))
        else:
            raise ValueError("unknown variant " + variant)
        results.append([int(k) for k in kp])
    json.dump({"results": results}, sys.stdout)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
