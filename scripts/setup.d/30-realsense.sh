#!/usr/bin/env bash
# RealSense SDK stand-in for CI (see ../shared/robot/README.md, "RealSense without a camera"):
# the pyrealsense2 2.56.5 wheel exports librealsense's whole C API, so a pkg-config shim that
# points `-lrealsense2` at its module lets realsense-sys link against it. Then runs the
# `realsense` feature test (a .bag written through librealsense's software device, read back
# through realsense-rust and our fusion), which the default `cargo test --workspace` skips.
#
# Idempotent. Set CELL_SKIP_REALSENSE=1 to skip. On a cell PC with the real librealsense 2.56
# none of this is needed (see README "RealSense").
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ "${CELL_SKIP_REALSENSE:-0}" = 1 ]; then
  echo "realsense: skipped (CELL_SKIP_REALSENSE=1)"
  if [ -n "${CELL_SKIP_LOG:-}" ]; then
    echo "realsense .bag test: CELL_SKIP_REALSENSE=1" >>"$CELL_SKIP_LOG"
  fi
  exit 0
fi
VENV="${CELL_VENV:-$HOME/.cache/cell-venv}"
SHIM="${CELL_RS_SHIM:-$HOME/.cache/cell-rs-shim}"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/cell-target}"

# Without the stand-in SDK (no network, no root for apt) the feature test cannot run: say so
# loudly and skip it rather than fail the suite for an environment problem.
skip() {
  echo "realsense: WARNING: $1; the realsense feature test is SKIPPED" >&2
  # Counted in the test command's closing summary (scripts/test.sh).
  if [ -n "${CELL_SKIP_LOG:-}" ]; then
    echo "realsense .bag test (scripts/setup.d/30-realsense.sh): $1" >>"$CELL_SKIP_LOG"
  fi
  exit 0
}
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV" || skip "cannot create the venv $VENV"
fi
if ! "$VENV/bin/python" -c "import pyrealsense2" 2>/dev/null; then
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "pyrealsense2==2.56.5.9235" \
    || skip "cannot install pyrealsense2==2.56.5.9235"
fi

# The module needs libusb at run time; pkg-config finds the shim.
if ! { ldconfig -p | grep -q 'libusb-1.0.so.0'; } || ! command -v pkg-config >/dev/null; then
  SUDO=""
  if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
  { $SUDO apt-get update -qq && $SUDO apt-get install -y -qq libusb-1.0-0 pkg-config; } \
    || skip "cannot install libusb-1.0-0 and pkg-config"
fi
"$VENV/bin/python" -c "import pyrealsense2" 2>/dev/null || skip "pyrealsense2 does not import"

MODULE="$("$VENV/bin/python" - <<'PY'
import glob, os, pyrealsense2
d = os.path.dirname(pyrealsense2.__file__)
print(sorted(glob.glob(os.path.join(d, "pyrealsense2.cpython-*.so")))[0])
PY
)"
SONAME="$(readelf -d "$MODULE" | sed -n 's/.*Library soname: \[\(.*\)\].*/\1/p')"
LIBPYTHON="$("$VENV/bin/python" - <<'PY'
import os, sysconfig
lib = sysconfig.get_config_var("INSTSONAME") or "libpython3.11.so.1.0"
for d in (sysconfig.get_config_var("LIBDIR"), "/usr/lib/x86_64-linux-gnu", "/usr/local/lib"):
    if d and os.path.exists(os.path.join(d, lib)):
        print(os.path.join(d, lib)); break
else:
    print(lib)
PY
)"
mkdir -p "$SHIM"
ln -sf "$MODULE" "$SHIM/librealsense2.so"
if [ -n "$SONAME" ]; then ln -sf "$MODULE" "$SHIM/$SONAME"; fi
cat > "$SHIM/realsense2.pc" <<PC
prefix=$SHIM
libdir=$SHIM
includedir=$SHIM

Name: realsense2
Description: librealsense2 2.56.5 C API from the pyrealsense2 wheel (CI stand-in)
Version: 2.56.5
Libs: -L$SHIM -lrealsense2
Cflags:
PC
cat > "$SHIM/env.sh" <<ENV
export PKG_CONFIG_PATH="$SHIM\${PKG_CONFIG_PATH:+:\$PKG_CONFIG_PATH}"
export LD_LIBRARY_PATH="$SHIM\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
export CELL_RS_PRELOAD="$LIBPYTHON"
export CELL_PYTHON="$VENV/bin/python"
ENV
echo "realsense: shim in $SHIM (module $MODULE, soname ${SONAME:-none}, preload $LIBPYTHON)"

if [ "${CELL_RS_SETUP_ONLY:-0}" = 1 ]; then
  exit 0
fi

# The feature test: build first, then run with libpython preloaded (the module leaves its
# Python symbols unresolved).
# shellcheck disable=SC1091
. "$SHIM/env.sh"
cargo test -p cell --features realsense --test realsense_bag --no-run
# The test has been seen to hang inside librealsense on this stand-in (threads parked on a
# futex, no CPU, for minutes); bound it so CI cannot hang. A timeout is reported
# loudly and counted as a skipped check in the closing summary; a failed assertion still
# fails the run.
rc=0
LD_PRELOAD="$LIBPYTHON" timeout --kill-after=10 "${CELL_RS_TEST_TIMEOUT:-240}" \
  cargo test -p cell --features realsense --test realsense_bag || rc=$?
if [ "$rc" = 124 ] || [ "$rc" = 137 ]; then
  echo "WARNING: realsense .bag test timed out after ${CELL_RS_TEST_TIMEOUT:-240}s (librealsense playback hang); SKIPPED"
  if [ -n "${CELL_SKIP_LOG:-}" ]; then
    echo "realsense .bag test: timed out after ${CELL_RS_TEST_TIMEOUT:-240}s inside librealsense" >>"$CELL_SKIP_LOG"
  fi
  exit 0
fi
exit "$rc"
