# The project image: every `handover` process of docker-compose.yml runs from it.
FROM python:3.11-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md constraints.txt ./
COPY protocol ./protocol
COPY handover ./handover
COPY services ./services
COPY sim_server ./sim_server
COPY dashboard ./dashboard
RUN pip install --no-cache-dir -c constraints.txt .
ENTRYPOINT []
CMD ["handover", "--help"]
