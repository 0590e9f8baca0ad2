#!/usr/bin/env bash
# Peer benchmark end to end (not part of CI): venv with pinned onnx/onnxruntime/openvino/numpy,
# dump of the shipped SLCF-S f32 weights and a real frame (tests/examples/peer_dump.rs), ONNX
# export, ORT-vs-slcf agreement check, int8 quantization, and the side-by-side timing.
#
#   tools/peer-bench/run.sh [bench.py options...]      e.g. --rounds 5 --iters 9
#
# Environment: SLCF_KITTI_ROOT (default ../shared/kitti-mini), SLCF_BIN (default
# target/release/slcf, which must already be built), VENV (default tools/peer-bench/.venv),
# PYTHON (default python3).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
# shellcheck source=../python-env.sh
. "$here/../python-env.sh"
out="$here/out"

cargo build --release -p slcf-tests --example peer_dump
target/release/examples/peer_dump "$out/dump" --data "$data" \
    --f32 models/slcf-s.f32.slcf --int8 models/slcf-s.int8.slcf
"$py" "$here/export_onnx.py" "$out/dump" "$out/onnx"
"$py" "$here/bench.py" --dump "$out/dump" --onnx "$out/onnx" --slcf "$slcf" --data "$data" "$@"
