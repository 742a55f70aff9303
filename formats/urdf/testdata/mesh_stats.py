#!/usr/bin/python3
"""Independent reading of the Panda's Collada visual meshes and the wx250s STL meshes.

Used to measure the expected values in formats/urdf/robot_model_test.cc. Collada: a plain
xml.etree parse of <float_array> positions, <triangles>/<polylist> <p> indices (the VERTEX input's
offset) and the <visual_scene> node <matrix> chain; the <up_axis> is NOT applied (as ROS tools do).
STL: numpy on the binary layout. Prints per mesh: triangles, bounding box (min, max) in the mesh's
frame (after node matrices; STL times `scale`) and the total triangle area.
usage: dae_stats.py FILE.dae|FILE.stl [--scale S] [--rpy R P Y] [--xyz X Y Z]
--rpy/--xyz: a URDF <visual><origin> applied after the scale (R = Rz(Y) Ry(P) Rx(R)), so the box
is in the LINK frame.
"""
import argparse
import sys
import xml.etree.ElementTree as ET
import numpy as np

NS = {"c": "http://www.collada.org/2005/11/COLLADASchema"}


def collada(path):
    root = ET.parse(path).getroot()
    meter = float(root.find("c:asset/c:unit", NS).get("meter", "1"))
    geoms = {g.get("id"): g for g in root.iter("{%s}geometry" % NS["c"])}
    tris = []

    def geometry_triangles(g):
        mesh = g.find("c:mesh", NS)
        sources = {s.get("id"): s for s in mesh.findall("c:source", NS)}
        verts = mesh.find("c:vertices", NS)
        pos_id = [i.get("source")[1:] for i in verts.findall("c:input", NS)
                  if i.get("semantic") == "POSITION"][0]
        pos = np.array(sources[pos_id].find("c:float_array", NS).text.split(), float).reshape(-1, 3)
        out = []
        for prim in list(mesh):
            tag = prim.tag.split("}")[1]
            if tag not in ("triangles", "polylist"):
                continue
            inputs = prim.findall("c:input", NS)
            stride = max(int(i.get("offset")) for i in inputs) + 1
            voff = [int(i.get("offset")) for i in inputs if i.get("semantic") == "VERTEX"][0]
            p = np.array(prim.find("c:p", NS).text.split(), int).reshape(-1, stride)[:, voff]
            if tag == "polylist":
                vc = np.array(prim.find("c:vcount", NS).text.split(), int)
                start = 0
                for n in vc:  # fan, as assimp's Triangulate does for convex polygons
                    for k in range(1, n - 1):
                        out.append([p[start], p[start + k], p[start + k + 1]])
                    start += n
            else:
                out.extend(p.reshape(-1, 3).tolist())
        return pos[np.array(out)]  # (T, 3, 3)

    def walk(node, m):
        mat = node.find("c:matrix", NS)
        if mat is not None:
            m = m @ np.array(mat.text.split(), float).reshape(4, 4)
        for ig in node.findall("c:instance_geometry", NS):
            t = geometry_triangles(geoms[ig.get("url")[1:]])
            h = np.concatenate([t, np.ones(t.shape[:2] + (1,))], axis=2)
            tris.append((h @ m.T)[..., :3])
        for child in node.findall("c:node", NS):
            walk(child, m)

    for vs in root.iter("{%s}visual_scene" % NS["c"]):
        for n in vs.findall("c:node", NS):
            walk(n, np.diag([meter, meter, meter, 1.0]))
    return np.concatenate(tris)


def stl(path, scale):
    data = open(path, "rb").read()
    n = int(np.frombuffer(data, "<u4", 1, 80)[0])
    rec = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    return np.frombuffer(data, rec, n, 84)["v"].astype(float) * scale


ap = argparse.ArgumentParser()
ap.add_argument("path")
ap.add_argument("--scale", type=float, default=1.0)
ap.add_argument("--rpy", type=float, nargs=3, default=[0, 0, 0])
ap.add_argument("--xyz", type=float, nargs=3, default=[0, 0, 0])
a = ap.parse_args()
path = a.path
t = (collada(path) if path.endswith(".dae") else stl(path, 1.0)) * a.scale
r, p, y = a.rpy
rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
t = t @ (rz @ ry @ rx).T + np.array(a.xyz)
v = t.reshape(-1, 3)
area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum()
np.set_printoptions(precision=6, suppress=True)
print(path.split("/")[-1], "triangles", len(t), "min", v.min(0), "max", v.max(0), "area %.8f" % area)
