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
need_apt=0
dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | grep -q "^25\." || need_apt=1
for p in libvulkan1 vulkan-tools ffmpeg; do dpkg -s "$p" >/dev/null 2>&1 || need_apt=1; done
if [ "$need_apt" = 1 ]; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends libvulkan1 vulkan-tools ffmpeg >/dev/null
  apt-get install -y -qq --no-install-recommends -t bookworm-backports mesa-vulkan-drivers >/dev/null
fi

# --- python ---
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
# torch first and pinned: an unpinned torch (pulled by mani-skill) would be a multi-GB CUDA build.
"$VENV/bin/python" -m pip install -q "torch==2.13.0"
"$VENV/bin/python" -m pip install -q -e ".[dev]"
"$VENV/bin/python" -c "import factorynav, sapien, mani_skill, torch; print('factorynav set up: sapien', sapien.__version__, 'torch', torch.__version__)"
