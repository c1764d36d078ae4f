# The RSDS services, in Compose Specification format.
#
#   docker compose up          runs them in containers (where Docker exists)
#   rsds up [--detach]         runs the same services as local processes under supervisor
#
# All services share the host network: they talk over Zenoh on loopback endpoints
# (protocol/zenoh.json5), and find each other through liveliness, so start order is free.
#
# A cell of one or more hosts (docs/services.md "Cells") adds the `router` service, which is
# in the `cell` profile and so starts only when named: on each host
#   RSDS_ZENOH_CONFIG=deploy/service.json5 RSDS_CELL_DIR=<secrets> rsds up router [SERVICE ...]
# runs that host's router and the services chosen for it, connected to the router only.
# `rsds up` reads `command`, `environment` and `restart` from this file; `healthcheck` is used by
# `docker compose` and, locally, by `rsds status`.
name: rsds

x-service: &service
  build: .
  image: rsds:latest
  network_mode: host
  working_dir: /app
  volumes:
    - ./var:/app/var
  restart: unless-stopped

services:
  router:
    <<: *service
    profiles: [cell]  # not part of the single-host default; `rsds up router ...` names it
    command: ["rsds", "serve", "router"]
    environment:
      # No value: taken from the caller's environment (see the header). Unset: the one-host
      # router (deploy/one-host/router.json5, deploy/access_control.json5, var/cell).
      RSDS_ROUTER_CONFIG:
      RSDS_ACCESS_CONTROL:
      RSDS_CELL_DIR:
      RSDS_ROUTER_LISTEN:   # endpoints replacing the router file's (a multi-host cell)
      RSDS_ROUTER_CONNECT:
      RSDS_LOG_LEVEL: "INFO"
    healthcheck:
      test: ["CMD", "rsds", "health", "router"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 10s

  skill-server:
    <<: *service
    command: ["rsds", "serve", "skill-server"]
    environment:
      RSDS_MODELS: "var/models"  # the store; skills/shipped is always loaded too
      RSDS_LOG_LEVEL: "INFO"
      # SCHED_FIFO priority for 1 kHz queries (e.g. 20; docs/performance.md). No value: taken
      # from the caller's environment (`RSDS_REALTIME_PRIORITY=20 rsds up`); unset means off.
      RSDS_REALTIME_PRIORITY:
    cap_add: [SYS_NICE]  # what SCHED_FIFO needs in a container
    ulimits:
      rtprio: 98
    healthcheck:
      test: ["CMD", "rsds", "health", "skill_server"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 20s

  sim:
    <<: *service
    command: ["rsds", "serve", "sim"]
    environment:
      RSDS_ROBOT: "panda"
      RSDS_SIM_CLOCK: "realtime"
      RSDS_LOG_LEVEL: "INFO"
      RSDS_REALTIME_PRIORITY:  # as for skill-server
    cap_add: [SYS_NICE]
    ulimits:
      rtprio: 98
    healthcheck:
      test: ["CMD", "rsds", "health", "sim"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 20s

  trainer:
    <<: *service
    command: ["rsds", "serve", "trainer"]
    environment:
      RSDS_MODELS: "var/models"   # the model store: <skill>/<version>.rsds, shared with skill-server
      RSDS_JOBS: "var/jobs"
      RSDS_TRAIN_CONCURRENCY: "1"
      RSDS_TRAIN_QUEUE: "8"
      RSDS_LOG_LEVEL: "INFO"
    healthcheck:
      test: ["CMD", "rsds", "health", "trainer"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 20s
