#!/usr/bin/env bash
# Installs the real RTDE peer the tests talk to: the `ur-rtde` Python package (PyPI), into the
# virtual environment at $CELL_VENV (created if missing). Idempotent.
set -euo pipefail
UR_RTDE_VERSION="1.6.5"
VENV="${CELL_VENV:-$HOME/.cache/cell-venv}"
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
fi
installed="$("$VENV/bin/python" -m pip show ur-rtde 2>/dev/null | sed -n 's/^Version: //p' || true)"
if [ "$installed" != "$UR_RTDE_VERSION" ]; then
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "ur-rtde==$UR_RTDE_VERSION"
fi
"$VENV/bin/python" -c 'import rtde_receive, rtde_io, dashboard_client' 
echo "ur-rtde $UR_RTDE_VERSION ready in $VENV"
