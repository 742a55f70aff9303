#!/bin/bash
#SBATCH --job-name=lastcot-stage
#SBATCH --nodes=1
#SBATCH --ntasks=1
# Runs ONE lastcot stage executable on a workspace, as a Slurm batch job (tools/slurm/README.md).
#
#   sbatch [SBATCH OPTIONS] stage.sbatch TOOLS_DIR STAGE WORKSPACE [STAGE ARGS...]
#   sbatch --export=ALL,LASTCOT_TOOLS_DIR=build/tools,LASTCOT_STAGE=keyframes,\
#          LASTCOT_WORKSPACE=ws,LASTCOT_ARGS="--reduce --num-shards 4" stage.sbatch
#
# runs TOOLS_DIR/lastcot-STAGE --workspace WORKSPACE STAGE ARGS... (the second form splits
# LASTCOT_ARGS on blanks). Any stage submitted with --array=0-(N-1) takes its shard from
# SLURM_ARRAY_TASK_ID/_MIN/_COUNT (every stage runs sharded); its reduce job gets
# "--reduce --num-shards N".
#
# Exit status (so that --dependency=afterok chains stop where they must):
#   0  the stage converted everything
#   0  the stage exited 1: it ran to the end but some episodes failed (listed in the stage's
#      manifest.json and failed.jsonl). Like the local lastcot-run, which runs the later stages
#      over the episodes that converted, this does NOT block the next stage. With
#      LASTCOT_FAILED_EPISODES=block in the job's environment it exits 1 instead and the chain
#      stops there.
#   2  the stage could not run (bad options, missing input or upstream output, unknown stage)
#   3  lastcot-validate's quality gate failed: always blocks the later stages
#   other: whatever the stage returned (a crash: 128 + signal)
set -u

if [ $# -ge 3 ]; then
  tools=$1 stage=$2 workspace=$3
  shift 3
else
  tools=${LASTCOT_TOOLS_DIR:-} stage=${LASTCOT_STAGE:-} workspace=${LASTCOT_WORKSPACE:-}
  # shellcheck disable=SC2086  # LASTCOT_ARGS is a blank-separated list on purpose
  set -- ${LASTCOT_ARGS:-}
fi
if [ -z "$tools" ] || [ -z "$stage" ] || [ -z "$workspace" ]; then
  echo "stage.sbatch: usage: sbatch stage.sbatch TOOLS_DIR STAGE WORKSPACE [ARGS...]" \
       "(or LASTCOT_TOOLS_DIR, LASTCOT_STAGE, LASTCOT_WORKSPACE, LASTCOT_ARGS)" >&2
  exit 2
fi
case $stage in
  *[!a-z0-9_]*) echo "stage.sbatch: bad stage name '$stage'" >&2; exit 2 ;;
esac
exe=$tools/lastcot-$stage
if [ ! -x "$exe" ]; then
  echo "stage.sbatch: $exe is not an executable (TOOLS_DIR is the build's tools/ folder)" >&2
  exit 2
fi

echo "stage.sbatch: lastcot-$stage on $(hostname), job ${SLURM_JOB_ID:-?}" \
     "array task ${SLURM_ARRAY_TASK_ID:-none} of ${SLURM_ARRAY_TASK_COUNT:-1}: $exe" \
     "--workspace $workspace $*" >&2
"$exe" --workspace "$workspace" "$@"
rc=$?
echo "stage.sbatch: lastcot-$stage exited $rc" >&2

if [ "$rc" -eq 1 ]; then
  if [ "${LASTCOT_FAILED_EPISODES:-continue}" = block ]; then
    echo "stage.sbatch: some episodes failed; LASTCOT_FAILED_EPISODES=block stops the chain" >&2
    exit 1
  fi
  echo "stage.sbatch: some episodes failed (see $workspace/$stage/manifest.json); the next" \
       "stage runs on the others, as lastcot-run does locally (LASTCOT_FAILED_EPISODES=block" \
       "stops the chain instead)" >&2
  exit 0
fi
exit "$rc"
