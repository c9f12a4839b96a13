#!/usr/bin/env bash
# Build and install an interface package (default msg_defs/: coman_valve_msgs) into the venv prefix with CMake.
# Called by `make msgs` (also for msg_defs/tf2_msgs where no tf2_msgs is installed); prints a clear error (and
# the relevant log lines) on any failure. MSG_PKG: the package name; MSG_IMPORT: the modules the smoke test imports.
set -euo pipefail
: "${VENV:=.venv}" "${MSG_SRC:=msg_defs}" "${MSG_PKG:=coman_valve_msgs}" "${MSG_BUILD:=build/$MSG_PKG}"
: "${MSG_IMPORT:=coman_valve_msgs.msg, coman_valve_msgs.srv, coman_valve_msgs.action}"
VENV=$(cd "$VENV" && pwd)
: "${MSG_PREFIX:=$VENV}"
fail() { echo "ERROR: $MSG_PKG: $*" >&2; exit 1; }

for tool in cmake "${CC:-cc}" "${CXX:-c++}"; do
  command -v "$tool" >/dev/null 2>&1 || fail "'$tool' not found: building the interfaces needs CMake and a C/C++ compiler (Debian: apt-get install cmake build-essential)"
done
GENERATOR=()
command -v ninja >/dev/null 2>&1 && GENERATOR=(-G Ninja)
# A build dir configured with another generator cannot be reused.
if [ -f "$MSG_BUILD/CMakeCache.txt" ] && ! grep -q "CMAKE_GENERATOR:INTERNAL=${GENERATOR[1]:-Unix Makefiles}" "$MSG_BUILD/CMakeCache.txt"; then
  rm -rf "$MSG_BUILD"
fi
mkdir -p "$MSG_BUILD"
log="$MSG_BUILD/build.log"
: > "$log"
echo "building $MSG_PKG ($MSG_SRC) into $MSG_PREFIX (log: $log)"
export PATH="$VENV/bin:$PATH"
# ament_index look-ups (e.g. the available rosidl type supports) search AMENT_PREFIX_PATH.
export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
run() {
  if ! "$@" >>"$log" 2>&1; then
    echo "---- last lines of $log ----" >&2
    grep -E -B2 -A12 'Error|error:|ERROR' "$log" | tail -n 40 >&2 || tail -n 40 "$log" >&2
    fail "step failed: $* (full log: $log)"
  fi
}
run cmake -S "$MSG_SRC" -B "$MSG_BUILD" "${GENERATOR[@]}" \
  -DCMAKE_BUILD_TYPE=Release -DBUILD_TESTING=OFF \
  -DCMAKE_INSTALL_PREFIX="$MSG_PREFIX" -DCMAKE_PREFIX_PATH="$VENV" \
  -DPython3_EXECUTABLE="$VENV/bin/python" -DPython3_FIND_VIRTUALENV=ONLY
run cmake --build "$MSG_BUILD" --parallel "$(nproc 2>/dev/null || echo 2)"
run cmake --install "$MSG_BUILD"
# Smoke test: the generated Python types import in the venv.
PYTHONPATH="$MSG_PREFIX/lib/python$("$VENV/bin/python" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')/site-packages${PYTHONPATH:+:$PYTHONPATH}" \
  run "$VENV/bin/python" -c "import $MSG_IMPORT"
echo "$MSG_PKG installed into $MSG_PREFIX"
