#!/usr/bin/env bash
# Idempotent workspace setup: venv with pinned ROS 2 Jazzy wheels -> CMake export fix -> colcon build.
#
# Each step leaves a stamp only when it succeeded; a failed step removes its stamp (and the stamps
# of the steps after it), says which step failed and why, and exits non-zero, so no later step and
# no later run trusts a half-built tree. A second run with nothing changed only compares stamps.
set -euo pipefail

top=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$top"
VENV="$top/.venv"
PY_SYS=${PYTHON:-python3.11}
UV_VERSION=0.13.8          # the installer of the pinned wheels (step 2)
STAMP_VENV="$VENV/.dsdm-requirements.sha256"
STAMP_FIX="$VENV/.dsdm-cmake-fixed"
STAMP_BUILD="$top/install/.dsdm-build.sha256"
LOG_DIR="$top/log/setup"
mkdir -p "$LOG_DIR"
# One setup at a time per checkout (parallel make targets, several shells).
exec 9>"$LOG_DIR/.lock"
flock 9

say() { printf '[setup] %s\n' "$*"; }
trap 'printf "[setup] FAILED at line %s: %s\n" "$LINENO" "$BASH_COMMAND" >&2' ERR
fail() {
  local step=$1 log=$2
  printf '[setup] FAILED step "%s".\n' "$step" >&2
  if [ -n "$log" ] && [ -f "$log" ]; then
    printf '[setup] last lines of %s:\n' "$log" >&2
    tail -n 25 "$log" | sed 's/^/    /' >&2
  fi
  exit 1
}

sha_of() { sha256sum "$@" | sha256sum | cut -d' ' -f1; }

# ---- step 1: interpreter ------------------------------------------------------------------
command -v "$PY_SYS" >/dev/null 2>&1 || {
  printf '[setup] FAILED step "python": %s not found. Install Python 3.11 (e.g. apt install python3.11 python3.11-venv python3.11-dev) or set PYTHON=/path/to/python3.11.\n' "$PY_SYS" >&2
  exit 1
}
ver=$("$PY_SYS" -c 'import sys; print("%d.%d" % sys.version_info[:2])')
[ "$ver" = "3.11" ] || { printf '[setup] FAILED step "python": the ROS 2 Jazzy wheels need Python 3.11, %s is %s.\n' "$PY_SYS" "$ver" >&2; exit 1; }

# ---- step 2: venv with pinned wheels -----------------------------------------------------
req_sha=$(sha_of requirements.txt)
if [ ! -f "$STAMP_VENV" ] || [ "$(cat "$STAMP_VENV")" != "$req_sha" ] || [ ! -x "$VENV/bin/python" ]; then
  rm -f "$STAMP_VENV" "$STAMP_FIX" "$STAMP_BUILD"
  log="$LOG_DIR/pip.log"
  if [ ! -x "$VENV/bin/python" ]; then
    say "creating $VENV"
    "$PY_SYS" -m venv "$VENV" >"$log" 2>&1 || fail "venv (python -m venv)" "$log"
  fi
  # uv (pinned, from PyPI like the rest) installs the same pinned set ~5x faster than pip
  # (parallel downloads; 15 s against 78 s here); the bytecode is compiled as pip would, or
  # every process of the tests would compile rclpy and numpy again. pip when uv cannot run.
  say "installing pinned requirements into .venv (log: $log)"
  if "$VENV/bin/python" -m pip install --disable-pip-version-check -q "uv==$UV_VERSION" >>"$log" 2>&1 \
      && "$VENV/bin/uv" pip install --python "$VENV/bin/python" --compile-bytecode -q \
           -r requirements.txt >>"$log" 2>&1; then
    :
  else
    say "uv could not install them (log: $log); installing with pip instead"
    "$VENV/bin/python" -m pip install --disable-pip-version-check -q -r requirements.txt >>"$log" 2>&1 \
      || fail "pip install -r requirements.txt" "$log"
  fi
  "$VENV/bin/python" -c 'import rclpy, numpy, mcap, yaml, colcon_core' >>"$log" 2>&1 \
    || fail "import check of the installed wheels" "$log"
  echo "$req_sha" >"$STAMP_VENV"
fi
# colcon must not crawl the venv's share/ (it holds a package.xml for every ROS wheel).
touch "$VENV/COLCON_IGNORE"

# ---- step 3: fix the wheels' CMake exports ------------------------------------------------
if [ ! -f "$STAMP_FIX" ]; then
  rm -f "$STAMP_BUILD"
  log="$LOG_DIR/cmake-fix.log"
  say "pointing the wheels' CMake exports at this venv's Python and numpy include dirs"
  "$VENV/bin/python" "$top/.setup/fix_cmake_exports.py" "$VENV" >"$log" 2>&1 || fail "fix CMake exports" "$log"
  touch "$STAMP_FIX"
fi

# ---- step 4: colcon build -----------------------------------------------------------------
src_sha=$(find dsdm_msgs dsdm_driver dsdm_sim_node config -type f \
             -not -path '*/__pycache__/*' -not -path '*.egg-info/*' -print0 \
           | LC_ALL=C sort -z | xargs -0 sha256sum | sha256sum | cut -d' ' -f1)
if [ ! -f "$STAMP_BUILD" ] || [ "$(cat "$STAMP_BUILD")" != "$src_sha" ]; then
  rm -f "$STAMP_BUILD"
  log="$LOG_DIR/colcon.log"
  say "colcon build (log: $log)"
  (
    export AMENT_PREFIX_PATH="$VENV" CMAKE_PREFIX_PATH="$VENV" PATH="$VENV/bin:$PATH"
    export PYTHONWARNINGS=ignore::DeprecationWarning,ignore::UserWarning
    unset COLCON_PREFIX_PATH
    "$VENV/bin/colcon" --log-base "$top/log/colcon" build \
      --base-paths dsdm_msgs dsdm_driver dsdm_sim_node \
      --build-base "$top/build" --install-base "$top/install" --symlink-install \
      --cmake-args -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF \
      --event-handlers console_direct-
  ) >"$log" 2>&1 || fail "colcon build" "$log"
  for exe in install/dsdm_driver/lib/dsdm_driver/node install/dsdm_sim_node/lib/dsdm_sim_node/node; do
    [ -x "$exe" ] || { printf 'missing %s after colcon build\n' "$exe" >>"$log"; fail "colcon build (executables)" "$log"; }
  done
  echo "$src_sha" >"$STAMP_BUILD"
  say "built: $(ls install | grep -v -e '\.' -e '^COLCON_IGNORE$' | tr '\n' ' ')"
fi
# ---- step 5: bytecode of our packages and the test tools --------------------------------------
# With PYTHONDONTWRITEBYTECODE set (as on these machines) Python never caches what it compiles,
# so every node and tool process would compile our ~15,000 lines again (0.2 s of each start; the
# suite starts hundreds). compileall writes the caches once; a stale one (an edited file) is
# recompiled in memory by Python as usual. Cheap when nothing changed.
"$VENV/bin/python" -m compileall -q -j 0 dsdm_driver/dsdm_driver dsdm_sim_node/dsdm_sim_node \
  test/tools test/bench >"$LOG_DIR/compileall.log" 2>&1 || fail "compileall" "$LOG_DIR/compileall.log"
say "ready"
