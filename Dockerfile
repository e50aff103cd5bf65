# The project image: every `handover` process of docker-compose.yml runs from it.
#
# BASE is the image it is built on: python:3.11-slim from Docker Hub by default. A machine
# without a container registry builds on the Debian 12 root of scripts/docker_base.sh instead
# (BASE=youbot-handover-base:..., PIP_WHEELS=/wheels: the wheelhouse that base carries, so
# pip needs no index); tests/test_docker.py does.
ARG BASE=python:3.11-slim
FROM ${BASE}
ARG PIP_WHEELS=
# The EGL libraries for the sim's headless renderer (scripts/setup.sh installs the same ones),
# unless the base has them already.
RUN missing=""; \
    for p in libegl1 libegl-mesa0 libgl1-mesa-dri; do \
      dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "ok installed" || missing="$missing $p"; \
    done; \
    if [ -n "$missing" ]; then \
      apt-get update && apt-get install -y --no-install-recommends $missing \
      && rm -rf /var/lib/apt/lists/*; \
    fi
# The project in a virtual environment (one layout on either base), at the versions of the
# lock: the same constraints.txt scripts/setup.sh and CI install with.
RUN python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1
WORKDIR /app
COPY pyproject.toml README.md constraints.txt ./
COPY protocol ./protocol
COPY handover ./handover
COPY services ./services
COPY sim_server ./sim_server
COPY dashboard ./dashboard
RUN pip install --no-cache-dir ${PIP_WHEELS:+--no-index --find-links "$PIP_WHEELS"} \
      -c constraints.txt . \
 && pip check
# Not root: the processes need no privilege (the dashboard's port 8080 is above 1024).
RUN useradd --uid 10001 --create-home --home-dir /home/handover handover
USER handover
# Healthy while the router holds the liveliness token of the container's handover process
# (handover/health.py), with the Zenoh settings and identity the process has. A check takes
# about a second; the timeout is for a machine loaded far beyond its cores.
HEALTHCHECK --interval=20s --timeout=60s --start-period=120s --retries=3 \
  CMD ["handover", "health"]
ENTRYPOINT []
CMD ["handover", "--help"]
