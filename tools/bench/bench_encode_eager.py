#!/usr/bin/python3
"""PyTorch EAGER vs TorchScript (from Python) throughput of an exported LaST0 encoder.

Rebuilds the eager nn.Module from tools/export_encoders.py's classes with the config recorded
in the encoders.json next to the model file (or --arch-config), loads the TorchScript file's
state_dict into it (strict), and times both on random inputs of the right shapes under
torch.inference_mode() with torch.set_num_threads(--threads). Prints one JSON line:

  {"eager_items_per_s": ..., "script_items_per_s": ..., "batch": B, "threads": T, ...}

An item is one image (visual) or one grouped cloud (geometric). The lastcot C++ encode stage
runs the same TorchScript file through libtorch; this is the Python baseline it is compared with.

  /usr/bin/python3 tools/bench/bench_encode_eager.py \\
      --model tests/data/encoders/tiny_random_siglip_aligner.pt --kind visual \\
      --batch 2 --iters 20 --threads 1

Full-size random-weight models for benchmarking (not committed, ~1.6 GB):
  /usr/bin/python3 tools/export_encoders.py --full-size-random --out /tmp/encoders_full
"""

import argparse
import json
import os
import sys
import time

TOOLS_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, TOOLS_DIR)

import torch  # noqa: E402

import export_encoders  # noqa: E402

KIND_OF_ARCH = {export_encoders.ARCH_VISUAL: "visual", export_encoders.ARCH_GEOMETRIC: "geometric"}


def find_entry(model_path: str, manifest_path: str = None):
    manifest_path = manifest_path or os.path.join(os.path.dirname(os.path.abspath(model_path)),
                                                  "encoders.json")
    if not os.path.exists(manifest_path):
        return None
    with open(manifest_path) as f:
        manifest = json.load(f)
    base = os.path.basename(model_path)
    for m in manifest.get("models", []):
        if m.get("file") == base:
            return m
    return None


def load_config(args):
    entry = None
    if args.arch_config:
        text = args.arch_config
        if os.path.exists(text):
            with open(text) as f:
                text = f.read()
        cfg = json.loads(text)
        if "config" in cfg:          # a whole encoders.json model entry
            entry = cfg
            cfg = cfg["config"]
    else:
        entry = find_entry(args.model, args.manifest)
        if entry is None:
            raise SystemExit("%s: no encoders.json entry next to it; pass --arch-config JSON "
                             "(the 'config' dict export_encoders.py records)" % args.model)
        cfg = entry["config"]
    kind = args.kind
    if kind is None and entry is not None:
        kind = entry.get("kind") or KIND_OF_ARCH.get(entry.get("architecture"))
    if kind is None:
        kind = "geometric" if "in_channels" in cfg else "visual"
    if kind not in ("visual", "geometric"):
        raise SystemExit("--kind must be visual or geometric")
    return kind, cfg, entry


def time_it(fn, inputs, iters: int, warmup: int) -> float:
    for _ in range(warmup):
        fn(*inputs)
    t0 = time.perf_counter()
    for _ in range(iters):
        fn(*inputs)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--model", required=True, help="TorchScript file from export_encoders.py")
    p.add_argument("--kind", choices=["visual", "geometric"],
                   help="default: from encoders.json")
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--iters", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--arch-config", metavar="JSON",
                   help="config dict (or a file holding it / a whole encoders.json model entry); "
                        "default: the entry for --model in the encoders.json beside it")
    p.add_argument("--manifest", help="encoders.json to look the model up in")
    p.add_argument("--groups", type=int, default=export_encoders.NUM_GROUP,
                   help="geometric: G (default 512)")
    p.add_argument("--group-size", type=int, default=export_encoders.GROUP_SIZE,
                   help="geometric: K (default 64)")
    p.add_argument("--dtype", default="fp32", choices=["fp32", "bf16"],
                   help="compute dtype of both modules (CPU: fp32 or bf16)")
    p.add_argument("--skip-eager", action="store_true", help="time only the TorchScript module")
    args = p.parse_args(argv)

    torch.set_num_threads(args.threads)
    kind, cfg, _ = load_config(args)
    dtype = export_encoders.dtype_from_name(args.dtype)

    t0 = time.perf_counter()
    script = torch.jit.load(args.model, map_location="cpu").eval()
    load_s = time.perf_counter() - t0
    eager = None
    if not args.skip_eager:
        eager = export_encoders.build_module(kind, cfg).eval()
        sd = {k: v.float() for k, v in script.state_dict().items()}
        eager.load_state_dict(sd, strict=True)   # fails loudly on any mismatch
        eager = eager.to(dtype)
    script = script.to(dtype)

    kw = dict(groups=args.groups, k=args.group_size) if kind == "geometric" else {}
    inputs = tuple(t.to(dtype) for t in export_encoders.example_inputs(kind, cfg, args.batch, **kw))

    result = dict(model=os.path.basename(args.model), kind=kind, batch=args.batch,
                  threads=args.threads, iters=args.iters, dtype=args.dtype,
                  torch_version=torch.__version__, script_load_s=round(load_s, 3))
    with torch.inference_mode():
        out_s = script(*inputs)
        result["output_shape"] = list(out_s.shape)
        if eager is not None:
            out_e = eager(*inputs)
            result["max_abs_diff_eager_vs_script"] = float("%.3g" % (out_e.float() - out_s.float())
                                                         .abs().max().item())
            t_e = time_it(eager, inputs, args.iters, args.warmup)
            result["eager_items_per_s"] = round(args.batch * args.iters / t_e, 4)
        t_s = time_it(script, inputs, args.iters, args.warmup)
        result["script_items_per_s"] = round(args.batch * args.iters / t_s, 4)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
