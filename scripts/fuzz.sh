#!/usr/bin/env bash
# Runs every fuzz target (fuzz/fuzz_targets/*.rs) for SECONDS_PER_TARGET seconds, one after
# another, each from its committed seed corpus fuzz/corpus/<target>/seed-* (plus whatever earlier
# runs added there; those files are not committed).
#
#   scripts/fuzz.sh [SECONDS_PER_TARGET]      (default 600, as issue 8 asks)
#
# Environment: FUZZ_TARGETS (space-separated subset), FUZZ_TIMEOUT (seconds one input may take
# before it counts as a hang, default 10), FUZZ_TOOLCHAIN (default nightly).
# Needs a nightly toolchain (installed with rustup if missing) and cargo-fuzz (the pinned version
# is installed if missing). One process per target: the machine has two cores.
# Exits non-zero if any target finds a crash, a panic, a timeout or a leak; the input is kept
# in fuzz/artifacts/<target>/ and the log in fuzz/logs/<target>.log.
set -euo pipefail
cd "$(dirname "$0")/.."

SECONDS_PER_TARGET="${1:-600}"
TARGETS="${FUZZ_TARGETS:-scenario_parser model_loader dataset_loader qp_layer}"
TIMEOUT="${FUZZ_TIMEOUT:-10}"
TOOLCHAIN="${FUZZ_TOOLCHAIN:-nightly}"

if ! rustup run "$TOOLCHAIN" rustc --version >/dev/null 2>&1; then
    rustup toolchain install "$TOOLCHAIN" --profile minimal
fi
scripts/install-cargo-fuzz.sh

echo "== building the fuzz targets ($TOOLCHAIN, ASan, debug assertions)"
cargo "+$TOOLCHAIN" fuzz build

mkdir -p fuzz/logs
failed=()
summary=()
for target in $TARGETS; do
    # The shipped model (260 kB) is a seed of model_loader; everything else is small.
    case "$target" in
        model_loader) max_len=300000 ;;
        *) max_len=8192 ;;
    esac
    log="fuzz/logs/$target.log"
    echo "== $target: ${SECONDS_PER_TARGET}s, -timeout=$TIMEOUT, -max_len=$max_len (log: $log)"
    start=$(date +%s)
    status=0
    cargo "+$TOOLCHAIN" fuzz run "$target" "fuzz/corpus/$target" -- \
        -max_total_time="$SECONDS_PER_TARGET" -timeout="$TIMEOUT" -max_len="$max_len" \
        -rss_limit_mb=4096 -print_final_stats=1 >"$log" 2>&1 || status=$?
    elapsed=$(($(date +%s) - start))
    execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo "?")
    corpus=$(find "fuzz/corpus/$target" -type f | wc -l)
    if [ "$status" -ne 0 ]; then
        failed+=("$target")
        echo "!! $target FAILED (exit $status); last lines of $log:"
        tail -n 40 "$log"
    fi
    summary+=("$(printf '%-16s %6ss  %12s execs  corpus %6s  exit %s' \
        "$target" "$elapsed" "$execs" "$corpus" "$status")")
done

echo "== summary"
printf '%s\n' "${summary[@]}"
if [ "${#failed[@]}" -ne 0 ]; then
    echo "fuzzing found problems in: ${failed[*]} (inputs in fuzz/artifacts/)"
    exit 1
fi
echo "no crash, panic, hang or leak"
