#!/usr/bin/python3
"""Bounded memory and open files at scale (issue 8's 100,000-episode memory test).

Usage: scale_test.py BUILD_TOOLS_DIR SOURCE_DIR [--episodes 10000,100000] [--keep DIR]

Writes, in a temporary folder, a synthetic RLDS dataset (TFDS features.json + TFRecord shards of
tf.train.Example episodes with valid masked CRC32C) of 4-step episodes with one 8x8 JPEG camera,
7-d state and action and a language instruction; then, for each episode count (default 10,000
and 100,000), runs every stage of the Bridge-like recipe as its own process (ingest, keyframes,
validate, tokenize, assemble: what `lastcot-run` runs in one process, split so that each
stage's peak RSS is its own) under RLIMIT_NOFILE = 64, sampling /proc/<pid>/fd while it runs.

Checks:
  1. every stage exits 0 and the outputs hold every episode (counts in the manifests);
  2. peak RSS (ru_maxrss of the stage process, from wait4) of every stage <= RSS_BOUND_MIB at
     every episode count, and at the largest count <= its value at the smallest count +
     RSS_GROWTH_MIB. Memory that is O(episodes) and allowed (documented in docs/benchmarks.md, "Scale"):
     the validate stage's duplicate-episode map (a 32-byte content hash per episode,
     ~3.2 MB plus map overhead at 100,000), ingest's duplicate-id set and the stages'
     shard/ordinal bookkeeping (a few tens of bytes per episode). Anything that holds whole
     episodes, per-step data or per-episode JSON for the whole run shows up as growth well
     beyond the allowance (a 4-step episode record here is ~1 KB: 100 MB at 100,000).
  3. open files: every stage runs with RLIMIT_NOFILE = NOFILE_LIMIT (a stage that keeps one
     file per shard or per episode open fails with EMFILE), and the largest sampled
     /proc/<pid>/fd count stays <= FD_BOUND.
Prints a table of the figures (episodes, stage, seconds, peak RSS MiB, max fds).
"""
import argparse
import json
import os
import resource
import shutil
import struct
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

# Bounds (see the module docstring and docs/benchmarks.md, "Scale").
RSS_BOUND_MIB = 160.0   # absolute, per stage process, 2 threads (measured 35-95 MiB)
RSS_GROWTH_MIB = 24.0   # allowed growth from 10,000 to 100,000 episodes (measured <= 10 MiB)
NOFILE_LIMIT = 64       # RLIMIT_NOFILE of every stage process
FD_BOUND = 32           # largest sampled /proc/<pid>/fd count (measured <= 12)
STEPS = 4
THREADS = 2
STAGES = ["ingest", "keyframes", "validate", "tokenize", "assemble"]

# ----------------------------------------------------------------------------------------------
# CRC32C (Castagnoli), masked as TFRecord frames it.

_POLY = 0x82F63B78
_TABLE = np.zeros(256, dtype=np.uint32)
for _i in range(256):
    _c = _i
    for _ in range(8):
        _c = (_c >> 1) ^ _POLY if _c & 1 else _c >> 1
    _TABLE[_i] = _c


def crc32c_rows(rows):
    """CRC32C of every row of a 2-D uint8 array (vectorised over the rows)."""
    crc = np.full(rows.shape[0], 0xFFFFFFFF, dtype=np.uint32)
    for j in range(rows.shape[1]):
        crc = _TABLE[(crc ^ rows[:, j]) & 0xFF] ^ (crc >> 8)
    return crc ^ np.uint32(0xFFFFFFFF)


def mask(crc):
    crc = np.asarray(crc, dtype=np.uint64)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


# ----------------------------------------------------------------------------------------------
# tf.train.Example, by hand (wire format).

def varint(n):
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def ld(field, payload):  # length-delimited field
    return varint(field << 3 | 2) + varint(len(payload)) + payload


def feature_entry(key, feature):  # Features.feature map entry
    return ld(1, ld(1, key.encode()) + ld(2, feature))


def bytes_feature(values):
    return ld(1, b"".join(ld(1, v) for v in values))


def float_feature_zeros(n):  # Feature{float_list: FloatList{value: [0] * n, packed}}
    return ld(2, ld(1, b"\0" * (4 * n)))


def int_feature(values):
    packed = b"".join(varint(v) for v in values)
    return ld(3, ld(1, packed))


def tiny_jpegs(n):
    from PIL import Image  # python3-pil
    import io
    rng = np.random.default_rng(7)
    out = []
    for _ in range(n):
        buf = io.BytesIO()
        Image.fromarray(rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)).save(buf, "JPEG", quality=90)
        out.append(buf.getvalue())
    return out


def features_json():
    def tensor(shape, dtype):
        return {"pythonClassName": "tensorflow_datasets.core.features.tensor_feature.Tensor",
                "tensor": {"shape": {"dimensions": [str(s) for s in shape]}, "dtype": dtype,
                           "encoding": "none"}}

    def scalar(dtype):
        return {"pythonClassName": "tensorflow_datasets.core.features.scalar.Scalar",
                "tensor": {"shape": {}, "dtype": dtype, "encoding": "none"}}

    image = {"pythonClassName": "tensorflow_datasets.core.features.image_feature.Image",
             "image": {"shape": {"dimensions": ["8", "8", "3"]}, "dtype": "uint8",
                       "encodingFormat": "jpeg"}}
    text = {"pythonClassName": "tensorflow_datasets.core.features.text_feature.Text", "text": {}}
    step = {"action": tensor([7], "float32"), "is_first": scalar("bool"),
            "is_last": scalar("bool"), "is_terminal": scalar("bool"),
            "language_instruction": text,
            "observation": {"pythonClassName":
                            "tensorflow_datasets.core.features.features_dict.FeaturesDict",
                            "featuresDict": {"features": {"image_0": image,
                                                          "state": tensor([7], "float32")}}}}
    return {"pythonClassName": "tensorflow_datasets.core.features.features_dict.FeaturesDict",
            "featuresDict": {"features": {"steps": {
                "pythonClassName": "tensorflow_datasets.core.features.dataset_feature.Dataset",
                "sequence": {"feature": {
                    "pythonClassName":
                        "tensorflow_datasets.core.features.features_dict.FeaturesDict",
                    "featuresDict": {"features": step}}, "length": -1}}}}}


def write_dataset(dst, n, shards, name="scale"):
    """n episodes of STEPS steps in `shards` TFRecord files; every record has the same length."""
    os.makedirs(dst, exist_ok=True)
    with open(os.path.join(dst, "features.json"), "w") as f:
        json.dump(features_json(), f)
    with open(os.path.join(dst, "dataset_info.json"), "w") as f:
        json.dump({"name": name, "version": "1.0.0"}, f)
    jpegs = tiny_jpegs(STEPS)
    entries = [
        feature_entry("steps/is_first", int_feature([1] + [0] * (STEPS - 1))),
        feature_entry("steps/is_last", int_feature([0] * (STEPS - 1) + [1])),
        feature_entry("steps/is_terminal", int_feature([0] * (STEPS - 1) + [1])),
        feature_entry("steps/observation/image_0", bytes_feature(jpegs)),
        feature_entry("steps/language_instruction", bytes_feature([b"pick up the block"] * STEPS)),
    ]
    # The float values end their map entry, so they sit at the end of these two entries.
    entries.append(feature_entry("steps/observation/state", float_feature_zeros(7 * STEPS)))
    entries.append(feature_entry("steps/action", float_feature_zeros(7 * STEPS)))
    body = b"".join(entries)
    example = ld(1, body)  # Example.features
    head = len(example) - len(body)
    st_pos = head + sum(len(e) for e in entries[:-1]) - 28 * STEPS
    ac_pos = len(example) - 28 * STEPS
    L = len(example)
    header = struct.pack("<Q", L)
    header_crc = struct.pack("<I", int(mask(crc32c_rows(np.frombuffer(header, np.uint8)[None]))[0]))
    template = np.frombuffer(example, dtype=np.uint8)
    rng = np.random.default_rng(1)
    per = (n + shards - 1) // shards
    written = 0
    for s in range(shards):
        m = min(per, n - written)
        rows = np.tile(template, (m, 1))
        # A random walk per episode, so that no two episodes (or consecutive states) are equal.
        state = np.cumsum(rng.normal(0, 0.01, (m, STEPS, 7)), axis=1).astype(np.float32)
        state[:, :, 6] = (rng.random((m, STEPS)) > 0.5).astype(np.float32)
        action = np.diff(state, axis=1, append=state[:, -1:, :]).astype("<f4")
        action[:, :, 6] = state[:, :, 6]
        rows[:, st_pos:st_pos + 28 * STEPS] = state.astype("<f4").reshape(m, -1).view(np.uint8)
        rows[:, ac_pos:ac_pos + 28 * STEPS] = action.reshape(m, -1).view(np.uint8)
        crcs = mask(crc32c_rows(rows)).astype("<u4")
        framed = np.empty((m, 12 + L + 4), dtype=np.uint8)
        framed[:, :8] = np.frombuffer(header, np.uint8)
        framed[:, 8:12] = np.frombuffer(header_crc, np.uint8)
        framed[:, 12:12 + L] = rows
        framed[:, 12 + L:] = crcs[:, None].view(np.uint8)
        name = "scale-train.tfrecord-%05d-of-%05d" % (s, shards)
        with open(os.path.join(dst, name), "wb") as f:
            f.write(framed.tobytes())
        written += m
    return written, L


RECIPE = """name: scale
input:
  format: rlds
  path: {data}
  split: train
  cameras: {{primary: steps/observation/image_0}}
  state: {{key: steps/observation/state, names: [x, y, z, roll, pitch, yaw, gripper]}}
  action: {{key: steps/action, names: [dx, dy, dz, droll, dpitch, dyaw, gripper]}}
  language: steps/language_instruction
  gripper_open: {{source: action, index: 6, threshold: 0.5, open_above: true}}
  control_rate_hz: 5
ingest:
  episodes_per_shard: 256
keyframes: {{policy: stride, stride: 1, horizon: 2, padding: repeat_last}}
validate: {{}}
tokenize:
  state: {{mode: bounds_q99}}
  action: {{mode: bounds_q99}}
  tokenizer: {{n_bins: 256, vocab_size: 32000}}
assemble:
  modalities: [state]
  cameras: [primary]
  action: {{mode: source, chunk: 2}}
  ratios: [1, 2, 4]
  shard_max_samples: 1000
"""

# ----------------------------------------------------------------------------------------------
# Running a stage under the fd limit, sampling its fds, measuring its peak RSS.


def _limit_files():
    resource.setrlimit(resource.RLIMIT_NOFILE, (NOFILE_LIMIT, NOFILE_LIMIT))


def run_stage(cmd, log_path):
    """Runs cmd under RLIMIT_NOFILE; returns (rc, seconds, peak RSS MiB, max open fds).

    Peak RSS is the stage's VmHWM (/proc/<pid>/status), sampled every 20 ms once the child has
    exec'd the stage: ru_maxrss from wait4 would include the forked copy of this Python process
    (~32 MiB with numpy) that the child was before exec. The largest of the two is used only
    when no sample was taken (a stage that ran < 20 ms)."""
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=log, stdin=subprocess.DEVNULL,
                                preexec_fn=_limit_files, close_fds=True)
        peak = {"fds": 0, "hwm_kib": 0, "samples": 0}
        done = threading.Event()

        def sample():
            base = "/proc/%d" % proc.pid
            while not done.is_set():
                try:
                    with open(base + "/status") as f:
                        status = f.read()
                    if "\nName:\tlastcot-" in "\n" + status:  # exec'd (not the forked Python)
                        hwm = int(status.split("VmHWM:")[1].split()[0])
                        fds = len(os.listdir(base + "/fd"))
                        peak["hwm_kib"] = max(peak["hwm_kib"], hwm)
                        peak["fds"] = max(peak["fds"], fds)
                        peak["samples"] += 1
                except (OSError, IndexError, ValueError):
                    pass
                done.wait(0.02)

        t = threading.Thread(target=sample, daemon=True)
        t.start()
        start = time.monotonic()
        _, status, ru = os.wait4(proc.pid, 0)
        secs = time.monotonic() - start
        done.set()
        t.join()
        proc.returncode = os.waitstatus_to_exitcode(status)
    rss = peak["hwm_kib"] / 1024.0 if peak["samples"] else ru.ru_maxrss / 1024.0
    return proc.returncode, secs, rss, peak["fds"]


def convert(tools, recipe, data, ws, log):
    shutil.rmtree(ws, ignore_errors=True)
    figures = {}
    for stage in STAGES:
        cmd = [os.path.join(tools, "lastcot-" + stage), "--workspace", ws, "--threads", str(THREADS)]
        if stage == "ingest":
            cmd += ["--recipe", recipe, "--input", data]
        rc, secs, rss, fds = run_stage(cmd, log)
        if rc != 0:
            sys.stderr.write(open(log, errors="replace").read()[-4000:])
            raise SystemExit("FAIL: lastcot-%s exited %d (log %s)" % (stage, rc, log))
        figures[stage] = (secs, rss, fds)
    return figures


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("tools")
    ap.add_argument("source")
    ap.add_argument("--episodes", default="10000,100000")
    ap.add_argument("--keep", help="scratch folder to use and keep (default: a temp dir, removed)")
    args = ap.parse_args()
    counts = [int(x) for x in args.episodes.split(",")]
    t0 = time.monotonic()
    tmp = args.keep or tempfile.mkdtemp(prefix="lastcot-scale-")
    os.makedirs(tmp, exist_ok=True)
    failures = []
    rows = []
    try:
        results = {}
        for n in counts:
            data = os.path.join(tmp, "data_%d" % n, "scale", "1.0.0")
            g0 = time.monotonic()
            written, rec_len = write_dataset(data, n, shards=max(1, n // 6250))
            gen = time.monotonic() - g0
            recipe = os.path.join(tmp, "recipe_%d.yaml" % n)
            with open(recipe, "w") as f:
                f.write(RECIPE.format(data=data))
            ws = os.path.join(tmp, "ws_%d" % n)
            log = os.path.join(tmp, "log_%d.txt" % n)
            print("%d episodes written (%d-byte records, %.1fs); converting" % (written, rec_len, gen),
                  flush=True)
            results[n] = convert(args.tools, recipe, data, ws, log)
            # Every episode made it through.
            ing = json.load(open(os.path.join(ws, "ingest", "manifest.json")))
            asm = json.load(open(os.path.join(ws, "assemble", "manifest.json")))
            if ing["counts"].get("episodes") != n or ing["counts"].get("failed", 0) != 0:
                failures.append("%d: ingest counts %s" % (n, ing["counts"]))
            samples = sum(s["samples"] for s in asm["shards"])
            if samples != n * STEPS:
                failures.append("%d: assemble wrote %d samples, expected %d" % (n, samples, n * STEPS))
            for stage, (secs, rss, fds) in results[n].items():
                rows.append((n, stage, secs, rss, fds))
                if rss > RSS_BOUND_MIB:
                    failures.append("%d episodes: %s peak RSS %.1f MiB > %.0f MiB"
                                    % (n, stage, rss, RSS_BOUND_MIB))
                if fds > FD_BOUND:
                    failures.append("%d episodes: %s had %d open fds > %d" % (n, stage, fds, FD_BOUND))
            if not args.keep:
                shutil.rmtree(os.path.dirname(os.path.dirname(data)), ignore_errors=True)
                shutil.rmtree(ws, ignore_errors=True)
        lo, hi = min(counts), max(counts)
        if lo != hi:
            for stage in STAGES:
                grow = results[hi][stage][1] - results[lo][stage][1]
                if grow > RSS_GROWTH_MIB:
                    failures.append("%s peak RSS grew by %.1f MiB from %d to %d episodes (> %.0f)"
                                    % (stage, grow, lo, hi, RSS_GROWTH_MIB))
    finally:
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    print("| episodes | stage | seconds | peak RSS MiB | max open fds |")
    print("|---|---|---|---|---|")
    for n, stage, secs, rss, fds in rows:
        print("| %d | %s | %.1f | %.1f | %d |" % (n, stage, secs, rss, fds))
    print("total %.1fs (RLIMIT_NOFILE %d, %d threads)" % (time.monotonic() - t0, NOFILE_LIMIT, THREADS))
    if failures:
        for f in failures:
            print("FAIL:", f)
        return 1
    print("PASS")
    return 0


if __name__ == "__main__":
    sys.exit(main())
