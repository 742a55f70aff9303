#!/usr/bin/env bash
# tools/ci/sanitize.sh [BUILD_DIR]: the whole test suite built with AddressSanitizer and
# UndefinedBehaviorSanitizer (-DLASTCOT_SANITIZE=ON, top-level CMakeLists.txt) in BUILD_DIR
# (default <repo>/build-asan), then ctest. Exit status: ctest's (0 when every test passed with no
# sanitizer report; any ASan error, leak or UB aborts the test that hit it).
# Same compiler (g++) and options as the README's test command (tools/setup.sh), except the build
# type (-O1 -g1: line numbers in the reports) and no benchmarks (they are not tests).
# Environment: SANITIZE_JOBS (build and ctest parallelism, default 2), SANITIZE_NO_BUILD=1 (use
# BUILD_DIR as it is), extra ctest arguments in CTEST_ARGS (e.g. CTEST_ARGS="-R tfrecord").
set -euo pipefail

REPO=$(cd "$(dirname "$0")/../.." && pwd)
BUILD_DIR=${1:-$REPO/build-asan}
JOBS=${SANITIZE_JOBS:-2}

if [[ "${SANITIZE_NO_BUILD:-0}" != 1 ]]; then
  # -O1 -g1: ASan's recommended optimisation, and line tables for the reports (function, file and
  # line) without full debug info, which would double the build time on 2 cores.
  cmake -S "$REPO" -B "$BUILD_DIR" -DCMAKE_BUILD_TYPE=Sanitize -DCMAKE_CXX_FLAGS_SANITIZE="-O1 -g1" \
    -DCMAKE_C_FLAGS_SANITIZE="-O1 -g1" -DLASTCOT_SANITIZE=ON -DLASTCOT_BUILD_BENCH=OFF >/dev/null
  cmake --build "$BUILD_DIR" -j"$JOBS"
fi

# Reports from third-party libraries only (each entry says why); never lastcot's own code.
export LSAN_OPTIONS=suppressions=$REPO/tools/ci/lsan.supp:print_suppressions=0
export UBSAN_OPTIONS=suppressions=$REPO/tools/ci/ubsan.supp:print_stacktrace=1:halt_on_error=1
export ASAN_OPTIONS=detect_leaks=1:halt_on_error=1:abort_on_error=0:print_stacktrace=1:strict_string_checks=1:detect_stack_use_after_return=1:check_initialization_order=1

# The crash test's kills land at random times within a time budget; under ASan every process
# starts and runs 3-5x slower, so it converts fewer episodes and gets more time for the kills
# (its minimum kill counts stay the same).
export LASTCOT_CRASH_EPISODES=${LASTCOT_CRASH_EPISODES:-200}
export LASTCOT_CRASH_BUDGET_S=${LASTCOT_CRASH_BUDGET_S:-150}
export LASTCOT_CRASH_SHARD_BUDGET_S=${LASTCOT_CRASH_SHARD_BUDGET_S:-200}

# Tests that cannot run under the sanitizers (each with its reason):
EXCLUDE=(
  # Asserts bounds on peak RSS from 10,000 to 100,000 episodes: under ASan the RSS is the
  # allocator's quarantine and shadow memory, not lastcot's, and the 2-minute run takes ~3x.
  '^python_scale$'
  # Budgeted, not dropped: the RLBench registration (~45 s each in Release: the anchor camera and
  # the no-prior front camera search 31 starts each) takes ~8 min per test under ASan; the same
  # code runs under ASan in calibrate_panda_test and calibrate_register_test.
  '^calibrate_rlbench_test[.]'
  # Budgeted, not dropped: the calibrate stage end to end (~105 s in Release, past its 600 s
  # timeout under ASan: five lastcot-run runs); under ASan the stage runs end to end in
  # readme_commands (configs/rlbench-calibrate.yaml) and its parts in the calibrate_* tests.
  '^python_calibrate$'
  # Budgeted: the time offset on the Panda (3 lags x 24 frames re-posed each round; 16 s in
  # Release, 250 s under ASan); the same solve runs under ASan in calibrate_register_test's
  # SolvesTimeOffset and the stage's wiring in this test's Release run.
  '^calibrate_panda_test[.]CalibratePanda[.]RecoversTimeOffset$'
  # Budgeted: the D435 noise bound (640 x 480, 6 frames: 10 s in Release, 82 s under ASan); the
  # same registration code runs under ASan on 320 x 240 in RecoversPerturbedPriorExactlyWithout-
  # Noise and WristCameraExactWithoutNoise, the bound itself in this test's Release run.
  '^calibrate_panda_test[.]CalibratePanda[.]D435NoiseAndOutliersWithinStatedBound$'
)
exclude_re=$(IFS='|'; echo "${EXCLUDE[*]:-}")

start=$(date +%s)
status=0
# shellcheck disable=SC2086
ctest --test-dir "$BUILD_DIR" --output-on-failure -j"$JOBS" ${exclude_re:+-E "$exclude_re"} \
  ${CTEST_ARGS:-} || status=$?
echo "sanitize.sh: ctest took $(( $(date +%s) - start )) s (exit $status)"
exit "$status"
