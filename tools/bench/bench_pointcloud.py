#!/usr/bin/env python3
"""Benchmark of depth -> clean (crop) -> FPS(1024): lastcot's C++ stage against NumPy/Open3D.

    /usr/bin/python3 tools/bench/bench_pointcloud.py [--build build] [--min-time 2] [--threads N]

Needs the C++ executable (cmake --build build --target bench_pointcloud) and Debian's
python3-numpy and python3-open3d. Both sides process the same frames: ray-cast depth of the
synthetic table scene (stages/pointcloud/synthetic), 8 camera poses at 640x480 and at 128x128,
written by `bench_pointcloud --dump`. Per frame both do: back-projection with the pixel convention
of stages/pointcloud/backproject.h, removal of zero/non-finite depth, a closed workspace crop, and
farthest-point sampling to 1,024 points from index 0.

Python implementations:
  numpy   back-projection, crop and FPS in NumPy (FPS: one vectorised pass per chosen point)
  open3d  back-projection and crop in NumPy, FPS with Open3D's farthest_point_down_sample
"All threads" runs frames in parallel: a TBB arena in C++, a process pool in Python (one worker per
core, each with OMP/BLAS threads at 1). Each configuration runs in its own process, so peak RSS is
that configuration's (Python with a pool: the parent's and the largest worker's).
The NumPy FPS is also checked against the C++ sample of step 0 (same start, same tie rule).
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def peak_rss_mib():
    """VmHWM: this process image's peak RSS (ru_maxrss would include the parent's from before exec)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0  # kB
    return float("nan")


# ---------------------------------------------------------------- the Python implementation
_FRAMES = None  # (depth HxW float32, K, world_from_camera) list, per worker
_IMPL = None
_CROP = None


def load_frames(dump_dir, width, height):
    import numpy as np
    meta = json.load(open(os.path.join(dump_dir, "frames.json")))
    res = next(r for r in meta["resolutions"] if r["width"] == width and r["height"] == height)
    frames = []
    for f in res["frames"]:
        depth = np.fromfile(os.path.join(dump_dir, f["depth"]), dtype=np.float32).reshape(height, width)
        frames.append((depth, np.array(f["K"], dtype=np.float64).reshape(3, 3),
                       np.array(f["world_from_camera"], dtype=np.float64).reshape(4, 4)))
    return meta, res, frames


def backproject_crop(depth, K, T, crop):
    """Valid, cropped world points (float64, row-major pixel order), as the C++ stage keeps them."""
    import numpy as np
    h, w = depth.shape
    d = depth.astype(np.float64).ravel()
    u = np.tile(np.arange(w, dtype=np.float64), h)
    v = np.repeat(np.arange(h, dtype=np.float64), w)
    keep = np.isfinite(d) & (d > 0)
    d, u, v = d[keep], u[keep], v[keep]
    # world = inverse([K [R^T | -R^T C]; 0 0 0 1]) [u d, v d, d, 1] (backproject.h), evaluated as
    # backproject.cc does: (R K^-1) [u d, v d, d] + C with K^-1 by the adjugate and the same
    # operation order, so both sides get bit-identical points and FPS picks the same ones.
    a_, b_, c_, d_, e_, f_, g_, h_, i_ = K.ravel()
    c00, c01, c02 = e_ * i_ - f_ * h_, f_ * g_ - d_ * i_, d_ * h_ - e_ * g_
    r = 1.0 / (a_ * c00 + b_ * c01 + c_ * c02)
    ki = np.array([[c00 * r, (c_ * h_ - b_ * i_) * r, (b_ * f_ - c_ * e_) * r],
                   [c01 * r, (a_ * i_ - c_ * g_) * r, (c_ * d_ - a_ * f_) * r],
                   [c02 * r, (b_ * g_ - a_ * h_) * r, (a_ * e_ - b_ * d_) * r]])
    m = np.empty((3, 3))
    for row in range(3):
        for col in range(3):
            m[row, col] = T[row, 0] * ki[0, col] + T[row, 1] * ki[1, col] + T[row, 2] * ki[2, col]
    a, b = u * d, v * d
    xyz = np.empty((len(d), 3))
    for row in range(3):
        xyz[:, row] = m[row, 0] * a + m[row, 1] * b + m[row, 2] * d + T[row, 3]
    lo, hi = np.asarray(crop["min"]), np.asarray(crop["max"])
    inside = np.all((xyz >= lo) & (xyz <= hi), axis=1)
    return np.ascontiguousarray(xyz[inside])


def fps_numpy(p, k):
    import numpy as np
    n = len(p)
    k = min(k, n)
    idx = np.empty(k, dtype=np.int64)
    best = np.full(n, np.inf)
    nxt = 0
    for s in range(k):
        idx[s] = nxt
        diff = p - p[nxt]
        d = diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1] + diff[:, 2] * diff[:, 2]
        np.minimum(best, d, out=best)
        nxt = int(np.argmax(best))  # first maximum: the lowest index wins a tie
    return p[idx]


def fps_open3d(p, k):
    import numpy as np
    import open3d as o3d
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    return np.asarray(pcd.farthest_point_down_sample(k).points)


def process_frame(i):
    depth, K, T = _FRAMES[i % len(_FRAMES)]
    xyz = backproject_crop(depth, K, T, _CROP)
    sample = fps_numpy(xyz, 1024) if _IMPL == "numpy" else fps_open3d(xyz, 1024)
    return len(xyz), len(sample), peak_rss_mib()


def _init_worker(dump_dir, width, height, impl):
    global _FRAMES, _IMPL, _CROP
    meta, _, _FRAMES = load_frames(dump_dir, width, height)
    _CROP = meta["crop"]
    _IMPL = impl
    if impl == "open3d":
        import open3d  # noqa: F401  (import outside the timed loop)


def worker_main(dump_dir, width, height, impl, threads, min_time):
    """Runs in its own process; prints one JSON line."""
    _init_worker(dump_dir, width, height, impl)
    process_frame(0)  # warm-up
    batch = max(8, 4 * threads)
    frames = 0
    if threads == 1:
        t0 = time.perf_counter()
        while True:
            for i in range(batch):
                process_frame(i)
            frames += batch
            if time.perf_counter() - t0 >= min_time:
                break
        elapsed = time.perf_counter() - t0
        worker_peak = peak_rss_mib()
    else:
        import multiprocessing as mp
        with mp.get_context("fork").Pool(threads, initializer=_init_worker,
                                          initargs=(dump_dir, width, height, impl)) as pool:
            pool.map(process_frame, range(threads))  # warm-up
            t0 = time.perf_counter()
            worker_peak = 0.0
            while True:
                results = pool.map(process_frame, range(batch), chunksize=1)
                worker_peak = max([worker_peak] + [r[2] for r in results])
                frames += batch
                if time.perf_counter() - t0 >= min_time:
                    break
            elapsed = time.perf_counter() - t0
    print(json.dumps({"frames_per_s": frames / elapsed, "peak_rss_mib": peak_rss_mib(),
                      "worker_peak_rss_mib": worker_peak}))


# ---------------------------------------------------------------- the driver
def run_cpp(exe, name, min_time):
    out = subprocess.run([exe, "--benchmark_filter=^" + name + "(/real_time)?$", "--benchmark_format=json",
                          "--benchmark_min_time=%g" % min_time],
                         check=True, capture_output=True, text=True).stdout
    b = json.loads(out)["benchmarks"][0]
    if b.get("error_occurred"):
        raise RuntimeError("%s: %s" % (name, b.get("error_message")))
    return {"frames_per_s": b["items_per_second"], "peak_rss_mib": b["peak_rss_mib"],
            "cleaned_points": b.get("cleaned_points")}


def run_py(dump_dir, width, height, impl, threads, min_time):
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run([sys.executable, os.path.abspath(__file__), "--worker", dump_dir, str(width),
                          str(height), impl, str(threads), str(min_time)],
                         check=True, capture_output=True, text=True, env=env).stdout
    return json.loads(out.strip().splitlines()[-1])


def check_agreement(dump_dir):
    import numpy as np
    meta = json.load(open(os.path.join(dump_dir, "frames.json")))
    lines = []
    for res in meta["resolutions"]:
        _, _, frames = load_frames(dump_dir, res["width"], res["height"])
        depth, K, T = frames[0]
        xyz = backproject_crop(depth, K, T, meta["crop"])
        cpp = np.asarray(res["step0"]["sample_xyz"], dtype=np.float64).reshape(-1, 3)
        ours = fps_numpy(xyz, 1024).astype(np.float32).astype(np.float64)
        line = "%dx%d step 0: cleaned points C++ %d, NumPy %d; NumPy FPS vs C++ sample: max |diff| %.3g m" % (
            res["width"], res["height"], res["step0"]["cleaned"], len(xyz),
            np.abs(ours - cpp).max() if ours.shape == cpp.shape else float("nan"))
        try:
            o3 = fps_open3d(xyz, 1024).astype(np.float32).astype(np.float64)
            line += "; Open3D FPS: %s" % ("identical" if o3.shape == cpp.shape and np.array_equal(o3, cpp)
                                          else "differs (its own start/tie rule)")
        except Exception as e:  # noqa: BLE001
            line += "; Open3D FPS unavailable: %s" % e
        lines.append(line)
    return lines


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        _, _, dump_dir, w, h, impl, threads, min_time = sys.argv
        worker_main(dump_dir, int(w), int(h), impl, int(threads), float(min_time))
        return
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--build", default=os.path.join(REPO, "build"), help="CMake build dir")
    ap.add_argument("--min-time", type=float, default=2.0, help="seconds per configuration")
    ap.add_argument("--threads", type=int, default=os.cpu_count(), help="'all threads' (default: cores)")
    ap.add_argument("--impl", default="numpy,open3d", help="Python implementations to run")
    args = ap.parse_args()
    exe = os.path.join(args.build, "tools", "bench_pointcloud")
    if not os.path.exists(exe):
        sys.exit("%s missing: cmake --build %s --target bench_pointcloud" % (exe, args.build))
    all_threads = max(1, args.threads)
    impls = [i for i in args.impl.split(",") if i]
    if "open3d" in impls:
        try:
            import open3d  # noqa: F401
        except ImportError:
            print("open3d not importable (apt-get install python3-open3d): skipping it", file=sys.stderr)
            impls.remove("open3d")
    with tempfile.TemporaryDirectory(prefix="lastcot-bench-pc-") as dump:
        subprocess.run([exe, "--dump", dump], check=True)
        print("frames: synthetic table scene, 8 poses per resolution; crop %s" %
              json.load(open(os.path.join(dump, "frames.json")))["crop"])
        for line in check_agreement(dump):
            print(line)
        rows = []
        for (w, h) in [(640, 480), (128, 128)]:
            for t in sorted({1, all_threads}):
                name = "DepthCropFps/%dx%d/threads:%d" % (w, h, t)
                cpp = run_cpp(exe, name, args.min_time)
                py = {impl: run_py(dump, w, h, impl, t, args.min_time) for impl in impls}
                rows.append((w, h, t, cpp, py))
                print("  done %s" % name, file=sys.stderr)
    hdr = "| depth | threads | C++ frames/s | C++ peak MiB |"
    sep = "|---|---|---|---|"
    for impl in impls:
        hdr += " %s frames/s | %s peak MiB (parent / worker) | C++ / %s |" % (impl, impl, impl)
        sep += "---|---|---|"
    print()
    print(hdr)
    print(sep)
    for (w, h, t, cpp, py) in rows:
        line = "| %dx%d | %d | %.1f | %.0f |" % (w, h, t, cpp["frames_per_s"], cpp["peak_rss_mib"])
        for impl in impls:
            p = py[impl]
            worker = "%.0f / %.0f" % (p["peak_rss_mib"], p["worker_peak_rss_mib"]) if t > 1 else "%.0f" % p["peak_rss_mib"]
            line += " %.2f | %s | %.1fx |" % (p["frames_per_s"], worker, cpp["frames_per_s"] / p["frames_per_s"])
        print(line)
    print("\ncommand: /usr/bin/python3 tools/bench/bench_pointcloud.py --build %s --min-time %g --threads %d"
          % (os.path.relpath(args.build, REPO), args.min_time, all_threads))


if __name__ == "__main__":
    main()
