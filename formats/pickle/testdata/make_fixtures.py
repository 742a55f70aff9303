"""Writes pickle fixtures for unpickler_test.cc and the values they must decode to.

Usage: /usr/bin/python3 make_fixtures.py OUT_DIR

For every case and protocol it writes OUT_DIR/<case>.p<protocol>.pkl and records in
OUT_DIR/expected.json a tagged description of the value, in the form the C++ test produces
from the decoded tree:
  ["none"] ["bool", b] ["int", "123"] ["float", "<16 hex digits of the IEEE bits>"] ["str", s]
  ["bytes", hex] ["list", [...]] ["tuple", [...]] ["set", [...]] ["dict", [[k, v], ...]]
  ["object", "module.name", args, state]
  ["ndarray", dtype_str, shape, hex_of_C_order_little_endian_bytes | [tagged objects]]
Objects of rlbench classes are built from stand-in classes registered under the real module names,
so pickle writes exactly the globals a real RLBench demo has. Nothing from a pickle is ever loaded.
"""
import json
import os
import pickle
import struct
import sys
import types

import numpy as np


def register(module, name):
    parts = module.split(".")
    for i in range(1, len(parts) + 1):
        sys.modules.setdefault(".".join(parts[:i]), types.ModuleType(".".join(parts[:i])))
    cls = type(name, (), {})
    cls.__module__ = module
    cls.__qualname__ = name
    setattr(sys.modules[module], name, cls)
    return cls


Demo = register("rlbench.demo", "Demo")
Observation = register("rlbench.backend.observation", "Observation")


def float_bits(x):
    return "%016x" % struct.unpack("<Q", struct.pack("<d", float(x)))[0]


def tag(x):
    if x is None:
        return ["none"]
    if isinstance(x, (bool, np.bool_)):
        return ["bool", bool(x)]
    if isinstance(x, np.ndarray):
        le = x.dtype.newbyteorder("<") if x.dtype.byteorder in "<>=" else x.dtype
        if x.dtype.kind == "O":
            return ["ndarray", "|O", list(x.shape), [tag(v) for v in x.ravel(order="C")]]
        data = np.ascontiguousarray(x.astype(le)).tobytes()
        return ["ndarray", le.str, list(x.shape), data.hex()]
    if isinstance(x, np.generic):
        if isinstance(x, np.integer):
            return ["int", str(int(x))]
        if isinstance(x, np.floating) and x.dtype.itemsize <= 8:
            return ["float", float_bits(x)]
        return tag(np.array(x))
    if isinstance(x, int):
        return ["int", str(x)]
    if isinstance(x, float):
        return ["float", float_bits(x)]
    if isinstance(x, str):
        return ["str", x]
    if isinstance(x, (bytes, bytearray)):
        return ["bytes", bytes(x).hex()]
    if isinstance(x, list):
        return ["list", [tag(v) for v in x]]
    if isinstance(x, tuple):
        return ["tuple", [tag(v) for v in x]]
    if isinstance(x, (set, frozenset)):
        return ["set", [tag(v) for v in x]]
    if isinstance(x, dict):
        return ["dict", [[tag(k), tag(v)] for k, v in x.items()]]
    if isinstance(x, (Demo, Observation)):
        cls = type(x)
        return ["object", cls.__module__ + "." + cls.__qualname__, ["tuple", []], tag(x.__dict__)]
    raise TypeError(type(x))


def plain_values():
    shared = [1, 2, 3]
    return {
        "ints": [0, 1, -1, 255, 256, 65535, 65536, 2**31 - 1, -(2**31), 2**31, 2**32,
                 2**63 - 1, -(2**63), 12345678901234],
        "floats": [0.0, -0.0, 1.5, -2.25, 1e300, 5e-324, float("inf"), float("-inf"),
                   float("nan"), 0.1],
        "bools": [True, False, None],
        "strs": ["", "hello", "caf\u00e9", "\u65e5\u672c", "\U0001F916", "a\nb\\c d", "x" * 300],
        "bytes": [b"", b"\x00\xff", bytes(range(256)), b"z" * 300, bytearray(b"ba")],
        "tuples": [(), (1,), (1, 2), (1, 2, 3), (1, 2, 3, 4), ((),)],
        "nested": {"a": [{"b": (1, [2.5, "c"])}], 7: "int key", (1, 2): None},
        "shared": [shared, shared, {"again": shared}],
        "long_list": list(range(1500)),
        "long_dict": {("k%d" % i): i for i in range(1200)},
    }


def arrays():
    f3 = np.arange(24, dtype=">f4").reshape(2, 3, 4)
    return {
        "f8": np.array([0.5, -1.25, 3e10, float("nan")]),
        "f4_2d": np.arange(6, dtype=np.float32).reshape(2, 3) / 3,
        "f2": np.array([0.5, -2.0, 65504.0, 6e-8], dtype=np.float16),
        "ints": [np.array(v, dtype=t) for v, t in [([-128, 0, 127], "i1"), ([-30000, 1], "i2"),
                                                   ([-(2**31), 7], "i4"), ([-(2**63), 9], "i8"),
                                                   ([0, 255], "u1"), ([65535, 1], "u2"),
                                                   ([2**32 - 1], "u4"), ([2**64 - 1], "u8")]],
        "bool": np.array([True, False, True]),
        "big_endian": [np.array([1.5, -2.5], dtype=">f8"), np.array([1, -2, 70000], dtype=">i4"),
                       np.array([1, 65534], dtype=">u2")],
        "fortran": [np.asfortranarray(np.arange(6.0).reshape(2, 3)),
                    np.asfortranarray(f3),
                    np.asfortranarray(np.arange(60, dtype="<i2").reshape(3, 4, 5))],
        "objects": np.array([1, "two", None, [3]], dtype=object),
        "objects_fortran": np.asfortranarray(np.array([[1, "a"], [2.5, None], [(), "z"]],
                                                      dtype=object)),
        "strings": [np.array(["ab", "c\u00e9de"], dtype="<U5"), np.array(["xyz"], dtype=">U3"),
                    np.array([b"ab", b"c"], dtype="S4")],
        "zero_d": np.array(2.75),
        "empty": np.zeros((0, 3)),
        "complex": [np.array([1 + 2j, -3j]), np.array([1 - 1j], dtype=">c8")],
        "scalars": [np.float64(1.25), np.float32(-2.5), np.float16(0.5), np.int64(-7),
                    np.int32(123), np.int8(-1), np.uint8(200), np.uint64(2**63 - 1),
                    np.bool_(True), np.bool_(False), np.complex128(1 + 2j)],
    }


def demo():
    d = Demo()
    d._observations = []
    for i in range(3):
        o = Observation()
        o.front_rgb = None
        o.joint_velocities = np.arange(7.0) * i
        o.gripper_open = 1.0 if i < 2 else 0.0
        o.gripper_pose = np.array([0.1 * i, 0.2, 0.3, 0.0, 1.0, 0.0, 0.0])
        o.misc = {"front_camera_near": 0.01, "front_camera_far": 4.5,
                  "front_camera_intrinsics": -np.eye(3)}
        d._observations.append(o)
    d.random_seed = (3, (1, 2, 3), None)
    return d


def main():
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)
    cases = {"plain": (plain_values(), range(0, 6)),
             "sets": ({"s": {1, "a", (2, 3)}, "f": frozenset([4.5])}, range(4, 6)),
             "arrays": (arrays(), range(0, 6)),
             "demo": (demo(), range(2, 6))}
    expected = {}
    for name, (value, protocols) in cases.items():
        for p in protocols:
            fname = "%s.p%d.pkl" % (name, p)
            with open(os.path.join(out, fname), "wb") as f:
                pickle.dump(value, f, protocol=p)
            expected[fname] = tag(value)
    # Protocols 0 and 1 pickle plain class instances through copyreg._reconstructor: forbidden.
    for p in (0, 1):
        with open(os.path.join(out, "demo.p%d.forbidden.pkl" % p), "wb") as f:
            pickle.dump(demo(), f, protocol=p)
    with open(os.path.join(out, "expected.json"), "w") as f:
        json.dump(expected, f)


if __name__ == "__main__":
    main()
