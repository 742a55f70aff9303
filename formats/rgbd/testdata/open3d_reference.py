#!/usr/bin/python3
"""Reference values for rgbd_reader_test, computed by Open3D itself (Debian python3-open3d).

Usage: open3d_reference.py <open3d folder> <out.json>

Writes {"K": 3x3 row-major from read_pinhole_camera_intrinsic, "width", "height",
"world_from_camera": per frame inverse(extrinsic) from read_pinhole_camera_trajectory,
"depth": per frame [[row, col, metres], ...] from RGBDImage.create_from_color_and_depth with
depth_scale 1000 and no truncation}. Exits 3 when open3d is not importable (the test skips).
"""
import json
import os
import sys

try:
    import numpy as np
    import open3d as o3d
except ImportError:
    sys.exit(3)


def main():
    root, out = sys.argv[1], sys.argv[2]
    json_files = sorted(f for f in os.listdir(root) if f.endswith(".json"))
    intr = o3d.io.read_pinhole_camera_intrinsic(os.path.join(root, json_files[0]))
    traj = o3d.io.read_pinhole_camera_trajectory(os.path.join(root, "trajectory.log"))
    poses = [np.linalg.inv(p.extrinsic).tolist() for p in traj.parameters]
    pairs = []
    with open(os.path.join(root, "rgbd.match")) as f:
        for line in f:
            if line.strip():
                d, c = line.split()
                pairs.append((d, c))
    depth = []
    for d, c in pairs:
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.io.read_image(os.path.join(root, c)),
            o3d.io.read_image(os.path.join(root, d)),
            depth_scale=1000.0,
            depth_trunc=1e9,
            convert_rgb_to_intensity=False,
        )
        z = np.asarray(rgbd.depth)
        samples = []
        for r in range(0, z.shape[0], 23):
            for col in range(0, z.shape[1], 29):
                samples.append([r, col, float(z[r, col])])
        depth.append(samples)
    with open(out, "w") as f:
        json.dump(
            {
                "K": np.asarray(intr.intrinsic_matrix).tolist(),
                "width": intr.width,
                "height": intr.height,
                "world_from_camera": poses,
                "depth": depth,
            },
            f,
        )


if __name__ == "__main__":
    main()
