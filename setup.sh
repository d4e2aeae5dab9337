#!/usr/bin/env bash
# One-shot set-up of FactoryNav on a fresh Debian 12 machine (run as root).
#   bash setup.sh            -> system Vulkan (Mesa >= 24.3 from bookworm-backports), .venv, the package
# Idempotent: a second run only checks what is there.
set -euo pipefail
cd "$(dirname "$0")"
VENV="${FACTORYNAV_VENV:-.venv}"
PY="${PYTHON:-python3}"

# --- system: SAPIEN needs VK_KHR_external_semaphore_fd, which lavapipe has only from Mesa 24.3 ---
if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
  echo "deb http://deb.debian.org/debian bookworm-backports main" > /etc/apt/sources.list.d/bookworm-backports.list
fi
# Always ask apt (a no-op when all is installed), so a missing package fails here on any machine.
export DEBIAN_FRONTEND=noninteractive
APT_PKGS="libvulkan1 vulkan-tools ffmpeg chromium chromium-driver"  # chromium: the leaderboard site's browser test
if ! apt-get install -y -qq --no-install-recommends $APT_PKGS >/dev/null 2>&1 \
   || ! apt-get install -y -qq --no-install-recommends -t bookworm-backports mesa-vulkan-drivers >/dev/null 2>&1; then
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends $APT_PKGS >/dev/null
  apt-get install -y -qq --no-install-recommends -t bookworm-backports mesa-vulkan-drivers >/dev/null
fi
mesa=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers)
case "$mesa" in 2[4-9].*|[3-9][0-9].*) ;; *) echo "setup: mesa-vulkan-drivers $mesa is too old (need >= 24.3)" >&2; exit 1;; esac
vulkaninfo --summary 2>/dev/null | grep -q llvmpipe || { echo "setup: Vulkan does not list llvmpipe" >&2; exit 1; }

# --- python ---
pip_install() {  # quiet unless it fails: on success the log is setuptools' notes on the data folders
  local log; log=$(mktemp)
  if ! "$VENV/bin/python" -m pip install -q "$@" >"$log" 2>&1; then cat "$log" >&2; rm -f "$log"; return 1; fi
  rm -f "$log"
}
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
pip_install --upgrade pip
# torch first and pinned: an unpinned torch (pulled by mani-skill) would be a multi-GB CUDA build.
pip_install "torch==2.13.0"
pip_install -e ".[dev]"
"$VENV/bin/python" -c "import factorynav.tasks, sapien, mani_skill, torch; print('factorynav set up: sapien', sapien.__version__, 'mani-skill', mani_skill.__version__, 'torch', torch.__version__)"
