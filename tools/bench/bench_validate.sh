#!/usr/bin/env bash
# Benchmark of lastcot-validate against ingest on the Bridge sample replicated to N episodes
# (default 2000: 20,000 steps, 40,000 JPEG frames, every frame decoded by the image checks).
#   tools/bench/bench_validate.sh [BUILD_DIR] [N]
# Prints steps/s and peak RSS of ingest and of validate on 1 and 2 threads, side by side.
# Scratch data: ${BENCH_DIR:-/tmp/lastcot-bench}.
set -euo pipefail
cd "$(dirname "$0")/../.."
BENCH_N=2000
# shellcheck source=tools/bench/bench_common.sh
source tools/bench/bench_common.sh "$@"
ws="$WORK/ws_validate_$N"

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
