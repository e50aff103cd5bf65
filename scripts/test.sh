#!/usr/bin/env bash
# Set up (scripts/setup.sh) and run the whole test suite. Extra arguments go to pytest.
#
# The whole suite (no arguments) with Docker here: the Docker test's images
# (scripts/docker_images.sh, several minutes on a fresh machine) are built in the background
# while the other tests run, and the Docker test, which the suite runs last, waits for that
# build and finds them cached. Its log: $DOCKER_BUILD_LOG.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .

DOCKER_BUILD_LOG="${DOCKER_BUILD_LOG:-${TMPDIR:-/tmp}/youbot-handover-docker-build.log}"
prebuild=""
if (($# == 0)) && docker version >/dev/null 2>&1 && command -v debootstrap >/dev/null; then
  echo "test: building the Docker test's images in the background (log: $DOCKER_BUILD_LOG)"
  setsid bash scripts/docker_images.sh >"$DOCKER_BUILD_LOG" 2>&1 &
  prebuild=$!
fi
rc=0
.venv/bin/python -m pytest -q "$@" || rc=$?
if [ -n "$prebuild" ] && kill -0 "$prebuild" 2>/dev/null; then
  kill -- "-$prebuild" 2>/dev/null || true  # the build's process group (setsid)
fi
exit "$rc"
