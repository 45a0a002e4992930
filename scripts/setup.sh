#!/usr/bin/env bash
# Install everything DockAnywhere needs on a fresh Debian machine (system
# packages included) into .venv, then run the main job on the bundled sample.
set -euo pipefail
cd "$(dirname "$0")/.."
SHARED="${DOCKANYWHERE_SHARED:-$(cd .. && pwd)/shared}"

if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then
  # open3d links against libusb
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq && $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi
[ -x .venv/bin/python ] || python3.11 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[dev]"

if [ "${1:-}" != "--no-run" ] && [ -d "$SHARED/data/demogen" ]; then
  out=$(mktemp -d)
  .venv/bin/dockanywhere augment "$SHARED/data/demogen/mug.zarr" --docks 4 --seed 0 \
    --describe tests/data/demogen/mug.yaml --out "$out/mug_aug.zarr" --report "$out/report.json"
  .venv/bin/dockanywhere plot "$out/report.json" --out "$out/dock_map.png"
  .venv/bin/python "$SHARED/tools/check_dataset.py" "$out/mug_aug.zarr" \
    --source "$SHARED/data/demogen/mug.zarr" --report "$out/report.json" | tail -1
  echo "main job output in $out"
fi
