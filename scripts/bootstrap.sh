#!/usr/bin/env bash
# One idempotent setup: Debian packages, .venv with pinned requirements, ct_interfaces built and
# installed into the venv, the Python packages installed editable. A second run with nothing
# changed only checks stamps and takes seconds.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
VENV=$ROOT/.venv
PYTHON=${CT_PYTHON:-python3.11}
PIP_VERSION=26.3
say() { printf '[bootstrap] %s\n' "$*"; }

# --- Debian packages: libusb for open3d and pyrealsense2; cmake and g++ to build ct_interfaces;
#     Mesa's EGL (libegl1 + libegl-mesa0 + the DRI drivers) for MuJoCo's headless renderer (ct_robot).
missing=()
# The library list read once: `ldconfig -p | grep -q` under pipefail fails whenever grep exits before
# ldconfig has written everything (SIGPIPE), which reported installed libraries as missing.
libs=$(ldconfig -p 2>/dev/null || true)
grep -q 'libusb-1.0.so.0' <<<"$libs" || missing+=(libusb-1.0-0)
command -v cmake >/dev/null || missing+=(cmake)
command -v g++ >/dev/null || missing+=(g++)
grep -q 'libEGL.so.1 ' <<<"$libs" || missing+=(libegl1)
grep -q 'libEGL_mesa.so.0' <<<"$libs" || missing+=(libegl-mesa0 libgl1-mesa-dri)
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    say "installing Debian packages: ${missing[*]}"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  else
    echo "Missing system packages: ${missing[*]}. Install them with:" >&2
    echo "  sudo apt-get install -y ${missing[*]}" >&2
    exit 1
  fi
fi

if ! command -v "$PYTHON" >/dev/null; then
  echo "Needs CPython 3.11 ($PYTHON not found): the ROS 2 wheels are built for cp311. Set CT_PYTHON to one." >&2
  exit 1
fi

stamp_of() { cat "$@" | sha256sum | cut -c1-16; }
mkdir -p build/venv
# Run a step with its output in a log; show the log's tail only if it fails.
logged() {
  local log=$1; shift
  if ! "$@" >"$log" 2>&1; then
    grep -v "^WARNING: Location" "$log" | tail -n 30 >&2
    echo "[bootstrap] failed: $*; full log: $log" >&2
    exit 1
  fi
}

# --- The venv and the pinned requirements.
if [ ! -x "$VENV/bin/python" ]; then
  say "creating $VENV"
  "$PYTHON" -m venv "$VENV"
fi
req_stamp=$( (cat requirements.txt; echo "pip==$PIP_VERSION") | sha256sum | cut -c1-16)
if [ "$(cat "$VENV/.ct-requirements" 2>/dev/null)" != "$req_stamp" ]; then
  say "installing requirements.txt (a minute or two the first time)"
  # pip first, pinned: the bundled pip 23 installs these setup.py packages with the legacy
  # `setup.py develop`, which honours setup.cfg's ROS script_dir and hides the console scripts.
  logged build/venv/pip.log "$VENV/bin/python" -m pip install "pip==$PIP_VERSION"
  logged build/venv/requirements.log "$VENV/bin/python" -m pip install -r requirements.txt
  echo "$req_stamp" > "$VENV/.ct-requirements"
fi

# --- ct_interfaces: rosidl build installed into the venv prefix, so it imports with no extra env.
if_stamp=$(find src/ct_interfaces -type f | sort | xargs cat | sha256sum | cut -c1-16)
if [ "$(cat "$VENV/.ct-interfaces" 2>/dev/null)" != "$if_stamp" ]; then
  say "building ct_interfaces (about 30 s)"
  build=$ROOT/build/venv/ct_interfaces
  rm -rf "$build"
  log=$ROOT/build/venv/ct_interfaces.log
  mkdir -p "$build"
  if ! (AMENT_PREFIX_PATH=$VENV cmake -S src/ct_interfaces -B "$build" -DCMAKE_PREFIX_PATH="$VENV" \
          -DCMAKE_INSTALL_PREFIX="$VENV" -DBUILD_TESTING=OFF -DPython3_EXECUTABLE="$VENV/bin/python" \
        && cmake --build "$build" -j2 && cmake --install "$build") >"$log" 2>&1; then
    tail -n 30 "$log" >&2
    echo "ct_interfaces failed to build; full log: $log" >&2
    exit 1
  fi
  echo "$if_stamp" > "$VENV/.ct-interfaces"
fi

# --- The Python packages, editable, so the tree is what runs.
pkgs=(src/ct_ros src/ct_mesh src/ct_capture src/ct_reconstruct src/ct_interpolate src/ct_robot src/ct_dataset src/ct_eval launch)
py_stamp=$( (echo "pip==$PIP_VERSION"; cat $(for p in "${pkgs[@]}"; do ls "$p"/setup.py "$p"/setup.cfg "$p"/package.xml; done)) | sha256sum | cut -c1-16)
if [ "$(cat "$VENV/.ct-packages" 2>/dev/null)" != "$py_stamp" ]; then
  say "installing the suite's Python packages (editable)"
  args=()
  for p in "${pkgs[@]}"; do args+=(-e "$p"); done
  logged build/venv/packages.log "$VENV/bin/python" -m pip install --no-deps --no-build-isolation "${args[@]}"
  echo "$py_stamp" > "$VENV/.ct-packages"
fi
say "ready: $VENV"
