#!/usr/bin/python3
"""Start-up cost of lastcot's executables (issue 15, item 13).

  tools/bench/bench_startup.py BUILD_DIR [--repeat N] [--shared ../shared/data]

Prints, for each executable in BUILD_DIR/tools, the median wall time of `--help` over N runs
and the number of shared libraries it maps (ldd), then the median wall time of an up-to-date
`lastcot-run` (every stage skipped) on the Bridge sample, and on the RLBench sample with the
encoder fixtures (configs/rlbench-encode.yaml) when the shared data is there. `/bin/true` and
`python3 -c pass` run alongside as the floor of a process start on this machine.
"""
import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
TOOLS = ["lastcot-run", "lastcot-ingest", "lastcot-keyframes", "lastcot-validate",
         "lastcot-pointcloud", "lastcot-encode", "lastcot-encode-torch", "lastcot-tokenize",
         "lastcot-assemble"]


def median_s(cmd, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - t0)
        if r.returncode != 0:
            raise SystemExit("bench_startup: %s exited %d" % (" ".join(cmd), r.returncode))
    return statistics.median(times)


def libraries(exe):
    out = subprocess.run(["ldd", exe], capture_output=True, text=True).stdout
    return sum(1 for line in out.splitlines() if "=>" in line or line.strip().startswith("/"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("build")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--shared", default=os.path.join(REPO, "..", "shared", "data"))
    a = ap.parse_args()
    tools = os.path.join(os.path.abspath(a.build), "tools")
    print("load average: %.2f %.2f %.2f" % os.getloadavg())
    print("%-24s %10s %6s" % ("command", "median s", "libs"))
    print("%-24s %10.3f %6s" % ("/bin/true", median_s(["/bin/true"], a.repeat), "-"))
    print("%-24s %10.3f %6s" % ("python3 -c pass", median_s([sys.executable, "-c", "pass"], a.repeat), "-"))
    for t in TOOLS:
        exe = os.path.join(tools, t)
        if not os.path.exists(exe):
            continue
        print("%-24s %10.3f %6d" % (t + " --help", median_s([exe, "--help"], a.repeat), libraries(exe)))

    run = os.path.join(tools, "lastcot-run")
    tmp = tempfile.mkdtemp(prefix="lastcot_startup_")
    try:
        cases = [("bridge, up to date", [run, os.path.join(REPO, "configs", "bridge.yaml"),
                                         "--workspace", os.path.join(tmp, "bridge"), "--quiet"])]
        rlbench = os.path.join(a.shared, "rlbench", "reach_target")
        if os.path.isdir(rlbench):
            models = os.path.join(REPO, "tests", "data", "encoders")
            cases.append(("rlbench-encode, up to date", [
                run, os.path.join(REPO, "configs", "rlbench-encode.yaml"), "--workspace",
                os.path.join(tmp, "rlbench"), "--input", rlbench, "--quiet",
                "--set", "encode.visual.model=" + os.path.join(models, "tiny_random_siglip_aligner.pt"),
                "--set", "encode.visual.dim=128",
                "--set", "encode.geometric.model=" + os.path.join(models, "tiny_random_uni3d_xyz.pt"),
                "--set", "encode.geometric.dim=96"]))
        else:
            print("(no RLBench sample at %s: its case skipped)" % rlbench)
        for name, cmd in cases:
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            print("%-24s %10.3f %6s" % ("lastcot-run " + name.split(",")[0], median_s(cmd, a.repeat),
                                         "(%s)" % name.split(", ")[1]))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
