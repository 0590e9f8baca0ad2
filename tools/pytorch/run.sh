#!/usr/bin/env bash
# The PyTorch network against the engine (not part of CI): venv with the pinned torch and
# safetensors, `slcf export` of the f32 model, the engine's dump of frames 0-1 of a sequence
# (tests/examples/torch_dump.rs), then check.py (logits rel L2 <= 1e-5, labels >= 99.99 %).
#
#   tools/pytorch/run.sh [MODEL.f32.slcf]          default models/slcf-s.f32.slcf
#
# Environment: SLCF_KITTI_ROOT (default ../shared/kitti-mini), SLCF_BIN (default
# target/release/slcf, which must already be built), VENV (default tools/pytorch/.venv),
# PYTHON (default python3), SEQ (default 09).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
# shellcheck source=../python-env.sh
. "$here/../python-env.sh"
model="${1:-models/slcf-s.f32.slcf}"
out="$here/out"
target="${CARGO_TARGET_DIR:-target}"
mkdir -p "$out"
"$slcf" export --format safetensors "$model" --out "$out/model.safetensors"
cargo build --release --workspace --features slcf-tests/train --example torch_dump
"$target/release/examples/torch_dump" "$out/dump.safetensors" --data "$data" --seq "${SEQ:-09}" \
    --model "$model"
cd "$here"
"$py" check.py "$out/model.safetensors" "$out/dump.safetensors" "$out/saved.safetensors"
# The deploy path: what PyTorch saved, imported back, is the model we started from.
config="$("$py" -c 'import sys; from safetensors import safe_open
print(safe_open(sys.argv[1], "pt").metadata()["config"])' "$out/saved.safetensors")"
cd "$root"
"$slcf" import --format safetensors --config "$config" "$out/saved.safetensors" \
    --out "$out/imported.f32.slcf"
cmp "$out/imported.f32.slcf" "$model"
echo "run.sh: saved by PyTorch, slcf import --config $config: identical to $model"
