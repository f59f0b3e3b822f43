"""``hil replay TRACE --bus IF:CH``: play a recorded trace back onto a bus.

The frames keep their recorded spacing, as python-can's player (``python -m can.player``)
does, with a ``--speed`` scale that the player lacks; ``--fast`` sends them as fast as the bus
takes them. The trace is read with python-can's readers (any format). ``--id`` limits the
replay to some messages,
e.g. the bench's ``BENCH_Meas`` and the manager's ``HIL_Ref`` to feed recorded measurements to
a target (a hil node target, or a real ECU) and try another estimator on the same data.
"""

from __future__ import annotations

import time
from pathlib import Path

import can

from dbc import DBC_PATH
from dbc.codec import RigCodec
from hil.errors import HilError
from hil.traces import read_frames


def replay(trace: str | Path, bus_spec: str, ids: list[str] | None = None, speed: float = 1.0,
           fast: bool = False, dbc: str | Path = DBC_PATH) -> int:
    if ":" not in bus_spec:
        raise HilError(f"--bus {bus_spec!r}: expected INTERFACE:CHANNEL")
    interface, channel = bus_spec.split(":", 1)
    if interface not in can.interfaces.VALID_INTERFACES:
        raise HilError(f"--bus {bus_spec!r}: unknown python-can interface {interface!r}")
    wanted = None
    if ids:
        codec = RigCodec(dbc, required={})
        wanted = set()
        for n in ids:
            if n in codec.by_name:
                wanted.add(codec.by_name[n].frame_id)
            else:
                try:
                    wanted.add(int(n, 16))
                except ValueError:
                    raise HilError(f"--id {n!r}: neither a message of {dbc} nor a hex ID") from None
    if not speed > 0:
        raise HilError(f"--speed {speed}: must be > 0")
    frames = (m for m in read_frames(trace) if wanted is None or m.arbitration_id in wanted)
    try:
        bus = can.Bus(interface=interface, channel=channel, fd=True)
    except Exception as exc:
        raise HilError(f"--bus {bus_spec}: cannot open: {exc}") from None
    n = 0
    try:
        if fast:
            for m in frames:
                bus.send(m)
                n += 1
        else:
            t0 = None
            w0 = time.perf_counter()
            for m in frames:
                if t0 is None:
                    t0 = m.timestamp
                due = w0 + (m.timestamp - t0) / speed
                delay = due - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                bus.send(m)
                n += 1
    finally:
        if hasattr(bus, "flush_tx_buffer"):
            bus.flush_tx_buffer()
        bus.shutdown()
    return n
