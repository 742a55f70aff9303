#!/usr/bin/python3
"""What every array of a padded future step holds, per keyframes.padding mode (issue 15, item 5).

Usage: padding_test.py LASTCOT_RUN REPO_DIR [SHARED_DATA_DIR]

Runs the real lastcot-run and reads what it wrote with tarfile, json, numpy and PIL only, as a
trainer would, checking each cell of the "Padded futures" table (docs/output.md#padded-futures):

  1. Bridge (the RLDS sample in the repo; its first 2 episodes of 10 steps, re-framed here), stride
     2, H = 4, so step t has futures t+2..t+8 of which 4, 1-3 or none exist. Visual latents from
     the random-weight SigLIP-MAP fixture (tests/data/encoders, tokens stored), float32 latents,
     keyframe_delta actions, writers webdataset + last0 with precomputed latents. Modes:
     repeat_last (with padded_latents zeros and encoder), zeros (padded_latents zeros and
     encoder), drop.
  2. RLBench (SHARED_DATA_DIR/rlbench/reach_target; skipped with a message when absent): PerAct
     keyframes, point clouds, geometric latents (Uni3D fixture, tokens stored) and the LaST0
     export's clouds, repeat_last and zeros.

Expected values come from the source (TFRecord decoded by consumer_test.py's reader), the
keyframe rule, the encode stage's own latent cache (protobuf wire format decoded here) and, for the
padding latents, the EAGER PyTorch module on a black image / an all-zero grouped cloud.
"""
import io
import json
import os
import struct
import subprocess
import sys
import tarfile
import tempfile

import numpy as np
import PIL.Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import consumer_test as ct  # noqa: E402  (TFRecord / protobuf wire readers, bounds_q99)

STRIDE, H = 2, 4
EPISODES = 2
VOCAB, BINS = 32000, np.linspace(-1, 1, 256)


# --- inputs ---------------------------------------------------------------------------------------
def _crc32c_table():
    t = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        t.append(c)
    return t


_CRC = _crc32c_table()


def masked_crc(data):
    c = 0xFFFFFFFF
    for b in data:
        c = _CRC[(c ^ b) & 0xFF] ^ (c >> 8)
    c ^= 0xFFFFFFFF
    return (((c >> 15) | (c << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def small_bridge(repo, dst):
    """The first EPISODES episodes of the Bridge sample, as a valid TFRecord shard."""
    src = os.path.join(repo, "tests", "data", "bridge_debug", "1.0.0")
    os.makedirs(dst)
    records = None
    for name in os.listdir(src):
        if ".tfrecord-" not in name:
            with open(os.path.join(src, name), "rb") as f, open(os.path.join(dst, name), "wb") as g:
                g.write(f.read())
            continue
        records = ct.read_tfrecord(os.path.join(src, name))[:EPISODES]
        with open(os.path.join(dst, name), "wb") as g:
            for r in records:
                n = struct.pack("<Q", len(r))
                g.write(n + struct.pack("<I", masked_crc(n)) + r + struct.pack("<I", masked_crc(r)))
    states = []
    for r in records:
        ex = ct.parse_example(r)
        t = len(ex["steps/is_first"])
        states.append(ex["steps/observation/state"].reshape(t, -1).astype(np.float64))
    return states


def run(lastcot_run, repo, recipe, ws, source, args):
    cmd = [lastcot_run, os.path.join(repo, "configs", recipe), "--workspace", ws, "--input", source,
           "--quiet"]
    for a in args:
        cmd += ["--set", a]
    p = subprocess.run(cmd, cwd=repo, capture_output=True, text=True)
    if p.returncode != 0:
        raise AssertionError(f"lastcot-run failed ({p.returncode}): {' '.join(cmd)}\n{p.stderr}")


# --- outputs --------------------------------------------------------------------------------------
def read_samples(ws):
    man = json.load(open(os.path.join(ws, "assemble", "manifest.json")))
    samples = {}
    for shard in man["shards"]:
        with tarfile.open(os.path.join(ws, "assemble", shard["file"])) as tar:
            for m in tar.getmembers():
                key, ext = m.name.split(".", 1)
                samples.setdefault(key, {})[ext] = tar.extractfile(m).read()
    out = {}
    for key, f in samples.items():
        s = {"meta": json.loads(f["meta.json"])}
        for ext, data in f.items():
            if ext.endswith(".npy"):
                s[ext[:-4]] = np.load(io.BytesIO(data))
        out[key] = s
    return man, out


def frame_latent(buf):
    """pb::encode::FrameLatent (pipeline/latents.proto) from its wire bytes."""
    f = {"step": 0, "camera": "", "latent": b"", "tokens": b"", "num_tokens": 0}
    for num, v in ct.fields(buf):
        if num == 1:
            f["step"] = v if v < 1 << 63 else v - (1 << 64)
        elif num == 2:
            f["camera"] = v.decode()
        elif num == 3:
            f["latent"] = bytes(v)
        elif num == 4:
            f["tokens"] = bytes(v)
        elif num == 5:
            f["num_tokens"] = v
    return f


def encode_cache(ws, modality):
    """{(episode id, camera, step): FrameLatent} and the padding FrameLatent of one modality."""
    enc = json.load(open(os.path.join(ws, "encode", "manifest.json")))
    cache = {}
    with open(os.path.join(ws, "encode", "latents.jsonl")) as f:
        for line in f:
            e = json.loads(line)
            data = open(os.path.join(ws, "encode", e[modality]["file"]), "rb").read()
            for num, v in ct.fields(data):
                if num == 6:
                    fl = frame_latent(v)
                    cache[(e["id"], fl["camera"], fl["step"])] = fl
    pad = enc["encoders"][modality]["padding"]["file"]
    return cache, frame_latent(open(os.path.join(ws, "encode", pad), "rb").read())


def f32(b):
    return np.frombuffer(b, "<f4")


def f16(b):
    return np.frombuffer(b, "<f2")


def state_tokens(rows, stats, man):
    """Token ids of `rows` as the dataset writes them: OpenVLA's bin d = digitize(clip(x)),
    mapped to the id of the dataset's vocabulary through the schema's table (ids[vocab][d - 1]);
    for vocab openvla that is VOCAB - d, checked here too."""
    ps = stats["proprio"]
    norm = ct.bounds_q99(rows, np.array(ps["q01"]), np.array(ps["q99"]), np.array(ps["mask"]))
    d = np.digitize(np.clip(norm, -1, 1), BINS)
    mapping = man["schema"]["latents"]["state"]["mapping"]
    ids = np.array(mapping["ids"][mapping["vocab"]])
    if mapping["vocab"] == "openvla":
        assert (ids == VOCAB - np.arange(1, 257)).all(), "the openvla table is not 32000 - d"
    return ids[d - 1]


def close(a, b, what, half=False):
    """encoders.json's tolerance (cosine >= 0.9999, max abs <= 1e-4); float16 tokens also get
    their rounding (relative 2^-11)."""
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    cos = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    err = float(np.max(np.abs(a - b) - (np.abs(b) * 2.0 ** -11 if half else 0)))
    assert cos >= 0.9999 and err <= 1e-4, (what, cos, err)


def eager_padding_latents(repo):
    """The fixtures' latents of a black image and of an all-zero cloud, from PyTorch eager."""
    import torch
    sys.path.insert(0, os.path.join(repo, "tools"))
    import export_encoders as ee
    torch.set_num_threads(1)
    models = os.path.join(repo, "tests", "data", "encoders")
    index = json.load(open(os.path.join(models, "encoders.json")))

    def module(kind, file):
        cfg = next(m for m in index["models"] if m["file"] == file)["config"]
        m = ee.build_module(kind, cfg).eval()
        m.load_state_dict(torch.jit.load(os.path.join(models, file)).state_dict())
        return m

    black = PIL.Image.new("RGB", (384, 384))
    with torch.inference_mode():
        v = module("visual", "tiny_random_siglip_map.pt")(
            torch.from_numpy(ee.janus_preprocess(black))[None])[0].double()
        # An all-zero cloud groups into all-zero offsets around all-zero centres.
        g = module("geometric", "tiny_random_uni3d_xyz.pt")(torch.zeros(1, 512, 64, 3),
                                                           torch.zeros(1, 512, 3))[0].double()
    return {"visual": (v.mean(0).numpy(), v.float().numpy()),
            "geometric": (g.mean(0).numpy(), g.float().numpy())}


def last0_lines(ws, name):
    d = os.path.join(ws, "assemble", "last0")
    data = json.load(open(os.path.join(d, f"{name}_train.json")))
    return d, {x["key"]: x for x in data if x["ratio"] == 1}


# --- 1. Bridge ------------------------------------------------------------------------------------
def expected_future(t, n, mode):
    valid = [t + STRIDE * k for k in range(1, H + 1) if t + STRIDE * k < n]
    if mode == "drop" and len(valid) < H:
        return None
    pad = -1 if mode == "zeros" else (valid[-1] if valid else n - 1)
    return valid + [pad] * (H - len(valid)), [True] * len(valid) + [False] * (H - len(valid))


def check_bridge(lastcot_run, repo, tmp, eager):
    states = small_bridge(repo, os.path.join(tmp, "bridge"))
    ws = os.path.join(tmp, "ws_bridge")
    model = os.path.join(repo, "tests", "data", "encoders", "tiny_random_siglip_map.pt")
    base = ["keyframes.stride=%d" % STRIDE,
            "encode.visual.model=" + model, "encode.visual.dim=64", "encode.visual.num_tokens=1",
            "encode.visual.projection=map", "encode.visual.store_tokens=true",
            "encode.visual.cameras=[primary]", "assemble.modalities=[visual,state]",
            "assemble.latent_dtype=float32", "assemble.action.mode=keyframe_delta",
            "assemble.action.chunk=1", "assemble.writers=[webdataset,last0]",
            "assemble.last0.latents=true", "assemble.last0.slow_camera=primary"]
    checked = {}
    previous = {}
    for mode, padded_latents in (("repeat_last", "zeros"), ("repeat_last", "encoder"),
                                 ("zeros", "zeros"), ("zeros", "encoder"), ("drop", "zeros")):
        label = f"bridge {mode}/{padded_latents}"
        run(lastcot_run, repo, "bridge.yaml", ws, os.path.join(tmp, "bridge"),
            base + ["keyframes.padding=" + mode, "assemble.padded_latents=" + padded_latents])
        man, samples = read_samples(ws)
        cache, pad = encode_cache(ws, "visual")
        stats = man["statistics"]["bridge"]
        zero_tokens = json.load(open(os.path.join(ws, "tokenize", "manifest.json")))["zero_state_tokens"]
        l0dir, l0 = last0_lines(ws, "bridge")
        text = man["schema"]["latents"]["visual"]["padding"]
        assert {"repeat_last": "repeated step", "drop": "none", "zeros": "index -1"}[mode] in text, text
        assert (padded_latents == "encoder" and mode == "zeros") == ("black image" in text), text
        # The padding latent in the cache is the encoder's latent of a black image.
        close(f32(pad["latent"]), eager["visual"][0], label + ": padding latent vs eager")
        close(f16(pad["tokens"]), eager["visual"][1], label + ": padding tokens vs eager", True)
        want_keys = set()
        padded_rows = 0
        for ordinal, st in enumerate(states):
            n = len(st)
            for t in range(n):
                fut = expected_future(t, n, mode)
                if fut is None:
                    continue
                future, valid = fut
                key = "%08d_%06d" % (ordinal, t)
                want_keys.add(key)
                s = samples[key]
                meta = s["meta"]
                where = f"{label} {key}"
                assert meta["future_steps"] == future, (where, meta["future_steps"], future)
                assert meta["future_valid"] == valid, where
                np.testing.assert_array_equal(s["future_valid"], valid, where)
                zeros = np.zeros(st.shape[1])
                rows = np.stack([st[f] if f >= 0 else zeros for f in future])
                np.testing.assert_array_equal(s["future_state"], rows.astype(np.float32), where)
                np.testing.assert_array_equal(s["z_state"], state_tokens(rows, stats, man), where)
                eid = meta["episode_id"]
                for k, f in enumerate(future):
                    if f >= 0:
                        fl = cache[(eid, "primary", f)]
                        want, want_tok = f32(fl["latent"]), f16(fl["tokens"])
                    elif padded_latents == "encoder":
                        want, want_tok = f32(pad["latent"]), f16(pad["tokens"])
                    else:
                        want, want_tok = np.zeros(64, np.float32), np.zeros(64, np.float16)
                    np.testing.assert_array_equal(s["z_visual"][k], want, f"{where} z_visual[{k}]")
                    np.testing.assert_array_equal(s["z_visual_tokens"][k].ravel(), want_tok,
                                                  f"{where} z_visual_tokens[{k}]")
                    if f < 0:
                        np.testing.assert_array_equal(s["z_state"][k], zero_tokens, where)
                    padded_rows += not valid[k]
                # keyframe_delta: the first future (the slow step itself when it is -1).
                f0 = future[0] if future[0] >= 0 else t
                act = st[f0].copy()
                act[:3] = st[f0, :3] - st[t, :3]
                np.testing.assert_array_equal(s["action"], act.astype(np.float32)[None], where)
                # LaST0 export: the same futures, black PNG / zero state at -1.
                x = l0[key]
                assert x["future_steps"] == future, where
                for k, f in enumerate(future):
                    if f >= 0:
                        assert x["output_image"][k] == "images/%08d/primary_%06d.png" % (ordinal, f), where
                        assert x["output_state"][k] == st[f].astype(np.float32).tolist(), where
                    else:
                        assert x["output_image"][k] == "images/black_64x64.png", where
                        assert x["output_state"][k] == [0.0] * st.shape[1], where
                    assert os.path.isfile(os.path.join(l0dir, x["output_image"][k])), where
                lat = np.load(os.path.join(l0dir, x["output_latent_visual"]))
                np.testing.assert_array_equal(lat, s["z_visual"], where + " output_latent_visual")
        assert set(samples) == want_keys, (label, sorted(set(samples) ^ want_keys))
        black = os.path.join(l0dir, "images", "black_64x64.png")
        if mode == "zeros":
            img = np.asarray(PIL.Image.open(black))
            assert img.shape == (64, 64, 3) and not img.any(), label
        else:
            assert not os.path.exists(black), label + ": no -1 future, no black image"
        if mode == "drop":
            assert padded_rows == 0 and len(samples) == EPISODES * 2, (label, len(samples))
        else:
            assert padded_rows > 0
        # padded_latents only acts on -1 futures: under repeat_last it changes nothing.
        if mode == "repeat_last" and previous:
            for key in samples:
                np.testing.assert_array_equal(samples[key]["z_visual"], previous[key]["z_visual"])
        previous = samples
        checked[label] = (len(samples), padded_rows)
    return checked


# --- 2. RLBench -----------------------------------------------------------------------------------
def check_rlbench(lastcot_run, repo, shared, tmp, eager):
    src = os.path.join(shared, "rlbench", "reach_target")
    ws = os.path.join(tmp, "ws_rlbench")
    models = os.path.join(repo, "tests", "data", "encoders")
    base = ["encode.visual.model=" + os.path.join(models, "tiny_random_siglip_map.pt"),
            "encode.visual.dim=64", "encode.visual.num_tokens=1", "encode.visual.projection=map",
            "encode.geometric.model=" + os.path.join(models, "tiny_random_uni3d_xyz.pt"),
            "encode.geometric.dim=96", "assemble.latent_dtype=float32",
            "assemble.writers=[webdataset,last0]", "assemble.last0.latents=true"]
    checked = {}
    valid_futures = None
    for mode, padded_latents in (("repeat_last", "zeros"), ("zeros", "zeros"), ("zeros", "encoder")):
        label = f"rlbench {mode}/{padded_latents}"
        run(lastcot_run, repo, "rlbench-encode.yaml", ws, src,
            base + ["keyframes.padding=" + mode, "assemble.padded_latents=" + padded_latents])
        man, samples = read_samples(ws)
        cache, pad = encode_cache(ws, "geometric")
        close(f32(pad["latent"]), eager["geometric"][0], label + ": padding latent vs eager")
        close(f16(pad["tokens"]), eager["geometric"][1], label + ": padding tokens vs eager", True)
        stats = man["statistics"]["rlbench"]
        zero_tokens = json.load(open(os.path.join(ws, "tokenize", "manifest.json")))["zero_state_tokens"]
        l0dir, l0 = last0_lines(ws, "rlbench")
        padded_rows = 0
        vf = {}
        for key, s in sorted(samples.items()):
            meta, where = s["meta"], f"{label} {key}"
            future, valid = meta["future_steps"], meta["future_valid"]
            nv = sum(valid)
            assert valid == [True] * nv + [False] * (H - nv), where
            vf[key] = future[:nv]
            pad_step = -1 if mode == "zeros" else future[nv - 1]
            assert future[nv:] == [pad_step] * (H - nv), where
            eid = meta["episode_id"]
            d = s["future_state"].shape[1]
            for k in range(nv, H):
                padded_rows += 1
                if mode == "zeros":
                    np.testing.assert_array_equal(s["future_state"][k], np.zeros(d), where)
                    np.testing.assert_array_equal(s["z_state"][k], zero_tokens, where)
                    np.testing.assert_array_equal(
                        s["z_state"][k], state_tokens(np.zeros((1, d)), stats, man)[0], where)
                else:
                    np.testing.assert_array_equal(s["future_state"][k], s["future_state"][nv - 1], where)
                    np.testing.assert_array_equal(s["z_state"][k], s["z_state"][nv - 1], where)
            for k, f in enumerate(future):
                if f >= 0:
                    fl = cache[(eid, "cloud", f)]
                    want, want_tok = f32(fl["latent"]), f16(fl["tokens"])
                elif padded_latents == "encoder":
                    want, want_tok = f32(pad["latent"]), f16(pad["tokens"])
                else:
                    want, want_tok = np.zeros(96, np.float32), np.zeros(512 * 96, np.float16)
                np.testing.assert_array_equal(s["z_geometric"][k], want, f"{where} z_geometric[{k}]")
                np.testing.assert_array_equal(s["z_geometric_tokens"][k].ravel(), want_tok,
                                              f"{where} z_geometric_tokens[{k}]")
            x = l0[key]
            ordinal = meta["episode_ordinal"]
            for k, f in enumerate(future):
                cloud = os.path.join(l0dir, x["output_pointcloud"][k])
                if f >= 0:
                    assert x["output_pointcloud"][k] == "clouds/%08d/%06d.npy" % (ordinal, f), where
                    assert x["output_image"][k] == "images/%08d/front_%06d.png" % (ordinal, f), where
                    assert x["output_state"][k] == s["future_state"][k].tolist(), where
                    assert np.load(cloud).shape == (1024, 3), where
                else:
                    assert x["output_pointcloud"][k] == "clouds/zero_1024.npy", where
                    assert x["output_image"][k] == "images/black_128x128.png", where
                    assert x["output_state"][k] == [0.0] * d, where
                    c = np.load(cloud)
                    assert c.shape == (1024, 3) and c.dtype == np.float32 and not c.any(), where
                    img = np.asarray(PIL.Image.open(os.path.join(l0dir, x["output_image"][k])))
                    assert img.shape == (128, 128, 3) and not img.any(), where
            np.testing.assert_array_equal(np.load(os.path.join(l0dir, x["output_latent_geometric"])),
                                          s["z_geometric"], where)
        assert padded_rows > 0, label
        if valid_futures is not None:
            assert vf == valid_futures, label + ": the valid futures do not depend on the padding"
        valid_futures = vf
        checked[label] = (len(samples), padded_rows)
    return checked


def main():
    lastcot_run, repo = sys.argv[1], sys.argv[2]
    shared = sys.argv[3] if len(sys.argv) > 3 else os.path.join(repo, "..", "shared", "data")
    eager = eager_padding_latents(repo)
    with tempfile.TemporaryDirectory() as tmp:
        for label, (n, rows) in check_bridge(lastcot_run, repo, tmp, eager).items():
            print(f"{label}: {n} samples, {rows} padded future rows checked")
        if os.path.isdir(os.path.join(shared, "rlbench", "reach_target")):
            for label, (n, rows) in check_rlbench(lastcot_run, repo, shared, tmp, eager).items():
                print(f"{label}: {n} samples, {rows} padded future rows checked")
        else:
            print("SKIP rlbench part: no RLBench sample at " + os.path.join(shared, "rlbench"))
    print("padding test passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
