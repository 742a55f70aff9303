#!/usr/bin/env bash
# Benchmark of lastcot-validate against ingest on the Bridge sample replicated to N episodes
# (default 2000: 20,000 steps, 40,000 JPEG frames, every frame decoded by the image checks).
#   tools/bench/bench_validate.sh [BUILD_DIR] [N]
# Prints steps/s and peak RSS of ingest and of validate on 1 and 2 threads, side by side.
# Scratch data: ${BENCH_DIR:-/tmp/lastcot-bench}.
set -euo pipefail
cd "$(dirname "$0")/../.."
BUILD=${1:-build}
N=${2:-2000}
WORK=${BENCH_DIR:-/tmp/lastcot-bench}
BIN=$BUILD/tools
mkdir -p "$WORK"
data="$WORK/bridge_x$N/1.0.0"
[ -f "$data/features.json" ] || /usr/bin/python3 tools/bench/replicate_rlds.py \
    tests/data/bridge_debug/1.0.0 "$data" "$N" 16 >&2
ws="$WORK/ws_validate_$N"

field() {  # LOG STAGE -> "secs peak_mib"
  sed -n "s/.*$2: done: .* in \([0-9.]*\)s .*peak RSS \([0-9.]*\) MiB.*/\1 \2/p" "$1" | tail -1
}
echo "| stage | threads | steps/s | peak RSS MiB |"
echo "|---|---|---|---|"
for threads in 1 2; do
  rm -rf "$ws"
  log="$WORK/log_validate.txt"
  "$BIN/lastcot-ingest" --workspace "$ws" --recipe configs/bridge.yaml --input "$data" --threads "$threads" 2> "$log"
  "$BIN/lastcot-keyframes" --workspace "$ws" --threads "$threads" 2>> "$log"
  "$BIN/lastcot-validate" --workspace "$ws" --threads "$threads" 2>> "$log"
  steps=$(/usr/bin/python3 -c "import json;print(json.load(open('$ws/ingest/manifest.json'))['counts']['steps'])")
  for stage in ingest validate; do
    read -r secs peak <<< "$(field "$log" "$stage")"
    /usr/bin/python3 -c "print(f'| $stage | $threads | {$steps / $secs:,.0f} | $peak |')"
  done
done
rm -rf "$ws"
