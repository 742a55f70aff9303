"""Reference values for rlbench_reader_test.cc, computed independently of the C++ reader.

Usage: /usr/bin/python3 rlbench_reference.py EPISODE_DIR OUT.json

- low_dim_obs.pkl is loaded with a restricted Unpickler: rlbench classes become a dummy class,
  numpy is allowed for its arrays, anything else is refused.
- Euler angles: scipy is not installed here, so they are computed in numpy with the extrinsic x-y-z
  formula (scipy's as_euler('xyz')), after the formula is checked on hand-built rotations.
- Depth PNGs are decoded by a small pure-Python PNG decoder (zlib + the five PNG filters), so the
  comparison does not depend on OpenCV.
"""
import json
import math
import os
import pickle
import struct
import sys
import zlib

import numpy as np

CAMERAS = ["front", "left_shoulder", "right_shoulder", "overhead", "wrist"]


class Dummy:
    def __setstate__(self, state):
        self.__dict__.update(state)


class RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if module.startswith("rlbench"):
            return Dummy
        if module.startswith("numpy"):
            return super().find_class(module, name)
        raise pickle.UnpicklingError("refused global %s.%s" % (module, name))


def euler_xyz(q):
    """scipy Rotation.from_quat([x, y, z, w]).as_euler('xyz') for one quaternion."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    cos_b = math.hypot(r[0, 0], r[1, 0])
    b = math.atan2(-r[2, 0], cos_b)
    if cos_b < 1e-7:
        return np.array([math.atan2(-r[1, 2], r[1, 1]), b, 0.0])
    return np.array([math.atan2(r[2, 1], r[2, 2]), b, math.atan2(r[1, 0], r[0, 0])])


def quat_from_extrinsic_xyz(a, b, c):
    """Quaternion (x, y, z, w) of R = Rz(c) Ry(b) Rx(a), composed from elementary quaternions."""
    def mul(p, q):  # Hamilton product, (x, y, z, w)
        px, py, pz, pw = p
        qx, qy, qz, qw = q
        return np.array([pw * qx + px * qw + py * qz - pz * qy,
                         pw * qy - px * qz + py * qw + pz * qx,
                         pw * qz + px * qy - py * qx + pz * qw,
                         pw * qw - px * qx - py * qy - pz * qz])
    qx = np.array([math.sin(a / 2), 0, 0, math.cos(a / 2)])
    qy = np.array([0, math.sin(b / 2), 0, math.cos(b / 2)])
    qz = np.array([0, 0, math.sin(c / 2), math.cos(c / 2)])
    return mul(qz, mul(qy, qx))


def check_euler():
    def close(u, v):
        d = (np.asarray(u) - np.asarray(v) + math.pi) % (2 * math.pi) - math.pi
        return np.all(np.abs(d) < 1e-9)
    # Hand-computed: single-axis rotations, and a rotation of 166 deg about y (an RLBench gripper
    # pointing down), which extrinsic x-y-z writes as (pi, pi - 166 deg, pi).
    t = math.radians(166)
    cases = [([math.sin(0.15), 0, 0, math.cos(0.15)], [0.3, 0, 0]),
             ([0, math.sin(0.25), 0, math.cos(0.25)], [0, 0.5, 0]),
             ([0, 0, math.sin(1.0), math.cos(1.0)], [0, 0, 2.0]),
             ([0, math.sin(t / 2), 0, math.cos(t / 2)], [math.pi, math.pi - t, math.pi]),
             # Gimbal lock (b = pi/2): scipy sets the last angle to 0, so a = a' - c'.
             (quat_from_extrinsic_xyz(0.7, math.pi / 2, 0.2), [0.5, math.pi / 2, 0.0])]
    for a, b, c in [(0.1, 0.2, 0.3), (-2.0, 1.2, 3.0), (3.0, -1.5, -0.5)]:
        cases.append((quat_from_extrinsic_xyz(a, b, c), [a, b, c]))
    for q, want in cases:
        got = euler_xyz(q)
        if not close(got, want):
            sys.exit("euler check failed for %s: %s != %s" % (q, got, want))


def wrap(a):
    a = math.fmod(a, 2 * math.pi)
    if a < 0:
        a += 2 * math.pi
    return 0.0 if a >= 2 * math.pi else a


def read_png(path):
    """8-bit RGB, non-interlaced PNG -> uint8 (H, W, 3) in R, G, B order."""
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    pos, idat = 8, b""
    while pos < len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            w, h, depth, color, _, _, interlace = struct.unpack(">IIBBBBB", body)
            assert (depth, color, interlace) == (8, 2, 0), path
        elif kind == b"IDAT":
            idat += body
        elif kind == b"IEND":
            break
    raw = zlib.decompress(idat)
    bpp, stride = 3, w * 3
    out = np.zeros((h, stride), np.uint8)
    prev = bytearray(stride)
    for row in range(h):
        f = raw[row * (stride + 1)]
        line = bytearray(raw[row * (stride + 1) + 1:(row + 1) * (stride + 1)])
        for x in range(stride):
            a = line[x - bpp] if x >= bpp else 0
            b = prev[x]
            c = prev[x - bpp] if x >= bpp else 0
            if f == 1:
                line[x] = (line[x] + a) & 255
            elif f == 2:
                line[x] = (line[x] + b) & 255
            elif f == 3:
                line[x] = (line[x] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                line[x] = (line[x] + pred) & 255
        out[row] = np.frombuffer(bytes(line), np.uint8)
        prev = line
    return out.reshape(h, w, 3)


def main():
    episode, out_path = sys.argv[1], sys.argv[2]
    check_euler()
    with open(os.path.join(episode, "low_dim_obs.pkl"), "rb") as f:
        demo = RestrictedUnpickler(f).load()
    obs = demo._observations
    n = len(obs)
    pose = np.array([o.gripper_pose for o in obs])
    grip = [float(o.gripper_open) for o in obs]
    euler = [[wrap(a) for a in euler_xyz(p[3:7])] for p in pose]
    ref = {
        "steps": n,
        "gripper_open": grip,
        "state_last0": [list(pose[i, :3]) + euler[i] + [grip[i]] for i in range(n)],
        "state_gripper_pose": [list(pose[i]) + [grip[i]] for i in range(n)],
        "state_joint_positions": [list(o.joint_positions) + [float(o.gripper_open)] for o in obs],
        "action": [list(pose[min(i + 1, n - 1), :3] - pose[i, :3]) + euler[min(i + 1, n - 1)] +
                   [grip[min(i + 1, n - 1)]] for i in range(n)],
        "joint_velocities": [list(o.joint_velocities) for o in obs],
        "cameras": {},
        "depth_samples": [],
    }
    for cam in CAMERAS:
        ref["cameras"][cam] = {
            "near": [float(o.misc[cam + "_camera_near"]) for o in obs],
            "far": [float(o.misc[cam + "_camera_far"]) for o in obs],
            "intrinsics": [list(np.ravel(o.misc[cam + "_camera_intrinsics"])) for o in obs],
            "extrinsics": [list(np.ravel(o.misc[cam + "_camera_extrinsics"])) for o in obs],
        }
    rng = np.random.default_rng(0)
    for cam in CAMERAS:
        for step in (0, n // 2, n - 1):
            rgb = read_png(os.path.join(episode, "%s_depth" % cam, "%d.png" % step)).astype(np.float64)
            d = (rgb[..., 0] * 65536 + rgb[..., 1] * 256 + rgb[..., 2]) / (2**24 - 1)
            near = obs[step].misc[cam + "_camera_near"]
            far = obs[step].misc[cam + "_camera_far"]
            metres = near + d * (far - near)
            pixels = [(0, 0), (127, 127), (64, 31)] + [tuple(p) for p in rng.integers(0, 128, (20, 2))]
            ref["depth_samples"].append({
                "camera": cam, "step": step,
                "pixels": [[int(r), int(c), float(metres[r, c])] for r, c in pixels]})
    with open(out_path, "w") as f:
        json.dump(ref, f)


if __name__ == "__main__":
    main()
