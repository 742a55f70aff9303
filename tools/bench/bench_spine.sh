#!/usr/bin/env bash
# Benchmark of the spine (ingest and assemble) on the Bridge sample replicated to N episodes.
#   tools/bench/bench_spine.sh [BUILD_DIR] [N] [M]   (defaults: build, 10000, 4 x N)
# Prints, for 1 and 2 threads, steps/s and MB/s of ingest (input bytes) and of assemble (shard
# bytes written), and each stage's peak RSS; then the same at N/4 and M episodes (2 threads) to
# show that peak memory does not grow with the episode count. Scratch data goes to ${BENCH_DIR:-/tmp/lastcot-bench}.
set -euo pipefail
cd "$(dirname "$0")/../.."
BENCH_N=10000
# shellcheck source=tools/bench/bench_common.sh
source tools/bench/bench_common.sh "$@"
M=${3:-$((N * 4))}

run_one() {  # N THREADS
  local data ws log
  data=$(replicate "$1")
  ws="$WORK/ws_$1_t$2"
  rm -rf "$ws"
  log="$WORK/log_$1_t$2.txt"
  : > "$log"
  "$BIN/lastcot-ingest" --workspace "$ws" --recipe configs/bridge.yaml --input "$data" --threads "$2" 2>> "$log"
  "$BIN/lastcot-keyframes" --workspace "$ws" --threads "$2" 2>> "$log"
  "$BIN/lastcot-tokenize" --workspace "$ws" --threads "$2" 2>> "$log"
  "$BIN/lastcot-assemble" --workspace "$ws" --threads "$2" 2>> "$log"
  local steps in_bytes out_bytes
  steps=$(/usr/bin/python3 -c "import json;print(json.load(open('$ws/ingest/manifest.json'))['counts']['steps'])")
  in_bytes=$(du -sb "$data" | cut -f1)
  out_bytes=$(/usr/bin/python3 -c "import json;print(sum(s['bytes'] for s in json.load(open('$ws/assemble/manifest.json'))['shards']))")
  read -r isec imem <<< "$(field "$log" ingest)"
  read -r asec amem <<< "$(field "$log" assemble)"
  /usr/bin/python3 - "$1" "$2" "$steps" "$in_bytes" "$out_bytes" "$isec" "$imem" "$asec" "$amem" <<'PY'
import sys
n, t, steps, ib, ob, isec, imem, asec, amem = sys.argv[1:]
steps, ib, ob, isec, asec = int(steps), int(ib), int(ob), float(isec), float(asec)
print(f"| {n} | {t} | ingest | {steps / isec:,.0f} | {ib / isec / 1e6:,.1f} | {imem} |")
print(f"| {n} | {t} | assemble | {steps / asec:,.0f} | {ob / asec / 1e6:,.1f} | {amem} |")
PY
  rm -rf "$ws" "$data"
}

echo "| episodes | threads | stage | steps/s | MB/s | peak RSS MiB |"
echo "|---|---|---|---|---|---|"
run_one "$N" 1
run_one "$N" 2
run_one $((N / 4)) 2
run_one "$M" 2
