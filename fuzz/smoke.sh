#!/usr/bin/env bash
# Fuzz smoke test: builds every cargo-fuzz target and runs each for SECONDS (default 20) from
# the committed seed corpus; exits non-zero on any crash, panic, timeout or out-of-memory.
#
#   fuzz/smoke.sh [SECONDS]
#
# Self-installing: a nightly toolchain (minimal profile) and cargo-fuzz are installed when
# missing. New corpus entries go to a temporary directory, never into fuzz/corpus; crashers
# land in fuzz/artifacts/<target>/ (reproduce: cargo +nightly fuzz run <target> <file>).
# Targets run one after another (one CPU-heavy process at a time).
set -euo pipefail

SECS="${1:-20}"
case "$SECS" in '' | *[!0-9]*) echo "usage: $0 [SECONDS]" >&2; exit 2 ;; esac
cd "$(dirname "$0")"

if ! rustup run nightly rustc --version >/dev/null 2>&1; then
    rustup toolchain install nightly --profile minimal
fi
if ! cargo fuzz --version >/dev/null 2>&1; then
    cargo install cargo-fuzz --locked
fi

# Parsers of untrusted bytes: AddressSanitizer (cargo-fuzz's default).
ASAN_TARGETS=(model_file frame_decoder kitti_text kitti_binary)
# The engine: no sanitizer and no compare tracing, or one SLCF-T step takes seconds.
ENGINE_FLAGS=(-s none --no-trace-compares --target-dir target/nosan)

start=$(date +%s)
for t in "${ASAN_TARGETS[@]}"; do
    cargo +nightly fuzz build "$t"
done
cargo +nightly fuzz build "${ENGINE_FLAGS[@]}" engine_step
built=$(date +%s)

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
fail=0
summary=()
for t in "${ASAN_TARGETS[@]}" engine_step; do
    flags=()
    timeout=10
    if [ "$t" = engine_step ]; then
        flags=("${ENGINE_FLAGS[@]}")
        timeout=60
    fi
    mkdir -p "$work/$t" "artifacts/$t"
    log="$work/$t.log"
    echo "== $t: ${SECS}s"
    if cargo +nightly fuzz run "${flags[@]}" "$t" "$work/$t" "corpus/$t" -- \
        -max_total_time="$SECS" -timeout="$timeout" -rss_limit_mb=4096 \
        -print_final_stats=1 >"$log" 2>&1; then
        status=ok
    else
        status=FAILED
        fail=1
        tail -n 40 "$log" >&2
    fi
    runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
    last=$(grep -E '^#[0-9]+' "$log" | tail -n 1 | grep -oE 'cov: [0-9]+ ft: [0-9]+' || true)
    summary+=("$(printf '%-14s %-7s %10s execs  %s' "$t" "$status" "${runs:-?}" "$last")")
done
end=$(date +%s)

echo "== fuzz smoke: build $((built - start)) s, runs $((end - built)) s (${SECS} s per target)"
printf '%s\n' "${summary[@]}"
exit "$fail"
