#!/usr/bin/env bash
# Benchmark of the LaST0 export (assemble.writers: [last0]) on the Bridge sample replicated to N
# episodes (default 1000: 10,000 steps, 30,000 samples of ratios 1, 2, 4, 20,000 PNG frames).
#   tools/bench/bench_last0_export.sh [BUILD_DIR] [N]
# Ingest, keyframes and tokenize run once; then assemble runs with the WebDataset writer alone
# (the baseline) and with the LaST0 writer alone at PNG zlib levels 0, 1 (the default), 3, 6 and
# 9 on 2 threads (level 1 also on 1 thread). Prints samples/s of the merged list, MB/s of export
# bytes written, the export's size and assemble's peak RSS. Bridge frames are JPEGs, so every
# exported frame is decoded and PNG-encoded. Scratch data: ${BENCH_DIR:-/tmp/lastcot-bench}.
set -euo pipefail
cd "$(dirname "$0")/../.."
BENCH_N=1000
# shellcheck source=tools/bench/bench_common.sh
source tools/bench/bench_common.sh "$@"
ws="$WORK/ws_last0_$N"
rm -rf "$ws"
"$BIN/lastcot-ingest" --workspace "$ws" --recipe configs/bridge.yaml --input "$data" -q
"$BIN/lastcot-keyframes" --workspace "$ws" -q
"$BIN/lastcot-tokenize" --workspace "$ws" -q

run() {  # LABEL THREADS SET...
  local label=$1 threads=$2
  shift 2
  local log="$WORK/log_last0.txt"
  "$BIN/lastcot-assemble" --workspace "$ws" --threads "$threads" --force "$@" 2> "$log"
  /usr/bin/python3 - "$label" "$threads" "$ws" "$log" <<'PY'
import json, os, re, sys
label, threads, ws, log = sys.argv[1:]
text = open(log).read()
m = re.findall(r"assemble: done: .* in ([0-9.]+)s .*peak RSS ([0-9.]+) MiB", text)
secs, peak = float(m[-1][0]), m[-1][1]
man = json.load(open(os.path.join(ws, "assemble", "manifest.json")))
if "last0" in man:
    root = os.path.join(ws, "assemble", "last0")
    size = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(root) for f in fs)
    samples = man["last0"]["counts"]["samples"]
else:
    size = sum(s["bytes"] for s in man["shards"])
    samples = man["counts"]["samples"]
print(f"| {label} | {threads} | {samples / secs:,.0f} | {size / secs / 1e6:,.1f} | "
      f"{size / 1e6:,.1f} | {peak} |")
PY
}

echo "| writer | threads | samples/s | MB/s | output MB | peak RSS MiB |"
echo "|---|---|---|---|---|---|"
run "webdataset (baseline)" 2 --set 'assemble.writers=[webdataset]'
for level in 0 1 3 6 9; do
  run "last0, PNG level $level" 2 --set 'assemble.writers=[last0]' \
      --set assemble.last0.slow_camera=primary --set assemble.last0.fast_camera=secondary \
      --set assemble.last0.png_compression=$level
done
run "last0, PNG level 1" 1 --set 'assemble.writers=[last0]' \
    --set assemble.last0.slow_camera=primary --set assemble.last0.fast_camera=secondary
rm -rf "$ws"
