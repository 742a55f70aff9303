#!/usr/bin/python3
"""Replicates an RLDS version folder to N episodes for benchmarks (records copied byte for byte,
so CRCs stay valid; episode ids differ because they include the shard and record index).

Usage: replicate_rlds.py SRC_VERSION_DIR DST_VERSION_DIR N_EPISODES [N_SHARDS]
"""
import json
import os
import shutil
import struct
import sys


def records(path):
    data = open(path, "rb").read()
    pos, out = 0, []
    while pos < len(data):
        (n,) = struct.unpack_from("<Q", data, pos)
        out.append(data[pos:pos + 12 + n + 4])
        pos += 12 + n + 4
    return out


def main():
    src, dst, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    shards = int(sys.argv[4]) if len(sys.argv) > 4 else 16
    os.makedirs(dst, exist_ok=True)
    for f in ("features.json", "dataset_info.json"):
        shutil.copy(os.path.join(src, f), os.path.join(dst, f))
    src_shards = sorted(f for f in os.listdir(src) if ".tfrecord-" in f)
    recs = [r for f in src_shards for r in records(os.path.join(src, f))]
    name = src_shards[0].split(".tfrecord-")[0]
    per = (n + shards - 1) // shards
    written = 0
    for s in range(shards):
        with open(os.path.join(dst, "%s.tfrecord-%05d-of-%05d" % (name, s, shards)), "wb") as out:
            for _ in range(min(per, n - written)):
                out.write(recs[written % len(recs)])
                written += 1
    print("%d episodes in %d shards -> %s" % (written, shards, dst))


if __name__ == "__main__":
    main()
