#!/usr/bin/env bash
# System libraries for MuJoCo's offscreen rendering on the CPU (rimless walk3d --render, the
# 3D reproduction's video), on Debian 12 / Ubuntu:
#   MUJOCO_GL=egl     libegl1 (GLVND loader) + libegl-mesa0 (Mesa's EGL) + libgbm1 (its
#                     surfaceless/GBM platform) + libgl1-mesa-dri (llvmpipe, the software
#                     rasteriser) + libopengl0 / libgl1 (GL entry points PyOpenGL loads)
#   MUJOCO_GL=osmesa  libosmesa6 (the fallback rimless.sim3d.render tries when EGL fails)
# MP4 encoding needs no system package: imageio-ffmpeg ships its ffmpeg binary.
# The documentation site's browser check (tests/test_docs.py) opens the built site in Debian's
#   chromium (headless), with fonts-liberation and fonts-dejavu-core for its text.
#
# Idempotent and quiet: installs only what is missing (one apt-get update, then
# apt-get install --no-install-recommends); prints one line.
set -euo pipefail

PACKAGES=(libegl1 libegl-mesa0 libgbm1 libgl1 libgl1-mesa-dri libopengl0 libosmesa6
          chromium fonts-liberation fonts-dejavu-core)

missing=()
for p in "${PACKAGES[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$p")
    fi
done
if [ ${#missing[@]} -eq 0 ]; then
    echo "install-system-deps: present (${PACKAGES[*]})"
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "install-system-deps: apt-get not found; install ${missing[*]} (or your system's" \
         "EGL/OSMesa libraries) by hand" >&2
    exit 1
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
        echo "install-system-deps: need root to install ${missing[*]}" >&2
        exit 1
    fi
fi
export DEBIAN_FRONTEND=noninteractive
log=$(mktemp)
trap 'rm -f "$log"' EXIT
if ! { $SUDO apt-get update -qq && \
       $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"; } >"$log" 2>&1; then
    cat "$log" >&2
    echo "install-system-deps: failed to install ${missing[*]}" >&2
    exit 1
fi
echo "install-system-deps: installed ${missing[*]}"
