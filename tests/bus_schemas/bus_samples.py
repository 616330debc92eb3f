"""Shared helpers for the bus_schemas tests: one valid instance of every message type.

(A plain module with a unique name rather than a conftest.py, so that it cannot clash with the
helpers of other test folders, which have no __init__.py either.)"""
import msgpack
import numpy as np

from bus_schemas import (Delivery, Trace, AreaState, ClockTick, ControlCommand, FaultAck, FaultCommand,
                         MeasurementSet, OperatorCommand, PMUBatch, PMUFrame, Presence, Status, layout_hash)


def pmu_frame(**kw) -> PMUFrame:
    base = dict(sender="plant", seq=7, t_meas=1.25, t_send=1.25, pmu_id="B1", area="A1", bus=1,
                vm=1.0312, va=-0.1234, freq=59.98, rocof=-0.02, line_ids=("1-2", "1-30", "1-61"),
                p=np.array([2.5, -1.25, 0.75]), q=np.array([0.1, -0.2, 0.05]), flags=0)
    base.update(kw)
    return PMUFrame(**base)


def gen_frame(**kw) -> PMUFrame:
    base = dict(pmu_id="G3", bus=55, line_ids=("55-54",), p=np.array([6.5]), q=np.array([1.5]),
                gen_p=6.5003, gen_q=0.8123, flags=2)
    base.update(kw)
    return pmu_frame(**base)


def make_samples() -> dict[str, object]:
    return {
        "pmu": pmu_frame(),
        "pmu_gen": gen_frame(t_meas=1.2, flags=2),   # stale (older) generator frame
        "mset": MeasurementSet(sender="wams", seq=3, t_meas=1.25, t_send=1.27, area="A1",
                               complete=False, missing=("B9",), frames=(pmu_frame(), gen_frame(t_meas=1.2))),
        "pmub": PMUBatch(sender="plant", seq=8, t_meas=1.25, t_send=1.25, area="A1",
                         frames=(pmu_frame(seq=5), gen_frame(seq=6, flags=0))),
        "state": AreaState(sender="plant", seq=0, t_meas=2.0, t_send=2.0, area="A2",
                           x=np.linspace(-1.0, 1.0, 12), layout=layout_hash([f"s{i}" for i in range(12)]),
                           y=np.array([0.5, 1.5]), lines_out=("L18", "L3"), gens_out=("G12",)),
        "cmd": ControlCommand(sender="A1", seq=11, t_meas=1.3, t_send=1.31, area="A1",
                              u=np.array([0.01, -0.02, 0.003]), input_names=("exc_G10", "exc_G12", "tcsc_1"),
                              mode="mpc", answers=1.25),
        "dlv": Delivery(sender="wams", seq=4, t_meas=1.3, t_send=1.36, area="A1", answers=1.3, t_apply=1.36,
                        lost=False, origin="A1", origin_seq=11, u=np.array([0.01, -0.02]),
                        input_names=("exc_G10", "tcsc_1"), mode="mpc"),
        "trace": Trace(sender="plant", seq=2, t_meas=0.2, t_send=0.2, columns=("t", "omega_G1", "P_1_2"),
                       data=np.array([0.1, 1.0, -0.9, 0.2, 1.001, -0.95])),
        "tick": ClockTick(sender="launcher", seq=5, t_meas=0.05, t_send=0.05, k=5, period=0.01, phase="tick"),
        "fault": FaultCommand(sender="injector", seq=1, t_meas=0.0, t_send=1.7e9, fault_id="f1",
                              kind="trip_line", params={"line": (1, 2), "x": 1e-7, "circuit": 1,
                                                        "label": "bus 1", "permanent": True},
                              t_apply=0.1),
        "status": Status(sender="A1", seq=42, t_meas=3.0, t_send=3.0, process="A1", state="running",
                         counters={"solves": 300, "dropped": 0}, note="ok"),
        "ack": FaultAck(sender="plant", seq=2, t_meas=0.1, t_send=0.1, fault_id="f1", accepted=False,
                        reason="line 1-2 is already open"),
        "alive": Presence(sender="A2", seq=0, t_meas=0.0, t_send=1.7e9, process="A2", up=False),
        "op": OperatorCommand(sender="operator", seq=3, t_meas=0.0, t_send=1.7e9, command_id="rearm-A1-1",
                              action="rearm", area="A1", reason="trip understood"),
    }


def wire(msg) -> dict:
    """Decoded msgpack map of a message (to mutate it)."""
    return msgpack.unpackb(msg.pack(), raw=False)


def packb(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def frame_columns(*frames, **changes) -> dict:
    """The wire columns of frames (as in a version-2 MeasurementSet or PMUBatch), decoded from
    msgpack so that they can be mutated; ``changes`` replace columns."""
    from bus_schemas.messages import _frames_to_columns
    cols = msgpack.unpackb(packb(_frames_to_columns(frames)), raw=False)
    cols.update(changes)
    return cols
