#!/usr/bin/python3
"""Conformance test: lastcot's LaST0 export, read the way LaST0's released loader reads it.

Usage: last0_export_conformance_test.py LASTCOT_RUN REPO_DIR [SHARED_DATA_DIR]

Runs the real `lastcot-run` binary (each recipe in its own temporary workspace) and checks the
files under WORKSPACE/assemble/last0/ against what LaST0's training code does with them:
buaaplay/last0, scripts/train.py at commit 410f43fb725505582fab37e04f4dd77e338c4be2
(SftDataset.__init__, SftDataset.process_image, SftDataset.collate_fn).

Exports checked:
  1. LIBERO  (configs/last0-libero.yaml) on a synthetic HDF5 file written here in LIBERO's
     create_dataset.py layout, with planted no-op steps; stride rule (futures slow + 8k),
     plus the exported states / action chunks / frames against the synthetic input.
  2. RLBench (configs/last0-rlbench.yaml) on SHARED_DATA_DIR/rlbench/reach_target when present
     (skipped otherwise); keyframe rule and the .npy point clouds.
  3. Bridge  (configs/bridge.yaml, the RLDS sample in the repo) with the last0 writer enabled.
Generic checks for each: list / .jsonl / statistics files, the type and shape of every field the
loader reads, paths, PNGs, padding, LaST0's normalisation, the 1:r ratio anchors and files being
written once.
State tokens (LIBERO and RLBench, whose recipes use tokenize.tokenizer.vocab: last0; run with the
WebDataset writer beside the export): every z_state.npy against LaST0's own state-token path
reimplemented from its code (janus/models/processing_vlm.py's 256 <action_i> + 3 latent tokens,
janus/models/action_tokenizer.py's ActionTokenizer(tokenizer, need_to_sub=3), collate_fn's
tokenizer.encode), with the default action_token_offset 0 (the k of <action_k>) and, for LIBERO,
with action_token_offset set to <action_0>'s id in a tokenizer of made-up length (LaST0's ids
exactly); the schema's latents.state.mapping converts them to OpenVLA's ids.

It reimplements nothing of lastcot: every expectation comes from the synthetic input, from the
loader's code, from the layout documented in formats/last0/last0_export.h, or from the export's
own ratio-1 samples. Any failure raises (non-zero exit status).
"""
import json
import os
import struct
import subprocess
import sys
import tarfile
import tempfile
from collections import defaultdict

import numpy as np
import PIL.Image

from last0_reference import JanusLikeTokenizer, Last0ActionTokenizer  # beside this file

TRAIN_PY = "buaaplay/last0 scripts/train.py@410f43fb"
HORIZON = 4          # LaST0 FUTURE_STEPS; every recipe here uses keyframes.horizon: 4
RATIOS = [1, 2, 4]   # assemble.last0.ratios of every recipe here
STRIDE = 8           # configs/last0-libero.yaml keyframes.stride
LIBERO_CHUNK = 16    # configs/last0-libero.yaml assemble.action.chunk
CLOUD_POINTS = 1024  # configs/last0-rlbench.yaml pointcloud.num_points
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# The LaST0 recipes write only the export; the state-token checks read the WebDataset shards.
WITH_WEBDATASET = ["--set", "assemble.writers=[webdataset, last0]"]


class Fail(AssertionError):
    pass


def check(cond, export, what):
    if not cond:
        raise Fail(f"[{export}] {what}")


# --------------------------------------------------------------------------------------------
# Running lastcot
# --------------------------------------------------------------------------------------------

def run_recipe(lastcot_run, repo_dir, recipe, workspace, extra_args=()):
    cmd = [lastcot_run, os.path.join(repo_dir, "configs", recipe), "--workspace", workspace,
           "--quiet", *extra_args]
    p = subprocess.run(cmd, cwd=repo_dir, capture_output=True, text=True)
    if p.returncode != 0:
        raise Fail(f"[{recipe}] lastcot-run failed ({p.returncode}): {' '.join(cmd)}\n"
                   f"{p.stdout}\n{p.stderr}")


def recipe_name(repo_dir, recipe):
    # The recipe's top-level `name:` (the export's file prefix); a plain line scan, no YAML lib.
    with open(os.path.join(repo_dir, "configs", recipe)) as f:
        for line in f:
            if line.startswith("name:"):
                return line.split(":", 1)[1].strip()
    raise Fail(f"[{recipe}] no name: line")


class Export:
    """The files of one export, loaded as SftDataset.__init__ loads them."""

    def __init__(self, label, workspace, name):
        self.label = label
        self.dir = os.path.join(workspace, "assemble", "last0")
        # SftDataset.__init__: json.load(config.data_path); img_dir = dirname(data_path).
        self.data_path = os.path.join(self.dir, f"{name}_train.json")
        check(os.path.isfile(self.data_path), label, f"missing {self.data_path}")
        with open(self.data_path) as f:
            self.data = json.load(f)
        self.img_dir = os.path.dirname(self.data_path)
        # SftDataset.__init__: statistics at data_path.replace(".json", "_statistics.json").
        with open(self.data_path.replace(".json", "_statistics.json")) as f:
            self.stats_all = json.load(f)
        self.jsonl_path = self.data_path[:-len(".json")] + ".jsonl"
        self.workspace = workspace

    def path(self, rel):
        return os.path.join(self.img_dir, rel)


# --------------------------------------------------------------------------------------------
# Generic checks (every export)
# --------------------------------------------------------------------------------------------

def is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)


def check_list_and_jsonl(ex):
    # SftDataset.__init__ / __getitem__: self.data = json.load(...); self.data[index].
    check(isinstance(ex.data, list) and ex.data, ex.label, "the list is not a non-empty JSON list")
    check(all(isinstance(x, dict) for x in ex.data), ex.label, "a list entry is not an object")
    with open(ex.jsonl_path) as f:
        lines = [json.loads(l) for l in f if l.strip()]
    check(len(lines) == len(ex.data), ex.label,
          f".jsonl has {len(lines)} samples, the list {len(ex.data)}")
    for i, (a, b) in enumerate(zip(ex.data, lines)):
        check(a == b, ex.label, f"sample #{i} ({a.get('key')}): .jsonl line differs from the list")


def check_statistics(ex):
    # SftDataset.__init__: dataset_name = next(iter(stats)); stats[name]['action'|'state']
    # ['mask'|'q01'|'q99'].
    st = ex.stats_all
    check(isinstance(st, dict) and len(st) == 1, ex.label,
          f"statistics must hold exactly one dataset key, got {list(st)}")
    name = next(iter(st))
    s = st[name]
    dims = {}
    for block in ("action", "state"):
        check(block in s, ex.label, f"statistics[{name}] lacks '{block}'")
        b = s[block]
        for k in ("mean", "std", "max", "min", "q01", "q99", "mask"):
            check(k in b and isinstance(b[k], list), ex.label, f"statistics {block}.{k} missing")
        n = len(b["q01"])
        check(n > 0, ex.label, f"statistics {block} has no dims")
        for k in ("mean", "std", "max", "min", "q99", "mask"):
            check(len(b[k]) == n, ex.label,
                  f"statistics {block}.{k} has {len(b[k])} values, q01 has {n}")
        check(all(isinstance(m, bool) for m in b["mask"]), ex.label, f"{block}.mask not booleans")
        for k in ("mean", "std", "max", "min", "q01", "q99"):
            check(all(is_number(v) for v in b[k]), ex.label, f"{block}.{k}: non-finite value")
        check(all(lo <= hi for lo, hi in zip(b["q01"], b["q99"])), ex.label,
              f"{block}: q01 > q99")
        dims[block] = n
    check(s.get("num_transitions") == len(ex.data), ex.label,
          f"num_transitions {s.get('num_transitions')} != len(list) {len(ex.data)}")
    episodes = {x.get("episode_id") for x in ex.data}
    check(s.get("num_trajectories") == len(episodes), ex.label,
          f"num_trajectories {s.get('num_trajectories')} != {len(episodes)} episodes in the list")
    ex.stats = s
    ex.action_dim = dims["action"]
    ex.state_dim = dims["state"]


def check_vector(ex, x, field, v, n):
    check(isinstance(v, list) and len(v) == n and all(is_number(e) for e in v), ex.label,
          f"{x.get('key')} (ratio {x.get('ratio')}): {field} is not {n} finite numbers: {v!r}"[:300])


def check_fields(ex):
    """Every field collate_fn reads exists with the type and shape it needs."""
    D, A = ex.state_dim, ex.action_dim
    n_slow, n_fast, action_shape = set(), set(), set()
    has_clouds = "output_pointcloud" in ex.data[0]
    for x in ex.data:
        k = f"{x.get('key')} (ratio {x.get('ratio')})"
        # collate_fn: prompts = ... + x['input_prompt'] + ... (string concatenation).
        check(isinstance(x.get("input_prompt"), str) and x["input_prompt"], ex.label,
              f"{k}: input_prompt not a non-empty str")
        # collate_fn: slow_imgs + fast_imgs (lists), joined to img_dir for process_image; the
        # batch's fast_img_len is taken from the last sample, so the count must be uniform.
        for f, seen in (("input_image_slow", n_slow), ("input_image_fast", n_fast)):
            v = x.get(f)
            check(isinstance(v, list) and v and all(isinstance(p, str) for p in v), ex.label,
                  f"{k}: {f} not a non-empty list of str")
            seen.add(len(v))
        # collate_fn (use_latent): [join(img_dir, img) for img in x['output_image']], stacked.
        v = x.get("output_image")
        check(isinstance(v, list) and len(v) == HORIZON and all(isinstance(p, str) for p in v),
              ex.label, f"{k}: output_image not a list of {HORIZON} str")
        # collate_fn (use_latent): each single_state of x['output_state'] -> np.array float32,
        # normalised with the D-dim state mask/q01/q99, then torch.LongTensor of the token ids.
        v = x.get("output_state")
        check(isinstance(v, list) and len(v) == HORIZON, ex.label,
              f"{k}: output_state not {HORIZON} states")
        for h, st in enumerate(v):
            check_vector(ex, x, f"output_state[{h}]", st, D)
        # collate_fn (robot_state): np.array(x['state_slow'|'state_fast'], float32).
        for f in ("state", "state_slow", "state_fast"):
            check_vector(ex, x, f, x.get(f), D)
        # collate_fn: np.array(actions, float32).reshape(B, -1, config.action_dim).
        a = np.asarray(x.get("action"), dtype=np.float64)
        check(a.size > 0 and a.size % A == 0 and np.all(np.isfinite(a)), ex.label,
              f"{k}: action has {a.size} numbers, not a multiple of action dim {A}")
        check(a.ndim in (1, 2) and a.shape[-1] == A, ex.label,
              f"{k}: action shape {a.shape}, want (A,) or (chunk, {A})")
        action_shape.add(a.shape)
        # collate_fn (use_latent): np.load(join(img_dir, pc)) for pc in x['output_pointcloud'].
        if has_clouds:
            v = x.get("output_pointcloud")
            check(isinstance(v, list) and len(v) == HORIZON and all(isinstance(p, str) for p in v),
                  ex.label, f"{k}: output_pointcloud not a list of {HORIZON} str")
            check(isinstance(x.get("input_pointcloud"), str), ex.label,
                  f"{k}: input_pointcloud not a str")
        else:
            check("output_pointcloud" not in x, ex.label, f"{k}: output_pointcloud in some only")
        # Export metadata used by the checks below (last0_export.h).
        for f in ("ratio", "fast_step", "slow_step", "slow_sample_index"):
            check(isinstance(x.get(f), int), ex.label, f"{k}: {f} not an int")
        check(isinstance(x.get("future_steps"), list) and len(x["future_steps"]) == HORIZON,
              ex.label, f"{k}: future_steps not {HORIZON} ints")
        check(isinstance(x.get("episode_id"), str) and isinstance(x.get("key"), str), ex.label,
              f"{k}: episode_id / key not str")
    check(len(n_slow) == 1 and len(n_fast) == 1, ex.label,
          f"image counts vary across samples: slow {n_slow}, fast {n_fast}")
    # collate_fn: np.array(list of actions) must be rectangular to reshape(B, -1, action_dim).
    check(len(action_shape) == 1, ex.label, f"action shapes vary across samples: {action_shape}")
    ex.action_shape = action_shape.pop()
    ex.has_clouds = has_clouds


def check_normalisation(ex):
    # collate_fn: np.where(mask, np.clip(2*(x-q01)/(q99-q01+1e-8)-1, -1, 1), x) on the actions
    # (B, -1, action_dim) and every output_state / state_slow / state_fast.
    def norm(block, arr):
        b = ex.stats[block]
        mask, lo, hi = np.array(b["mask"]), np.array(b["q01"]), np.array(b["q99"])
        with np.errstate(all="raise"):
            return np.where(mask, np.clip(2 * (arr - lo) / (hi - lo + 1e-8) - 1, -1, 1), arr)

    actions = np.array([x["action"] for x in ex.data], dtype=np.float32)
    actions = actions.reshape(len(actions), -1, ex.action_dim)
    check(np.all(np.isfinite(norm("action", actions))), ex.label, "normalised action has NaN/inf")
    for x in ex.data:
        for f in ("state_slow", "state_fast"):
            check(np.all(np.isfinite(norm("state", np.array(x[f], dtype=np.float32)))), ex.label,
                  f"{x['key']}: normalised {f} NaN/inf")
        for h, st in enumerate(x["output_state"]):
            check(np.all(np.isfinite(norm("state", np.array(st, dtype=np.float32)))), ex.label,
                  f"{x['key']}: normalised output_state[{h}] NaN/inf")


def png_ihdr(path):
    with open(path, "rb") as f:
        head = f.read(33)
    if head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
        return None
    w, h, depth, colour = struct.unpack(">IIBB", head[16:26])
    return w, h, depth, colour


def check_images(ex):
    # process_image: PIL.Image.open(join(img_dir, p)).convert("RGB") for input_image_slow +
    # input_image_fast (collate_fn) and output_image (use_latent).
    roles = {"slow": set(), "fast": set()}
    for x in ex.data:
        roles["slow"].update(x["input_image_slow"] + x["output_image"])
        roles["fast"].update(x["input_image_fast"])
    sizes = {}
    for role, paths in roles.items():
        role_sizes = set()
        for rel in sorted(paths):
            p = ex.path(rel)
            check(os.path.isfile(p), ex.label, f"{role} image {rel} does not resolve under "
                                               f"{ex.img_dir}")
            ihdr = png_ihdr(p)
            check(ihdr is not None, ex.label, f"{rel} is not a PNG")
            check(ihdr[2] == 8 and ihdr[3] == 2, ex.label,
                  f"{rel}: PNG bit depth {ihdr[2]} colour type {ihdr[3]}, want 8 / 2 (RGB)")
            with PIL.Image.open(p) as im:
                check(im.mode == "RGB", ex.label, f"{rel}: PIL mode {im.mode}, want RGB")
                arr = np.asarray(im.convert("RGB"))
                role_sizes.add(im.size)
            if "black_" in os.path.basename(rel):
                check(not arr.any(), ex.label, f"padding image {rel} is not all zero")
        check(len(role_sizes) == 1, ex.label, f"{role} camera images differ in size: {role_sizes}")
        sizes[role] = role_sizes.pop()
    # Each distinct frame written once: files under images/ == distinct referenced paths.
    referenced = roles["slow"] | roles["fast"]
    on_disk = count_files(os.path.join(ex.img_dir, "images"))
    check(on_disk == len(referenced), ex.label,
          f"{on_disk} files under images/, {len(referenced)} distinct image paths referenced")
    ex.image_sizes = sizes
    ex.num_images = len(referenced)


def count_files(folder):
    return sum(len(files) for _, _, files in os.walk(folder))


def check_clouds(ex):
    # collate_fn (use_latent): np.load(join(img_dir, pc)) -> torch.from_numpy(...).float(), then
    # torch.stack per sample and across the batch: every cloud the same shape.
    paths = set()
    for x in ex.data:
        paths.add(x["input_pointcloud"])
        paths.update(x["output_pointcloud"])
    shapes = set()
    for rel in sorted(paths):
        p = ex.path(rel)
        check(os.path.isfile(p), ex.label, f"cloud {rel} does not resolve under {ex.img_dir}")
        a = np.load(p)
        check(a.dtype == np.float32 and a.ndim == 2 and a.shape[1] == 3, ex.label,
              f"{rel}: {a.dtype} {a.shape}, want float32 (N, 3)")
        check(np.all(np.isfinite(a)), ex.label, f"{rel}: non-finite points")
        shapes.add(a.shape)
        if os.path.basename(rel).startswith("zero_"):
            check(not a.any(), ex.label, f"padding cloud {rel} is not all zero")
    check(shapes == {(CLOUD_POINTS, 3)}, ex.label, f"cloud shapes {shapes}, want ({CLOUD_POINTS}, 3)")
    on_disk = count_files(os.path.join(ex.img_dir, "clouds"))
    check(on_disk == len(paths), ex.label,
          f"{on_disk} files under clouds/, {len(paths)} distinct cloud paths referenced")
    ex.num_clouds = len(paths)


def episodes_ratio1(ex):
    """episode_id -> its ratio-1 samples sorted by fast_step (index = fast sample index i)."""
    eps = defaultdict(list)
    for x in ex.data:
        if x["ratio"] == 1:
            eps[x["episode_id"]].append(x)
    for v in eps.values():
        v.sort(key=lambda x: x["fast_step"])
    return eps


def check_ratios(ex):
    # last0_export.h: one sample per lastcot sample i and ratio r, ratio 1's samples first (the
    # per-ratio lists concatenated, as LaST0's authors merged their 1:1, 1:2, 1:4 lists).
    seq = [x["ratio"] for x in ex.data]
    present = sorted(set(seq))
    check(present == RATIOS, ex.label, f"ratios present {present}, want {RATIOS}")
    blocks = [r for i, r in enumerate(seq) if i == 0 or seq[i - 1] != r]
    check(blocks == RATIOS, ex.label, f"ratio blocks in list order {blocks}, want {RATIOS}")
    by_ratio = {r: [(x["episode_id"], x["key"]) for x in ex.data if x["ratio"] == r]
                for r in RATIOS}
    for r in RATIOS[1:]:
        check(by_ratio[r] == by_ratio[1], ex.label,
              f"ratio {r} does not hold the same samples in the same order as ratio 1")

    eps = episodes_ratio1(ex)
    for ep, r1 in eps.items():
        steps = [x["fast_step"] for x in r1]
        check(len(set(steps)) == len(steps), ex.label, f"{ep}: duplicate ratio-1 fast_step")
        for x in r1:
            check(x["slow_step"] == x["fast_step"], ex.label,
                  f"{x['key']} ratio 1: slow_step {x['slow_step']} != fast_step {x['fast_step']}")
            check(x["state_slow"] == x["state_fast"] == x["state"], ex.label,
                  f"{x['key']} ratio 1: state / state_slow / state_fast differ")
    index_of = {ep: {x["fast_step"]: i for i, x in enumerate(r1)} for ep, r1 in eps.items()}
    for x in ex.data:
        r, ep, key = x["ratio"], x["episode_id"], x["key"]
        i = index_of[ep].get(x["fast_step"])
        check(i is not None, ex.label, f"{key} ratio {r}: fast_step {x['fast_step']} is no "
                                       f"ratio-1 sample of {ep}")
        me, anchor = eps[ep][i], eps[ep][(i // r) * r]
        where = f"{key} ratio {r} (fast index {i}, anchor {(i // r) * r})"
        check(x["slow_step"] == anchor["fast_step"], ex.label,
              f"{where}: slow_step {x['slow_step']}, want {anchor['fast_step']}")
        check(x["slow_sample_index"] == (i // r) * r, ex.label,
              f"{where}: slow_sample_index {x['slow_sample_index']}, want {(i // r) * r}")
        # Slow side = the anchor (input_image_slow, output_*, state_slow, futures) ...
        for f in ("input_image_slow", "output_image", "output_state", "future_steps",
                  "input_pointcloud", "output_pointcloud"):
            check(x.get(f) == anchor.get(f), ex.label, f"{where}: {f} differs from the anchor's")
        check(x["state_slow"] == anchor["state"], ex.label,
              f"{where}: state_slow is not the anchor's state")
        # ... fast side = sample i itself (input_image_fast, state, state_fast, action).
        for f in ("input_image_fast", "state", "state_fast", "action", "input_prompt"):
            check(x[f] == me[f], ex.label, f"{where}: {f} differs from ratio-1 sample {i}'s")


def check_futures_consistent(ex):
    """Futures vs the episode's own samples: a valid future step's image is that step's slow
    image and its state that step's state; a padded one (-1) is black / zero (LaST0's padding)."""
    eps = episodes_ratio1(ex)
    for ep, r1 in eps.items():
        by_step = {x["fast_step"]: x for x in r1}
        last = max(by_step)
        for x in r1:
            for h, s in enumerate(x["future_steps"]):
                where = f"{x['key']} output[{h}] (future step {s})"
                if s == -1:
                    check("black_" in x["output_image"][h], ex.label,
                          f"{where}: padded but output_image is {x['output_image'][h]}")
                    check(not any(x["output_state"][h]), ex.label,
                          f"{where}: padded but output_state is not zeros")
                    if ex.has_clouds:
                        check(os.path.basename(x["output_pointcloud"][h]).startswith("zero_"),
                              ex.label, f"{where}: padded but cloud {x['output_pointcloud'][h]}")
                    continue
                # After the slow step; with repeat_last padding (bridge.yaml) a last frame with
                # no future left repeats itself (keyframes.h FuturePadding::kRepeatLast).
                check(s > x["slow_step"] or s == x["slow_step"] == last, ex.label,
                      f"{where}: future not after the slow step {x['slow_step']}")
                check(h == 0 or x["future_steps"][h - 1] <= s, ex.label,
                      f"{where}: futures not in step order {x['future_steps']}")
                check("black_" not in x["output_image"][h], ex.label,
                      f"{where}: valid future with a padding image")
                tgt = by_step.get(s)
                if tgt is not None:
                    check(x["output_image"][h] == tgt["input_image_slow"][0], ex.label,
                          f"{where}: output_image {x['output_image'][h]} != that step's slow "
                          f"image {tgt['input_image_slow'][0]}")
                    check(x["output_state"][h] == tgt["state"], ex.label,
                          f"{where}: output_state != that step's state")
                    if ex.has_clouds:
                        check(x["output_pointcloud"][h] == tgt["input_pointcloud"], ex.label,
                              f"{where}: output_pointcloud != that step's cloud")


# --------------------------------------------------------------------------------------------
# State tokens: z_state.npy of the WebDataset shards against LaST0's state-token code
# --------------------------------------------------------------------------------------------

# JanusLikeTokenizer, Last0ActionTokenizer: tests/python/last0_reference.py (shared with
# stages/tokenize/tokenize_test.cc).


def last0_normalise(state, stats):
    # collate_fn: np.where(state_mask, np.clip(2 * (x - q01) / (q99 - q01 + 1e-8) - 1, -1, 1), x).
    mask, lo, hi = np.array(stats["mask"]), np.array(stats["q01"]), np.array(stats["q99"])
    return np.where(mask, np.clip(2 * (state - lo) / (hi - lo + 1e-8) - 1, -1, 1), state)


def webdataset_samples(workspace):
    """key -> {ext: bytes} of every sample of the assemble stage's tar shards, and its manifest."""
    ds = os.path.join(workspace, "assemble")
    with open(os.path.join(ds, "manifest.json")) as f:
        manifest = json.load(f)
    samples = {}
    for shard in manifest["shards"]:
        with tarfile.open(os.path.join(ds, shard["file"])) as tar:
            for m in tar.getmembers():
                key, ext = m.name.split(".", 1)
                samples.setdefault(key, {})[ext] = tar.extractfile(m).read()
    return manifest, samples


def npy(b):
    import io
    return np.load(io.BytesIO(b))


def check_state_tokens(label, workspace, offset, export_stats=None):
    """z_state.npy == LaST0's state ids of the same future states, with a tokenizer whose
    <action_0> has id `offset` (0: the ids are the k of <action_k>)."""
    manifest, samples = webdataset_samples(workspace)
    check(samples, label, "no WebDataset samples (writers must include webdataset)")
    st = manifest["schema"]["latents"]["state"]
    check(st.get("vocab") == "last0", label, f"latents.state.vocab {st.get('vocab')}, want last0")
    mapping = st["mapping"]
    check(mapping["vocab"] == "last0" and mapping["last0"]["action_token_offset"] == offset, label,
          f"mapping {mapping['vocab']} offset {mapping['last0']['action_token_offset']}, want "
          f"last0 offset {offset}")
    name = manifest["recipe"]["name"]
    stats = manifest["statistics"][name]["proprio"]  # what the tokenize stage normalised with
    tok = JanusLikeTokenizer(offset)
    at = Last0ActionTokenizer(tok, need_to_sub=3)
    vocab_size = mapping["openvla"]["vocab_size"]
    edges = np.linspace(-1, 1, 256)
    lo, hi = np.array(stats["q01"]), np.array(stats["q99"])
    scale = np.where(np.array(stats["mask"]), 2 / (hi - lo + 1e-8), 1.0)
    values = near_edge = differ_export = 0
    for key, files in sorted(samples.items()):
        z = npy(files["z_state.npy"])
        future = npy(files["future_state.npy"])  # float32 raw states, zeros where padded
        check(z.dtype == np.int32 and z.shape == future.shape, label,
              f"{key}: z_state {z.dtype} {z.shape}, future_state {future.shape}")
        for h in range(z.shape[0]):
            # collate_fn: state_arr = np.array(single_state, float32), normalised, tokenised,
            # tokenizer.encode(state_token_str) -> the ids LaST0 embeds.
            state = future[h].astype(np.float32)
            norm = last0_normalise(state, stats)
            ids = np.array(tok.encode(at(norm), add_special_tokens=False))
            values += len(ids)
            bad = np.nonzero(ids != z[h])[0]
            # lastcot tokenised the float64 state; LaST0 sees its float32 copy (the JSON's and
            # future_state.npy's precision). They may part only within float32 rounding of an edge.
            # (Unclipped: a state at q99 normalises to just below 1 in float64 and can round up
            # past it in float32, to be clipped to the last bin.)
            tol = np.abs(state.astype(np.float64)) * 2.0 ** -24 * scale * 2 + 1e-12
            unclipped = np.where(np.array(stats["mask"]), 2 * (state - lo) / (hi - lo + 1e-8) - 1,
                                 state)
            for c in bad:
                at_edge = np.min(np.abs(edges - unclipped[c])) <= tol[c]
                check(at_edge and abs(int(ids[c]) - int(z[h][c])) == 1, label,
                      f"{key} z_state[{h}][{c}] = {z[h][c]}, LaST0's id {ids[c]} "
                      f"(<action_{ids[c] - offset}>) of the normalised state {norm[c]!r}")
                near_edge += 1
            # The manifest's mapping converts to OpenVLA's ids: d = offset + 256 - z.
            d = np.digitize(np.clip(norm, -1, 1), edges)  # OpenVLA's encode
            openvla = np.array(mapping["ids"]["openvla"])[offset + 256 - z[h] - 1]
            ok = (openvla == vocab_size - d) | np.isin(np.arange(len(d)), bad)
            check(ok.all(), label, f"{key}: mapping to OpenVLA ids {openvla} != {vocab_size - d}")
            if export_stats is not None:
                alt = tok.encode(at(last0_normalise(state, export_stats)), add_special_tokens=False)
                differ_export += int(np.sum(np.array(alt) != z[h]))
    print(f"  {label}: z_state == LaST0's ids (offset {offset}) for {values} values of "
          f"{len(samples)} samples ({near_edge} one bin apart at a float32-rounded edge)"
          + (f"; with the export's own statistics LaST0 would embed {differ_export} of them "
             f"differently" if export_stats is not None else ""), flush=True)


def generic_checks(ex):
    check_list_and_jsonl(ex)
    check_statistics(ex)
    check_fields(ex)
    check_normalisation(ex)
    check_images(ex)
    if ex.has_clouds:
        check_clouds(ex)
    check_ratios(ex)
    check_futures_consistent(ex)


def summary(ex, extra=""):
    n1 = sum(1 for x in ex.data if x["ratio"] == 1)
    eps = len({x["episode_id"] for x in ex.data})
    clouds = f", {ex.num_clouds} clouds" if ex.has_clouds else ", no clouds"
    note = ""
    if not ex.has_clouds:
        # train.py collate_fn reads x["output_pointcloud"] under config.use_latent; LaST0 trains
        # cloud-free data (LIBERO) with scripts/train_wopc.py, whose collate_fn does not.
        note = " [no clouds: train with scripts/train_wopc.py]"
    sys.stdout.flush()
    print(f"PASS {ex.label}: {len(ex.data)} samples ({n1} per ratio x {RATIOS}) from {eps} "
          f"episodes; state D={ex.state_dim}, action {list(ex.action_shape)} (dim "
          f"{ex.action_dim}); {ex.num_images} PNGs {ex.image_sizes}{clouds}{extra}{note}", flush=True)


# --------------------------------------------------------------------------------------------
# 1. LIBERO
# --------------------------------------------------------------------------------------------

# (T, no-op steps) per demo. A no-op: first 6 action dims zero, gripper unchanged (OpenVLA's
# filter, enabled by the recipe's input.noop_filter). T = 30..40 so stride-8 futures run past
# the end for the last samples.
LIBERO_DEMOS = [(30, [3, 4]), (37, [10]), (40, [20, 21, 22])]
LIBERO_INSTRUCTION = "put the black bowl on the plate"


def write_libero_hdf5(path):
    """A file in LIBERO's create_dataset.py layout (Lifelong-Robot-Learning/LIBERO)."""
    import h5py
    rng = np.random.default_rng(0)
    src = []
    with h5py.File(path, "w") as f:
        g = f.create_group("data")
        g.attrs["problem_info"] = json.dumps({"problem_name": "libero_10",
                                              "domain_name": "robosuite",
                                              "language_instruction": LIBERO_INSTRUCTION})
        g.attrs["env_args"] = json.dumps({"type": 1, "env_name": "Libero_Tabletop_Manipulation",
                                          "env_kwargs": {}})
        g.attrs["macros_image_convention"] = "opengl"
        g.attrs["bddl_file_name"] = "libero_10/put_the_black_bowl_on_the_plate.bddl"
        total = 0
        for e, (T, noops) in enumerate(LIBERO_DEMOS):
            d = g.create_group(f"demo_{e}")
            a = rng.uniform(-1, 1, (T, 7))
            a[:, 6] = np.where(np.arange(T) < T // 2, -1.0, 1.0)
            for t in noops:
                a[t, :6] = 0.0
                a[t, 6] = a[t - 1, 6]
            d.attrs["num_samples"] = T
            total += T
            d["actions"] = a
            d["states"] = rng.normal(size=(T, 45))
            d["robot_states"] = rng.normal(size=(T, 9))
            d["rewards"] = np.zeros(T)
            d["dones"] = (np.arange(T) == T - 1).astype(np.uint8)
            o = d.create_group("obs")
            obs = {
                "agentview_rgb": rng.integers(0, 256, (T, 32, 32, 3), dtype=np.uint8),
                "eye_in_hand_rgb": rng.integers(0, 256, (T, 32, 32, 3), dtype=np.uint8),
                "ee_pos": rng.normal(size=(T, 3)),
                "ee_ori": rng.normal(size=(T, 3)),
                "gripper_states": rng.normal(size=(T, 2)),
                "joint_states": rng.normal(size=(T, 7)),
            }
            for k, v in obs.items():
                o[k] = v
            kept = [t for t in range(T) if t not in noops]
            src.append({"id": f"demo_{e}", "kept": kept, "actions": a, **obs})
        g.attrs["total"] = total
    return src


def check_libero_stride(ex, src):
    eps = episodes_ratio1(ex)
    check(len(eps) == len(src), ex.label, f"{len(eps)} episodes, {len(src)} demos written")
    for ep_id, r1 in eps.items():
        demo = next((d for d in src if ep_id.endswith("/" + d["id"])), None)
        check(demo is not None, ex.label, f"episode {ep_id} matches no demo written")
        # Steps are indices into the ingested, no-op-filtered episode: its ratio-1 fast_steps
        # are 0..n-1, and n is the demo's length less its planted no-ops.
        n = len(r1)
        steps = [x["fast_step"] for x in r1]
        check(steps == list(range(n)), ex.label, f"{ep_id}: ratio-1 fast_steps {steps[:5]}..., "
                                                 f"want 0..{n - 1}")
        check(n == len(demo["kept"]), ex.label,
              f"{ep_id}: {n} samples, want {len(demo['kept'])} (T={len(demo['actions'])} less "
              f"{len(demo['actions']) - len(demo['kept'])} no-ops)")
        for x in r1:
            s = x["slow_step"]
            want = [s + STRIDE * k if s + STRIDE * k < n else -1 for k in range(1, HORIZON + 1)]
            check(x["future_steps"] == want, ex.label,
                  f"{x['key']} ({ep_id}) future_steps {x['future_steps']}, want {want}")
        check_libero_content(ex, r1, demo)


def check_libero_content(ex, r1, demo):
    """The exported values against the synthetic input (source step = kept[step])."""
    kept = demo["kept"]
    n = len(kept)
    state_src = np.concatenate([demo["ee_pos"], demo["ee_ori"], demo["gripper_states"]], axis=1)
    for x in r1:
        s = x["fast_step"]
        t = kept[s]
        check(np.allclose(x["state"], state_src[t], atol=1e-5), ex.label,
              f"{x['key']}: state {x['state']} != [ee_pos, ee_ori, gripper_states] of source "
              f"step {t} {state_src[t].tolist()}")
        # A chunk of 16 actions from this step, end-padded with the episode's last action.
        want = np.stack([demo["actions"][kept[min(s + c, n - 1)]] for c in range(LIBERO_CHUNK)])
        got = np.asarray(x["action"], dtype=np.float64)
        check(got.shape == (LIBERO_CHUNK, 7), ex.label,
              f"{x['key']}: action shape {got.shape}, want ({LIBERO_CHUNK}, 7)")
        check(np.allclose(got, want, atol=1e-5), ex.label,
              f"{x['key']}: action chunk differs from source steps kept[{s}..]")
        # Frames: the recipe's image_rotation rot180 of the kept source frame.
        for field, cam in (("input_image_slow", "agentview_rgb"),
                           ("input_image_fast", "eye_in_hand_rgb")):
            with PIL.Image.open(ex.path(x[field][0])) as im:
                got = np.asarray(im)
            want = np.rot90(demo[cam][t], 2)
            check(np.array_equal(got, want), ex.label,
                  f"{x['key']}: {field} {x[field][0]} is not source step {t}'s {cam} rotated 180")


def test_libero(lastcot_run, repo_dir):
    recipe = "last0-libero.yaml"
    with tempfile.TemporaryDirectory() as tmp:
        h5 = os.path.join(tmp, "synthetic_demo.hdf5")
        src = write_libero_hdf5(h5)
        ws = os.path.join(tmp, "ws")
        run_recipe(lastcot_run, repo_dir, recipe, ws, ["--input", h5, *WITH_WEBDATASET])
        ex = Export("libero", ws, recipe_name(repo_dir, recipe))
        generic_checks(ex)
        check(ex.action_shape == (LIBERO_CHUNK, 7), ex.label,
              f"action shape {ex.action_shape}, want ({LIBERO_CHUNK}, 7)")
        for x in ex.data:
            check(x["input_prompt"] == LIBERO_INSTRUCTION, ex.label,
                  f"{x['key']}: input_prompt {x['input_prompt']!r}")
        check_libero_stride(ex, src)
        summary(ex, "; stride-8 futures, no-op filter, content vs input OK")
        check_state_tokens("libero", ws, 0, ex.stats["state"])
        # LaST0's ids themselves: <action_0>'s id in a tokenizer of made-up length 100000 + 259.
        run_recipe(lastcot_run, repo_dir, recipe, ws,
                   ["--input", h5, *WITH_WEBDATASET,
                    "--set", "tokenize.tokenizer.action_token_offset=100000"])
        check_state_tokens("libero", ws, 100000)


# --------------------------------------------------------------------------------------------
# 2. RLBench
# --------------------------------------------------------------------------------------------

def stage_keyframes(workspace):
    """episode id -> keyframe indices, as the keyframes stage wrote them (keyframes.jsonl)."""
    out = {}
    with open(os.path.join(workspace, "keyframes", "keyframes.jsonl")) as f:
        for line in f:
            if line.strip():
                j = json.loads(line)
                out[j["id"]] = sorted(k["index"] for k in j["keyframes"])
    return out


def check_rlbench_keyframes(ex):
    # The keyframe list of an episode: its ratio-1 slow steps (frame 0 plus every keyframe but
    # the last, keyframes.h SlowSteps::kDefault) plus its last keyframe, which is a future only.
    # Cross-checked against the keyframes the keyframes stage reported for the episode.
    kf_stage = stage_keyframes(ex.workspace)
    for ep, r1 in episodes_ratio1(ex).items():
        slow = sorted(x["slow_step"] for x in r1)
        futures = {s for x in r1 for s in x["future_steps"] if s != -1}
        K = sorted(set(slow) | futures)
        check(K[:len(slow)] == slow, ex.label,
              f"{ep}: a future step {sorted(futures)} lies between slow steps {slow}")
        check(ep in kf_stage, ex.label, f"{ep} not in keyframes/keyframes.jsonl")
        want_K = sorted({0} | set(kf_stage[ep]))
        check(K == want_K, ex.label, f"{ep}: keyframe list {K} (slow steps + futures), the "
                                     f"keyframes stage found {want_K}")
        for j, x in enumerate(sorted(r1, key=lambda x: x["slow_step"])):
            want = [K[j + k] if j + k < len(K) else -1 for k in range(1, HORIZON + 1)]
            check(x["future_steps"] == want, ex.label,
                  f"{x['key']} ({ep}, keyframe {j}): future_steps {x['future_steps']}, "
                  f"want {want}")


def test_rlbench(lastcot_run, repo_dir, shared):
    data = os.path.join(shared, "rlbench", "reach_target") if shared else None
    if not data or not os.path.isdir(data):
        print(f"SKIP rlbench: skipped: {data or 'SHARED_DATA_DIR/rlbench/reach_target'} absent")
        return
    recipe = "last0-rlbench.yaml"
    with tempfile.TemporaryDirectory() as tmp:
        run_recipe(lastcot_run, repo_dir, recipe, tmp, ["--input", data, *WITH_WEBDATASET])
        ex = Export("rlbench", tmp, recipe_name(repo_dir, recipe))
        generic_checks(ex)
        check(ex.has_clouds, ex.label, "no input/output_pointcloud (pointclouds: required)")
        check_rlbench_keyframes(ex)
        summary(ex, "; keyframe futures OK")
        check_state_tokens("rlbench", tmp, 0, ex.stats["state"])


# --------------------------------------------------------------------------------------------
# 3. Bridge
# --------------------------------------------------------------------------------------------

def test_bridge(lastcot_run, repo_dir):
    recipe = "bridge.yaml"
    with tempfile.TemporaryDirectory() as tmp:
        run_recipe(lastcot_run, repo_dir, recipe, tmp,
                   ["--set", "assemble.writers=[webdataset, last0]",
                    "--set", "assemble.last0.slow_camera=primary",
                    "--set", "assemble.last0.fast_camera=secondary"])
        ex = Export("bridge", tmp, recipe_name(repo_dir, recipe))
        generic_checks(ex)
        summary(ex)


def main(argv):
    if len(argv) not in (3, 4):
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    lastcot_run, repo_dir = os.path.abspath(argv[1]), os.path.abspath(argv[2])
    shared = os.path.abspath(argv[3]) if len(argv) == 4 else None
    test_libero(lastcot_run, repo_dir)
    test_rlbench(lastcot_run, repo_dir, shared)
    test_bridge(lastcot_run, repo_dir)
    print("all LaST0 export conformance checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
