#!/usr/bin/python3
"""Input-derived names never leave the workspace (episode ids, camera names, the recipe name).

Usage: episode_id_paths_test.py BUILD_TOOLS_DIR SOURCE_DIR

Episode ids come from the input: the RLDS reader makes them "<dataset>/<split>/<shard>/<record>"
with <dataset> from dataset_info.json's "name" (or input.dataset). For datasets named
"../../etc/x", "/abs/path" (an absolute path inside the sandbox), "a/../../b", "..", "x<NUL>y" and
"x<newline>y", the whole recipe (ingest, keyframes, validate, tokenize, assemble with the
WebDataset and the LaST0 writers, which write per-episode files) runs in a workspace nested
three folders deep inside a sandbox; then:
  - no file or folder appears in the sandbox outside the workspace (and the input), nor at the
    absolute path;
  - every stage exits 0, the episode ids come back unchanged (NUL and newline included) in
    ingest/episodes.jsonl, validate/findings.jsonl and the samples' meta.json, every tar member
    name and every LaST0 file is a plain relative name inside its folder;
  - a camera name "../x" (from the recipe) fails every episode with an error naming the camera,
    writing nothing outside;
  - a recipe name "../../escape" is refused by assemble (exit 2) naming it, writing nothing
    outside.
"""
import json
import os
import subprocess
import sys
import tarfile
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scale_test  # noqa: E402  (the synthetic RLDS writer)

TOOLS = SRC = None
FAILURES = []


def check(cond, msg):
    if not cond:
        FAILURES.append(msg)
        print("FAIL:", msg, flush=True)


def snapshot(root, skip):
    out = set()
    for d, dirs, files in os.walk(root):
        dirs[:] = [x for x in dirs if os.path.join(d, x) not in skip]
        for x in dirs + files:
            out.add(os.path.relpath(os.path.join(d, x), root))
    return out


RECIPE = scale_test.RECIPE.replace("  shard_max_samples: 1000\n", """  shard_max_samples: 3
  writers: [webdataset, last0]
  last0: {{slow_camera: primary, pointclouds: none}}
""")


def run(cmd, cwd):
    p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, errors="replace")
    return p.returncode, p.stdout + p.stderr


def plain_member(name):
    parts = name.split("/")
    return not name.startswith("/") and all(x not in ("", ".", "..") for x in parts) and "\0" not in name


def case_dataset_name(sandbox, dataset):
    data = os.path.join(sandbox, "input", "ds", "1.0.0")
    scale_test.write_dataset(data, 5, 2, name=dataset)
    ws = os.path.join(sandbox, "a", "b", "c", "ws")
    recipe = os.path.join(sandbox, "input", "recipe.yaml")
    with open(recipe, "w") as f:
        f.write(RECIPE.format(data=data))
    before = snapshot(sandbox, {ws})
    rc, log = run([os.path.join(TOOLS, "lastcot-run"), recipe, "--workspace", ws, "--threads", "2"],
                  cwd=os.path.join(sandbox, "a", "b", "c"))
    label = repr(dataset)
    check(rc == 0, "%s: lastcot-run exited %d:\n%s" % (label, rc, log[-2000:]))
    after = snapshot(sandbox, {ws})
    check(after == before, "%s: written outside the workspace: %s" % (label, sorted(after - before)))
    if dataset.startswith("/"):
        check(not os.path.exists(dataset) and not os.path.exists(os.path.dirname(dataset)),
              "%s: the absolute path was created" % label)
    if rc != 0:
        return
    want = ["%s/train/%05d/%d" % (dataset, s, r) for s, r in [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1)]]
    ids = [json.loads(l)["id"] for l in open(os.path.join(ws, "ingest", "episodes.jsonl"))]
    check(ids == want, "%s: ingest ids %r, expected %r" % (label, ids, want))
    seen = set()
    asm = os.path.join(ws, "assemble")
    for shard in json.load(open(os.path.join(asm, "manifest.json")))["shards"]:
        check(plain_member(shard["file"]) and "/" not in shard["file"], "%s: shard name %r" % (label, shard["file"]))
        with tarfile.open(os.path.join(asm, shard["file"])) as tar:
            for m in tar.getmembers():
                check(plain_member(m.name) and "/" not in m.name, "%s: tar member %r" % (label, m.name))
                if m.name.endswith(".meta.json"):
                    seen.add(json.loads(tar.extractfile(m).read())["episode_id"])
    check(seen == set(want), "%s: meta.json ids %r" % (label, sorted(seen)))
    export = os.path.join(asm, "last0")
    real_export = os.path.realpath(export)
    for d, _, files in os.walk(export):
        for x in files:
            p = os.path.realpath(os.path.join(d, x))
            check(p.startswith(real_export + os.sep), "%s: LaST0 file %r" % (label, p))
    samples = json.load(open(os.path.join(export, "scale_train.json")))
    check(len(samples) > 0, "%s: empty LaST0 list" % label)
    for smp in samples:
        for key in ("input_image_slow", "input_image_fast"):
            path = smp[key] if isinstance(smp[key], str) else smp[key][0]
            rel = os.path.relpath(os.path.realpath(os.path.join(export, path)) if not os.path.isabs(path)
                                  else os.path.realpath(path), real_export)
            check(not rel.startswith(".."), "%s: LaST0 %s %r leaves the export" % (label, key, path))
    findings = [json.loads(l) for l in open(os.path.join(ws, "validate", "findings.jsonl"))]
    check(all(f["episode"] in want for f in findings if f.get("ordinal", -1) >= 0),
          "%s: findings name other episodes" % label)


def case_camera_name(sandbox):
    data = os.path.join(sandbox, "input", "ds", "1.0.0")
    scale_test.write_dataset(data, 3, 1)
    ws = os.path.join(sandbox, "a", "b", "c", "ws")
    recipe = os.path.join(sandbox, "input", "recipe.yaml")
    with open(recipe, "w") as f:
        f.write(RECIPE.format(data=data).replace("{primary: steps/observation/image_0}",
                                                 "{'../x': steps/observation/image_0}"))
    before = snapshot(sandbox, {ws})
    rc, log = run([os.path.join(TOOLS, "lastcot-ingest"), "--workspace", ws, "--recipe", recipe],
                  cwd=os.path.join(sandbox, "a", "b", "c"))
    check(rc in (1, 2), "camera '../x': ingest exited %d" % rc)
    failed = open(os.path.join(ws, "ingest", "failed.jsonl")).read() if os.path.exists(
        os.path.join(ws, "ingest", "failed.jsonl")) else ""
    check("camera name '../x'" in log + failed, "camera '../x': no error naming it:\n" + log[-1500:])
    check(snapshot(sandbox, {ws}) == before, "camera '../x': written outside the workspace")


def case_recipe_name(sandbox, writers):
    data = os.path.join(sandbox, "input", "ds", "1.0.0")
    scale_test.write_dataset(data, 3, 1)
    ws = os.path.join(sandbox, "a", "b", "c", "ws")
    recipe = os.path.join(sandbox, "input", "recipe.yaml")
    with open(recipe, "w") as f:
        f.write(RECIPE.format(data=data).replace("name: scale", "name: ../../escape")
                .replace("writers: [webdataset, last0]", "writers: %s" % writers))
    before = snapshot(sandbox, {ws})
    rc, log = run([os.path.join(TOOLS, "lastcot-run"), recipe, "--workspace", ws],
                  cwd=os.path.join(sandbox, "a", "b", "c"))
    label = "recipe name '../../escape', writers %s" % writers
    check(rc == 2, "%s: lastcot-run exited %d (expected 2)" % (label, rc))
    check("recipe name '../../escape'" in log, "%s: no error naming it:\n%s" % (label, log[-1500:]))
    check(snapshot(sandbox, {ws}) == before,
          "%s: written outside the workspace: %s" % (label, sorted(snapshot(sandbox, {ws}) - before)))


def main():
    global TOOLS, SRC
    TOOLS, SRC = os.path.abspath(sys.argv[1]), os.path.abspath(sys.argv[2])
    with tempfile.TemporaryDirectory(prefix="lastcot-ids-") as tmp:
        absolute = os.path.join(tmp, "absolute_target", "abs", "path")
        names = ["../../etc/x", absolute, "a/../../b", "..", "x\0y", "x\ny", "../../../../../../tmp/z"]
        for i, name in enumerate(names):
            sandbox = os.path.join(tmp, "case%d" % i)
            os.makedirs(os.path.join(sandbox, "a", "b", "c"))
            case_dataset_name(sandbox, name)
        sandbox = os.path.join(tmp, "camera")
        os.makedirs(os.path.join(sandbox, "a", "b", "c"))
        case_camera_name(sandbox)
        for i, writers in enumerate(["[webdataset, last0]", "[last0]"]):
            sandbox = os.path.join(tmp, "recipe%d" % i)
            os.makedirs(os.path.join(sandbox, "a", "b", "c"))
            case_recipe_name(sandbox, writers)
    if FAILURES:
        print("%d failure(s)" % len(FAILURES))
        return 1
    print("PASS")
    return 0


if __name__ == "__main__":
    sys.exit(main())
