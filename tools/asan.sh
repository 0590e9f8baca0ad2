#!/usr/bin/env bash
# AddressSanitizer (nightly) over slcf-core's unit tests, native code: the optimized x86
# kernels this CPU has (AVX2; AVX-512 VNNI where present) against the scalar reference on
# random and tiny edge-case shapes (kernels/x86/tests.rs), the NEON algorithm through its
# lane emulation (kernels/neon.rs), and every other slcf-core test. Any heap, stack or global
# access out of bounds in the SIMD loads/stores (tiles, packed weights, row tails) aborts the
# run with a report. See tools/README.md.
#
#   tools/asan.sh [extra libtest args, e.g. a filter such as kernels::]
set -euo pipefail
cd "$(dirname "$0")/.."

TOOLCHAIN=${ASAN_TOOLCHAIN:-nightly}
TARGET=x86_64-unknown-linux-gnu
# -Zsanitizer=address instruments every crate built here (std stays the prebuilt one: its
# allocations are still checked, malloc being intercepted; the ABI-mismatch guard of
# sanitizer builds is lifted for that). --target keeps build scripts and proc macros
# uninstrumented; its own target dir keeps the normal builds untouched.
export RUSTFLAGS="-Zsanitizer=address -Cunsafe-allow-abi-mismatch=sanitizer -Cforce-frame-pointers=yes"
export RUSTDOCFLAGS="$RUSTFLAGS"
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-target/asan}
# detect_stack_use_after_return: also catches a view of a kernel's stack tile escaping.
export ASAN_OPTIONS=${ASAN_OPTIONS:-"detect_leaks=1:detect_stack_use_after_return=1:abort_on_error=1"}
# The SIMD convs keep ~200 KiB of tiles on the stack; ASan's redzones grow every frame.
export RUST_MIN_STACK=${RUST_MIN_STACK:-16777216}
t0=$SECONDS
nice -n 5 cargo "+$TOOLCHAIN" test -p slcf-core --lib --target "$TARGET" -- "$@" 2>&1 | tee /tmp/asan.$$.log
rc=${PIPESTATUS[0]}
echo
echo "ASan summary: $(grep '^test result:' /tmp/asan.$$.log | tail -1) [$((SECONDS - t0)) s, rc $rc]"
rm -f /tmp/asan.$$.log
exit "$rc"
