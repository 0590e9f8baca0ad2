#!/usr/bin/env bash
# Miri (nightly) over slcf-core's unit tests: the scalar kernels (reference_f32/i8, direct,
# requant, upsample), model parsing, plan, arena carving, geometry, gdp, depth_prior, metrics,
# and the x86 SIMD kernels whose intrinsics Miri implements. See tools/README.md.
#
#   tools/miri.sh            # both passes below
#   tools/miri.sh scalar     # pass 1 only (extra args go to libtest: scalar -- kernels::)
#   tools/miri.sh avx2       # pass 2 only
#   tools/miri.sh vnni       # probe: AVX-512 VNNI kernels under Miri (not in the default run)
#
# Tests too slow to interpret at full size run a smaller sample under `cfg(miri)`, or are
# `#[cfg_attr(miri, ignore)]` with the reason beside them; libtest's summary counts both.
set -euo pipefail
cd "$(dirname "$0")/.."

TOOLCHAIN=${MIRI_TOOLCHAIN:-nightly}
if ! cargo "+$TOOLCHAIN" miri --version >/dev/null 2>&1; then
    rustup component add --toolchain "$TOOLCHAIN" miri rust-src
fi

# MIRIFLAGS (on top of Miri's defaults: Stacked Borrows aliasing checks, validity checks of
# every typed value, uninitialized-memory, bounds, use-after-free and alignment checks, data
# races, isolation from the host):
#   -Zmiri-strict-provenance  no integer-to-pointer casts: every pointer the SIMD kernels or
#                             bytemuck form must be derived from a live allocation.
# Not used: -Zmiri-symbolic-alignment-check. plan::align_arena aligns a byte buffer by its
# address (legal Rust, and what the engine's arena relies on); the symbolic check would reject
# every typed view of such a buffer. Alignment is still checked against the real address.
# Isolation stays on: the tests that read /work/shared data are ignored under Miri.
export MIRIFLAGS=${MIRIFLAGS:-"-Zmiri-strict-provenance"}
# libm's x86 sqrt is inline assembly, which Miri cannot run: its portable (equally correctly
# rounded) implementation instead. This feature is set only here; builds are unchanged.
FEATURES=(--features libm/force-soft-floats)
PASS=${1:-all}
shift || true
[[ ${1:-} == -- ]] && shift
EXTRA=("$@")
LOG=$(mktemp)
trap 'rm -f "$LOG"' EXIT
SUMMARY=()

run() { # name, extra env..., -- cargo args
    local name=$1
    shift
    local t0=$SECONDS
    echo "== miri $name: $*" >&2
    if ! env "$@" 2>&1 | tee "$LOG"; then
        echo "miri $name FAILED" >&2
        exit 1
    fi
    local res
    res=$(grep '^test result:' "$LOG" | tail -1)
    SUMMARY+=("$name: ${res#test result: } [$((SECONDS - t0)) s]")
}

if [[ $PASS == all || $PASS == scalar ]]; then
    # Pass 1: every slcf-core unit test, default target features (no AVX2: the x86 tests
    # then check the reference and the NEON lane emulation only; detection reads the
    # compile-time features under Miri, see kernels/x86/detect.rs).
    run scalar nice -n 5 cargo "+$TOOLCHAIN" miri test -p slcf-core --lib "${FEATURES[@]}" \
        -- "${EXTRA[@]}"
fi
if [[ $PASS == all || $PASS == avx2 ]]; then
    # Pass 2: the AVX2 kernels, interpreted (Miri implements the AVX2 intrinsics they use).
    # Own target dir: RUSTFLAGS change every crate's build.
    run avx2 CARGO_TARGET_DIR=target/miri-avx2 RUSTFLAGS="-C target-feature=+avx2" \
        nice -n 5 cargo "+$TOOLCHAIN" miri test -p slcf-core --lib "${FEATURES[@]}" -- kernels::x86:: kernels::tests::
fi
if [[ $PASS == vnni ]]; then
    run vnni CARGO_TARGET_DIR=target/miri-vnni \
        RUSTFLAGS="-C target-feature=+avx2,+avx512f,+avx512bw,+avx512vl,+avx512vnni" \
        nice -n 5 cargo "+$TOOLCHAIN" miri test -p slcf-core --lib "${FEATURES[@]}" -- kernels::x86::
fi
echo
echo "Miri summary (MIRIFLAGS=$MIRIFLAGS):"
printf '  %s\n' "${SUMMARY[@]}"
