#!/usr/bin/env bash
# Install the ManiSkill simulator stack for dockanywhere.core.sim (idempotent).
#
#   sudo ./scripts/setup_sim.sh [VENV]      # VENV defaults to .venv (relative to the repo root)
#
# System: Mesa 25's lavapipe (Vulkan on the CPU) from bookworm-backports; bookworm's
# Mesa 22 lacks a Vulkan feature SAPIEN needs ("failed to find a rendering device").
# Python: mani-skill 3.0.1 pins mplib==0.1.1, which segfaults under numpy 2, so
# mani-skill goes in with --no-deps and its other requirements are listed here
# explicitly (mplib is only used by ManiSkill's motion-planning examples).
# Set DOCKANYWHERE_SIM_CHECK=0 to skip the final PickCube point-cloud smoke check.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${1:-.venv}"
SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"

# --- system packages ------------------------------------------------------
SRC=/etc/apt/sources.list.d/debian.sources
BP=/etc/apt/sources.list.d/debian-backports.sources
if [ ! -f "$BP" ]; then
  # the same Debian host as the main source (a mirror or snapshot may be configured there)
  uri=$(awk '/^URIs:/ {print $2; exit}' "$SRC" 2>/dev/null || true)
  uri="${uri:-http://deb.debian.org/debian}"
  printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: %s\n' \
    "$uri" /usr/share/keyrings/debian-archive-keyring.gpg | $SUDO tee "$BP" >/dev/null
fi
need_apt=0
dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | grep -q '^25\.' || need_apt=1
for p in libvulkan1 libegl1 libgl1 libglib2.0-0 libusb-1.0-0; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || need_apt=1
done
if [ "$need_apt" = 1 ]; then
  $SUDO apt-get update -qq
  # libegl1/libgl1/libglib2.0-0: opencv-python (a sapien dependency) links them
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq -t bookworm-backports \
    mesa-vulkan-drivers libvulkan1 >/dev/null
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libgl1 libglib2.0-0 libusb-1.0-0 >/dev/null
fi

# --- python packages --------------------------------------------------------
[ -x "$VENV/bin/python" ] || python3.11 -m venv "$VENV"
PIP=("$VENV/bin/python" -m pip install -q)
if ! "$VENV/bin/python" -c "import mani_skill, sapien" 2>/dev/null; then
  # mani-skill's requirements minus mplib; gymnasium 1.x is the first line that runs on numpy 2
  "${PIP[@]}" "sapien==3.0.3" "gymnasium==1.2.3" "pytorch_kinematics==0.7.6" \
    dacite h5py pyyaml tqdm GitPython tabulate transforms3d trimesh "imageio[ffmpeg]" IPython \
    defusedxml nvidia-ml-py "tyro>=0.8.5" huggingface_hub
  "${PIP[@]}" --no-deps "mani-skill==3.0.1"
fi

if [ "${DOCKANYWHERE_SIM_CHECK:-1}" != 0 ]; then
  "$VENV/bin/python" - <<'EOF'
import time
import gymnasium as gym
import mani_skill.envs  # noqa: F401  (registers the tasks)
t = time.perf_counter()
env = gym.make("PickCube-v1", obs_mode="pointcloud", render_backend="cpu", sim_backend="cpu")
obs, _ = env.reset(seed=0)
xyz = obs["pointcloud"]["xyzw"]
print(f"PickCube-v1 point cloud {tuple(xyz.shape)} in {time.perf_counter() - t:.1f} s: sim ok")
env.close()
EOF
fi
