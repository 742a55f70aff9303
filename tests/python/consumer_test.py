#!/usr/bin/python3
"""A training-side consumer of a lastcot dataset, with nothing but tarfile + numpy.

It converts the shipped Bridge RLDS sample with lastcot-run, then checks every sample of the
WebDataset shards against values it computes itself from the source TFRecord (parsed here with a
tiny protobuf decoder: no TensorFlow, no lastcot code): states, action chunks, future indices,
statistics (exact numpy quantiles), BOUNDS_Q99 normalisation and OpenVLA tokens (with the
manifest's mapping to LaST0's state tokens), and that the
interleaved CoT sequence can be put together from the manifest alone.

Usage: consumer_test.py LASTCOT_RUN REPO_DIR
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


# --- a minimal tf.train.Example decoder (wire format only) -------------------------------------
def varint(buf, pos):
    result, shift = 0, 0
    while True:
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7


def fields(buf):
    pos = 0
    while pos < len(buf):
        key, pos = varint(buf, pos)
        num, wire = key >> 3, key & 7
        if wire == 2:
            n, pos = varint(buf, pos)
            yield num, buf[pos:pos + n]
            pos += n
        elif wire == 0:
            v, pos = varint(buf, pos)
            yield num, v
        elif wire == 5:
            yield num, buf[pos:pos + 4]
            pos += 4
        elif wire == 1:
            yield num, buf[pos:pos + 8]
            pos += 8
        else:
            raise ValueError("unsupported wire type %d" % wire)


# --- a protobuf message as a dict (no google.protobuf on the test machine; shared by the tests
# that read lastcot's own .proto records: predicted_geometry_test, calibrate_test) ---------------
def _signed(v):
    return v - (1 << 64) if v >= 1 << 63 else v


def decode(buf, schema):
    """A message as a dict from its wire bytes. schema: {field number: (name, kind, repeated)};
    kind is "int", "bool", "str", "bytes", "f64", "f32" or a nested schema. Packed and unpacked
    repeated scalars are both read."""
    defaults = {"str": "", "bytes": b"", "f64": 0.0, "f32": 0.0, "int": 0, "bool": False}
    out = {name: [] if rep else defaults.get(kind) if isinstance(kind, str) else None
           for name, kind, rep in schema.values()}
    for num, v in fields(buf):
        if num not in schema:
            continue
        name, kind, rep = schema[num]
        if isinstance(kind, dict):
            vals = [decode(bytes(v), kind)]
        elif kind == "str":
            vals = [bytes(v).decode()]
        elif kind == "bytes":
            vals = [bytes(v)]
        elif kind in ("f64", "f32"):
            vals = np.frombuffer(bytes(v), "<f8" if kind == "f64" else "<f4").tolist()
        else:  # varint, packed or not
            if isinstance(v, int):
                raw = [v]
            else:
                raw, p = [], 0
                while p < len(v):
                    x, p = varint(v, p)
                    raw.append(x)
            vals = [bool(x) if kind == "bool" else _signed(x) for x in raw]
        if rep:
            out[name].extend(vals)
        else:
            out[name] = vals[-1]
    return out


def parse_example(buf):
    out = {}
    for num, features in fields(buf):          # Example.features = 1
        for fnum, entry in fields(features):   # Features.feature = 1 (map entry)
            name, value = None, None
            for enum, ev in fields(entry):
                if enum == 1:
                    name = ev.decode()
                else:
                    value = ev
            kind, payload = next(fields(value))  # Feature oneof: 1 bytes, 2 float, 3 int64
            if kind == 1:
                out[name] = [v for _, v in fields(payload)]
            elif kind == 2:
                vals = []
                for _, v in fields(payload):
                    vals.extend(np.frombuffer(v, "<f4").tolist() if isinstance(v, (bytes, bytearray)) else [v])
                out[name] = np.array(vals, dtype=np.float32)
            else:
                vals = []
                for _, v in fields(payload):
                    if isinstance(v, (bytes, bytearray)):
                        p = 0
                        while p < len(v):
                            x, p = varint(v, p)
                            vals.append(x)
                    else:
                        vals.append(v)
                out[name] = np.array(vals, dtype=np.int64)
    return out


def read_tfrecord(path):
    with open(path, "rb") as f:
        data = f.read()
    pos, records = 0, []
    while pos < len(data):
        (n,) = struct.unpack_from("<Q", data, pos)
        records.append(data[pos + 12:pos + 12 + n])
        pos += 12 + n + 4
    return records


# --- the checks ---------------------------------------------------------------------------------
def bounds_q99(x, q01, q99, mask):
    y = np.clip(2 * (x - q01) / (q99 - q01 + 1e-8) - 1, -1, 1)
    return np.where(mask, y, x)


def main():
    lastcot_run, repo = sys.argv[1], sys.argv[2]
    src_dir = os.path.join(repo, "tests", "data", "bridge_debug", "1.0.0")
    with tempfile.TemporaryDirectory() as tmp:
        ws = os.path.join(tmp, "ws")
        subprocess.run([lastcot_run, os.path.join(repo, "configs", "bridge.yaml"), "--workspace", ws,
                        "--input", src_dir, "--quiet"], check=True)
        ds = os.path.join(ws, "assemble")
        manifest = json.load(open(os.path.join(ds, "manifest.json")))
        recipe = manifest["recipe"]
        schema = manifest["schema"]
        horizon, order = schema["horizon"], schema["modality_order"]
        stride = manifest["keyframes"]["stride"]
        chunk = schema["arrays"]["action"]["shape"][0]

        # Source values, decoded independently.
        source = {}
        shard = [f for f in sorted(os.listdir(src_dir)) if ".tfrecord-" in f][0]
        for i, rec in enumerate(read_tfrecord(os.path.join(src_dir, shard))):
            ex = parse_example(rec)
            t = len(ex["steps/is_first"])
            source[i] = dict(state=ex["steps/observation/state"].reshape(t, -1).astype(np.float64),
                             action=ex["steps/action"].reshape(t, -1).astype(np.float64),
                             image=ex["steps/observation/image_0"],
                             instruction=ex["steps/language_instruction"][0].decode())
        all_state = np.concatenate([s["state"] for s in source.values()])
        all_action = np.concatenate([s["action"] for s in source.values()])

        # Statistics: exact, from all steps of all episodes, OpenVLA layout.
        stats = manifest["statistics"][recipe["name"]]
        for key, values in (("proprio", all_state), ("action", all_action)):
            s = stats[key]
            np.testing.assert_allclose(s["mean"], values.mean(0), rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(s["std"], values.std(0), rtol=1e-9, atol=1e-12)
            np.testing.assert_array_equal(s["min"], values.min(0))
            np.testing.assert_array_equal(s["max"], values.max(0))
            np.testing.assert_allclose(s["q01"], np.quantile(values, 0.01, axis=0), rtol=0, atol=1e-12)
            np.testing.assert_allclose(s["q99"], np.quantile(values, 0.99, axis=0), rtol=0, atol=1e-12)
            assert s["p01"] == s["q01"] and s["p99"] == s["q99"]
            assert s["mask"][-1] is False and all(s["mask"][:-1]), s["mask"]
        assert stats["num_transitions"] == len(all_state)
        assert stats["num_trajectories"] == len(source)
        ps = stats["proprio"]
        q01, q99, mask = np.array(ps["q01"]), np.array(ps["q99"]), np.array(ps["mask"])
        vocab = manifest["tokenizer"]["tokenizer"]["vocab_size"]
        bins = np.linspace(-1, 1, 256)
        # Bridge stays in OpenVLA's vocabulary; the mapping also gives LaST0's <action_k> per bin.
        z_spec = schema["latents"]["state"]
        assert z_spec["vocab"] == "openvla", z_spec
        d_all = np.arange(1, 257)
        np.testing.assert_array_equal(z_spec["mapping"]["ids"]["openvla"], vocab - d_all)
        np.testing.assert_array_equal(z_spec["mapping"]["ids"]["last0"], 256 - d_all)

        # Every sample.
        shards = [s["file"] for s in manifest["shards"]]
        assert sum(s["samples"] for s in manifest["shards"]) == manifest["counts"]["samples"]
        seen = 0
        sample_actions = []
        for shard_name in shards:
            with tarfile.open(os.path.join(ds, shard_name)) as tar:
                samples = {}
                for m in tar.getmembers():
                    key, ext = m.name.split(".", 1)
                    samples.setdefault(key, {})[ext] = tar.extractfile(m).read()
            for key, files in samples.items():
                meta = json.loads(files["meta.json"])
                arr = {name: np.load(io.BytesIO(files[spec["file"]]))
                       for name, spec in schema["arrays"].items()}
                src = source[meta["episode_ordinal"]]
                t, n = meta["step"], len(src["state"])
                assert meta["instruction"] == src["instruction"]
                assert files["primary.jpg"] == src["image"][t], "image bytes must be the source's"
                np.testing.assert_array_equal(arr["state"], src["state"][t].astype(np.float32))
                expect_future = [min(t + stride * k, n - 1) if t + stride * k < n else None
                                 for k in range(1, horizon + 1)]
                valid = [f is not None for f in expect_future]
                filled, prev = [], None
                for f in expect_future:
                    prev = f if f is not None else (prev if prev is not None else n - 1)
                    filled.append(prev)
                assert meta["future_steps"] == filled, (meta["future_steps"], filled)
                assert meta["future_valid"] == valid
                np.testing.assert_array_equal(arr["future_valid"], np.array(valid))
                np.testing.assert_array_equal(arr["future_state"], src["state"][filled].astype(np.float32))
                rows = [min(t + c, n - 1) for c in range(chunk)]
                np.testing.assert_array_equal(arr["action"], src["action"][rows].astype(np.float32))
                sample_actions.append(arr["action"].astype(np.float64))
                # z^s: OpenVLA tokens of the BOUNDS_Q99-normalised future states.
                norm = bounds_q99(src["state"][filled], q01, q99, mask)
                tokens = vocab - np.digitize(np.clip(norm, -1, 1), bins)
                np.testing.assert_array_equal(arr["z_state"], tokens)
                # The CoT sequence from the manifest alone: [z_m[k] for k for m].
                cot = [(m, k) for k in range(horizon) for m in order]
                assert len(cot) == horizon * len(order)
                z = {m: np.load(io.BytesIO(files[schema["latents"][m]["file"]])) for m in order}
                seq = [z[m][k] for m, k in cot]
                assert len(seq) == horizon * len(order)
                # Mixed fast:slow: the anchor of ratio r is sample (i // r) * r of this episode.
                for r, a in meta["anchors"].items():
                    assert a["sample_index"] == (meta["sample_index"] // int(r)) * int(r)
                seen += 1
        assert seen == manifest["counts"]["samples"] == len(all_state), (seen, len(all_state))
        # Statistics of the action chunks exactly as the samples hold them.
        sa = np.concatenate(sample_actions)
        block = stats["sample_action"]
        assert block["num_rows"] == len(sa)
        np.testing.assert_allclose(block["mean"], sa.mean(0), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(block["q01"], np.quantile(sa, 0.01, axis=0), rtol=0, atol=1e-12)
        np.testing.assert_allclose(block["q99"], np.quantile(sa, 0.99, axis=0), rtol=0, atol=1e-12)
        on_disk = json.load(open(os.path.join(ds, "dataset_statistics.json")))
        assert on_disk == manifest["statistics"]
    print("python consumer: %d samples checked against the source" % seen)
    print("1 passed, 0 failed")


if __name__ == "__main__":
    main()
