# The stack on several containers: a Zenoh router and the services, each configured by
# environment. Inside the compose network the services reach the router by name; only the
# API is published, and only on the host's loopback.
services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["--config", "/etc/zenoh/router.json5"]
    volumes:
      - ./zenoh-router.json5:/etc/zenoh/router.json5:ro
    restart: unless-stopped

  estimator:
    build: {context: .., dockerfile: docker/Dockerfile}
    image: adhesion:latest
    command: ["estimate", "--connect", "${ZENOH_ENDPOINT:-tcp/router:7447}", "--vehicle", "${VEHICLE:-rig}",
              "--measurements", "${MEASUREMENTS:-z2}", "--key-file", "/run/secrets/bus_key"]
    secrets: [{source: bus_key, mode: 0400}]  # the key file must be readable by its owner alone
    depends_on: [router]
    restart: unless-stopped

  api:
    image: adhesion:latest
    command: ["api", "--connect", "${ZENOH_ENDPOINT:-tcp/router:7447}", "--host", "0.0.0.0", "--port", "8000",
              "--db", "/data/adhesion.sqlite", "--key-file", "/run/secrets/bus_key"]
    secrets: [{source: bus_key, mode: 0400}]  # the key file must be readable by its owner alone
    ports:
      - "127.0.0.1:${API_PORT:-8000}:8000"
    volumes:
      - adhesion-data:/data
    depends_on: [router]
    restart: unless-stopped

  acquisition:
    image: adhesion:latest
    command: ["acquire", "--connect", "${ZENOH_ENDPOINT:-tcp/router:7447}", "--vehicle", "${VEHICLE:-rig}",
              "--axle", "${AXLE:-axle1}", "--scenario", "${SCENARIO:-ch5_water}", "--set", "load.case=3",
              "--speed", "${SPEED:-1}", "--repeat", "--key-file", "/run/secrets/bus_key"]
    secrets: [{source: bus_key, mode: 0400}]  # the key file must be readable by its owner alone
    depends_on: [router, estimator]
    restart: unless-stopped

volumes:
  adhesion-data:

# the run's key: every message on the bus is signed with it and checked against it, so a
# container without it can neither command a drive nor make the API show anything
# (make it once with `adhesion command-key docker/bus.key`; never commit it)
secrets:
  bus_key:
    file: ./bus.key
