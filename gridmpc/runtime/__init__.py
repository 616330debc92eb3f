"""The distributed runtime of gridmpc: one OS process per role (plant, WAMS, area controllers,
recorder) on a Zenoh bus, the launcher that starts and supervises them, the run configuration they
all read, and the deployments (docker-compose, the live view, C37.118.2 streams).

It uses the closed loop's shared pieces one level up (``gridmpc.driver``, ``gridmpc.control``,
``gridmpc.faults``, ``gridmpc.results``, ``gridmpc.metrics``, ``gridmpc.measured_modes``) and never
the application (CLI, in-process runner, reports).
"""
