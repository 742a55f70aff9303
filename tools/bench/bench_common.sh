# Sourced by the bench scripts after `cd` to the repository root, with their arguments:
#   BENCH_N=2000; source tools/bench/bench_common.sh "$@"      # [BUILD_DIR] [N]
# Sets BUILD (default build), N (default BENCH_N), WORK (${BENCH_DIR:-/tmp/lastcot-bench}),
# BIN ($BUILD/tools) and data (replicate N), and defines:
#   replicate K   the Bridge sample replicated to K episodes in 16 RLDS shards under $WORK (made
#                 once, reused by every benchmark); prints its folder
#   field LOG STAGE   "seconds peak_MiB" from the stage's "done: ... in Xs ... peak RSS Y MiB" line
BUILD=${1:-build}
N=${2:-$BENCH_N}
WORK=${BENCH_DIR:-/tmp/lastcot-bench}
BIN=$BUILD/tools
mkdir -p "$WORK"

replicate() {
  local dir="$WORK/bridge_x$1/1.0.0"
  [ -f "$dir/features.json" ] || /usr/bin/python3 tools/bench/replicate_rlds.py \
      tests/data/bridge_debug/1.0.0 "$dir" "$1" 16 >&2
  echo "$dir"
}

field() {
  sed -n "s/.*$2: done: .* in \([0-9.]*\)s .*peak RSS \([0-9.]*\) MiB.*/\1 \2/p" "$1" | tail -1
}

data=$(replicate "$N")
