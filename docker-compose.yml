# The stack as services built from one Dockerfile. The zenoh router is the official image; every
# other service connects to it. Configs are mounted from ./config.
# Validate without an engine: docker compose -f docker-compose.yml config --quiet
name: blimp

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    ports:
      - "7447:7447"
    restart: unless-stopped

  emulator:
    build: .
    command: ["emulator", "--config", "/config/emulator.toml", "--link", "udpout:gcs:14540",
              "--zenoh-connect", "tcp/zenoh:7447"]
    volumes:
      - ./config:/config:ro
    depends_on:
      - zenoh

  gcs:
    build: .
    command: ["hover", "--link", "udpin:0.0.0.0:14540", "--altitude", "2"]
    depends_on:
      - emulator
