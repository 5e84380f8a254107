#!/usr/bin/env bash
# onnxruntime in the test venv: the PUN ONNX export is cross-checked against it
# (planner/tests/pun_onnxruntime.rs, which reads CELL_PYTHON).
set -euo pipefail
VENV="${CELL_VENV:-$HOME/.cache/cell-venv}"
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
fi
if "$VENV/bin/python" -c "import onnxruntime, numpy" 2>/dev/null; then
  exit 0
fi
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "onnxruntime==1.31.1" numpy
