#!/usr/bin/env bash
# Sharded execution on one machine: a stage as 1 worker (one shard, 1 thread) against 2 workers
# (two shards as two processes of 1 thread each, then --reduce), on the Bridge sample replicated
# to N episodes (default 2000).
#   tools/bench/bench_shards.sh [BUILD_DIR] [N]
# Prints episodes/s of the shards alone and including the reduce, for every stage of the Bridge
# recipe with validate (ingest, keyframes, validate, tokenize, assemble), and checks that each
# stage's manifest is byte-identical between the two.
# Scratch data: ${BENCH_DIR:-/tmp/lastcot-bench}.
set -euo pipefail
cd "$(dirname "$0")/../.."
BENCH_N=2000
# shellcheck source=tools/bench/bench_common.sh
source tools/bench/bench_common.sh "$@"
ws1="$WORK/ws_shards1_$N" ws2="$WORK/ws_shards2_$N"
R=(--recipe configs/bridge.yaml --input "$data" --set validate.gate.max_errors=0 -q -j 1)
now() { date +%s.%N; }
rate() { /usr/bin/python3 -c "print(f'{$N / ($2 - $1):,.0f}')"; }
rm -rf "$ws1" "$ws2"
echo "| stage | workers | episodes/s (shards) | episodes/s (with reduce) |"
echo "|---|---|---|---|"
for stage in ingest keyframes validate tokenize assemble; do
  args=()
  [ "$stage" = ingest ] && args=("${R[@]}") || args=(-q -j 1)
  t0=$(now); "$BIN/lastcot-$stage" -w "$ws1" "${args[@]}"; t1=$(now)
  echo "| $stage | 1 | $(rate "$t0" "$t1") | $(rate "$t0" "$t1") |"
  t0=$(now)
  "$BIN/lastcot-$stage" -w "$ws2" "${args[@]}" --shard-index 0 --num-shards 2 &
  "$BIN/lastcot-$stage" -w "$ws2" "${args[@]}" --shard-index 1 --num-shards 2
  wait
  t1=$(now)
  "$BIN/lastcot-$stage" -w "$ws2" "${args[@]}" --reduce --num-shards 2
  t2=$(now)
  echo "| $stage | 2 | $(rate "$t0" "$t1") | $(rate "$t0" "$t2") |"
  cmp "$ws1/$stage/manifest.json" "$ws2/$stage/manifest.json"  # the same bytes
done
rm -rf "$ws1" "$ws2"
