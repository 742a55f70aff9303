#!/usr/bin/python3
"""Throughput of lastcot-encode against PyTorch eager on the same model, batch and threads.

For each thread count, in one run:
  C++:   the real stage (`lastcot-encode --force`, cache removed first) on a workspace made from
         a real dataset: images/s from JPEG bytes to pooled latents (decode, PIL-exact resize,
         normalisation, libtorch forward, pooling, cache writes), wall clock of the process
         including model load; clouds/s from the point-cloud stage's sampled clouds (grouping,
         forward, pooling) likewise.
  Eager: tools/bench/bench_encode_eager.py, PyTorch eager nn.Module with the same weights on
         random tensors of the same shape (no decode, no preprocessing: the ratio is
         conservative for C++), torch.set_num_threads(threads), same batch.
Prints a Markdown table and one JSON line per row.

  /usr/bin/python3 tools/bench/bench_encode.py --build build
  /usr/bin/python3 tools/bench/bench_encode.py --build build --visual-model /tmp/full/x.pt --visual-dim 2048
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MODELS = os.path.join(REPO, "tests", "data", "encoders")


def run(cmd, **kw):
    return subprocess.run(cmd, check=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True, **kw)


def peak_rss_mib(stderr):
    for line in stderr.splitlines()[::-1]:
        if "peak RSS" in line:
            return float(line.rsplit("peak RSS", 1)[1].split()[0])
    return float("nan")


def time_stage(build, ws, threads, repeats):
    best, rss, frames = None, None, None
    for _ in range(repeats):
        shutil.rmtree(os.path.join(ws, "encode", "cache"), ignore_errors=True)
        t0 = time.perf_counter()
        r = run([os.path.join(build, "tools", "lastcot-encode"), "--workspace", ws, "--force",
                 "--threads", str(threads)])
        dt = time.perf_counter() - t0
        man = json.load(open(os.path.join(ws, "encode", "manifest.json")))
        c = man["counts"]
        frames = sum(c[m]["computed"] for m in ("visual", "geometric") if m in c)
        if best is None or dt < best:
            best, rss = dt, peak_rss_mib(r.stderr)
    return frames / best, frames, rss


def eager(model, kind, batch, threads, iters):
    r = run(["/usr/bin/python3", os.path.join(REPO, "tools", "bench", "bench_encode_eager.py"),
             "--model", model, "--kind", kind, "--batch", str(batch), "--threads", str(threads),
             "--iters", str(iters)])
    return json.loads(r.stdout.strip().splitlines()[-1])["eager_items_per_s"]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--build", default=os.path.join(REPO, "build"))
    p.add_argument("--threads", default="1,2")
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--repeats", type=int, default=2, help="best of N stage runs")
    p.add_argument("--eager-iters", type=int, default=4)
    p.add_argument("--visual-model", default=os.path.join(MODELS, "tiny_random_siglip_aligner.pt"))
    p.add_argument("--visual-dim", type=int, default=128)
    p.add_argument("--geometric-model", default=os.path.join(MODELS, "tiny_random_uni3d_xyz.pt"))
    p.add_argument("--geometric-dim", type=int, default=96)
    p.add_argument("--rlbench", default=os.path.join(REPO, "..", "shared", "data", "rlbench",
                                                     "reach_target", "variation0"))
    a = p.parse_args()
    run_bin = os.path.join(a.build, "tools", "lastcot-run")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        # Visual: the 250 real 64x64 JPEG frames of the shipped Bridge sample (every frame is a
        # target with stride 1), Janus preprocessing to 384 px.
        vws = os.path.join(tmp, "bridge")
        run([run_bin, os.path.join(REPO, "configs", "bridge.yaml"), "--workspace", vws,
             "--input", os.path.join(REPO, "tests", "data", "bridge_debug", "1.0.0"),
             "--set", "stages=[ingest,keyframes,encode]", "--set", "keyframes.stride=1",
             "--set", "encode.visual.model=" + a.visual_model,
             "--set", "encode.visual.dim=%d" % a.visual_dim,
             "--set", "encode.visual.cameras=[primary]",
             "--set", "encode.batch_size=%d" % a.batch, "--quiet"])
        todo = [("visual", vws, a.visual_model, "images (Bridge 64x64 JPEG -> 384 px)")]
        if os.path.isdir(a.rlbench) and os.path.exists(os.path.join(a.build, "tools",
                                                                    "lastcot-pointcloud")):
            gws = os.path.join(tmp, "rlbench")
            run([run_bin, os.path.join(REPO, "configs", "rlbench-encode.yaml"), "--workspace", gws,
                 "--input", a.rlbench, "--set", "stages=[ingest,keyframes,pointcloud,encode]",
                 "--set", "pointcloud.frames=all", "--set", "encode.frames=all",
                 "--set", "encode.visual.model=", "--set", "encode.geometric.model=" +
                 a.geometric_model, "--set", "encode.geometric.dim=%d" % a.geometric_dim,
                 "--set", "encode.batch_size=%d" % a.batch, "--quiet"])
            todo.append(("geometric", gws, a.geometric_model, "clouds (RLBench, 1,024 points)"))
        else:
            print("bench_encode: no RLBench sample or no lastcot-pointcloud: clouds skipped",
                  file=sys.stderr)
        for kind, ws, model, what in todo:
            for t in [int(x) for x in a.threads.split(",")]:
                rate, frames, rss = time_stage(a.build, ws, t, a.repeats)
                e = eager(model, kind, a.batch, t, a.eager_iters)
                row = {"kind": kind, "what": what, "model": os.path.basename(model),
                       "threads": t, "batch": a.batch, "frames": frames,
                       "cpp_items_per_s": round(rate, 2), "cpp_peak_rss_mib": rss,
                       "eager_items_per_s": round(e, 2), "ratio": round(rate / e, 2)}
                rows.append(row)
                print(json.dumps(row), flush=True)
    print("\n| items | model | threads | batch | C++ stage items/s | peak MiB | PyTorch eager items/s | C++ / eager |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print("| %s | %s | %d | %d | %.2f | %.0f | %.2f | %.2fx |" % (
            r["what"], r["model"], r["threads"], r["batch"], r["cpp_items_per_s"],
            r["cpp_peak_rss_mib"], r["eager_items_per_s"], r["ratio"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
