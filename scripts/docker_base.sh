#!/usr/bin/env bash
# A base image for the project's Dockerfile that needs no container registry, for machines
# that reach Debian's mirror and PyPI but not Docker Hub (tests/test_docker.py, CI):
#
#   1. a Debian 12 (bookworm) root made by debootstrap from deb.debian.org, with Python 3.11,
#      its venv module and the EGL libraries, turned into an image by `docker import`;
#   2. on top of it, /wheels: a wheelhouse of every runtime dependency at the versions of
#      constraints.txt (and setuptools, the project's build backend), built here with pip,
#      so the image build installs the project with `pip install --no-index` and needs no index.
#
# Prints the tag of the image (2.) on its last line; build the project on it with
#   docker build --build-arg BASE=<tag> --build-arg PIP_WHEELS=/wheels -t youbot-handover .
# Both images are tagged by a hash of what they are made from, so a second run with nothing
# changed only checks that they exist. Needs root (debootstrap) and Docker.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON="${PYTHON:-python3}"
[ -x .venv/bin/python ] && PYTHON=.venv/bin/python
MIRROR="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"
SUITE=bookworm
# What the root holds: Python 3.11 and venv; the EGL libraries of scripts/setup.sh and the
# Dockerfile (the sim's headless renderer).
PACKAGES=python3,python3-venv,libegl1,libegl-mesa0,libgl1-mesa-dri

log() { echo "docker_base: $*" >&2; }
need() { command -v "$1" >/dev/null || { log "$1 not found ($2)"; exit 1; }; }
need docker "install Docker Engine"
need debootstrap "apt-get install debootstrap"
hash_of() { sha256sum | cut -c1-12; }

ROOT_TAG="youbot-handover-debian:${SUITE}-$(printf '%s\n' "$SUITE" "$PACKAGES" | hash_of)"
if docker image inspect "$ROOT_TAG" >/dev/null 2>&1; then
  log "$ROOT_TAG exists"
else
  work="$(mktemp -d /var/tmp/handover-debootstrap.XXXXXX)"
  trap 'rm -rf "$work"' EXIT
  log "debootstrap $SUITE from $MIRROR with $PACKAGES (a few minutes)"
  debootstrap --variant=minbase --include="$PACKAGES" "$SUITE" "$work/root" "$MIRROR" \
    > "$work/debootstrap.log" 2>&1 || { tail -n 30 "$work/debootstrap.log" >&2; exit 1; }
  # Keep the image small: no downloaded packages, no package lists (an image build that
  # needs a package runs apt-get update itself).
  rm -rf "$work/root/var/cache/apt/archives/"*.deb "$work/root/var/lib/apt/lists/"*
  echo "deb $MIRROR $SUITE main" > "$work/root/etc/apt/sources.list"
  tar -C "$work/root" -c . | docker import \
    --change 'ENV LANG=C.UTF-8' --change 'CMD ["/bin/bash"]' - "$ROOT_TAG" >/dev/null
  rm -rf "$work"
  trap - EXIT
  log "imported $ROOT_TAG"
fi

# The wheelhouse depends on the lock and on pyproject.toml's dependencies (not the project:
# the image build installs it from its source).
REQUIREMENTS="$("$PYTHON" -c 'import tomllib; print("\n".join(tomllib.load(open(
  "pyproject.toml", "rb"))["project"]["dependencies"]))')"
BASE_TAG="youbot-handover-base:$(printf '%s\n' "$REQUIREMENTS" | cat - constraints.txt | hash_of)"
BASE_TAG="$BASE_TAG-${ROOT_TAG##*-}"
if docker image inspect "$BASE_TAG" >/dev/null 2>&1; then
  log "$BASE_TAG exists"
else
  ctx="$(mktemp -d /var/tmp/handover-wheels.XXXXXX)"
  trap 'rm -rf "$ctx"' EXIT
  log "pip wheel: the runtime dependencies at constraints.txt's versions"
  printf '%s\n' "$REQUIREMENTS" > "$ctx/requirements.txt"
  "$PYTHON" -m pip wheel -q --wheel-dir "$ctx/wheels" -c constraints.txt -r "$ctx/requirements.txt"
  "$PYTHON" -m pip download -q --only-binary :all: --dest "$ctx/wheels" "setuptools>=68"
  printf 'FROM %s\nCOPY wheels /wheels\n' "$ROOT_TAG" > "$ctx/Dockerfile"
  docker build -q -t "$BASE_TAG" "$ctx" >/dev/null
  rm -rf "$ctx"
  trap - EXIT
  log "built $BASE_TAG ($(docker image inspect -f '{{.Size}}' "$BASE_TAG" | awk '{printf "%.0f MB", $1/1e6}'))"
  # The older bases' tags go (their layers stay while an image is built on them).
  docker images --format '{{.Repository}}:{{.Tag}}' youbot-handover-base \
    | grep -vxF "$BASE_TAG" | xargs -r docker rmi >/dev/null 2>&1 || true
fi
echo "$BASE_TAG"
