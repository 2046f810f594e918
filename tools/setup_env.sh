#!/usr/bin/env bash
# make setup: create the venv, install the core and every plugin (editable), then the CPU
# Vulkan driver SAPIEN needs where no working Vulkan device exists (tools/setup_vulkan.sh).
set -euo pipefail
PY=${1:-python3}
VENV=${2:-.venv}
cd "$(dirname "$0")/.."

if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null
args=(-e ".[dev]")
for p in plugins/*/pyproject.toml; do
  [ -f "$p" ] && args+=(-e "$(dirname "$p")")
done
"$VENV/bin/python" -m pip install -q "${args[@]}"

# sapien pulls opencv-python beside opencv-python-headless; both write cv2/. Keep them equal.
pyver() { "$VENV/bin/python" -c "import importlib.metadata as m, sys
try: print(m.version(sys.argv[1]))
except m.PackageNotFoundError: pass" "$1"; }
full=$(pyver opencv-python)
head=$(pyver opencv-python-headless)
if [ -n "$full" ] && [ "$full" != "$head" ]; then
  "$VENV/bin/python" -m pip install -q --force-reinstall --no-deps "opencv-python-headless==$full"
fi
"$VENV/bin/python" -c "import cv2, numpy; print('cv2', cv2.__version__, 'numpy', numpy.__version__)"

if [ -f tools/setup_vulkan.sh ]; then
  bash tools/setup_vulkan.sh "$VENV"
fi
