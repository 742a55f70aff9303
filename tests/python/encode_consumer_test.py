#!/usr/bin/python3
"""The visual latents of a lastcot dataset against PyTorch itself.

Converts the shipped Bridge RLDS sample with lastcot-run and the random-weight SigLIP + Janus
aligner fixture (tests/data/encoders), then, for the samples of the first episodes, recomputes
every future step's latent in Python the way LaST0's training code does: PIL decodes the frame's
JPEG bytes, Janus' VLMImageProcessor preprocessing (tools/export_encoders.py mirrors it), the
EAGER nn.Module (rebuilt from the fixture's config, weights loaded from the TorchScript file),
mean of the 576 tokens. lastcot's C++ path (OpenCV decode, its own PIL-exact resize, libtorch)
must agree to cosine >= 0.9999 and max abs error <= 1e-4 (float32 latents).

Usage: encode_consumer_test.py LASTCOT_RUN REPO_DIR
"""
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile

import numpy as np
import torch
from PIL import Image

EPISODES_CHECKED = 3


def main():
    run, repo = sys.argv[1], sys.argv[2]
    sys.path.insert(0, os.path.join(repo, "tools"))
    import export_encoders as ee  # the reference architectures and preprocessing

    models = os.path.join(repo, "tests", "data", "encoders")
    model_file = os.path.join(models, "tiny_random_siglip_aligner.pt")
    index = json.load(open(os.path.join(models, "encoders.json")))
    config = next(m for m in index["models"] if m["file"] == "tiny_random_siglip_aligner.pt")
    eager = ee.build_module("visual", config["config"]).eval()
    eager.load_state_dict(torch.jit.load(model_file).state_dict())
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory() as tmp:
        ws = os.path.join(tmp, "ws")
        cmd = [run, os.path.join(repo, "configs", "bridge.yaml"), "--workspace", ws,
               "--input", os.path.join(repo, "tests", "data", "bridge_debug", "1.0.0"),
               "--set", "encode.visual.model=" + model_file, "--set", "encode.visual.dim=128",
               "--set", "encode.visual.cameras=[primary]",
               "--set", "assemble.modalities=[visual,state]",
               "--set", "assemble.latent_dtype=float32", "--quiet",
               # stride 1: futures t+1..t+4, so nearly every frame is some latent target
               "--set", "keyframes.stride=1"]
        subprocess.run(cmd, check=True)
        man = json.load(open(os.path.join(ws, "assemble", "manifest.json")))
        assert man["schema"]["modality_order"] == ["visual", "state"]
        lat = man["schema"]["latents"]["visual"]
        assert lat["dtype"] == "<f4" and lat["shape"] == [4, 128], lat
        assert lat["encoder"]["model_sha256"] == config["sha256"]
        samples = {}
        for shard in man["shards"]:
            with tarfile.open(os.path.join(ws, "assemble", shard["file"])) as tar:
                for m in tar.getmembers():
                    key, ext = m.name.split(".", 1)
                    samples.setdefault(key, {})[ext] = tar.extractfile(m).read()
        # Stride policy: every step is a sample, so every future frame's JPEG is some sample's
        # current image.
        jpeg = {}
        for f in samples.values():
            meta = json.loads(f["meta.json"])
            jpeg[(meta["episode_id"], meta["step"])] = f["primary.jpg"]

        cache = {}
        checked, worst_cos, worst_abs = 0, 1.0, 0.0
        for key in sorted(samples):
            f = samples[key]
            meta = json.loads(f["meta.json"])
            if meta["episode_ordinal"] >= EPISODES_CHECKED:
                continue
            z = np.load(io.BytesIO(f["z_visual.npy"]))
            assert z.shape == (4, 128) and z.dtype == np.float32
            for k, step in enumerate(meta["future_steps"]):
                if step < 0:
                    assert not z[k].any()
                    continue
                ref_key = (meta["episode_id"], step)
                if ref_key not in cache:
                    img = Image.open(io.BytesIO(jpeg[ref_key])).convert("RGB")
                    x = torch.from_numpy(ee.janus_preprocess(img))[None]
                    with torch.inference_mode():
                        tokens = eager(x)[0].double()
                    cache[ref_key] = tokens.mean(0).float().numpy()
                ref = cache[ref_key]
                cos = float(np.dot(z[k].astype(np.float64), ref) /
                            (np.linalg.norm(z[k]) * np.linalg.norm(ref)))
                err = float(np.abs(z[k] - ref).max())
                worst_cos, worst_abs = min(worst_cos, cos), max(worst_abs, err)
                assert cos >= 0.9999 and err <= 1e-4, (key, k, step, cos, err)
                checked += 1
        assert checked >= 3 * 10 * 4, checked
        print("encode consumer: %d latents of %d frames match PyTorch eager (worst cosine %.7f, "
              "max abs %.2e)" % (checked, len(cache), worst_cos, worst_abs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
