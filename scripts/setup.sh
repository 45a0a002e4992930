#!/usr/bin/env bash
# Install everything DockAnywhere needs on a fresh Debian machine (system
# packages included) into .venv, then run the main job on the bundled sample.
set -euo pipefail
cd "$(dirname "$0")/.."
# the independent dataset checker is not part of the project: it is used when it sits beside it
SHARED="${DOCKANYWHERE_SHARED:-../shared}"
SAMPLE=data/demogen

SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
# libusb: open3d links it; chromium + chromium-driver: the status page's browser test;
# redis-server: the service tests run private brokers (the machine's own keeps running)
need=""
for p in libusb-1.0-0 chromium chromium-driver redis-server; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || need="$need $p"
done
if [ -n "$need" ]; then
  $SUDO apt-get update -qq && $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $need >/dev/null
fi
[ -x .venv/bin/python ] || python3.11 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[dev]"
# numba's kernels compiled once here, not inside the first job
.venv/bin/python -m dockanywhere.core.compiled
# ManiSkill + SAPIEN on the CPU (Mesa's lavapipe from bookworm-backports); see the script
DOCKANYWHERE_SIM_CHECK="${DOCKANYWHERE_SIM_CHECK:-1}" ./scripts/setup_sim.sh .venv

if [ "${1:-}" != "--no-run" ]; then
  out=$(mktemp -d)
  .venv/bin/dockanywhere augment "$SAMPLE/mug.zarr" --docks 4 --seed 0 \
    --describe tests/data/demogen/mug.yaml --out "$out/mug_aug.zarr" --report "$out/report.json"
  .venv/bin/dockanywhere plot "$out/report.json" --out "$out/dock_map.png"
  if [ -f "$SHARED/tools/check_dataset.py" ]; then
    .venv/bin/python "$SHARED/tools/check_dataset.py" "$out/mug_aug.zarr" \
      --source "$SAMPLE/mug.zarr" --report "$out/report.json" | tail -1
  else
    echo "independent checker skipped: no $SHARED/tools/check_dataset.py beside the project"
  fi
  echo "main job output in $out"
fi
