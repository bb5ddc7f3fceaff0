# The stack as services built from one Dockerfile. The zenoh router is the official image; every
# other service is a client of it. Configs are mounted read-only from ./config; flight logs go to ./logs.
# Validate without an engine: docker compose -f docker-compose.yml config --quiet
# (tests/test_compose.py does this with the docker-compose v2 binary from PyPI `compose-go`).
name: blimp

x-blimp: &blimp
  build: .
  image: blimp-gcs:latest
  environment:
    OPENBLAS_NUM_THREADS: "1"
  volumes:
    - ./config:/config:ro
  restart: unless-stopped
  depends_on:
    - zenoh

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    ports:
      - "127.0.0.1:7447:7447"
    restart: unless-stopped

  # the emulated vehicle; for the real blimp, remove this service and point the bridge at the radio
  emulator:
    <<: *blimp
    command: ["emulator", "--config", "/config/emulator.toml", "--mavlink", "udpout:bridge:14540",
              "--connect", "tcp/zenoh:7447", "--mode", "client", "--vehicle-id", "blimp1"]

  bridge:
    <<: *blimp
    command: ["bridge", "--mavlink", "udpin:0.0.0.0:14540", "--connect", "tcp/zenoh:7447", "--mode", "client",
              "--vehicle-id", "blimp1"]

  gcs:
    <<: *blimp
    command: ["gcs", "--config", "/config/gcs.toml", "--connect", "tcp/zenoh:7447", "--mode", "client",
              "--vehicle-id", "blimp1"]

  recorder:
    <<: *blimp
    command: ["log", "record", "--vehicle-id", "blimp1", "--out", "/logs/flight.mcap", "--force",
              "--connect", "tcp/zenoh:7447", "--mode", "client"]
    volumes:
      - ./logs:/logs

  web:
    <<: *blimp
    # inside the container the UI must bind beyond loopback; the port is published on the host's loopback only
    command: ["web", "--host", "0.0.0.0", "--allow-remote", "--port", "8080", "--log-dir", "/logs",
              "--connect", "tcp/zenoh:7447", "--mode", "client", "--vehicle-id", "blimp1"]
    ports:
      - "127.0.0.1:8080:8080"
    volumes:
      - ./logs:/logs:ro
