#!/usr/bin/env bash
# Set up everything the project needs on a fresh Debian/Ubuntu machine:
# the EGL/Mesa libraries for pybullet's headless renderer, zbar (compared with zxing-cpp),
# Chromium (the dashboard's browser tests drive it with playwright; never `playwright install`),
# debootstrap (tests/test_docker.py builds its registry-free base image with it,
# scripts/docker_base.sh; with Docker present, also Debian's docker-compose if no Compose runs),
# and a virtual environment in .venv with the project installed (editable) and its test extra.
set -euo pipefail
cd "$(dirname "$0")/.."

SYSTEM_PACKAGES=(libegl1 libegl-mesa0 libgl1-mesa-dri libzbar0 chromium debootstrap)
if command -v docker >/dev/null && ! docker compose version >/dev/null 2>&1; then
  SYSTEM_PACKAGES+=(docker-compose)
fi
if command -v apt-get >/dev/null; then
  missing=()
  for p in "${SYSTEM_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  if ((${#missing[@]})); then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    echo "setup: installing ${missing[*]}"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
  fi
else
  echo "setup: no apt-get here; install EGL (libegl1, Mesa) yourself or the sim uses TinyRenderer,"
  echo "       and Chromium at /usr/bin/chromium for the dashboard's browser tests"
fi

PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $($PYTHON --version)"
  "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install -q -c constraints.txt -e '.[test,cluster]'
echo "setup: done ($(.venv/bin/python -c 'from importlib.metadata import version as v; print("eclipse-zenoh", v("eclipse-zenoh"), "pybullet", v("pybullet"))'))"
