#!/usr/bin/env bash
# Firmware CI: installs what the emulator tests need on a fresh machine, builds both firmware
# ELFs and the A53 kernel check `kernels-a53`, and runs the firmware tests (host simulator,
# memory budgets, QEMU A53 + M7, the NEON kernels against the reference on the A53).
#
#   firmware-sim/ci.sh                         # install (when missing), build, test
#   firmware-sim/ci.sh --no-install            # build, test
#   firmware-sim/ci.sh --no-install --no-test  # build only (when the workspace test run
#                                              # already ran tests/firmware_*.rs, elf_budget.rs,
#                                              # kernels_a53.rs)
#
# Installs, each only when missing: Debian's qemu-system-arm (qemu-system-arm and
# qemu-system-aarch64), the rustup targets aarch64-unknown-none and thumbv7em-none-eabihf, and
# defmt-print pinned to DEFMT_PRINT_VERSION (decodes the firmware's defmt log).
# Runs with CI=true by default, so a missing emulator or dataset fails instead of skipping.
set -euo pipefail

DEFMT_PRINT_VERSION=1.2.0
TARGETS=(aarch64-unknown-none thumbv7em-none-eabihf)

cd "$(dirname "$0")/.."
export CI="${CI:-true}"
INSTALL=1
TEST=1
for a in "$@"; do
  case "$a" in
    --no-install) INSTALL=0 ;;
    --no-test) TEST=0 ;;
    *) echo "usage: $0 [--no-install] [--no-test]" >&2; exit 2 ;;
  esac
done

log() { printf '\n== %s\n' "$*"; }

if [[ $INSTALL == 1 ]]; then
  if ! command -v qemu-system-aarch64 >/dev/null || ! command -v qemu-system-arm >/dev/null; then
    log "installing qemu-system-arm"
    SUDO=""
    if [[ "$(id -u)" != 0 ]]; then SUDO=sudo; fi
    $SUDO apt-get update
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y --no-install-recommends qemu-system-arm
  fi
  installed="$(rustup target list --installed)"
  for t in "${TARGETS[@]}"; do
    if ! grep -qx "$t" <<<"$installed"; then
      log "rustup target add $t"
      rustup target add "$t"
    fi
  done
  if ! defmt-print --version 2>/dev/null | grep -q "$DEFMT_PRINT_VERSION"; then
    log "cargo install defmt-print $DEFMT_PRINT_VERSION"
    cargo install defmt-print --locked --version "$DEFMT_PRINT_VERSION"
  fi
fi
export PATH="$HOME/.cargo/bin:$PATH"

log "tool versions"
qemu-system-aarch64 --version | head -1
qemu-system-arm --version | head -1
defmt-print --version || echo "defmt-print missing (logs will not be decoded)"

log "building the firmware ELFs"
# Unaligned loads allowed (the firmware enables the MMU with Normal RAM before any Rust code;
# see Target::build_args in host/src/fw/qemu.rs): the same build as `slcf fw-run --build`.
# kernels-a53: the NEON kernels against the reference on random shapes (tests/kernels_a53.rs).
cargo build -p slcf-firmware --bin fw-a53 --bin kernels-a53 --features a53 --target aarch64-unknown-none --release \
  --config 'target.aarch64-unknown-none.rustflags=["-C","target-feature=-strict-align"]'
cargo build -p slcf-firmware --bin fw-m7 --features m7 --target thumbv7em-none-eabihf --release

if [[ $TEST == 0 ]]; then
  exit 0
fi

log "firmware unit tests (host simulator build)"
cargo test -p slcf-firmware --features std

log "host simulator, memory budgets, QEMU Cortex-A53 / Cortex-M7, NEON kernels on the A53"
# One test at a time: the emulator runs are CPU-bound. --nocapture shows the instruction counts.
cargo test -p slcf-tests --test firmware_sim --test elf_budget --test firmware_qemu --test kernels_a53 \
  -- --test-threads=1 --nocapture
