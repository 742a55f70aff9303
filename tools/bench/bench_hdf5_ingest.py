#!/usr/bin/python3
"""Benchmark of HDF5 ingest: lastcot's C++ reading against h5py + NumPy, on one generated file.

    /usr/bin/python3 tools/bench/bench_hdf5_ingest.py [--build build] [--demos 50] [--steps 300]
        [--size 128] [--repeats 3] [--keep FILE]

Needs the C++ executable (cmake --build build --target bench_hdf5_ingest) and Debian's
python3-h5py and python3-numpy (hence /usr/bin/python3). `bench_hdf5_ingest --write` writes a
LIBERO-layout file (formats/hdf5/hdf5_test_writer.h, synthetic values: --demos demos of --steps
steps, two --size x --size RGB cameras, contiguous datasets as the test writer makes them) into a
temporary folder (or FILE with --keep, kept afterwards). Then, each in its own process so peak RSS
is that measurement's own, with the file read once first (warm page cache), best and median of
--repeats, with the minor page faults of the best repeat:

  lastcot arrays       per demo actions, obs/{ee_pos, ee_ori, gripper_states, joint_states,
                       agentview_rgb, eye_in_hand_rgb} into memory (hdf5_access.h), then dropped
  lastcot episodes     the "robomimic" reader (LIBERO recipe: two cameras, rot180, 3 state keys)
                       Open + Decode of every demo on 1 and 2 threads: reads, rotates, PNG-encodes
  h5py arrays          the same datasets as "arrays", np.asarray(f[key][()]) per demo, dropped
  h5py arrays+rot180   the same, plus the images rotated: arr[:, ::-1, ::-1].copy()

"episodes" does more than "h5py arrays+rot180": it PNG-encodes every frame (and builds the
Episode); h5py has no counterpart to that, so the episodes / rot180 ratio is not like for like.

Where the time goes (docs/benchmarks.md#hdf5-ingest has the profiles): both sides read each dataset with
one H5Dread, which for these contiguous datasets is one pread() from the page cache straight into
the array. What else a read costs is the destination's memory: h5py reads into numpy.zeros, so it
either faults in fresh zeroed pages (4 KiB each when glibc mmaps the array) or, when glibc reuses
heap memory, memsets it; lastcot recycles its large read buffers (hdf5_access.h,
ReadBufferAllocator), uninitialised, so after the first demo the copy is all. Whether glibc gives
NumPy fresh pages or reused ones changes from run to run (minor faults per repeat are reported;
GLIBC_TUNABLES=glibc.malloc.mmap_threshold=67108864:glibc.malloc.trim_threshold=1073741824 makes
h5py's workers reuse heap memory). On a shared machine the CPU-time rate (steps/CPU-s) moves less
than the wall-clock ones.
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
NUMERIC_KEYS = ["actions", "obs/ee_pos", "obs/ee_ori", "obs/gripper_states", "obs/joint_states"]
IMAGE_KEYS = ["obs/agentview_rgb", "obs/eye_in_hand_rgb"]


def vm_hwm_mib():
    """VmHWM: this process image's peak RSS (ru_maxrss also counts the parent's before exec)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0  # kB
    return float("nan")


# ---------------------------------------------------------------- the h5py + NumPy reader
def read_h5py(path, rot180):
    """Every demo's datasets into NumPy arrays, dropped after each demo; returns (demos, steps)."""
    import h5py
    import numpy as np
    demos = steps = 0
    with h5py.File(path, "r") as f:
        data = f["data"]
        for name in sorted(data.keys(), key=lambda s: int(s.split("_")[1])):
            demo = data[name]
            arrays = [np.asarray(demo[k][()]) for k in NUMERIC_KEYS]
            images = [np.asarray(demo[k][()]) for k in IMAGE_KEYS]
            if rot180:
                images = [im[:, ::-1, ::-1].copy() for im in images]
            demos += 1
            steps += arrays[0].shape[0]
            del arrays, images
    return demos, steps


def worker_main(path, mode, repeats):
    """Runs in its own process; prints one JSON line like the C++ side's."""
    import h5py  # noqa: F401  (imports outside the timed loop)
    import numpy  # noqa: F401
    with open(path, "rb") as f:  # warm page cache
        while f.read(1 << 20):
            pass
    seconds, faults, cpu = [], [], []
    for _ in range(repeats):
        f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        c0 = time.process_time()
        t0 = time.perf_counter()
        demos, steps = read_h5py(path, rot180=(mode == "arrays+rot180"))
        seconds.append(time.perf_counter() - t0)
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
        cpu.append(time.process_time() - c0)
    best = min(range(repeats), key=lambda i: seconds[i])
    median = sorted(seconds)[repeats // 2]
    print(json.dumps({"impl": "h5py", "mode": mode, "threads": 1, "demos": demos, "steps": steps,
                      "repeats": repeats, "seconds": seconds[best],
                      "steps_per_s": steps / seconds[best], "median_steps_per_s": steps / median,
                      "all_seconds": seconds, "all_cpu_seconds": cpu, "minor_faults": faults[best],
                      "all_minor_faults": faults,
                      "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                      "vm_hwm_mib": vm_hwm_mib(), "file_bytes": os.path.getsize(path)}))


# ---------------------------------------------------------------- the driver
def last_json(cmd):
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        _, _, path, mode, repeats = sys.argv
        worker_main(path, mode, int(repeats))
        return
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--build", default=os.path.join(REPO, "build"), help="CMake build dir")
    ap.add_argument("--demos", type=int, default=50)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--size", type=int, default=128, help="camera width = height")
    ap.add_argument("--repeats", type=int, default=3, help="runs per measurement; best and median reported")
    ap.add_argument("--keep", metavar="FILE", help="write the HDF5 file here and keep it")
    args = ap.parse_args()
    exe = os.path.join(args.build, "tools", "bench_hdf5_ingest")
    if not os.path.exists(exe):
        sys.exit("%s missing: cmake --build %s --target bench_hdf5_ingest" % (exe, args.build))

    with tempfile.TemporaryDirectory(prefix="lastcot-bench-h5-") as tmp:
        path = os.path.abspath(args.keep) if args.keep else os.path.join(tmp, "libero_bench.hdf5")
        t0 = time.perf_counter()
        subprocess.run([exe, "--write", path, "--demos", str(args.demos), "--steps", str(args.steps),
                        "--size", str(args.size)], check=True)
        print("file: %s, %d demos x %d steps, two %dx%d RGB cameras, %.1f MiB (written in %.1f s)" % (
            os.path.basename(path), args.demos, args.steps, args.size, args.size,
            os.path.getsize(path) / 2**20, time.perf_counter() - t0), file=sys.stderr, flush=True)
        rep = str(args.repeats)
        # Other processes on a small machine move these figures: the load says how busy it was.
        load = "%.2f %.2f %.2f" % os.getloadavg()
        rows = [last_json([exe, "--mode", "arrays", path, "--repeats", rep])]
        for threads in (1, 2):
            rows.append(last_json([exe, "--mode", "episodes", path, "--threads", str(threads),
                                   "--repeats", rep]))
        for mode in ("arrays", "arrays+rot180"):
            rows.append(last_json([sys.executable, os.path.abspath(__file__), "--worker", path, mode, rep]))
        for r in rows:
            print(json.dumps(r), file=sys.stderr)
        sys.stderr.flush()

    h5py_rate = {r["mode"]: r["steps_per_s"] for r in rows if r["impl"] == "h5py"}
    h5py_median = {r["mode"]: r["median_steps_per_s"] for r in rows if r["impl"] == "h5py"}
    print()
    def cpu_rate(r):  # steps per CPU second, median repeat: less moved by a busy machine
        return r["steps"] / sorted(r["all_cpu_seconds"])[len(r["all_cpu_seconds"]) // 2]

    print("| implementation | mode | threads | steps/s best | steps/s median | steps/CPU-s median "
          "| page faults (best run) | peak RSS MiB | C++ / h5py (best; median) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if r["impl"] == "h5py":
            ratio = ""
        elif r["mode"] == "arrays":
            ratio = "%.2fx; %.2fx (vs h5py arrays)" % (
                r["steps_per_s"] / h5py_rate["arrays"],
                r["median_steps_per_s"] / h5py_median["arrays"])
        else:
            ratio = "%.2fx; %.2fx (vs h5py arrays+rot180; C++ also PNG-encodes)" % (
                r["steps_per_s"] / h5py_rate["arrays+rot180"],
                r["median_steps_per_s"] / h5py_median["arrays+rot180"])
        mode = r["mode"] + (" (read + rot180 + PNG)" if r["mode"] == "episodes" else "")
        print("| %s | %s | %d | %s | %s | %s | %s | %.1f | %s |" % (
            "lastcot C++" if r["impl"] == "lastcot" else "h5py + NumPy", mode, r["threads"],
            "{:,.0f}".format(r["steps_per_s"]), "{:,.0f}".format(r["median_steps_per_s"]),
            "{:,.0f}".format(cpu_rate(r)),
            "{:,}".format(r["minor_faults"]), r["peak_rss_mib"], ratio))
    print("\nfile: %d demos x %d steps (%d steps), two %dx%d cameras, %.1f MiB; best and median of %d, "
          "warm page cache; load average before: %s"
          % (args.demos, args.steps, rows[0]["steps"], args.size, args.size,
             rows[0]["file_bytes"] / 2**20, args.repeats, load))
    print("command: /usr/bin/python3 tools/bench/bench_hdf5_ingest.py --build %s --demos %d --steps %d "
          "--size %d --repeats %d" % (os.path.relpath(os.path.abspath(args.build), REPO), args.demos,
                                      args.steps, args.size, args.repeats))


if __name__ == "__main__":
    main()
