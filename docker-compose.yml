# gridmpc under Docker Compose: a Zenoh router and one container per process of the run (plant,
# WAMS, recorder, one MPC controller per area of scheme coord2 on paper70-2areas: A1, A2), all
# built from the one image of ./Dockerfile (ENTRYPOINT gridmpc; `command` is the subcommand).
#
#   docker compose up --build     # build and run; results in ./out; Ctrl-C once the recorder exits
#   docker compose up --build -d && docker compose wait recorder && docker compose down
#
# Results (timeseries.csv, summary.json) are written by the recorder into ./out. The run is
# configured by environment variables only (docker/run.env, GRIDMPC_<SECTION>_<FIELD>, see
# gridmpc/runtime/runconfig.py); every process is a Zenoh client of the router (no multicast scouting).
# The local equivalent without Docker (Zenoh peers on loopback, no router) is `gridmpc launch`:
#   gridmpc launch --scheme coord2 --latency-ms 50 --jitter-ms 10 --loss 0.01 --out out/launch
#
# Access control: the router (docker/zenohd.json5) admits only the users of docker/auth/users.txt
# (Zenoh user/password login; every service logs in as its own user, GRIDMPC_BUS_USER = the service
# name, with the password file mounted from docker/auth/<user>.password at GRIDMPC_BUS_PASSWORD_FILE)
# and enforces per-key rules, default deny: only the plant may put on pmu/**, state/*, clock and
# trace, only the WAMS on pdc/*, dstate/*, act/* and tie/*, only controller a1 on ctrl/A1 (a2 on
# ctrl/A2), every process only on its own status/<process> and liveliness token alive/<process>,
# only the injector on fault, only plant and WAMS on fault_ack; everybody may subscribe to
# everything. A put on a key its user may not use is dropped by the router, silently for the sender
# (tests/runtime/test_acl.py runs these very rules in a Zenoh router). The router sees keys, not
# payloads: the plant's own checks reject and count a command whose sender is not the area's
# controller (origin == area, increasing sequence numbers, registry of known senders), and in peer
# mode (`gridmpc launch`: no router, no access control) they are the only ones. See "Access control"
# in bus_schemas/README.md.
# The credentials in docker/auth/ are DEMO credentials, to be replaced (and kept out of the
# repository, e.g. as Docker secrets) in production.
# Message authentication (bus_schemas/auth.py): every process signs what it publishes with its own
# keys and verifies everything it receives, end to end through the router and the WAMS. The keys are
# Docker secrets, one file per process, made before the first `up` (and again to rotate them; then
# restart every service) with
#   gridmpc keys --out docker/keys            # (or python -m gridmpc.cli keys ...); files mode 0600
# docker/keys/ is neither in the repository nor in the image. A fault injection runs as user injector:
#   docker compose run --rm --no-deps -e GRIDMPC_BUS_USER=injector -e GRIDMPC_BUS_PASSWORD_FILE=/run/gridmpc/injector \
#     -e GRIDMPC_BUS_KEY_FILE=/run/gridmpc/injector.key -v "$PWD/docker/keys/injector.key:/run/gridmpc/injector.key:ro" \
#     -v "$PWD/docker/auth/injector.password:/run/gridmpc/injector:ro" recorder inject bus_fault bus=1 duration=0.05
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
      - ./docker/auth/users.txt:/etc/zenoh/users.txt:ro
    expose:
      - "7447"

  plant:
    build: .
    command:
      - plant
    env_file: docker/run.env
    environment:
      GRIDMPC_BUS_USER: plant
      GRIDMPC_BUS_PASSWORD_FILE: /run/gridmpc/password
      GRIDMPC_BUS_KEY_FILE: /run/secrets/plant_key
    secrets:
      - plant_key
    volumes:
      - ./docker/auth/plant.password:/run/gridmpc/password:ro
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
    environment:
      GRIDMPC_BUS_USER: wams
      GRIDMPC_BUS_PASSWORD_FILE: /run/gridmpc/password
      GRIDMPC_BUS_KEY_FILE: /run/secrets/wams_key
    secrets:
      - wams_key
    volumes:
      - ./docker/auth/wams.password:/run/gridmpc/password:ro
    depends_on:
      - router

  recorder:
    build: .
    command:
      - recorder
    env_file: docker/run.env
    environment:
      GRIDMPC_BUS_USER: recorder
      GRIDMPC_BUS_PASSWORD_FILE: /run/gridmpc/password
      GRIDMPC_BUS_KEY_FILE: /run/secrets/recorder_key
    secrets:
      - recorder_key
    volumes:
      - ./out:/out
      - ./docker/auth/recorder.password:/run/gridmpc/password:ro
    depends_on:
      - router

  a1:
    build: .
    command:
      - area
      - --area
      - A1
    env_file: docker/run.env
    environment:
      GRIDMPC_BUS_USER: a1
      GRIDMPC_BUS_PASSWORD_FILE: /run/gridmpc/password
      GRIDMPC_BUS_KEY_FILE: /run/secrets/a1_key
    secrets:
      - a1_key
    volumes:
      - ./docker/auth/a1.password:/run/gridmpc/password:ro
    depends_on:
      - router

  a2:
    build: .
    command:
      - area
      - --area
      - A2
    env_file: docker/run.env
    environment:
      GRIDMPC_BUS_USER: a2
      GRIDMPC_BUS_PASSWORD_FILE: /run/gridmpc/password
      GRIDMPC_BUS_KEY_FILE: /run/secrets/a2_key
    secrets:
      - a2_key
    volumes:
      - ./docker/auth/a2.password:/run/gridmpc/password:ro
    depends_on:
      - router

secrets:
  plant_key:
    file: ./docker/keys/plant.key
  wams_key:
    file: ./docker/keys/wams.key
  recorder_key:
    file: ./docker/keys/recorder.key
  a1_key:
    file: ./docker/keys/A1.key
  a2_key:
    file: ./docker/keys/A2.key
