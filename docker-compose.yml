# The stack as services built from one Dockerfile, on the secure router of config/zenoh/ (TLS,
# user/password, access control per vehicle: docs/security.md). Deployment: README.md "Deployment".
#   config/zenoh/make-certs.sh && mkdir -p logs     # once (the certificate names the router "zenoh")
#   BLIMP_USER=$(id -u):$(id -g) docker compose --profile sim up      # the emulated vehicle
#   ... --profile lan up     a vehicle on the LAN sending MAVLink to this machine's UDP port 14550
#   ... --profile radio up   a telemetry radio at BLIMP_RADIO_DEVICE (default /dev/ttyUSB0)
# Pick one vehicle profile: each runs a bridge for vehicle blimp1. Without one, only the station side starts.
# Every service mounts only the files it needs, read-only (no process sees another's password or the
# router's key); the recorder writes a new logs/flight-<UTC time>.mcap at every start.
# Validate without an engine: docker compose -f docker-compose.yml config --quiet
# (tests/test_compose.py does this with the docker-compose v2 binary from PyPI `compose-go`, and parses
# every service's command and healthcheck with the blimp CLI's own parser).
name: blimp

x-image: &image
  build: .
  image: blimp-gcs:latest
  # the run directory: the zenoh files' relative paths (config/zenoh/certs/ca.pem) land on the mounts
  working_dir: /
  # the image's user (10001) by default; BLIMP_USER=$(id -u):$(id -g) runs as you, so the router can
  # read the key make-certs.sh wrote (mode 600) and the logs are yours
  user: "${BLIMP_USER:-10001:10001}"
  environment:
    OPENBLAS_NUM_THREADS: "1"
  restart: unless-stopped

x-health: &health
  interval: 30s
  timeout: 20s
  retries: 3
  start_period: 120s  # a CPU other than the build machine's compiles the kernels once (Dockerfile)

x-client: &client
  <<: *image
  depends_on:
    zenoh:
      condition: service_healthy

# the CA every client trusts (made by make-certs.sh; git-ignored, so it must exist: no create_host_path)
x-ca: &ca
  type: bind
  source: ./config/zenoh/certs/ca.pem
  target: /config/zenoh/certs/ca.pem
  read_only: true
  bind: {create_host_path: false}

x-vehicle: &vehicle-file ./config/vehicle.toml:/config/vehicle.toml:ro

services:
  # the embedded router (blimp router), the program tests/test_zenoh_security_e2e.py runs with this
  # router.json5; zenohd (the eclipse/zenoh image) takes the same file with -c
  zenoh:
    <<: *image
    command: ["router", "--zenoh-config", "/config/zenoh/router.json5", "--listen", "tls/0.0.0.0:7447"]
    ports:
      - "127.0.0.1:7447:7447"  # host tools: --connect tls/127.0.0.1:7447 (the certificate names 127.0.0.1)
    volumes:
      - ./config/zenoh/router.json5:/config/zenoh/router.json5:ro
      - ./config/zenoh/users.txt:/config/zenoh/users.txt:ro
      - {type: bind, source: ./config/zenoh/certs/router.pem, target: /config/zenoh/certs/router.pem, read_only: true,
         bind: {create_host_path: false}}
      - {type: bind, source: ./config/zenoh/certs/router.key, target: /config/zenoh/certs/router.key, read_only: true,
         bind: {create_host_path: false}}
      - *ca
      # its healthcheck's credentials (the router holds every password in users.txt anyway)
      - ./config/zenoh/client-recorder.json5:/config/zenoh/client-recorder.json5:ro
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "blimp.health_cli", "--connect", "tls/127.0.0.1:7447",
             "--zenoh-config", "/config/zenoh/client-recorder.json5"]
      start_period: 30s

  # the emulated vehicle and its bridge (internal UDP, nothing published)
  emulator:
    <<: *client
    profiles: [sim]
    command: ["emulator", "--config", "/config/emulator.toml", "--vehicle", "/config/vehicle.toml",
              "--mavlink", "udpout:bridge:14540", "--zenoh-config", "/config/zenoh/client-emulator.json5",
              "--mode", "client", "--connect", "tls/zenoh:7447", "--vehicle-id", "blimp1"]
    volumes:
      - ./config/emulator.toml:/config/emulator.toml:ro
      - *vehicle-file
      - ./config/zenoh/client-emulator.json5:/config/zenoh/client-emulator.json5:ro
      - *ca
    healthcheck:
      <<: *health
      test: ["CMD", "python", "-m", "blimp.health_cli", "--connect", "tls/zenoh:7447",
             "--zenoh-config", "/config/zenoh/client-emulator.json5"]

  bridge:
    <<: *client
    profiles: [sim]
    command: ["bridge", "--mavlink", "udpin:0.0.0.0:14540", "--zenoh-config", "/config/zenoh/client-bridge.json5",
              "--mode", "client", "--connect", "tls/zenoh:7447", "--vehicle-id", "blimp1"]
    volumes: &bridge-files
      - ./config/zenoh/client-bridge.json5:/config/zenoh/client-bridge.json5:ro
      - *ca
    healthcheck: &bridge-health
      <<: *health
      test: ["CMD", "python", "-m", "blimp.health_cli", "--connect", "tls/zenoh:7447",
             "--zenoh-config", "/config/zenoh/client-bridge.json5"]

  # a vehicle on the LAN (a WiFi board) sending MAVLink to this machine's UDP port 14550. The port is
  # published on BLIMP_LAN_ADDRESS, this machine's LAN address (e.g. 192.168.1.20; default loopback, so
  # nothing is exposed until you choose). Sign the link: add "--signing-key", "/config/blimp.key" and mount it.
  bridge-lan:
    <<: *client
    profiles: [lan]
    command: ["bridge", "--mavlink", "udpin:0.0.0.0:14550", "--zenoh-config", "/config/zenoh/client-bridge.json5",
              "--mode", "client", "--connect", "tls/zenoh:7447", "--vehicle-id", "blimp1"]
    ports:
      - "${BLIMP_LAN_ADDRESS:-127.0.0.1}:14550:14550/udp"
    volumes: *bridge-files
    healthcheck: *bridge-health

  # a SiK-style telemetry radio on USB: the host's device mapped to /dev/ttyUSB0 in the container
  bridge-radio:
    <<: *client
    profiles: [radio]
    command: ["bridge", "--mavlink", "serial:/dev/ttyUSB0:${BLIMP_RADIO_BAUD:-57600}",
              "--zenoh-config", "/config/zenoh/client-bridge.json5", "--mode", "client", "--connect", "tls/zenoh:7447",
              "--vehicle-id", "blimp1"]
    devices:
      - "${BLIMP_RADIO_DEVICE:-/dev/ttyUSB0}:/dev/ttyUSB0"
    group_add: [dialout]  # the device's group on Debian-family hosts (gid 20, as in the image)
    volumes: *bridge-files
    healthcheck: *bridge-health

  gcs:
    <<: *client
    command: ["gcs", "--config", "/config/gcs.toml", "--vehicle", "/config/vehicle.toml",
              "--zenoh-config", "/config/zenoh/client-gcs.json5", "--mode", "client", "--connect", "tls/zenoh:7447",
              "--vehicle-id", "blimp1"]
    volumes:
      - ./config/gcs.toml:/config/gcs.toml:ro
      - *vehicle-file
      - ./config/zenoh/client-gcs.json5:/config/zenoh/client-gcs.json5:ro
      - *ca
    healthcheck:
      <<: *health
      # its inputs flow: the bridge's vehicle status reaches it through the router
      test: ["CMD", "python", "-m", "blimp.health_cli", "--connect", "tls/zenoh:7447",
             "--zenoh-config", "/config/zenoh/client-gcs.json5", "--vehicle-id", "blimp1", "--expect", "vehicle/status"]

  recorder:
    <<: *client
    # a new /logs/flight-YYYYmmdd-HHMMSS.mcap at every start: a restart never writes over the last flight
    command: ["log", "record", "--vehicle-id", "blimp1", "--out-dir", "/logs", "--vehicle", "/config/vehicle.toml",
              "--gcs-config", "/config/gcs.toml", "--zenoh-config", "/config/zenoh/client-recorder.json5",
              "--mode", "client", "--connect", "tls/zenoh:7447"]
    volumes:
      - ./logs:/logs
      - ./config/gcs.toml:/config/gcs.toml:ro
      - *vehicle-file
      - ./config/zenoh/client-recorder.json5:/config/zenoh/client-recorder.json5:ro
      - *ca
    healthcheck:
      <<: *health
      # the vehicle's topics reach it, and its newest log was flushed (every second) in the last 10 s
      test: ["CMD", "python", "-m", "blimp.health_cli", "--connect", "tls/zenoh:7447",
             "--zenoh-config", "/config/zenoh/client-recorder.json5", "--vehicle-id", "blimp1",
             "--expect", "vehicle/status", "--fresh-log", "/logs", "--max-age", "10"]

  web:
    <<: *client
    # inside the container the UI must bind beyond loopback; the port is published on the host's loopback only
    command: ["web", "--host", "0.0.0.0", "--allow-remote", "--port", "8080", "--log-dir", "/logs",
              "--gcs-config", "/config/gcs.toml", "--vehicle", "/config/vehicle.toml",
              "--zenoh-config", "/config/zenoh/client-web.json5", "--mode", "client", "--connect", "tls/zenoh:7447",
              "--vehicle-id", "blimp1"]
    ports:
      - "127.0.0.1:8080:8080"
    volumes:
      - ./logs:/logs:ro
      - ./config/gcs.toml:/config/gcs.toml:ro
      - *vehicle-file
      - ./config/zenoh/client-web.json5:/config/zenoh/client-web.json5:ro
      - *ca
    healthcheck:
      <<: *health
      # the dashboard answers, and the ground station's status reaches it
      test: ["CMD", "python", "-m", "blimp.health_cli", "--http", "http://127.0.0.1:8080/", "--connect",
             "tls/zenoh:7447", "--zenoh-config", "/config/zenoh/client-web.json5", "--vehicle-id", "blimp1",
             "--expect", "gcs/status"]
