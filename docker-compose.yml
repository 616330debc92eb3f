# gridmpc under Docker Compose: a Zenoh router and one container per process of the run (plant,
# WAMS, recorder, one MPC controller per area of scheme coord2 on paper70-2areas: A1, A2), all
# built from the one image of ./Dockerfile (ENTRYPOINT gridmpc; `command` is the subcommand).
#
#   docker compose up --build     # build and run; results in ./out; Ctrl-C once the recorder exits
#   docker compose up --build -d && docker compose wait recorder && docker compose down
#
# Results (timeseries.csv, summary.json) are written by the recorder into ./out. The run is
# configured by environment variables only (docker/run.env, GRIDMPC_<SECTION>_<FIELD>, see
# gridmpc/runconfig.py); every process is a Zenoh client of the router (no multicast scouting).
# The local equivalent without Docker (Zenoh peers on loopback, no router) is `gridmpc launch`:
#   gridmpc launch --scheme coord2 --latency-ms 50 --jitter-ms 10 --loss 0.01 --out out/launch
#
# Keep this file to plain block mappings, block lists and scalars (no anchors, aliases, merge keys,
# flow style or multi-line scalars): tests/runtime/test_compose.py parses and checks it without
# PyYAML or a Docker engine.

name: gridmpc

services:
  router:
    image: eclipse/zenoh:1.10.2
    init: true
    command:
      - --config
      - /etc/zenoh/zenohd.json5
      - --listen
      - "tcp/[::]:7447"
      - --no-multicast-scouting
    volumes:
      - ./docker/zenohd.json5:/etc/zenoh/zenohd.json5:ro
    expose:
      - "7447"

  plant:
    build: .
    command:
      - plant
    env_file: docker/run.env
    depends_on:
      - router
      - wams
      - recorder
      - a1
      - a2

  wams:
    build: .
    command:
      - wams
    env_file: docker/run.env
    depends_on:
      - router

  recorder:
    build: .
    command:
      - recorder
    env_file: docker/run.env
    volumes:
      - ./out:/out
    depends_on:
      - router

  a1:
    build: .
    command:
      - area
      - --area
      - A1
    env_file: docker/run.env
    depends_on:
      - router

  a2:
    build: .
    command:
      - area
      - --area
      - A2
    env_file: docker/run.env
    depends_on:
      - router
