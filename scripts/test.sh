#!/usr/bin/env bash
# The whole test suite: set-up steps, formatting, lints, and every test of every crate.
#
# Set-up steps live in scripts/setup.d/*.sh (run in name order, each idempotent): they install
# the real protocol peers the tests talk to (the ur-rtde and pyrealsense2 Python packages).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/cell-target}"
export CELL_VENV="${CELL_VENV:-$HOME/.cache/cell-venv}"
# Every check that could not run is written here and counted at the end; a test whose oracle
# (a Python peer, ../shared/datasets) is missing fails instead of skipping under this script.
export CELL_SKIP_LOG="${CELL_SKIP_LOG:-$CARGO_TARGET_DIR/cell-skipped-checks.txt}"
export CELL_REQUIRE_ORACLES=1
mkdir -p "$(dirname "$CELL_SKIP_LOG")"
: >"$CELL_SKIP_LOG"
summary() {
  local n
  n=$(wc -l <"$CELL_SKIP_LOG" | tr -d ' ')
  echo "== skipped checks: $n"
  sed 's/^/   - /' "$CELL_SKIP_LOG"
}
trap summary EXIT
for step in scripts/setup.d/*.sh; do
  [ -e "$step" ] || continue
  echo "== set-up: $step"
  bash "$step"
done
if [ -x "$CELL_VENV/bin/python" ]; then
  export CELL_PYTHON="$CELL_VENV/bin/python"
fi
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -- -D warnings
cargo test --workspace
