# icedrift with its SQLite job store in the "state" volume:
#   docker compose -f deploy/docker-compose.yml up -d
# With PostgreSQL instead, add the override file:
#   docker compose -f deploy/docker-compose.yml -f deploy/docker-compose.postgres.yml up -d
# Put the API token in deploy/.env (ICEDRIFT_API_TOKEN=...), never in this file; the
# settings below and ICEDRIFT_INPUTS (the host folder mounted at /data) come from there
# too (deploy/env.example). Inside the container the data and state folders are the
# image's /data and /state.
services:
  icedrift:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    image: icedrift:0.1.0
    restart: unless-stopped
    ports:
      - "127.0.0.1:8000:8000"
    environment:
      ICEDRIFT_API_TOKEN: ${ICEDRIFT_API_TOKEN:?set ICEDRIFT_API_TOKEN in deploy/.env}
      ICEDRIFT_MAX_WORKERS: "${ICEDRIFT_MAX_WORKERS:-2}"
      ICEDRIFT_RETENTION_DAYS: "${ICEDRIFT_RETENTION_DAYS:-14}"
      ICEDRIFT_LOG_LEVEL: "${ICEDRIFT_LOG_LEVEL:-INFO}"
    volumes:
      - ${ICEDRIFT_INPUTS:-../data}:/data:ro
      - state:/state
    stop_grace_period: 30s

volumes:
  state:
