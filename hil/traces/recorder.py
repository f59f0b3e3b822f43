"""The trace recorder: every frame on the bus to a trace file, and decoded into columns.

The trace is written with python-can's writers (BLF by default, ASC, candump ``.log``),
with the frames' own timestamps, which in lockstep are the experiment's time. At the same
time each known frame is decoded with the DBC codec into per-message columns on disk, from
which :mod:`hil.results.signals` builds the signal table after the run (no second pass over the
trace). Frame counts by payload length feed the bus-load metrics.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from operator import attrgetter
from pathlib import Path

import can
import numpy as np

from dbc.codec import FrameDecodeError, MessageCodec, RigCodec
from hil.errors import OutputError
from hil.interfaces.posted import as_message
from hil.traces.blf_batch import BatchBLFWriter
from hil.traces.columns import ColumnStore, ColumnTable

TRACE_FORMATS = {"blf": ".blf", "asc": ".asc", "log": ".log"}
# zlib level of the BLF containers: 1 (fastest) costs 0.7 us a frame against 1.8 us for
# python-can's default 6, for a file 17 % larger (measured on the ECKF bench's frames).
BLF_COMPRESSION = 1
BATCH = 4096     # frames handled at once (about 0.1 s at 10 kHz)
_AID, _TS, _DATA, _FD, _ERR = (attrgetter(a) for a in ("arbitration_id", "timestamp", "data", "is_fd",
                                                        "is_error_frame"))


_HELD = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM wait while a batch is being written, so that Ctrl-C or a SIGTERM
    never leaves half a BLF container in the trace: their handlers are set aside for the
    write (a mask would not do: another thread may take the signal) and a signal that came
    meanwhile is raised again right after it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    old = {}
    for sig in _HELD:
        h = signal.getsignal(sig)
        if h is not None:           # None: not set from Python, leave it alone
            old[sig] = signal.signal(sig, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        for sig in dict.fromkeys(caught):
            signal.raise_signal(sig)


def open_writer(path: Path, fmt: str, channel: str = "can0") -> can.io.generic.MessageWriter:
    """python-can's writer for ``fmt``; ``channel`` names the interface in candump logs."""
    if fmt == "blf":
        return BatchBLFWriter(path, compression_level=BLF_COMPRESSION)
    if fmt == "asc":
        return can.ASCWriter(path)
    if fmt == "log":
        return can.CanutilsLogWriter(path, channel=channel)
    raise ValueError(f"unknown trace format {fmt!r} (expected one of {', '.join(TRACE_FORMATS)})")


def _discard(writer: can.io.generic.MessageWriter) -> None:
    """Close a writer's file whose last write failed (a full disk): what it still buffers is lost
    (the frames were counted as not written), and the file is closed now rather than by the
    garbage collector, which would report the same error again."""
    f = getattr(writer, "file", None)
    if f is not None and not f.closed:
        with contextlib.suppress(OSError):
            f.close()


def _spec(c: MessageCodec) -> tuple[tuple[str, ...], tuple[np.dtype, ...], tuple[tuple[float, float], ...]]:
    """The store's columns of a message: the timestamp (float64), then each signal's raw value."""
    dtypes, scaling = c.raw_spec()
    return ("timestamp", *c.signal_names), (np.dtype("<f8"), *dtypes), ((1.0, 0.0), *scaling)


class TraceRecorder:
    """Receives every frame of its bus, writes it to the trace and decodes it.

    Frames are taken off the bus at once and handled in batches of :data:`BATCH` (and at
    :meth:`close`): the BLF trace through :class:`~hil.traces.blf_batch.BatchBLFWriter`, the other
    formats frame by frame through python-can's writers; the decoding a whole message's
    frames at once (:meth:`~dbc.codec.MessageCodec.decode_columns`) into a
    :class:`~hil.traces.columns.ColumnStore` on disk, so memory stays flat however long the run.
    A run that stops early loses nothing: :meth:`close` writes the pending batch.
    """

    def __init__(self, bus: can.BusABC, codec: RigCodec, path: Path, fmt: str = "blf",
                 channel: str = "can0", batch: int = 0, store_dir: Path | None = None) -> None:
        self.bus = bus
        self.codec = codec
        self.path = Path(path)
        self.writer = open_writer(self.path, fmt, channel)
        self._batched = isinstance(self.writer, BatchBLFWriter)
        self.batch = batch or BATCH
        # The decoded rows: in a private temporary directory, or in ``store_dir`` (made here) for
        # another process to open (ColumnStore.keep / ColumnStore.open).
        if store_dir is not None:
            Path(store_dir).mkdir(parents=True, exist_ok=True)
        self.store = ColumnStore({c.name: _spec(c) for c in codec.by_name.values()}, directory=store_dir)
        self._codecs = dict(codec.by_id)
        self.names = {c.frame_id: c.name for c in codec.by_name.values()}
        self.frame_sizes: Counter = Counter()   # (payload length, is_fd) -> count
        self.frame_ids: Counter = Counter()
        self.unknown = 0
        self.undecodable = 0
        self.error_frames = 0
        self.frames = 0
        self.unwritten = 0          # frames that could not be written (the disk full, ...): counted
        self.write_error: str | None = None
        self.closed = False
        self._pending: list[can.Message] = []
        self._drain = getattr(bus, "drain", None)
        #: Sort each batch by timestamp (set for emulated wire time: the channels deliver in turn,
        #: and every frame delivered by a poll ends before any still on a wire).
        self.sort = False

    def poll(self) -> int:
        pending = self._pending
        n0 = len(pending)
        if self._drain is not None:
            self._drain(pending)
        else:
            recv = self.bus.recv
            while True:
                msg = recv(0.0)
                if msg is None:
                    break
                pending.append(msg)
        n = len(pending) - n0
        if len(pending) >= self.batch:
            self.flush()
        return n

    @property
    def pending(self) -> int:
        """Frames taken off the bus and not yet written."""
        return len(self._pending)

    def record(self, msg: can.Message) -> None:
        """Log one frame received elsewhere (the cross-process manager's own loop)."""
        self._pending.append(msg)
        if len(self._pending) >= self.batch:
            self.flush()

    def flush(self, most: int | None = None) -> None:
        """Write the pending frames (the first ``most`` of them) to the trace and their decoded
        rows to the store."""
        msgs = self._pending
        if not msgs:
            return
        if most is not None and most < len(msgs):
            msgs, self._pending = msgs[:most], msgs[most:]
        else:
            self._pending = []
        if self.sort:       # several wire channels deliver in turn: the trace in time order
            msgs.sort(key=_TS)
        if self.write_error is not None:        # the trace is broken off: counted, not written
            self.unwritten += len(msgs)
            return
        self.frames += len(msgs)
        with signals_held():
            try:
                self._write(msgs)
            except OSError as exc:
                self.frames -= len(msgs)
                self.unwritten += len(msgs)
                self.write_error = f"{exc.filename or self.path}: {exc.strerror or exc}"
                raise OutputError(f"writing the trace: {self.write_error}") from None

    def _write(self, msgs: list[can.Message]) -> None:
        m = len(msgs)
        aid = np.fromiter(map(_AID, msgs), dtype=np.int64, count=m)
        ts = np.fromiter(map(_TS, msgs), dtype=np.float64, count=m)
        data = list(map(_DATA, msgs))
        if self._batched:
            self.writer.write_batch(msgs, ts, aid, data)
        else:
            write = self.writer.on_message_received
            for msg in msgs:
                # The writers turn a channel name into a number by its trailing digits
                # ("vcan0" -> 1); a bus channel such as "t1a2b3" would overflow BLF's field.
                # The trace has the writer's own channel (CAN 1, or the name for candump), or the
                # physical channels' numbers that the emulated wire set (ints, 0-based).
                if type(msg.channel) is not int:
                    msg.channel = None
                write(as_message(msg))
        err = np.fromiter(map(_ERR, msgs), dtype=bool, count=m)
        if err.any():       # error frames are in the trace, not in the signal tables
            self.error_frames += int(err.sum())
            keep = np.flatnonzero(~err)
            msgs = [msgs[i] for i in keep.tolist()]
            aid, ts, data, m = aid[keep], ts[keep], [data[i] for i in keep.tolist()], len(keep)
            if not m:
                return
        size = np.fromiter(map(len, data), dtype=np.int64, count=m)
        fd = np.fromiter(map(_FD, msgs), dtype=bool, count=m)
        keys, counts = np.unique(size * 2 + fd, return_counts=True)
        for key, cnt in zip(keys.tolist(), counts.tolist(), strict=True):
            self.frame_sizes[(key >> 1, bool(key & 1))] += cnt
        ids, counts = np.unique(aid, return_counts=True)
        order = np.argsort(aid, kind="stable")      # each ID's frames, in arrival order
        start = 0
        for fid, cnt in zip(ids.tolist(), counts.tolist(), strict=True):
            self.frame_ids[fid] += cnt
            sel = order[start:start + cnt]
            start += cnt
            c = self._codecs.get(fid)
            if c is None:
                self.unknown += cnt
                continue
            got = self._decode(c, ts[sel], [data[i] for i in sel.tolist()], size[sel])
            if got is not None:
                self.store.tables[c.name].append(got)

    def _decode(self, c: MessageCodec, g_ts: np.ndarray, g_data: list, g_size: np.ndarray) -> list | None:
        """One message's frames of a batch as the store's columns (timestamps, then each signal's raw
        value, or physical value for a layout that is not compiled); None if none decodes."""
        if c.compiled:      # raw values; a longer (CAN FD padded) payload's first bytes, as decode() reads
            if g_size.min() != c.length or g_size.max() != c.length:
                ok = np.flatnonzero(g_size >= c.length)
                self.undecodable += len(g_data) - len(ok)
                if not len(ok):
                    return None
                g_ts, g_data = g_ts[ok], [bytes(g_data[i][:c.length]) for i in ok.tolist()]
            return [g_ts, *c.decode_raw_columns(b"".join(g_data), len(g_data))]
        rows, keep = [], []
        for i, d in enumerate(g_data):
            try:
                rows.append(c.decode(d))
                keep.append(i)
            except FrameDecodeError:
                self.undecodable += 1
        if not rows:
            return None
        arr = np.asarray(rows, dtype=np.float64)
        return [g_ts[keep], *(arr[:, j] for j in range(arr.shape[1]))]

    def stats(self) -> dict:
        out = {"frames": self.frames, "unknown": self.unknown, "undecodable": self.undecodable,
               "error_frames": self.error_frames}
        if self.write_error is not None:
            out.update(write_error=self.write_error, frames_unwritten=self.unwritten)
        return out

    def close(self) -> None:
        """Drain what is left on the bus, write it and close the trace properly."""
        if self.closed:
            return
        with signals_held():
            try:
                self.poll()
                self.flush()
            finally:
                self.closed = True
                try:
                    try:
                        self.writer.stop()
                    finally:
                        self.store.close_files()
                except OSError as exc:
                    _discard(self.writer)
                    if self.write_error is None:
                        self.write_error = f"{exc.filename or self.path}: {exc.strerror or exc}"
                        raise OutputError(f"closing the trace: {self.write_error}") from None

    def tables(self) -> dict[str, tuple[tuple[str, ...], ColumnTable]]:
        """Decoded rows per message name: (("timestamp", signals...), table), where the table
        gives ``len()``, ``column(j)`` and ``array()``."""
        return {name: (t.names, t) for name, t in self.store.tables.items()}
