# icedrift forecast service. Build from the repository root:
#   docker build -f deploy/Dockerfile -t icedrift:0.1.0 .
# Runs as the unprivileged user "icedrift" (uid 10001); inputs are mounted read-only
# at /data, the job store and run folders live in the /state volume.
FROM python:3.12-slim-bookworm

ARG PSYCOPG_VERSION=3.3.10

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    ICEDRIFT_DATA_DIR=/data \
    ICEDRIFT_STATE_DIR=/state \
    NUMBA_CACHE_DIR=/state/numba-cache \
    ICEDRIFT_CACHE_DIR=/state/cache \
    XDG_CACHE_HOME=/state/.cache \
    MPLCONFIGDIR=/tmp/matplotlib

RUN groupadd --system --gid 10001 icedrift \
 && useradd --system --uid 10001 --gid icedrift --home-dir /state --no-create-home --shell /usr/sbin/nologin icedrift

WORKDIR /opt/icedrift
COPY pyproject.toml README.md LICENSE ./
COPY solver ./solver
COPY forecast ./forecast
COPY service ./service
# the "distributed" extra is dask, which runs the ensemble forecasts (docs/ensemble.md)
RUN pip install ".[distributed]" "psycopg[binary]==${PSYCOPG_VERSION}" \
 && mkdir -p /data /state \
 && chown icedrift:icedrift /state

USER icedrift:icedrift
VOLUME ["/state"]
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
  CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"]

ENTRYPOINT ["icedrift"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8000"]
