#!/usr/bin/env bash
# Build, without a container registry, the images README's "Without a registry" runs: the
# base of scripts/docker_base.sh and the project image on it (docker-compose's build of
# docker-compose.yml with docker-compose.local-router.yml). tests/test_docker.py calls this;
# scripts/test.sh starts it in the background as the suite begins, so that the build overlaps
# the other tests. One build at a time (a lock under /var/tmp): a second call waits for the
# first and then finds both images in Docker's cache. Prints the base's tag on its last line.
set -euo pipefail
cd "$(dirname "$0")/.."

LOCK="${HANDOVER_DOCKER_LOCK:-/var/tmp/youbot-handover-docker-build.lock}"
exec 9>"$LOCK"
if ! flock -n 9; then
  echo "docker_images: waiting for the build that holds $LOCK" >&2
  flock 9
fi
if docker compose version >/dev/null 2>&1; then
  COMPOSE=(docker compose)
elif docker-compose version >/dev/null 2>&1; then
  COMPOSE=(docker-compose)
else
  echo "docker_images: neither \`docker compose\` nor \`docker-compose\` runs here" >&2
  exit 1
fi
BASE="$(bash scripts/docker_base.sh | tail -n 1)"
echo "docker_images: building youbot-handover:latest on $BASE" >&2
"${COMPOSE[@]}" -f docker-compose.yml -f docker-compose.local-router.yml build -q \
  --build-arg BASE="$BASE" --build-arg PIP_WHEELS=/wheels >&2
echo "$BASE"
