# Shared set-up of the Python developer tools (tools/peer-bench, tools/pytorch), sourced by their
# run.sh with the tool's folder as $here. Goes to the repository root and sets
#   data  the KITTI root: $SLCF_KITTI_ROOT, default ../shared/kitti-mini
#   slcf  the CLI: $SLCF_BIN, default target/release/slcf (must be built already)
#   py    the venv's python: $VENV (default $here/.venv) made with $PYTHON (default python3)
#         and the tool's pinned requirements.txt installed
root="$(cd "$here/../.." && pwd)"
cd "$root"
data="${SLCF_KITTI_ROOT:-../shared/kitti-mini}"
slcf="${SLCF_BIN:-target/release/slcf}"
venv="${VENV:-$here/.venv}"
if [ ! -x "$slcf" ]; then
    echo "$slcf not found: build it first (cargo build --release -p slcf-host --bin slcf)" >&2
    exit 1
fi
if [ ! -x "$venv/bin/python" ]; then
    "${PYTHON:-python3}" -m venv "$venv"
fi
"$venv/bin/pip" install -q --disable-pip-version-check -r "$here/requirements.txt"
py="$venv/bin/python"
