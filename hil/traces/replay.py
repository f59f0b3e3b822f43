"""``hil replay TRACE --bus IF:CH``: play a recorded trace back onto a bus.

The frames keep their recorded spacing, as python-can's player (``python -m can.player``)
does, with a ``--speed`` scale that the player lacks; ``--fast`` sends them as fast as the bus
takes them. The trace is read with python-can's readers (any format). ``--id`` limits the
replay to some messages,
e.g. the bench's ``BENCH_Meas`` and the manager's ``HIL_Ref`` to feed recorded measurements to
a target (a hil node target, or a real ECU) and try another estimator on the same data.
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import can

from dbc import DBC_PATH
from dbc.codec import RigCodec
from hil.errors import HilError
from hil.traces.decoding import payload_fits
from hil.traces.readers import check_trace_path, read_frames, wanted_ids, warn_stderr


def replay(trace: str | Path, bus_spec: str, ids: list[str] | None = None, speed: float = 1.0,
           fast: bool = False, dbc: str | Path = DBC_PATH) -> int:
    """Send the frames of ``trace`` onto the bus ``bus_spec`` (INTERFACE:CHANNEL); returns how
    many were sent. The arguments, the trace file and the bus are checked before the first
    frame goes out; a trace that turns out corrupt part-way stops the replay with an error
    that says how many frames were sent. A frame of a DBC message whose length is not the
    message's is not sent (a real target must not get a fragment), counted and warned about."""
    import math

    from hil.running.multiproc import bus_open_error, parse_bus
    interface, channel = parse_bus(bus_spec, in_process_ok=True)
    if not (speed > 0 and math.isfinite(speed)):
        raise HilError(f"--speed {speed}: expected a positive, finite time scale")
    check_trace_path(trace)
    codec = RigCodec(dbc, protocol=False)
    wanted = wanted_ids(codec, ids, dbc) if ids else None
    fits = _Fits(codec)
    frames = (m for m in read_frames(trace) if (wanted is None or m.arbitration_id in wanted) and fits(m))
    try:
        bus = can.Bus(interface=interface, channel=channel, fd=True)
    except Exception as exc:  # python-can and its drivers raise many types
        raise HilError(bus_open_error(bus_spec, interface, exc)) from None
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
    except HilError as exc:        # the trace is corrupt after a readable part
        raise HilError(f"{exc} (replayed {n} frames before it)") from None
    except can.CanError as exc:
        raise HilError(f"--bus {bus_spec}: sending frame {n + 1} failed: {' '.join(str(exc).split())}") from None
    finally:
        with contextlib.suppress(NotImplementedError, can.CanError):   # not every bus has a TX buffer
            bus.flush_tx_buffer()
        bus.shutdown()
        if fits.bad:
            warn_stderr(f"{trace}: did not send {sum(fits.bad.values())} frames whose length does not fit their "
                        f"message in {Path(dbc).name} ({', '.join(f'{k} {v}' for k, v in sorted(fits.bad.items()))})")
    return n


class _Fits:
    """Whether a frame may go out: one of a DBC message whose payload does not fit it (as the
    decoder judges: the message's length or its CAN FD padded size; XCP's 1 to 64 bytes) is not
    sent (a fragment of a cut trace, a foreign layout) and is counted in ``bad`` (message -> frames)."""

    def __init__(self, codec: RigCodec) -> None:
        self.codec = codec
        self.bad: dict[str, int] = {}

    def __call__(self, m: can.Message) -> bool:
        c = self.codec.by_id.get(m.arbitration_id)
        if c is None or m.is_error_frame or m.is_remote_frame or payload_fits(c, len(m.data)):
            return True
        self.bad[c.name] = self.bad.get(c.name, 0) + 1
        return False
