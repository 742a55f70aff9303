#!/usr/bin/python3
"""Predicted geometry (issue 16) end to end: the import path against the true-depth clouds.

Usage: predicted_geometry_test.py LASTCOT_RUN REPO_DIR SHARED_DATA_DIR

Prints "SKIP: ..." and passes when SHARED_DATA_DIR/rlbench/reach_target is absent.

On the shared RLBench episode (configs/rlbench.yaml, front camera 128 x 128, static), it turns the
episode's TRUE depth into what VGGT would have written (geometry spec, "Conventions"): depth on
the 518 x 518 preprocessed grid (nearest sampling, chosen so that the spec's inverse map gives back
every source pixel: asserted here bit for bit before lastcot runs), the pass's first camera as the
world (extrinsic_i = inverse(world_from_camera_i) world_from_camera_first, OpenCV
camera-from-world), everything divided by a known factor F, intrinsics in the preprocessed pixels
(K_pred = A K_src), a smooth confidence. An independent numpy back-projection of those predictions
must give the true-depth world points to 1e-6 m (the oracle the rest leans on). Then, with the
real lastcot-run:

  1. exactness: both import layouts (VGGT demo's predictions.npz with its extra keys, and the
     per-frame .npy layout) with scale fixed and with the scale estimated from the recorded depth:
     with a power-of-two factor (F_EXACT, an exact round trip) the clouds are the recorded-depth
     clouds byte for byte (same FPS points, mask, num_valid, rgb, cleaning counts) and the
     geometry records' depth is the recorded depth bit for bit; with F = 2.5 (an ulp off) the
     records to 2 ulp and the clouds set-wise (FPS moves points on ulp changes); the scale comes
     out as the factor; first_camera + normalized keeps the prediction's own frame and units
     (records = the inverse map, bit for bit); intrinsics: predicted gives back the dataset's K;
     a confidence percentile drops exactly the pixels numpy counts;
  2. chunk alignment: 3 overlapping passes, each in its own world (a known random rigid transform
     and scale per pass) with 0.5 % seeded depth noise: the stitched cameras and depth against the
     truth, and the stitched clouds (before and after FPS) against ONE pass made of the same noisy
     depths; bounds measured (NOTES-geo-test.md) and printed;
  3. bad input on a two-episode copy of the task: wrong depth shape, NaN depth, all-low
     confidence, a pass for another episode (frame count), missing files (npz, .npy), a non-rigid
     extrinsic, no line for the episode, passes sharing no step, a step in no pass: that episode
     fails with a message naming episode, camera and step/file, exit code 1, the other converts;
  4. determinism: --threads 1 and 2 give byte-identical DIR/geometry and DIR/pointcloud.
"""
import glob
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import PIL.Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import consumer_test as ct  # noqa: E402  (TFRecord reader, protobuf wire-format fields)

F = 2.5            # the known factor the "model" divides metric units by
# A power of two: dividing by it and multiplying back are exact in binary floating point, so the
# restored depth is the recorded depth bit for bit and the clouds must be the same bytes. Needed
# for a point-by-point comparison after FPS: FPS is a chain of argmax over squared distances and
# moves points on perturbations of 1e-7 m (measured with F = 2.5, whose round trip is off by an
# ulp: 2 and 4 of the 1,024 points of the two keyframes replaced by others up to 8.5 cm away).
F_EXACT = 4.0
EPISODE = "reach_target/variation0/episode0"
CAMERA = "front"
VGGT_SIZE = 518
CLOUD_TOL = 1e-5   # metres (issue 16, "How it is checked")


decode = ct.decode  # protobuf wire bytes -> dict (no google.protobuf here)


# pipeline/episode.proto (only what is used here)
CAMERA_PB = {1: ("name", "str", False), 4: ("rgb", "bytes", True), 5: ("width", "int", False),
             6: ("height", "int", False), 7: ("depth_width", "int", False),
             8: ("depth_height", "int", False), 9: ("depth_m", "bytes", True),
             10: ("intrinsics", "f64", True), 11: ("world_from_camera", "f64", True)}
EPISODE_PB = {1: ("id", "str", False), 11: ("cameras", CAMERA_PB, True)}
# pipeline/cloud.proto
COUNTS_PB = {n: (k, "int", False) for n, k in (
    (1, "pixels"), (2, "nonfinite"), (3, "no_depth"), (4, "near_far"), (5, "crop"), (6, "fusion"),
    (7, "outliers"), (8, "voxel"), (9, "cleaned"), (10, "color_outside"), (11, "color_missing"),
    (12, "fusion_carved"), (13, "low_confidence"))}
FRAME_PB = {1: ("step", "int", False), 2: ("valid", "bool", False), 3: ("reason", "str", False),
            4: ("num_points", "int", False), 5: ("num_valid", "int", False),
            7: ("xyz", "bytes", False), 8: ("rgb", "bytes", False), 9: ("mask", "bytes", False),
            13: ("counts", COUNTS_PB, False), 14: ("warnings", "str", True)}
CLOUDS_PB = {1: ("id", "str", False), 2: ("error", "str", False), 3: ("cameras", "str", True),
             4: ("num_points", "int", False), 5: ("frames", FRAME_PB, True),
             6: ("geometry", "str", False)}
# pipeline/geometry.proto
PFRAME_PB = {1: ("step", "int", False), 2: ("pass", "int", False), 3: ("depth", "bytes", False),
             4: ("confidence", "bytes", False), 5: ("intrinsics", "f64", True),
             6: ("world_from_camera", "f64", True), 7: ("confidence_threshold", "f32", False),
             8: ("low_confidence", "int", False), 9: ("pixels", "int", False)}
ALIGN_PB = {1: ("pass", "int", False), 2: ("reference_pass", "int", False),
            3: ("shared_steps", "int", True), 4: ("scale", "f64", False),
            5: ("rotation", "f64", True), 6: ("translation", "f64", True),
            7: ("correspondences", "int", False), 8: ("rms_residual", "f64", False),
            9: ("median_residual", "f64", False)}
CAMGEO_PB = {1: ("name", "str", False), 2: ("width", "int", False), 3: ("height", "int", False),
             4: ("intrinsics_source", "str", False), 5: ("frame", "str", False),
             6: ("scale", "f64", False), 7: ("scale_source", "str", False),
             8: ("scale_residual", "f64", False), 9: ("scale_pixels", "int", False),
             10: ("passes", "int", False), 11: ("alignments", ALIGN_PB, True),
             12: ("frames", PFRAME_PB, True), 13: ("preprocess", "str", False),
             14: ("predicted_width", "int", False), 15: ("predicted_height", "int", False)}
GEOMETRY_PB = {1: ("id", "str", False), 2: ("error", "str", False), 3: ("source", "str", False),
               4: ("cameras", CAMGEO_PB, True)}


def records(pattern, schema):
    out = []
    for path in sorted(glob.glob(pattern)):
        out += [decode(r, schema) for r in ct.read_tfrecord(path)]
    return out


def ingested(ws):
    """{episode id: {"steps": T, camera: {width, height, depth (T,h,w) f4, K (T,3,3),
    W (T,4,4), rgb (T,h,w,3)}}} from DIR/ingest's episode shards (full copy, with depth)."""
    man = json.load(open(os.path.join(ws, "ingest", "manifest.json")))
    eps = {}
    for shard in man["shards"]["episodes"]:
        for r in ct.read_tfrecord(os.path.join(ws, "ingest", shard["file"])):
            e = decode(r, EPISODE_PB)
            cams = {}
            for c in e["cameras"]:
                t = len(c["depth_m"])
                h, w = c["depth_height"], c["depth_width"]
                assert (h, w) == (c["height"], c["width"]), "RLBench depth is on the colour grid"
                cams[c["name"]] = dict(
                    width=c["width"], height=c["height"],
                    depth=np.stack([np.frombuffer(d, "<f4").reshape(h, w) for d in c["depth_m"]]),
                    K=np.array(c["intrinsics"]).reshape(t, 3, 3),
                    W=np.array(c["world_from_camera"]).reshape(t, 4, 4),
                    rgb=np.stack([np.asarray(PIL.Image.open(io.BytesIO(b)).convert("RGB"))
                                  for b in c["rgb"]]))
            eps[e["id"]] = cams
    return eps


def clouds(ws):
    return {e["id"]: e for e in records(os.path.join(ws, "pointcloud", "clouds-*.tfrecord"), CLOUDS_PB)}


def geometry(ws):
    return {e["id"]: e for e in records(os.path.join(ws, "geometry", "geometry-*.tfrecord"), GEOMETRY_PB)}


def frame_arrays(fr):
    n = fr["num_points"]
    return (np.frombuffer(fr["xyz"], "<f4").reshape(n, 3), np.frombuffer(fr["rgb"], np.uint8).reshape(n, 3),
            np.frombuffer(fr["mask"], np.uint8))


# --- VGGT's preprocessing and the spec's inverse map ---------------------------------------------
def crop_layout(w, h):
    """VGGT load_and_preprocess_images(mode="crop"): width 518, height a multiple of 14 (python
    round, as VGGT's code), centre-cropped to 518 rows when taller. -> new_w, new_h, crop_top,
    the predicted image's (width, height)."""
    new_w = VGGT_SIZE
    new_h = int(round(h * (new_w / w) / 14) * 14)
    top = (new_h - VGGT_SIZE) // 2 if new_h > VGGT_SIZE else 0
    return new_w, new_h, top, new_w, min(new_h, VGGT_SIZE)


def affine(w, h):
    """A: source pixel -> preprocessed pixel (x' = (x + 0.5) new_w / W - 0.5, rows minus the crop)."""
    new_w, new_h, top, _, _ = crop_layout(w, h)
    sx, sy = new_w / w, new_h / h
    return np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5 - top], [0, 0, 1]])


def to_predicted_grid(img, w, h):
    """Nearest sampling of a source-grid array (h, w, ...) onto the preprocessed grid: predicted
    pixel x' takes source pixel floor((x' + 0.5) W / new_w) (PIL's NEAREST rule)."""
    new_w, new_h, top, pw, ph = crop_layout(w, h)
    xs = np.minimum(((np.arange(pw) + 0.5) * w / new_w).astype(np.int64), w - 1)
    ys = np.minimum(((np.arange(ph) + top + 0.5) * h / new_h).astype(np.int64), h - 1)
    return img[ys[:, None], xs[None, :]]


def half_away(x):
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


def inverse_map(pred, w, h):
    """The spec's inverse map: source pixel (u, v) takes the predicted pixel nearest to
    ((u + 0.5) new_w / W - 0.5, (v + 0.5) new_h / H - 0.5 - crop_top), half away from zero;
    outside the predicted image -> 0."""
    new_w, new_h, top, pw, ph = crop_layout(w, h)
    up = half_away((np.arange(w) + 0.5) * new_w / w - 0.5).astype(np.int64)
    vp = half_away((np.arange(h) + 0.5) * new_h / h - 0.5 - top).astype(np.int64)
    out = np.zeros((h, w) + pred.shape[2:], pred.dtype)
    iu, iv = (up >= 0) & (up < pw), (vp >= 0) & (vp < ph)
    out[np.ix_(iv, iu)] = pred[np.ix_(vp[iv], up[iu])]
    return out


# --- geometry helpers -------------------------------------------------------------------------
def inv_rigid(T):
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def back_project(depth, K, W):
    """world = W (d K^-1 [u v 1]), pixel (u, v) = (column, row) (the pointcloud stage's and
    PyRep's convention), all pixels, (h*w, 3)."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    cam = rays * depth.astype(np.float64).ravel()
    return (W[:3, :3] @ cam + W[:3, 3:4]).T


def random_rigid(rng, max_t=0.5):
    q = rng.standard_normal(4)
    q /= np.linalg.norm(q)
    a, b, c, d = q
    R = np.array([[a*a + b*b - c*c - d*d, 2*(b*c - a*d), 2*(b*d + a*c)],
                  [2*(b*c + a*d), a*a - b*b + c*c - d*d, 2*(c*d - a*b)],
                  [2*(b*d - a*c), 2*(c*d + a*b), a*a - b*b - c*c + d*d]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = rng.uniform(-max_t, max_t, 3)
    return T


def confidence_pattern(pw, ph, i, scale=1.0):
    """1 + a smooth pattern in [0, 0.5] on the predicted grid, different per frame."""
    y, x = np.mgrid[0:ph, 0:pw].astype(np.float64)
    c = 1.0 + 0.25 * (1 + np.sin(x / 37.0 + i) * np.cos(y / 53.0 - 0.5 * i))
    return (scale * c).astype(np.float32)


class Pass:
    """One forward pass of the "model": steps, and the arrays VGGT would return for them."""

    def __init__(self, cam, steps, G=None, s=1.0, noise=0.0, seed=0, conf_scale=1.0, factor=F,
                 depth_of=None):
        """depth_of: {step: source-grid float32 depth in pass units} to use instead of the true
        depth / unit (the single pass made of the chunks' noisy depths)."""
        w, h = cam["width"], cam["height"]
        _, _, _, pw, ph = crop_layout(w, h)
        self.steps, self.G, self.s = list(steps), np.eye(4) if G is None else G, s
        self.width, self.height = w, h
        self.rgb = cam["rgb"][self.steps]
        A = affine(w, h)
        rng = np.random.default_rng(seed)
        self.F = factor
        unit = factor * s  # metres per pass unit
        first = cam["W"][self.steps[0]]
        self.src_depth, depth, conf, ext, intr = [], [], [], [], []
        for i, st in enumerate(self.steps):
            d = cam["depth"][st].astype(np.float64) / unit
            if noise:
                d = d * (1 + noise * rng.standard_normal(d.shape))
            d = d.astype(np.float32) if depth_of is None else depth_of[st]
            self.src_depth.append(d)
            depth.append(to_predicted_grid(d, w, h))
            conf.append(confidence_pattern(pw, ph, i, conf_scale))
            # camera_i from the pass's world: the pass's world is G applied to its first camera.
            # (A static camera's relative pose is exactly the identity, as VGGT's first frame's
            # is: RLBench's float32 rotations are orthonormal only to 3e-8, so R^T R is not.)
            rel = np.eye(4) if np.array_equal(cam["W"][st], first) else inv_rigid(cam["W"][st]) @ first
            E = rel @ inv_rigid(self.G)
            E[:3, 3] /= unit
            ext.append(E[:3, :4])
            intr.append(A @ cam["K"][st])
        self.depth = np.stack(depth)
        self.conf = np.stack(conf)
        self.extrinsic = np.stack(ext).astype(np.float32)
        self.intrinsic = np.stack(intr).astype(np.float32)

    def check_inverse_map(self, cam):
        """The lead's inverse map must recover each source pixel of the prediction exactly."""
        for i, st in enumerate(self.steps):
            back = inverse_map(self.depth[i], cam["width"], cam["height"])
            assert back.dtype == np.float32 and np.array_equal(back.view(np.uint32),
                                                               self.src_depth[i].view(np.uint32)), \
                f"inverse map does not give back step {st}'s depth bit for bit"

    def world_points(self, cam, i):
        """numpy oracle: the prediction of frame i back-projected on the source grid with the
        prediction's own camera (K_src = A^-1 K_pred, world_from_camera = inverse(extrinsic)),
        then out of the pass's world into the dataset's (first camera at its dataset pose, G
        undone, scale F s), (h*w, 3) metres."""
        w, h = cam["width"], cam["height"]
        d = inverse_map(self.depth[i], w, h)
        K = np.linalg.inv(affine(w, h)) @ self.intrinsic[i].astype(np.float64)
        E = np.eye(4)
        E[:3, :4] = self.extrinsic[i]
        pts = back_project(d, K, inv_rigid(E)) * (self.F * self.s)  # pass world, metres
        M = cam["W"][self.steps[0]] @ inv_rigid(self.G)
        return pts @ M[:3, :3].T + M[:3, 3]

    def vggt_extras(self):
        """world_points (S,H,W,3): the depth unprojected on the predicted grid into the pass's
        world; world_points_conf; images (S,3,H,W) in [0, 1]; pose_enc (S,9) absT_quaR_FoV."""
        s, ph, pw = self.depth.shape
        wp, pose = np.zeros((s, ph, pw, 3), np.float32), np.zeros((s, 9), np.float32)
        for i in range(s):
            E = np.eye(4)
            E[:3, :4] = self.extrinsic[i]
            K = self.intrinsic[i].astype(np.float64)
            wp[i] = back_project(self.depth[i], K, inv_rigid(E)).reshape(ph, pw, 3)
            R = E[:3, :3]
            qw = np.sqrt(max(1e-12, 1 + np.trace(R))) / 2
            q = [(R[2, 1] - R[1, 2]) / (4 * qw), (R[0, 2] - R[2, 0]) / (4 * qw),
                 (R[1, 0] - R[0, 1]) / (4 * qw), qw]
            fov = [2 * np.arctan(ph / 2 / abs(K[1, 1])), 2 * np.arctan(pw / 2 / abs(K[0, 0]))]
            pose[i] = np.concatenate([E[:3, 3], q, fov])
        images = np.stack([to_predicted_grid(im, self.width, self.height) for im in self.rgb])
        return dict(world_points=wp, world_points_conf=self.conf.copy(), pose_enc=pose,
                    images=(images.transpose(0, 3, 1, 2) / 255.0).astype(np.float32))

    def save_npz(self, path, extras=False, compressed=False):
        arrays = dict(depth=self.depth[..., None], depth_conf=self.conf, extrinsic=self.extrinsic,
                      intrinsic=self.intrinsic)
        if extras:  # what VGGT's demo also writes (the importer must skip them), made as VGGT does
            arrays.update(self.vggt_extras())
        os.makedirs(os.path.dirname(path), exist_ok=True)
        (np.savez_compressed if compressed else np.savez)(path, **arrays)

    def save_frames(self, folder):
        os.makedirs(folder, exist_ok=True)
        frames = []
        for i in range(len(self.steps)):
            f = {k: f"f{i:03d}_{k}.npy" for k in ("depth", "confidence", "intrinsic", "extrinsic")}
            np.save(os.path.join(folder, f["depth"]), self.depth[i])
            np.save(os.path.join(folder, f["confidence"]), self.conf[i])
            np.save(os.path.join(folder, f["intrinsic"]), self.intrinsic[i])
            E = np.eye(4, dtype=np.float32)
            E[:3, :4] = self.extrinsic[i]
            np.save(os.path.join(folder, f["extrinsic"]), E if i % 2 else E[:3])  # (4,4) and (3,4)
            frames.append(f)
        return frames


def write_manifest(path, lines):
    with open(path, "w") as f:
        for line in lines:
            f.write(json.dumps(line) + "\n")


def npz_line(root, name, p, episode=EPISODE, extras=False, compressed=False):
    p.save_npz(os.path.join(root, name), extras, compressed)
    return {"episode": episode, "camera": CAMERA, "steps": p.steps, "npz": name}


def frames_line(root, folder, p, episode=EPISODE):
    files = p.save_frames(os.path.join(root, folder))
    return {"episode": episode, "camera": CAMERA, "steps": p.steps,
            "frames": [{k: folder + "/" + v for k, v in f.items()} for f in files]}


# --- running lastcot ------------------------------------------------------------------------
class Runner:
    def __init__(self, lastcot_run, repo, tmp):
        self.bin, self.repo, self.tmp, self.n, self.seconds = lastcot_run, repo, tmp, 0, 0.0

    def __call__(self, source, sets, expect=0, threads=None, ws=None):
        """ws: a workspace name to reuse (ingest and keyframes then stay up to date, the stages
        whose options changed re-run, as for a user who changes a recipe); default a new one."""
        self.n += 1
        ws = os.path.join(self.tmp, ws or "ws%02d" % self.n)
        cmd = [self.bin, os.path.join(self.repo, "configs", "rlbench.yaml"), "--workspace", ws,
               "--input", source, "--quiet"]
        if threads:
            cmd += ["--threads", str(threads)]
        for s in sets:
            cmd += ["--set", s]
        t = time.time()
        p = subprocess.run(cmd, cwd=self.repo, capture_output=True, text=True)
        self.seconds += time.time() - t
        if p.returncode != expect:
            raise AssertionError(f"lastcot-run exited {p.returncode}, expected {expect}: "
                                 f"{' '.join(cmd)}\n{p.stdout}\n{p.stderr}")
        return ws, p.stderr


def predicted(manifest, frames="keyframes", scale="fixed", frame="dataset", extra=(), factor=F):
    sets = ["pointcloud.source=predicted", "pointcloud.frames=" + frames,
            "geometry.cameras=[front]", "geometry.frames=" + frames, "geometry.source=import",
            "geometry.import.manifest=" + manifest, "geometry.preprocess=crop",
            "geometry.frame=" + frame, "geometry.scale.source=" + scale]
    if scale == "fixed":
        sets.append("geometry.scale.factor=%r" % factor)
    return sets + list(extra)


def compare_clouds(ref, got, what, tol=CLOUD_TOL, counts=True):
    """Same frames, same FPS points: xyz within tol, rgb and mask exact, num_valid equal, and
    (counts) every cleaning count equal (nothing dropped for confidence). Returns the largest
    |xyz - reference| (0.0: the same float32 values)."""
    assert not got["error"], (what, got["error"])
    assert [f["step"] for f in got["frames"]] == [f["step"] for f in ref["frames"]], what
    worst = 0.0
    for a, b in zip(ref["frames"], got["frames"]):
        where = f"{what} step {a['step']}"
        assert b["valid"] == a["valid"] and b["num_points"] == a["num_points"], where
        assert b["num_valid"] == a["num_valid"], (where, a["num_valid"], b["num_valid"])
        if counts:
            assert b["counts"] == a["counts"], (where, a["counts"], b["counts"])
        if not a["valid"]:
            continue
        xa, ra, ma = frame_arrays(a)
        xb, rb, mb = frame_arrays(b)
        np.testing.assert_array_equal(mb, ma, where + " mask")
        err = float(np.abs(xb.astype(np.float64) - xa).max())
        assert err <= tol, (where, "max |xyz - reference|", err)
        np.testing.assert_array_equal(rb, ra, where + " rgb")
        worst = max(worst, err)
    return worst


def compare_clouds_robust(ref, got, cam, what, tol=CLOUD_TOL):
    """For inputs an ulp away from the reference (FPS may pick other points): same cleaning
    counts, num_valid and mask; every real point within tol of the true-depth world point of some
    pixel (numpy); returns (points not equal to the reference's within tol, of how many)."""
    assert not got["error"], (what, got["error"])
    assert [f["step"] for f in got["frames"]] == [f["step"] for f in ref["frames"]], what
    moved = total = 0
    for a, b in zip(ref["frames"], got["frames"]):
        where = f"{what} step {a['step']}"
        assert b["counts"] == a["counts"] and b["num_valid"] == a["num_valid"], where
        xa, _, ma = frame_arrays(a)
        xb, _, mb = frame_arrays(b)
        np.testing.assert_array_equal(mb, ma, where + " mask")
        st = a["step"]
        true = back_project(cam["depth"][st], cam["K"][st], cam["W"][st])
        x = xb[mb == 1].astype(np.float64)
        nn = np.concatenate([np.sqrt(((x[i:i + 128, None] - true[None]) ** 2).sum(-1)).min(1)
                             for i in range(0, len(x), 128)])
        assert nn.max() <= tol, (where, "a point off every true-depth point by", nn.max())
        moved += int((np.abs(xb.astype(np.float64) - xa).max(1) > tol).sum())
        total += len(xa)
    return moved, total


def geo_camera(ws, episode=EPISODE):
    g = geometry(ws)[episode]
    assert not g["error"], g["error"]
    assert g["source"] == "import", g["source"]
    (c,) = [c for c in g["cameras"] if c["name"] == CAMERA]
    return c


def load_jsonl(path):
    if not os.path.exists(path):
        return []
    return [json.loads(line) for line in open(path) if line.strip()]


# --- the checks -------------------------------------------------------------------------------
def check_oracle(cam, passes, noise_free=True):
    """Self-check of the generator (no lastcot): the predictions' own back-projection gives the
    true-depth world points to 1e-6 m."""
    worst = 0.0
    for p in passes:
        p.check_inverse_map(cam)
        for i, st in enumerate(p.steps):
            true = back_project(cam["depth"][st], cam["K"][st], cam["W"][st])
            err = np.abs(p.world_points(cam, i) - true).max()
            if noise_free:
                assert err <= 1e-6, (st, err)
            worst = max(worst, err)
    return worst


def check_exact(run, src, tmp, cam, ref_kf, ref_all, kf_steps):
    out = {}
    root = os.path.join(tmp, "pred_exact")
    os.makedirs(root)
    p_kf = Pass(cam, kf_steps, factor=F_EXACT)
    p_all = Pass(cam, range(len(cam["depth"])), factor=F_EXACT)
    p_kf25 = Pass(cam, kf_steps, factor=F)
    out["oracle max |numpy - true| (m)"] = check_oracle(cam, [p_kf, p_all, p_kf25])
    unknown = {"episode": "reach_target/variation0/episode99", "camera": CAMERA, "steps": [0],
               "npz": "does/not/matter.npz"}  # an episode not in the workspace: counted only
    man_npz = os.path.join(root, "npz.jsonl")
    write_manifest(man_npz, [npz_line(root, "ep0/front_kf.npz", p_kf, extras=True,
                                               compressed=True), unknown])
    man_frames = os.path.join(root, "frames.jsonl")
    write_manifest(man_frames, [frames_line(root, "ep0/front_kf", p_kf)])
    man_more = os.path.join(root, "more.jsonl")  # every 7th step and the keyframes
    write_manifest(man_more, [npz_line(root, "ep0/front_more.npz", Pass(
        cam, sorted(set(range(0, len(cam["depth"]), 7)) | set(kf_steps)), factor=F_EXACT))])
    man_all = os.path.join(root, "all.jsonl")
    write_manifest(man_all, [npz_line(root, "ep0/front_all.npz", p_all)])
    man_25 = {"npz": os.path.join(root, "npz25.jsonl"), "per-frame": os.path.join(root, "frames25.jsonl")}
    write_manifest(man_25["npz"], [npz_line(root, "ep0/front_kf25.npz", p_kf25, extras=True)])
    write_manifest(man_25["per-frame"], [frames_line(root, "ep0/front_kf25", p_kf25)])

    def check_records(ws, label, scale, factor, depth_rtol):
        c = geo_camera(ws)
        assert c["scale_source"] == scale and c["frame"] == "dataset", (label, c)
        assert c["intrinsics_source"] == "dataset", (label, c["intrinsics_source"])
        assert c["preprocess"] == "crop" and (c["predicted_width"], c["predicted_height"]) == (518, 518)
        assert c["passes"] == 1, (label, c["passes"])
        assert abs(c["scale"] / factor - 1) <= 1e-5, (label, c["scale"])
        if scale == "recorded_depth":
            assert c["scale_residual"] <= 1e-5 and c["scale_pixels"] > 0, (label, c)
            out[label + ": scale / factor - 1"] = c["scale"] / factor - 1
        for fr in c["frames"]:
            st = fr["step"]
            d = np.frombuffer(fr["depth"], "<f4").reshape(cam["height"], cam["width"])
            if depth_rtol == 0:
                assert np.array_equal(d, cam["depth"][st]), (label, st, "depth not bit-exact")
            np.testing.assert_allclose(d, cam["depth"][st], rtol=depth_rtol, atol=0,
                                       err_msg=f"{label} step {st} depth")
            np.testing.assert_allclose(np.array(fr["world_from_camera"]).reshape(4, 4),
                                       cam["W"][st], atol=1e-6, err_msg=f"{label} step {st}")
            np.testing.assert_allclose(np.array(fr["intrinsics"]).reshape(3, 3), cam["K"][st],
                                       rtol=1e-12, err_msg=f"{label} step {st}")
            assert fr["low_confidence"] == 0 and fr["pixels"] == d.size, label
        return c

    for layout, man in (("npz", man_npz), ("per-frame", man_frames)):
        for scale in ("fixed", "recorded_depth"):
            label = f"exact {layout} scale {scale} (F {F_EXACT})"
            ws, _ = run(src, predicted(man, scale=scale, factor=F_EXACT), ws="exact")
            got = clouds(ws)[EPISODE]
            assert got["geometry"] == "predicted", (label, got["geometry"])
            out[label + ": max |xyz - true| (m)"] = compare_clouds(ref_kf, got, label)
            check_records(ws, label, scale, F_EXACT, 0)
            counts = json.load(open(os.path.join(ws, "geometry", "manifest.json")))["counts"]
            # The spec names it unknown_episode_lines; the stage writes import_lines_unused.
            unused = counts.get("unknown_episode_lines", counts.get("import_lines_unused"))
            assert unused == (layout == "npz") and counts["import_lines_used"] == 1, (label, counts)
            # F 2.5 (npz fixed, per-frame recorded_depth): the restored depth is an ulp off;
            # records to 2 ulp, points robustly.
            if (layout == "npz") != (scale == "fixed"):
                continue
            label = f"{layout} scale {scale} (F {F})"
            ws, _ = run(src, predicted(man_25[layout], scale=scale), ws="exact")
            check_records(ws, label, scale, F, 2.4e-7)
            moved, total = compare_clouds_robust(ref_kf, clouds(ws)[EPISODE], cam, label)
            assert moved <= 0.01 * total, (label, moved, total)
            out[label + ": FPS points not at the reference's"] = f"{moved} of {total}"

    # Every step of the episode, one npz pass; and a pass of more steps than the keyframes (a VGGT
    # run over more of the episode, the recipe's frames taken from it).
    ws, _ = run(src, predicted(man_all, frames="all", factor=F_EXACT), ws="exact")
    out["exact npz all steps: max |xyz - true| (m)"] = compare_clouds(ref_all, clouds(ws)[EPISODE],
                                                                      "exact all steps")
    ws, _ = run(src, predicted(man_more, factor=F_EXACT), ws="exact")
    out["exact keyframes from a pass of more steps: max |xyz - true| (m)"] = compare_clouds(
        ref_kf, clouds(ws)[EPISODE], "keyframes from a pass of more steps")

    # A pass whose world is NOT its first camera (first extrinsic = a random rigid transform G):
    # the stage takes the first frame's camera as the world (E_first E_i^-1, docs/pointclouds.md),
    # so the clouds are still the true ones (robustly: G in float32 costs ulps).
    man_g = os.path.join(root, "moved.jsonl")
    write_manifest(man_g, [npz_line(root, "ep0/front_moved.npz", Pass(
        cam, kf_steps, G=random_rigid(np.random.default_rng(7)), factor=F_EXACT))])
    ws, _ = run(src, predicted(man_g, factor=F_EXACT), ws="exact")
    for fr in geo_camera(ws)["frames"]:
        np.testing.assert_allclose(np.array(fr["world_from_camera"]).reshape(4, 4),
                                   cam["W"][fr["step"]], atol=1e-6)
    moved, total = compare_clouds_robust(ref_kf, clouds(ws)[EPISODE], cam, "pass world moved")
    assert moved <= 0.01 * total, ("pass world moved", moved, total)
    out["pass world not its first camera: FPS points not at the reference's"] = f"{moved} of {total}"

    # intrinsics: predicted: K_src = A^-1 K_pred (float32 K_pred) gives the dataset's K back.
    ws, _ = run(src, predicted(man_npz, extra=["geometry.intrinsics=predicted"], factor=F_EXACT), ws="exact")
    c = geo_camera(ws)
    assert c["intrinsics_source"] == "predicted", c["intrinsics_source"]
    for fr in c["frames"]:
        np.testing.assert_allclose(np.array(fr["intrinsics"]).reshape(3, 3), cam["K"][fr["step"]],
                                   rtol=1e-6, atol=1e-4)
    moved, total = compare_clouds_robust(ref_kf, clouds(ws)[EPISODE], cam, "intrinsics predicted")
    assert moved <= 0.01 * total, ("intrinsics predicted", moved, total)
    out["intrinsics predicted: FPS points not at the reference's"] = f"{moved} of {total}"

    # first_camera + normalized: the prediction's own frame and units; the stored depth and
    # confidence are the inverse map of the predicted ones, bit for bit.
    ws, _ = run(src, predicted(man_npz, scale="normalized", frame="first_camera",
                               extra=["pointcloud.crop=null"]), ws="exact")
    c = geo_camera(ws)
    assert c["frame"] == "first_camera" and c["scale"] == 1.0, (c["frame"], c["scale"])
    for fr in c["frames"]:
        i = p_kf.steps.index(fr["step"])
        d = np.frombuffer(fr["depth"], "<f4").reshape(cam["height"], cam["width"])
        want = inverse_map(p_kf.depth[i], cam["width"], cam["height"])
        assert np.array_equal(d.view(np.uint32), want.view(np.uint32)), fr["step"]
        E = np.eye(4)
        E[:3, :4] = p_kf.extrinsic[i]
        np.testing.assert_allclose(np.array(fr["world_from_camera"]).reshape(4, 4), inv_rigid(E),
                                   atol=1e-6)
        conf = np.frombuffer(fr["confidence"], "<f4").reshape(d.shape)
        assert np.array_equal(conf, inverse_map(p_kf.conf[i], cam["width"], cam["height"]))
    # ... and the clouds are in that frame (VGGT's world, prediction units): every point is the
    # numpy back-projection of some pixel of the prediction with the dataset's K and inverse(E).
    for fr in clouds(ws)[EPISODE]["frames"]:
        i = p_kf.steps.index(fr["step"])
        E = np.eye(4)
        E[:3, :4] = p_kf.extrinsic[i]
        want = back_project(inverse_map(p_kf.depth[i], cam["width"], cam["height"]),
                            cam["K"][fr["step"]], inv_rigid(E))
        x, _, m = frame_arrays(fr)
        x = x[m == 1].astype(np.float64)
        assert len(x) == fr["num_valid"] == min(1024, cam["width"] * cam["height"]), fr["num_valid"]
        nn = np.concatenate([np.sqrt(((x[k:k + 128, None] - want[None]) ** 2).sum(-1)).min(1)
                             for k in range(0, len(x), 128)])
        assert nn.max() <= CLOUD_TOL / F_EXACT, ("first_camera cloud", fr["step"], nn.max())

    # Confidence: a percentile threshold and the pixels it drops, counted as numpy counts them on
    # the source grid. The threshold is numpy's linear percentile of the confidence on the SOURCE
    # grid (after the inverse map) of the frames used, one per needed step: what the stage does
    # (the spec's "confidence of all its predicted frames" leaves the grid open; on the 518 x 518
    # grid it would be 1.18030 instead of 1.17990 here).
    ws, _ = run(src, predicted(man_npz, extra=["geometry.confidence.percentile=30"], factor=F_EXACT),
                ws="exact")
    c = geo_camera(ws)
    used = np.stack([inverse_map(p_kf.conf[i], cam["width"], cam["height"]) for i in range(len(kf_steps))])
    want_thr = np.percentile(used.astype(np.float64), 30)
    got_cl = {f["step"]: f for f in clouds(ws)[EPISODE]["frames"]}
    for fr in c["frames"]:
        i = p_kf.steps.index(fr["step"])
        assert abs(fr["confidence_threshold"] - want_thr) <= 1e-6 * want_thr, \
            (fr["confidence_threshold"], want_thr)
        src_conf = inverse_map(p_kf.conf[i], cam["width"], cam["height"])
        dropped = int(((src_conf < fr["confidence_threshold"]) & (cam["depth"][fr["step"]] > 0)).sum())
        assert fr["low_confidence"] == dropped, (fr["step"], fr["low_confidence"], dropped)
        counts = got_cl[fr["step"]]["counts"]
        assert counts["low_confidence"] == dropped, counts
        # The rest goes through the recipe's crop (LaST0's open box) as numpy crops it.
        keep = (src_conf >= fr["confidence_threshold"]).ravel()
        pts = back_project(cam["depth"][fr["step"]], cam["K"][fr["step"]], cam["W"][fr["step"]])
        inside = ((pts > [-1.5, -1.5, 0.76]) & (pts < [1.5, 1.5, 3.0])).all(1)
        assert counts["cleaned"] == int((keep & inside).sum()), (counts, int((keep & inside).sum()))
        assert counts["crop"] == int((keep & ~inside).sum()), counts
    out["confidence percentile 30: threshold"] = want_thr
    return out


def chunk_passes(cam, n, overlap, size, seed):
    starts = list(range(0, n - overlap, size - overlap))
    rng = np.random.default_rng(seed)
    passes = []
    for k, s0 in enumerate(starts):
        steps = range(s0, min(s0 + size, n))
        if k == 0:
            G, s = None, 1.0   # the first pass: the episode's first camera, scale 1 / F
        else:
            G, s = random_rigid(rng), float(rng.uniform(0.5, 2.0))
        passes.append(Pass(cam, steps, G, s, noise=0.005, seed=seed + k))
        passes[-1].conf = passes[-1].conf.astype(np.float16)  # VGGT under autocast; half the bytes
        if passes[-1].steps[-1] == n - 1:
            break
    return passes


def check_chunks(run, src, tmp, cam):
    out = {}
    root = os.path.join(tmp, "pred_chunks")
    os.makedirs(root)
    n = len(cam["depth"])
    passes = chunk_passes(cam, n, overlap=6, size=30, seed=16)
    assert len(passes) == 3 and passes[-1].steps[-1] == n - 1, [p.steps for p in passes]
    # The oracle on the noisy passes: noise only (each pass's own frame undone exactly).
    out["chunks: oracle max |numpy - true| (m), 0.5 % noise"] = check_oracle(cam, passes, False)
    # Lines in reverse order: the stage orders passes by first step, not by manifest line.
    man = os.path.join(root, "chunks.jsonl")
    write_manifest(man, [npz_line(root, f"ep0/front_pass{k}.npz", p)
                         for k, p in reversed(list(enumerate(passes)))])
    def cloud_pixels(fr):
        """A geometry record's frame back-projected on the source grid in numpy, (h*w, 3)."""
        d = np.frombuffer(fr["depth"], "<f4").reshape(cam["height"], cam["width"])
        return back_project(d, np.array(fr["intrinsics"]).reshape(3, 3),
                            np.array(fr["world_from_camera"]).reshape(4, 4))

    single = {}
    for scale in ("fixed", "recorded_depth"):
        label = f"chunks scale {scale}"
        # (--threads 2: the fixed run is also the determinism test's 2-thread run)
        ws, _ = run(src, predicted(man, frames="all", scale=scale), threads=2,
                    ws=None if scale == "fixed" else "chunks")
        if scale == "fixed":
            ws_fixed = ws
        c = geo_camera(ws)
        assert c["passes"] == 3, (label, c["passes"])
        al = {a["pass"]: a for a in c["alignments"]}
        for k in (1, 2):  # pass k, aligned to an earlier pass on exactly the steps they share
            a = al[k]
            assert 0 <= a["reference_pass"] < k, (label, a)
            shared = sorted(set(passes[k].steps) & set(passes[a["reference_pass"]].steps))
            assert a["shared_steps"] == shared and a["correspondences"] >= 3, (label, a)
        assert [f["step"] for f in c["frames"]] == list(range(n)), label
        used = {f["step"]: f["pass"] for f in c["frames"]}
        assert all(st in passes[k].steps for st, k in used.items()), label
        # The single-pass reference: ONE pass over every step, each step's depth the noisy depth
        # of the pass the stage used for it (so stitched and single differ by the alignment
        # only), scale fixed F; both stitched runs are compared with it.
        if single:
            assert used == single["used"], (label, "another pass used for a shared step")
        else:
            one = Pass(cam, range(n), depth_of={
                st: (passes[k].src_depth[passes[k].steps.index(st)].astype(np.float64)
                     * passes[k].s).astype(np.float32) for st, k in used.items()})
            one.conf = one.conf.astype(np.float16)
            m1 = os.path.join(root, "single.jsonl")
            write_manifest(m1, [npz_line(root, "ep0/front_single.npz", one)])
            ws1, _ = run(src, predicted(m1, frames="all"), ws="chunks")
            single.update(used=used, geo=geo_camera(ws1), clouds=clouds(ws1)[EPISODE])
        c1, cl1 = single["geo"], single["clouds"]
        # Per frame, against the truth: the stage's camera, its depth (median ratio: the noise
        # averages out, a scale error does not), and the alignment's error on the scene (the TRUE
        # depth times that ratio, back-projected with the stage's camera, against the true
        # points). Against the single pass, before FPS: the same pixels' world points.
        rot_err, pos_err, depth_err, scene, pre_max, pre_mean = 0.0, 0.0, [], [], [], []
        for fr, fr1 in zip(c["frames"], c1["frames"]):
            st = fr["step"]
            Wg = np.array(fr["world_from_camera"]).reshape(4, 4)
            R = Wg[:3, :3].T @ cam["W"][st][:3, :3]
            rot_err = max(rot_err, float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))))
            pos_err = max(pos_err, float(np.linalg.norm(Wg[:3, 3] - cam["W"][st][:3, 3])))
            d = np.frombuffer(fr["depth"], "<f4").reshape(cam["height"], cam["width"])
            true = cam["depth"][st]
            ok = true > 0
            ratio = float(np.median(d[ok] / true[ok]))
            depth_err.append(ratio - 1)
            K = np.array(fr["intrinsics"]).reshape(3, 3)
            e = np.linalg.norm(back_project(true * ratio, K, Wg) -
                               back_project(true, cam["K"][st], cam["W"][st]), axis=1)
            scene.append(float(e.max()))
            e = np.linalg.norm(cloud_pixels(fr) - cloud_pixels(fr1), axis=1)
            pre_max.append(float(e.max()))
            pre_mean.append(float(e.mean()))
        # After FPS (which picks other points for perturbations far below these): per frame, the
        # mean distance of each stitched point to the nearest single-pass point and back.
        got = clouds(ws)[EPISODE]
        assert [f["step"] for f in got["frames"]] == list(range(n)), label
        post, same = [], 0
        for a, b in zip(cl1["frames"], got["frames"]):
            xa, _, ma = frame_arrays(a)
            xb, _, mb = frame_arrays(b)
            xa, xb = xa[ma == 1].astype(np.float64), xb[mb == 1].astype(np.float64)
            dd = np.sqrt(((xb[:, None, :] - xa[None, :, :]) ** 2).sum(-1))
            post.append(float((dd.min(1).mean() + dd.min(0).mean()) / 2))
            same += int((dd.min(1) <= 1e-4).sum())
        stats = dict(rot_deg=rot_err, cam_pos_m=pos_err,
                     median_depth_ratio_err=float(np.abs(depth_err).max()),
                     scene_alignment_max_m=max(scene),
                     vs_single_pre_fps_max_m=max(pre_max), vs_single_pre_fps_mean_m=float(np.mean(pre_mean)),
                     vs_single_fps_chamfer_mean_m=float(np.mean(post)),
                     vs_single_fps_chamfer_worst_frame_m=max(post),
                     fps_points_within_0_1mm=f"{same} of {sum(int(f['num_valid']) for f in got['frames'])}",
                     scale=c["scale"], single_pass_scale=c1["scale"],
                     rms_residual=[al[k]["rms_residual"] for k in (1, 2)])
        out[label] = stats
        # Bounds, about 3x what was measured (NOTES-geo-test.md has the figures); the 0.5 %
        # depth noise alone is 5-20 mm per point at these depths (1-4 m).
        assert rot_err <= 0.05, (label, stats)
        assert pos_err <= 0.002, (label, stats)
        assert stats["median_depth_ratio_err"] <= 0.0015, (label, stats)
        assert stats["scene_alignment_max_m"] <= 0.005, (label, stats)
        assert stats["vs_single_pre_fps_max_m"] <= 0.005, (label, stats)
        assert stats["vs_single_fps_chamfer_worst_frame_m"] <= 0.01, (label, stats)
        if scale == "recorded_depth":
            assert abs(c["scale"] / F - 1) <= 0.0015, (label, c["scale"])
    return out, man, ws_fixed


def check_determinism(run, src, man, ws2):
    ws1, _ = run(src, predicted(man, frames="all"), threads=1)
    n = 0
    for stage in ("geometry", "pointcloud"):
        a, b = os.path.join(ws1, stage), os.path.join(ws2, stage)
        fa = sorted(os.path.relpath(os.path.join(d, f), a) for d, _, fs in os.walk(a) for f in fs)
        fb = sorted(os.path.relpath(os.path.join(d, f), b) for d, _, fs in os.walk(b) for f in fs)
        assert fa == fb, (stage, fa, fb)
        for f in fa:
            assert open(os.path.join(a, f), "rb").read() == open(os.path.join(b, f), "rb").read(), \
                f"{stage}/{f} differs between --threads 1 and 2"
            n += 1
    return n


def task_copy(shared, tmp, n):
    """The task with episode0 copied to episode0..episode{n-1} (only what a front-camera
    conversion reads), writable."""
    task = os.path.join(tmp, "many", "reach_target")
    src = os.path.join(shared, "rlbench", "reach_target", "variation0")
    os.makedirs(os.path.join(task, "variation0", "episodes"))
    shutil.copy(os.path.join(src, "variation_descriptions.pkl"), os.path.join(task, "variation0"))
    for k in range(n):
        dst = os.path.join(task, "variation0", "episodes", "episode%d" % k)
        os.makedirs(dst)
        for f in ("front_rgb", "front_depth", "low_dim_obs.pkl"):
            a = os.path.join(src, "episodes", "episode0", f)
            (shutil.copytree if os.path.isdir(a) else shutil.copy)(a, os.path.join(dst, f))
    for d, _, fs in os.walk(task):
        os.chmod(d, 0o755)
        for f in fs:
            os.chmod(os.path.join(d, f), 0o644)
    return task


def check_bad_input(run, shared, tmp, cam, ref_kf, kf_steps):
    """One run over a task of copies of the episode: episode0 good, each other one with one
    defect; each fails with its own message, episode0 converts."""
    root = os.path.join(tmp, "pred_bad")
    os.makedirs(root)
    bad_step = kf_steps[-1]

    def ok(steps=kf_steps, **kw):  # confidence 10-15: above the run's confidence.min = 5
        return Pass(cam, steps, conf_scale=10.0, factor=F_EXACT, **kw)

    cases = []  # (label, lines for the episode given as (file name, Pass), words in its error)
    q = ok()  # 518 x 504 where the crop of 128 x 128 gives 518 x 518
    q.depth, q.conf = q.depth[:, :, :504].copy(), q.conf[:, :, :504].copy()
    cases.append(("wrong depth shape", [("shape.npz", q)], ["518", "504"]))
    q = ok()  # NaN depth (where the confidence passes) in the last frame
    q.depth[-1, 100:110, 200:210] = np.nan
    cases.append(("NaN depth", [("nan.npz", q)], ["step %d" % bad_step, "NaN"]))
    cases.append(("all-low confidence", [("lowconf.npz", Pass(cam, kf_steps, factor=F_EXACT))],
                  ["confidence"]))
    q = ok([0, 35, 69])  # another pass's file: 3 frames where the line lists the 2 keyframes
    q.steps = list(kf_steps)
    cases.append(("npz of another episode (frame count)", [("other.npz", q)], ["other.npz", "3"]))
    cases.append(("missing npz", [("MISSING.npz", ok())], ["MISSING.npz"]))
    cases.append(("missing per-frame .npy", [("frames_missing/", ok())], ["f001_depth.npy"]))
    q = ok()  # a non-rigid extrinsic (rotation scaled by 1.1) in the last frame
    q.extrinsic[-1, :, :3] *= 1.1
    cases.append(("non-rigid extrinsic", [("nonrigid.npz", q)], ["extrinsic", "step %d" % bad_step]))
    cases.append(("no manifest line for the episode", [], ["no predictions"]))
    cases.append(("passes sharing no step",  # cover the needed steps, share none
                  [("split_a.npz", ok([0, 1])), ("split_b.npz", ok([68, 69], s=1.5))],
                  ["shares no step", "split_b.npz"]))
    cases.append(("step in no pass", [("first.npz", ok(kf_steps[:1]))], ["step %d" % bad_step]))

    task = task_copy(shared, tmp, len(cases) + 1)
    eid = lambda k: "reach_target/variation0/episode%d" % k  # noqa: E731
    lines = [npz_line(root, "ep0/front.npz", ok(), episode=eid(0))]
    for k, (label, passes, _) in enumerate(cases, 1):
        for name, q in passes:
            path = "ep%d/%s" % (k, name)
            if name.endswith("/"):
                line = frames_line(root, path.rstrip("/"), q, episode=eid(k))
                os.remove(os.path.join(root, line["frames"][-1]["depth"]))
            else:
                line = npz_line(root, path, q, episode=eid(k))
                if "MISSING" in name:
                    os.remove(os.path.join(root, path))
            lines.append(line)
    man = os.path.join(root, "bad.jsonl")
    write_manifest(man, lines)
    ws, _ = run(task, predicted(man, extra=["geometry.confidence.min=5.0"], factor=F_EXACT),
                expect=1)
    failed = {x["id"]: x["error"] for x in load_jsonl(os.path.join(ws, "geometry", "failed.jsonl"))}
    assert sorted(failed) == sorted(eid(k) for k in range(1, len(cases) + 1)), sorted(failed)
    g, cl = geometry(ws), clouds(ws)
    out = {}
    for k, (label, _, words) in enumerate(cases, 1):
        for word in [eid(k), "camera " + CAMERA] + words:
            assert word in failed[eid(k)], (label, word, failed[eid(k)])
        assert g[eid(k)]["error"] == failed[eid(k)], label
        assert eid(k) not in cl or cl[eid(k)]["error"], label
        out[label] = failed[eid(k)][:240]
    preview = json.dumps(json.load(open(os.path.join(ws, "geometry", "manifest.json")))["failed_preview"])
    assert all(eid(k) in preview for k in range(1, len(cases) + 1)), preview
    # The rest converts: episode0's clouds are the recorded-depth clouds.
    assert not g[eid(0)]["error"], g[eid(0)]["error"]
    compare_clouds(ref_kf, cl[eid(0)], "the good episode beside %d bad ones" % len(cases))
    leftovers = [f for d, ds, fs in os.walk(ws) for f in ds + fs if ".tmp" in f]
    assert not leftovers, leftovers
    return out


def main():
    lastcot_run, repo = sys.argv[1], sys.argv[2]
    shared = sys.argv[3] if len(sys.argv) > 3 else os.path.join(repo, "..", "shared", "data")
    src = os.path.join(shared, "rlbench", "reach_target")
    if not os.path.isdir(src):
        print("SKIP: no RLBench sample at " + src)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        run = Runner(lastcot_run, repo, tmp)
        # References: the recorded depth's clouds (LaST0's crop kept: the predicted path must
        # reproduce it), for the recipe's keyframes and for every step.
        ws_kf, _ = run(src, [])
        ws_all, _ = run(src, ["pointcloud.frames=all"])
        cam = ingested(ws_kf)[EPISODE][CAMERA]
        ref_kf, ref_all = clouds(ws_kf)[EPISODE], clouds(ws_all)[EPISODE]
        assert ref_kf["geometry"] in ("", "measured"), ref_kf["geometry"]
        kf_steps = [f["step"] for f in ref_kf["frames"]]
        # The chain of oracles: the reference clouds' points are the numpy back-projection of
        # the ingested true depth (so "equal to the reference" means "equal to the truth").
        for fr in ref_kf["frames"]:
            x, _, m = frame_arrays(fr)
            true = back_project(cam["depth"][fr["step"]], cam["K"][fr["step"]], cam["W"][fr["step"]])
            x = x[m == 1].astype(np.float64)
            nn = np.concatenate([np.sqrt(((x[i:i + 128, None] - true[None]) ** 2).sum(-1)).min(1)
                                 for i in range(0, len(x), 128)])
            assert nn.max() <= 1e-6, (fr["step"], nn.max())
        assert len(ref_all["frames"]) == len(cam["depth"]) == 70
        report = {}
        t0 = time.time()
        report.update(check_exact(run, src, tmp, cam, ref_kf, ref_all, kf_steps))
        t1 = time.time()
        chunk, man, ws_threads2 = check_chunks(run, src, tmp, cam)
        report.update(chunk)
        t2 = time.time()
        report["determinism: files byte-identical (threads 1 vs 2)"] = check_determinism(
            run, src, man, ws_threads2)
        t3 = time.time()
        report.update({"bad input: " + k: v for k, v in
                       check_bad_input(run, shared, tmp, cam, ref_kf, kf_steps).items()})
        report["seconds: exact, chunks, determinism, bad input"] = [
            round(x, 1) for x in (t1 - t0, t2 - t1, t3 - t2, time.time() - t3)]
        report["lastcot-run: runs, seconds"] = [run.n, round(run.seconds, 1)]
        for k, v in report.items():
            print(f"{k}: {v}")
    print("predicted geometry test passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
