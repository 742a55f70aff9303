#!/usr/bin/python3
"""Camera calibration (the calibrate stage) end to end on the shared RLBench episode.

Usage: calibrate_test.py LASTCOT_RUN REPO_DIR SHARED_DATA_DIR

Prints "SKIP: ..." and passes when SHARED_DATA_DIR/rlbench/reach_target or
SHARED_DATA_DIR/robots/panda is absent. stdlib + numpy only.

configs/rlbench-calibrate.yaml (front registered to the Panda, overhead the anchor) on a task of
two episodes: episode0 the shared episode as it is, episode1 a copy whose front depth PNGs are all
zero (RLBench's packed depth 0 = the near plane, 0.01 m, below calibrate.min_depth_m: no usable
depth), so that one camera fails while the episode converts. With the real lastcot-run:

  1. pointcloud: episode0's front clouds are built with the calibrated extrinsic, episode1's with
     the source's (EpisodeClouds.extrinsics, counts.extrinsics = {calibrated: 1, source: 1}); a
     numpy back-projection of the ingested depth with each pose is the oracle (every cloud point
     is one of those back-projected points to 1e-5 m, and not one of the other pose's). A camera
     failure is no episode failure: lastcot-run exits 0 and both episodes convert.
  2. calibrate.jsonl: episode0 front ok, within 10 mm / 1 deg of RLBench's stored (exact)
     extrinsic, change_mm / change_deg as numpy computes them from prior and result; overhead
     the anchor (ok, its own extrinsic kept); the two episodes' overhead data are the same, so
     their world_from_base are the same numbers; that base pose against RLBench's own record of
     the gripper (a numpy forward kinematics of the URDF, parsed with ElementTree, at every
     step's joint_positions from low_dim_obs.pkl: TCP within 15 mm of gripper_pose); episode1's
     front failed with reasons naming the camera; previews for both episodes (an unregistered
     camera has none).
  3. determinism: --threads 1 and 2 give byte-identical DIR/calibrate (previews included) and
     DIR/pointcloud; lastcot-calibrate --shard-index 0/1 --num-shards 2 then --reduce gives
     byte-identical DIR/calibrate (calibrate.jsonl, failed.jsonl, previews, manifest.json).
  4. a re-run is up to date (every stage but validate says so, manifests untouched; validate
     re-runs once, see check_up_to_date; the run after is all up to date); a changed calibrate
     option (verdict.max_rms_mm: 0.001) re-runs calibrate (every camera failed: the anchor
     first, so front too) and pointcloud, which then uses the source's extrinsics.
  5. validate (a validate: section added with --set): report.json's "calibration" section has the
     stage's counts, report.html its "Camera calibration" section.
  6. a wrist camera (calibrate.wrist_cameras: {wrist: {link: panda_hand}}, episode0 alone): every
     step's calibrated world_from_camera within 10 mm / 1 deg of RLBench's stored one, and the
     wrist's clouds built with the pose of their own step (per-step numpy back-projection).

calibrate.frames is cut to 4 (default 6): registration cost is linear in it, and 4 distinct
configurations still exceed min_configurations (3); front's change is the same either way
(8.21 mm / 0.318 deg with 4, 8.06 mm / 0.295 deg with 6); the wrist run uses 6. ~75 s on 2 cores
(6 lastcot-run runs and one sharded lastcot-calibrate).
"""
import glob
import json
import os
import pickle
import re
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
import zlib

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import consumer_test as ct  # noqa: E402  (TFRecord reader, protobuf wire-format fields)

EP0 = "reach_target/variation0/episode0"
EP1 = "reach_target/variation0/episode1"
CAMERAS = ("front", "overhead")
POINT_TOL = 1e-5  # metres: float32 clouds of points 1-3 m away are exact to ~2e-7
# metres: the calibrated base pose puts the URDF's TCP 9.5 mm (max; mean 8.8, a constant
# (1.9, 5.6, 6.5) mm in the world) from RLBench's gripper_pose: the anchor's registration error,
# which every camera placed through it inherits (front's 8 mm change from its exact extrinsic).
TCP_TOL = 0.015


decode = ct.decode  # protobuf wire bytes -> dict (no google.protobuf here)


# pipeline/episode.proto (only what is used here)
CAMERA_PB = {1: ("name", "str", False), 7: ("depth_width", "int", False),
             8: ("depth_height", "int", False), 9: ("depth_m", "bytes", True),
             10: ("intrinsics", "f64", True), 11: ("world_from_camera", "f64", True)}
EPISODE_PB = {1: ("id", "str", False), 11: ("cameras", CAMERA_PB, True)}
# pipeline/cloud.proto
FRAME_PB = {1: ("step", "int", False), 2: ("valid", "bool", False), 4: ("num_points", "int", False),
            5: ("num_valid", "int", False), 7: ("xyz", "bytes", False), 9: ("mask", "bytes", False)}
CLOUDS_PB = {1: ("id", "str", False), 2: ("error", "str", False), 3: ("cameras", "str", True),
             5: ("frames", FRAME_PB, True), 7: ("extrinsics", "str", True)}


def clouds(ws):
    out = {}
    for path in sorted(glob.glob(os.path.join(ws, "pointcloud", "clouds-*.tfrecord"))):
        for r in ct.read_tfrecord(path):
            e = decode(r, CLOUDS_PB)
            out[e["id"]] = e
    return out


def ingested(ws):
    """{episode id: {camera: (depth (T,h,w) f4, K (T,3,3), W (T,4,4))}} from DIR/ingest."""
    man = json.load(open(os.path.join(ws, "ingest", "manifest.json")))
    eps = {}
    for shard in man["shards"]["episodes"]:
        for r in ct.read_tfrecord(os.path.join(ws, "ingest", shard["file"])):
            e = decode(r, EPISODE_PB)
            cams = {}
            for c in e["cameras"]:
                h, w = c["depth_height"], c["depth_width"]
                cams[c["name"]] = (
                    np.stack([np.frombuffer(d, "<f4").reshape(h, w) for d in c["depth_m"]]),
                    np.array(c["intrinsics"]).reshape(-1, 3, 3),
                    np.array(c["world_from_camera"]).reshape(-1, 4, 4))
            eps[e["id"]] = cams
    return eps


def load_jsonl(path):
    with open(path) as f:
        return [json.loads(l) for l in f if l.strip()]


def tree(path):
    """{relative path: bytes} of every file under path."""
    out = {}
    for d, _, fs in os.walk(path):
        for f in fs:
            p = os.path.join(d, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, path)] = fh.read()
    return out


# --- geometry (the numpy oracle) ---------------------------------------------------------------
def pose_difference(a, b):
    """(|t_a - t_b| metres, angle of R_a^T R_b degrees): what change_mm / change_deg report."""
    c = np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1, 1)
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), float(np.degrees(np.arccos(c)))


def back_project(depth, K, W):
    """world = W (d K^-1 [u v 1]), (u, v) = (column, row): the pointcloud stage's convention."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    cam = (np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])) * \
        depth.astype(np.float64).ravel()
    return (W[:3, :3] @ cam + W[:3, 3:4]).T


def nearest(x, ref):
    """Per point of x its distance to the nearest point of ref."""
    return np.concatenate([np.sqrt(((x[i:i + 128, None] - ref[None]) ** 2).sum(-1)).min(1)
                           for i in range(0, len(x), 128)])


def cloud_pose_errors(rec, depth, K, W):
    """Worst distance of the record's valid points to the depth back-projected with pose W."""
    worst = 0.0
    for fr in rec["frames"]:
        n = fr["num_points"]
        x = np.frombuffer(fr["xyz"], "<f4").reshape(n, 3).astype(np.float64)
        x = x[np.frombuffer(fr["mask"], np.uint8) == 1]
        assert len(x) > 100, (rec["id"], fr["step"], len(x))
        ref = back_project(depth[fr["step"]], K[fr["step"]], W)
        worst = max(worst, float(nearest(x, ref).max()))
    return worst


# --- forward kinematics (the base pose's oracle: RLBench's own gripper positions) -------------
class _Plain:
    def __setstate__(self, state):
        self.__dict__.update(state)


class _Unpickler(pickle.Unpickler):
    """low_dim_obs.pkl without RLBench installed: its classes become plain attribute bags."""
    def find_class(self, module, name):
        return _Plain if module.startswith("rlbench") else super().find_class(module, name)


def rpy_matrix(r, p, y):
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def axis_angle(axis, a):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def urdf_chain(urdf, base, tip):
    """[(joint, type, origin 4x4, axis)] from base to tip, parsed with ElementTree."""
    by_child = {}
    for j in ET.parse(urdf).getroot().findall("joint"):
        o, T = j.find("origin"), np.eye(4)
        if o is not None:
            T[:3, :3] = rpy_matrix(*map(float, o.get("rpy", "0 0 0").split()))
            T[:3, 3] = list(map(float, o.get("xyz", "0 0 0").split()))
        ax = j.find("axis")
        by_child[j.find("child").get("link")] = (
            j.get("name"), j.get("type"), j.find("parent").get("link"), T,
            None if ax is None else list(map(float, ax.get("xyz").split())))
    out, link = [], tip
    while link != base:
        name, kind, parent, T, axis = by_child[link]
        out.append((name, kind, T, axis))
        link = parent
    return out[::-1]


def forward(chain, q):
    T = np.eye(4)
    for name, kind, origin, axis in chain:
        T = T @ origin
        if kind in ("revolute", "continuous"):
            M = np.eye(4)
            M[:3, :3] = axis_angle(axis, q[name])
            T = T @ M
    return T


def base_pose_residuals(shared, urdf, repo, world_from_base):
    """Per step, |world_from_base * FK(q)'s TCP - RLBench's gripper_pose position| (metres): the
    calibrated base pose against the simulator's own record of where the gripper was. The joint
    offsets are the recipe's (fitted from the same gripper_pose, but they fix the arm's shape,
    not where the base stands, which comes from the overhead camera alone)."""
    with open(os.path.join(repo, "configs", "rlbench-calibrate.yaml")) as f:
        offsets = {m.group(1): float(m.group(2)) for m in re.finditer(
            r"(panda_joint\d): \{column: joint_\d, offset: ([-0-9.e]+)\}", f.read())}
    assert len(offsets) == 5, offsets
    chain = urdf_chain(urdf, "panda_link0", "panda_hand_tcp")
    pkl = os.path.join(shared, "rlbench", "reach_target", "variation0", "episodes", "episode0",
                       "low_dim_obs.pkl")
    with open(pkl, "rb") as f:
        obs = _Unpickler(f).load()._observations
    res = []
    for o in obs:
        q = {"panda_joint%d" % (i + 1): float(o.joint_positions[i]) +
             offsets.get("panda_joint%d" % (i + 1), 0.0) for i in range(7)}
        tcp = world_from_base @ forward(chain, q)
        res.append(np.linalg.norm(tcp[:3, 3] - np.asarray(o.gripper_pose[:3], float)))
    return np.array(res)


# --- the dataset -------------------------------------------------------------------------------
def png_rgb_zero(w, h):
    """An 8-bit RGB PNG of zeros (zlib + struct: no imaging library needed)."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + \
            struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    raw = b"".join(b"\x00" + bytes(3 * w) for _ in range(h))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)) +
            chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def png_size(data):
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR", "not a PNG"
    return struct.unpack(">II", data[16:24])


def task_copy(shared, tmp):
    """reach_target with episode0 as it is and episode1 a copy whose front depth is all zero
    (only what the recipe reads: front and overhead colour and depth, low_dim_obs.pkl)."""
    task = os.path.join(tmp, "data", "reach_target")
    src = os.path.join(shared, "rlbench", "reach_target", "variation0")
    os.makedirs(os.path.join(task, "variation0", "episodes"))
    shutil.copy(os.path.join(src, "variation_descriptions.pkl"), os.path.join(task, "variation0"))
    for k in (0, 1):
        dst = os.path.join(task, "variation0", "episodes", "episode%d" % k)
        os.makedirs(dst)
        for f in ("front_rgb", "front_depth", "overhead_rgb", "overhead_depth", "low_dim_obs.pkl"):
            a = os.path.join(src, "episodes", "episode0", f)
            (shutil.copytree if os.path.isdir(a) else shutil.copy)(a, os.path.join(dst, f))
    depth = os.path.join(task, "variation0", "episodes", "episode1", "front_depth")
    n = 0
    for f in os.listdir(depth):
        p = os.path.join(depth, f)
        with open(p, "rb") as fh:
            w, h = png_size(fh.read(24))
        os.chmod(p, 0o644)
        with open(p, "wb") as fh:
            fh.write(png_rgb_zero(w, h))
        n += 1
    assert n > 0, depth
    for d, _, fs in os.walk(task):
        os.chmod(d, 0o755)
        for f in fs:
            os.chmod(os.path.join(d, f), 0o644)
    return task


# --- running lastcot ---------------------------------------------------------------------------
class Runner:
    def __init__(self, lastcot_run, repo, task, urdf):
        self.bin, self.repo, self.task, self.n, self.seconds = lastcot_run, repo, task, 0, 0.0
        # The recipe's paths are relative to the repository's parent's shared/ (a worktree may have
        # none): the test's shared data instead.
        self.sets = ["calibrate.robot.urdf=" + urdf, "calibrate.frames=4",
                     "validate.gate.max_errors=1000"]

    def __call__(self, ws, threads=2, sets=(), expect=0, quiet=True):
        self.n += 1
        cmd = [self.bin, os.path.join(self.repo, "configs", "rlbench-calibrate.yaml"),
               "--workspace", ws, "--input", self.task, "--threads", str(threads)]
        if quiet:
            cmd.append("--quiet")
        for s in self.sets + list(sets):
            cmd += ["--set", s]
        return self.exe(cmd, expect)

    def exe(self, cmd, expect=0):
        t = time.time()
        p = subprocess.run(cmd, cwd=self.repo, capture_output=True, text=True)
        self.seconds += time.time() - t
        if p.returncode != expect:
            raise AssertionError(f"exited {p.returncode}, expected {expect}: {' '.join(cmd)}\n"
                                 f"{p.stdout}\n{p.stderr[-6000:]}")
        return p.stdout + p.stderr


def by_camera(line):
    return {c["camera"]: c for c in line["cameras"]}


# --- the checks --------------------------------------------------------------------------------
def check_calibration(ws, shared, urdf, repo):
    lines = load_jsonl(os.path.join(ws, "calibrate", "calibrate.jsonl"))
    assert [l["id"] for l in lines] == [EP0, EP1], [l.get("id") for l in lines]
    assert all("error" not in l for l in lines), lines
    assert load_jsonl(os.path.join(ws, "calibrate", "failed.jsonl")) == []
    c0, c1 = by_camera(lines[0]), by_camera(lines[1])
    assert sorted(c0) == sorted(c1) == sorted(CAMERAS), (sorted(c0), sorted(c1))
    f0, o0, f1, o1 = c0["front"], c0["overhead"], c1["front"], c1["overhead"]
    # episode0's front: ok, close to RLBench's stored extrinsic (exact: a simulator's camera).
    assert f0["verdict"] == "ok", f0
    assert f0["reasons"] == [], f0["reasons"]
    assert not f0["anchor"] and f0["start"] in ("prior", "motion"), f0
    prior = np.array(f0["prior"]).reshape(4, 4)
    got = np.array(f0["world_from_camera"]).reshape(4, 4)
    # Rigid to the anchor's float32 extrinsic's own orthonormality (RLBench stores float32: 2e-7).
    np.testing.assert_allclose(got[:3, :3].T @ got[:3, :3], np.eye(3), atol=1e-6)
    np.testing.assert_array_equal(got[3], [0, 0, 0, 1])
    dt, dr = pose_difference(prior, got)
    # (the angle of a float32 prior, orthonormal to ~1e-7, is defined to ~1e-4 degrees only)
    assert abs(dt * 1000 - f0["change_mm"]) < 1e-6 and abs(dr - f0["change_deg"]) < 1e-3, \
        (dt, dr, f0["change_mm"], f0["change_deg"])
    assert f0["change_mm"] < 10 and f0["change_deg"] < 1, (f0["change_mm"], f0["change_deg"])
    assert len(f0["steps"]) == 4 and f0["configurations"] >= 3, (f0["steps"], f0["configurations"])
    assert f0["rms_mm"] <= 10 and f0["inlier_fraction"] >= 0.3 and f0["robot_points"] >= 500, f0
    assert len(f0["covariance"]) == 36, f0["covariance"]
    assert f0["rotation_std_deg"] <= 0.2 and f0["translation_std_mm"] <= 5, f0
    # The anchor: registered without its prior, keeps its own extrinsic (it defines the world).
    for o in (o0, o1):
        assert o["anchor"] is True and o["verdict"] == "ok", o
        assert o["world_from_camera"] == o["prior"] and o["change_mm"] == 0, o
    # Same overhead data and joints in both episodes: the same base pose, to the bit.
    assert lines[0]["world_from_base"] == lines[1]["world_from_base"]
    wfb = np.array(lines[0]["world_from_base"]).reshape(4, 4)
    np.testing.assert_allclose(wfb[:3, :3].T @ wfb[:3, :3], np.eye(3), atol=1e-6)
    # ... and where RLBench says the gripper was, at every step, to a few millimetres.
    tcp = base_pose_residuals(shared, urdf, repo, wfb)
    assert tcp.max() <= TCP_TOL, tcp.max()
    # episode1's front: no usable depth -> failed, reasons naming the camera, nothing registered.
    assert f1["verdict"] == "failed", f1
    assert f1["reasons"] and all(r.startswith("camera front: ") for r in f1["reasons"]), \
        f1["reasons"]
    assert "valid depth" in " ".join(f1["reasons"]), f1["reasons"]
    assert f1["world_from_camera"] is None and f1["prior"] == f0["prior"], f1
    man = json.load(open(os.path.join(ws, "calibrate", "manifest.json")))
    assert man["counts"] == {"episodes": 2, "failed": 0, "cameras_ok": 3, "cameras_degenerate": 0,
                             "cameras_failed": 1}, man["counts"]
    # Previews (the first 4 episodes): every registered camera, before/after over the image.
    previews = sorted(os.listdir(os.path.join(ws, "calibrate", "previews")))
    want = sorted(e.replace("/", "_") + "__" + c + ".png"
                  for e, c in ((EP0, "front"), (EP0, "overhead"), (EP1, "overhead")))
    assert previews == want, previews
    for p in previews:
        with open(os.path.join(ws, "calibrate", "previews", p), "rb") as fh:
            assert png_size(fh.read(24)) == (512, 512), p  # 128 x 128, upscaled 4x
    return lines, {"base pose: TCP vs gripper_pose, max / mean mm": [round(tcp.max() * 1000, 2),
                                                                     round(tcp.mean() * 1000, 2)],
                   "front change_mm": round(f0["change_mm"], 3),
                   "front change_deg": round(f0["change_deg"], 4),
                   "front rms_mm": round(f0["rms_mm"], 3), "front start": f0["start"],
                   "front rotation/translation 1-sigma": [round(f0["rotation_std_deg"], 4),
                                                          round(f0["translation_std_mm"], 3)],
                   "episode1 front reasons": f1["reasons"]}


def check_clouds(ws, lines, want=("calibrated", "source")):
    """Which extrinsic built each episode's front clouds, by the record and by the points."""
    cl = clouds(ws)
    assert sorted(cl) == [EP0, EP1], sorted(cl)
    for eid, w in zip((EP0, EP1), want):
        assert not cl[eid]["error"], (eid, cl[eid]["error"])
        assert cl[eid]["cameras"] == ["front"] and cl[eid]["extrinsics"] == [w], \
            (eid, cl[eid]["cameras"], cl[eid]["extrinsics"])
        assert cl[eid]["frames"] and all(f["valid"] for f in cl[eid]["frames"]), eid
    counts = json.load(open(os.path.join(ws, "pointcloud", "manifest.json")))["counts"]
    assert counts["episodes"] == 2 and counts["failed"] == 0, counts
    assert counts["extrinsics"] == {"calibrated": want.count("calibrated"),
                                    "source": want.count("source")}, counts["extrinsics"]
    # The oracle: episode0's points back-projected with the calibrated pose (and not with the
    # source's, millimetres away); episode1's with the source's.
    ing = ingested(ws)
    out = {}
    for eid, w, line in zip((EP0, EP1), want, lines):
        depth, K, W = ing[eid]["front"]
        cal = by_camera(line)["front"]["world_from_camera"]
        src = cloud_pose_errors(cl[eid], depth, K, W[0])
        if w == "calibrated":
            used = cloud_pose_errors(cl[eid], depth, K, np.array(cal).reshape(4, 4))
            assert used <= POINT_TOL < src, (eid, used, src)
        else:
            used = src
            assert used <= POINT_TOL, (eid, used)
        out[eid] = {w: used, "source": src} if w == "calibrated" else {w: used}
    return out


def check_up_to_date(run, ws):
    mans = {s: os.stat(os.path.join(ws, s, "manifest.json")).st_mtime_ns
            for s in os.listdir(ws) if os.path.exists(os.path.join(ws, s, "manifest.json"))}
    # validate runs before pointcloud and adds pointcloud to its inputs once its manifest exists,
    # so the first re-run of a recipe with both re-runs validate (every other stage is up to
    # date); the second finds everything up to date.
    log = run(ws, quiet=False)
    for s in ("ingest", "keyframes", "calibrate", "pointcloud", "tokenize", "assemble"):
        assert f"{s}: up to date, nothing to do" in log, (s, log[-3000:])
        assert os.stat(os.path.join(ws, s, "manifest.json")).st_mtime_ns == mans[s], s
    validate_reran = "validate: up to date, nothing to do" not in log
    mans["validate"] = os.stat(os.path.join(ws, "validate", "manifest.json")).st_mtime_ns
    log = run(ws, quiet=False)
    for s in mans:
        assert f"{s}: up to date, nothing to do" in log, (s, log[-3000:])
        assert os.stat(os.path.join(ws, s, "manifest.json")).st_mtime_ns == mans[s], s
    assert "lastcot-run: 0 stage(s) ran" in log, log[-2000:]
    return sorted(mans), validate_reran


def check_option_change(run, ws_ref, tmp):
    ws = os.path.join(tmp, "ws_rms")
    shutil.copytree(ws_ref, ws)
    log = run(ws, sets=["calibrate.verdict.max_rms_mm=0.001"], quiet=False)
    for s in ("ingest", "keyframes"):
        assert f"{s}: up to date, nothing to do" in log, (s, log[-3000:])
    for s in ("calibrate", "pointcloud"):
        assert f"{s}: up to date, nothing to do" not in log, (s, log[-3000:])
    lines = load_jsonl(os.path.join(ws, "calibrate", "calibrate.jsonl"))
    assert [l["id"] for l in lines] == [EP0, EP1]
    c0 = by_camera(lines[0])
    # The anchor fails the threshold first; front then has no world to be placed in.
    assert c0["overhead"]["verdict"] == "failed", c0["overhead"]
    assert any("verdict.max_rms_mm 0.001" in r for r in c0["overhead"]["reasons"]), c0["overhead"]
    assert c0["front"]["verdict"] == "failed", c0["front"]
    assert c0["front"]["reasons"][0].startswith("camera front: "), c0["front"]["reasons"]
    counts = json.load(open(os.path.join(ws, "calibrate", "manifest.json")))["counts"]
    assert counts["cameras_ok"] == 0 and counts["cameras_failed"] == 4, counts
    check_clouds(ws, lines, want=("source", "source"))
    return c0["front"]["reasons"] + c0["overhead"]["reasons"]


def check_sharded(run, calibrate_exe, ws_ref, tmp):
    ws = os.path.join(tmp, "ws_sharded")
    shutil.copytree(ws_ref, ws)
    shutil.rmtree(os.path.join(ws, "calibrate"))
    for flags in (["--shard-index", "0", "--num-shards", "2"],
                  ["--shard-index", "1", "--num-shards", "2"], ["--num-shards", "2", "--reduce"]):
        run.exe([calibrate_exe, "--workspace", ws, "--quiet", "--threads", "2"] + flags)
    a, b = tree(os.path.join(ws_ref, "calibrate")), tree(os.path.join(ws, "calibrate"))
    assert sorted(a) == sorted(b), (sorted(a), sorted(b))
    for f in a:  # the manifest too (counts, previews, outputs' hashes, the robot's summary)
        assert a[f] == b[f], f"calibrate/{f} differs between the sharded and the single run"
    return sorted(a)


def check_validate(ws):
    report = json.load(open(os.path.join(ws, "validate", "report.json")))
    cal = report["calibration"]
    assert cal["episodes"] == 2 and cal["failed"] == 0, cal
    assert cal["cameras_ok"] >= 2 and cal["cameras_ok"] == 3 and cal["cameras_failed"] == 1, cal
    assert len(cal["cameras_preview"]) == 4, cal["cameras_preview"]
    with open(os.path.join(ws, "validate", "report.html")) as f:
        html = f.read()
    assert "Camera calibration" in html, "report.html has no Camera calibration section"
    return {k: cal[k] for k in ("episodes", "cameras_ok", "cameras_degenerate", "cameras_failed")}



def check_wrist(lastcot_run, repo, shared, urdf, tmp):
    """A wrist camera end to end: episode0 with front, overhead and wrist; calibrate.wrist_cameras
    puts the wrist on panda_hand; pointcloud builds the wrist's clouds. Each cloud frame is the
    wrist depth back-projected with that step's calibrated world_from_camera (per step, not one
    pose), within 10 mm / 1 deg of RLBench's stored (exact) wrist extrinsic of the step."""
    task = os.path.join(tmp, "wrist_data", "reach_target")
    src = os.path.join(shared, "rlbench", "reach_target", "variation0")
    dst = os.path.join(task, "variation0", "episodes", "episode0")
    os.makedirs(dst)
    shutil.copy(os.path.join(src, "variation_descriptions.pkl"), os.path.join(task, "variation0"))
    for f in ("front_rgb", "front_depth", "overhead_rgb", "overhead_depth", "wrist_rgb",
              "wrist_depth", "low_dim_obs.pkl"):
        a = os.path.join(src, "episodes", "episode0", f)
        (shutil.copytree if os.path.isdir(a) else shutil.copy)(a, os.path.join(dst, f))
    ws = os.path.join(tmp, "ws_wrist")
    run = Runner(lastcot_run, repo, task, urdf)
    run.sets += ["input.cameras=[front, overhead, wrist]",
                 "calibrate.cameras=[front, overhead, wrist]",
                 "calibrate.wrist_cameras={wrist: {link: panda_hand}}",
                 "pointcloud.cameras=[wrist]", "assemble.cameras=[wrist]",
                 "calibrate.frames=6"]  # 4 leave the wrist at 1.2 deg, 6 at 0.8
    run(ws)
    line = load_jsonl(os.path.join(ws, "calibrate", "calibrate.jsonl"))[0]
    w = by_camera(line)["wrist"]
    assert w["verdict"] == "ok" and w["link"] == "panda_hand", w
    assert sorted(w["scene_cameras"]) == ["front", "overhead"], w["scene_cameras"]
    per_step = np.array(w["world_from_camera_per_step"]).reshape(-1, 4, 4)
    depth, K, W = ingested(ws)[EP0]["wrist"]
    assert len(per_step) == len(W) == len(depth), (len(per_step), len(W))
    worst = [max(pose_difference(per_step[t], W[t])[i] for t in range(len(W))) for i in (0, 1)]
    assert worst[0] < 0.010 and worst[1] < 1.0, worst
    rec = clouds(ws)[EP0]
    assert rec["cameras"] == ["wrist"] and rec["extrinsics"] == ["calibrated"], rec["extrinsics"]
    used = src_err = 0.0
    for fr in rec["frames"]:
        one = dict(rec, frames=[fr])
        t = fr["step"]
        used = max(used, cloud_pose_errors(one, depth, K, per_step[t]))
        src_err = max(src_err, cloud_pose_errors(one, depth, K, W[t]))
    assert used <= POINT_TOL < src_err, (used, src_err)
    return {"wrist vs stored extrinsic, worst step (m, deg)": [round(x, 5) for x in worst],
            "wrist clouds: worst distance to the per-step calibrated / source back-projection (m)":
                [used, src_err], "seconds": round(run.seconds, 1)}

def main():
    lastcot_run, repo = sys.argv[1], sys.argv[2]
    shared = sys.argv[3] if len(sys.argv) > 3 else os.path.join(repo, "..", "shared", "data")
    src = os.path.join(shared, "rlbench", "reach_target")
    urdf = os.path.join(shared, "robots", "panda", "panda.urdf")
    for need in (src, urdf):
        if not os.path.exists(need):
            print("SKIP: no " + need)
            return 0
    calibrate_exe = os.path.join(os.path.dirname(lastcot_run), "lastcot-calibrate")
    report = {}
    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        run = Runner(lastcot_run, repo, task_copy(shared, tmp), os.path.abspath(urdf))
        ws2, ws1 = os.path.join(tmp, "ws_threads2"), os.path.join(tmp, "ws_threads1")
        run(ws2, threads=2)  # a camera failure is no episode failure: exit 0
        for stage in ("ingest", "keyframes", "pointcloud", "tokenize", "assemble"):
            c = json.load(open(os.path.join(ws2, stage, "manifest.json")))["counts"]
            assert c["episodes"] == 2 and c["failed"] == 0, (stage, c)  # episode1 converts
        lines, r = check_calibration(ws2, shared, urdf, repo)
        report.update(r)
        report["clouds: worst distance to each pose's back-projection (m)"] = \
            check_clouds(ws2, lines)
        report["validate: calibration"] = check_validate(ws2)
        t1 = time.time()
        run(ws1, threads=1)
        for stage in ("calibrate", "pointcloud"):
            a, b = tree(os.path.join(ws1, stage)), tree(os.path.join(ws2, stage))
            assert sorted(a) == sorted(b), (stage, sorted(a), sorted(b))
            for f in a:
                assert a[f] == b[f], f"{stage}/{f} differs between --threads 1 and 2"
            report[f"determinism: {stage} files byte-identical (threads 1 vs 2)"] = len(a)
        t2 = time.time()
        report["sharded calibrate: files as the single run"] = \
            check_sharded(run, calibrate_exe, ws2, tmp)
        report["up to date on re-run (stages), validate re-ran once"] = check_up_to_date(run, ws2)
        t3 = time.time()
        report["max_rms_mm=0.001: reasons"] = check_option_change(run, ws2, tmp)
        report["seconds: first run + checks, threads 1, sharded + re-run, option change"] = [
            round(x, 1) for x in (t1 - t0, t2 - t1, t3 - t2, time.time() - t3)]
        report["wrist camera"] = check_wrist(lastcot_run, repo, shared, os.path.abspath(urdf), tmp)
        report["runs, seconds in lastcot"] = [run.n, round(run.seconds, 1)]
    for k, v in report.items():
        print(f"{k}: {v}")
    print("calibrate test passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
