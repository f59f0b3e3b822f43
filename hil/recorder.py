"""The trace recorder: every frame on the bus to a trace file, and decoded into columns.

The trace is written with python-can's writers (BLF by default, ASC, candump ``.log``),
with the frames' own timestamps, which in lockstep are the experiment's time. At the same
time each known frame is decoded with the DBC codec into per-message row blocks, from
which :mod:`hil.signals` builds the signal table after the run (no second pass over the
trace). Frame counts by payload length feed the bus-load metrics.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import can
import numpy as np

from dbc.codec import FrameDecodeError, RigCodec

TRACE_FORMATS = {"blf": ".blf", "asc": ".asc", "log": ".log"}
_BLOCK = 8192


def open_writer(path: Path, fmt: str, channel: str = "can0") -> can.io.generic.MessageWriter:
    """python-can's writer for ``fmt``; ``channel`` names the interface in candump logs."""
    if fmt == "blf":
        return can.BLFWriter(path)
    if fmt == "asc":
        return can.ASCWriter(path)
    if fmt == "log":
        return can.CanutilsLogWriter(path, channel=channel)
    raise ValueError(f"unknown trace format {fmt!r} (expected one of {', '.join(TRACE_FORMATS)})")


class MessageColumns:
    """Rows (timestamp, signal values...) of one message, kept in float64 blocks."""

    __slots__ = ("blocks", "names", "rows")

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.rows: list[tuple] = []
        self.blocks: list[np.ndarray] = []

    def add(self, row: tuple) -> None:
        rows = self.rows
        rows.append(row)
        if len(rows) >= _BLOCK:
            self.blocks.append(np.asarray(rows, dtype=np.float64))
            rows.clear()

    def array(self) -> np.ndarray:
        if self.rows:
            self.blocks.append(np.asarray(self.rows, dtype=np.float64))
            self.rows.clear()
        if not self.blocks:
            return np.empty((0, len(self.names) + 1))
        if len(self.blocks) > 1:
            self.blocks = [np.concatenate(self.blocks)]
        return self.blocks[0]


class TraceRecorder:
    """Receives every frame of its bus, writes it to the trace and decodes it."""

    def __init__(self, bus: can.BusABC, codec: RigCodec, path: Path, fmt: str = "blf",
                 channel: str = "can0") -> None:
        self.bus = bus
        self.codec = codec
        self.path = Path(path)
        self.writer = open_writer(self.path, fmt, channel)
        self._write = self.writer.on_message_received
        self.columns: dict[int, MessageColumns] = {
            c.frame_id: MessageColumns(c.signal_names) for c in codec.by_name.values()}
        self._decoders = {fid: c.decode for fid, c in codec.by_id.items()}
        self.names = {c.frame_id: c.name for c in codec.by_name.values()}
        self.frame_sizes: Counter = Counter()   # (payload length, is_fd) -> count
        self.frame_ids: Counter = Counter()
        self.unknown = 0
        self.undecodable = 0
        self.frames = 0
        self.closed = False

    def poll(self) -> int:
        n = 0
        recv = self.bus.recv
        while True:
            msg = recv(0.0)
            if msg is None:
                return n
            n += 1
            self.record(msg)

    def record(self, msg: can.Message) -> None:
        if msg.channel is not None:
            # The writers turn a channel name into a number by its trailing digits ("vcan0" ->
            # 1); a bus channel such as "t1a2b3" would overflow BLF's field. The trace has one
            # channel: the writer's own (CAN 1, or the name given for candump logs).
            msg.channel = None
        self._write(msg)
        self.frames += 1
        aid = msg.arbitration_id
        self.frame_ids[aid] += 1
        self.frame_sizes[(len(msg.data), msg.is_fd)] += 1
        dec = self._decoders.get(aid)
        if dec is None:
            self.unknown += 1
            return
        try:
            self.columns[aid].add((msg.timestamp, *dec(msg.data)))
        except FrameDecodeError:
            self.undecodable += 1

    def stats(self) -> dict:
        return {"frames": self.frames, "unknown": self.unknown, "undecodable": self.undecodable}

    def close(self) -> None:
        """Drain what is left on the bus and close the trace properly."""
        if self.closed:
            return
        try:
            self.poll()
        finally:
            self.writer.stop()
            self.closed = True

    def tables(self) -> dict[str, tuple[tuple[str, ...], np.ndarray]]:
        """Decoded rows per message name: (("timestamp", signals...), array)."""
        return {self.names[fid]: (("timestamp", *c.names), c.array())
                for fid, c in self.columns.items()}
