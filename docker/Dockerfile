# One image for the daemon (gcs) and the emulator (autopilot-sim); the compose file picks the command.
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    OPENBLAS_NUM_THREADS=1 \
    OMP_NUM_THREADS=1 \
    MKL_NUM_THREADS=1 \
    PLANNER_CACHE_DIR=/data/planner-cache

WORKDIR /app
COPY pyproject.toml README.md ./
COPY src ./src
# gcc: the min-max solver compiles its CasADi functions to C once (cached in PLANNER_CACHE_DIR, on
# the volume); without a compiler it falls back to ~10x slower SX evaluation.
RUN apt-get update \
    && apt-get install -y --no-install-recommends gcc libc6-dev \
    && rm -rf /var/lib/apt/lists/*
RUN pip install --no-cache-dir . \
    && useradd --system --uid 10001 --home-dir /data gcs \
    && mkdir -p /data \
    && chown gcs /data

USER gcs
WORKDIR /data
# MAVLink GCS port (udpin)
EXPOSE 14550/udp
ENTRYPOINT ["gcs"]
CMD ["run", "--link-listen", "0.0.0.0:14550"]
