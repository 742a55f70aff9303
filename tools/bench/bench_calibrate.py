#!/usr/bin/python3
"""Benchmark of the calibrate stage's registration against Open3D's robust point-to-plane ICP.

Usage: bench_calibrate.py BUILD_DIR [URDF]

Runs build/tools/bench_calibrate (seconds per camera-episode of 640 x 480 D435-like depth of the
shared Panda, 6 frames, 1 and 2 threads; its prior 2 cm / 3 degrees off) and, on that run's frame
0 (exported: observed points, the posed surface with normals, the same prior), what a user would
write with Open3D instead: registration_icp with TransformationEstimationPointToPlane and a Tukey
robust kernel, the same coarse-to-fine gates (0.10 -> 0.005 m). Prints one JSON line per method
(seconds, error against the true pose). Needs python3-open3d; prints SKIP without it.
"""
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np


def pose_error(a, b):
    d = np.linalg.inv(a) @ b
    ang = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3]) * 1e3), float(ang)


def main():
    build = sys.argv[1]
    urdf = sys.argv[2] if len(sys.argv) > 2 else "../shared/data/robots/panda/panda.urdf"
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run([os.path.join(build, "tools", "bench_calibrate"), "--urdf", urdf,
                              "--frames", "6", "--repeats", "3", "--export", tmp],
                             check=True, capture_output=True, text=True).stdout
        ours = json.loads(out.strip().splitlines()[-1])
        print(json.dumps({"method": "lastcot calibrate (6 frames, shared pose)", **ours}))
        try:
            import open3d as o3d
        except ImportError:
            print("SKIP: python3-open3d is not installed (the Open3D comparison)")
            return 0
        obs = np.loadtxt(os.path.join(tmp, "observed.xyz"))
        srf = np.loadtxt(os.path.join(tmp, "surface.xyzn"))
        poses = np.loadtxt(os.path.join(tmp, "poses.txt")).reshape(2, 4, 4)
        prior, truth = poses[0], poses[1]
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(obs))
        dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(srf[:, :3]))
        dst.normals = o3d.utility.Vector3dVector(srf[:, 3:])
        best = None
        for _ in range(3):
            t0 = time.perf_counter()
            T = prior.copy()
            for gate in (0.10, 0.05, 0.02, 0.01, 0.005):
                loss = o3d.pipelines.registration.TukeyLoss(k=gate)
                est = o3d.pipelines.registration.TransformationEstimationPointToPlane(loss)
                r = o3d.pipelines.registration.registration_icp(
                    src, dst, gate, T, est,
                    o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=30))
                T = r.transformation
            dt = time.perf_counter() - t0
            best = dt if best is None else min(best, dt)
        e_mm, e_deg = pose_error(T, truth)
        print(json.dumps({"method": "Open3D registration_icp point-to-plane + Tukey (frame 0 only)",
                          "points": len(obs), "surface_samples": len(srf), "seconds": round(best, 3),
                          "threads": "Open3D default", "error_mm": round(e_mm, 3),
                          "error_deg": round(e_deg, 4)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
