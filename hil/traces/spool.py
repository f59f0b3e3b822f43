"""Frames kept raw as they come, for a trace written after a real-time loop.

A trace recorder's batch (BLF encoding and the decoded rows) costs about 400 us a call: more
than any period's slack on the wall clock, and, in a thread, it holds the interpreter that the
loop needs. :class:`FrameSpool` costs about a microsecond and a half a frame: each frame's time
stamp, ID, flags and payload go into a preallocated chunk of :data:`CHUNK` frames in memory; a
full chunk is written to ``DIR/spool-NNNNN.npy`` by a helper thread (the write releases the
interpreter; measured: no append waits on it) and its memory serves again, so memory stays at
two chunks however long the run (a third is made, in the loop, only if the disk falls a whole
chunk behind). :meth:`replay` gives the frames back as python-can Messages, in
order, for the recorder after the loop. A process killed outright leaves the chunks written so
far (numpy ``.npy`` files of :data:`DTYPE`); the chunk in memory is lost with it, and the run
says its logger's results are missing.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np

CHUNK = 1 << 16            # frames per chunk (5.2 MB)
WRITE_BYTES = 1 << 18      # bytes per write call of the helper thread
DTYPE = np.dtype([("ts", "<f8"), ("aid", "<u4"), ("flags", "u1"), ("dlc", "u1"), ("len", "u1"),
                  ("pad", "u1"), ("data", "S64")])
_EXT, _FD, _BRS, _ESI, _RTR, _ERR, _RX = 1, 2, 4, 8, 16, 32, 64


class FrameSpool:
    """Frames appended one by one; :meth:`replay` gives them back in order and removes the files."""

    def __init__(self, directory: Path) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.frames = 0
        self._files: list[Path] = []
        self._writer: threading.Thread | None = None
        self._todo: queue.SimpleQueue = queue.SimpleQueue()
        self._failed: dict[Path, np.ndarray] = {}       # chunks whose file could not be written
        self._error: OSError | None = None
        self._spare = _touched(np.empty(CHUNK, DTYPE))
        self._use(_touched(np.empty(CHUNK, DTYPE)))
        self._start_writer()

    def _start_writer(self) -> None:
        self._writer = threading.Thread(target=self._write_chunks, name="spool-writer", daemon=True)
        self._writer.start()

    def _use(self, chunk: np.ndarray) -> None:
        self._cur = chunk
        self._ts, self._aid, self._flags, self._dlc, self._len, self._data = (
            chunk["ts"], chunk["aid"], chunk["flags"], chunk["dlc"], chunk["len"], chunk["data"])
        self._i = 0

    def append(self, msg: can.Message, ts: float | None = None, rx: bool | None = None) -> None:
        """One frame, at ``ts`` (default its own time stamp), received or sent (``rx``, default its
        own ``is_rx``). OSError: a chunk before could not be written."""
        i = self._i
        if i == CHUNK:
            self._hand_over()
            i = 0
        self._ts[i] = msg.timestamp if ts is None else ts
        self._aid[i] = msg.arbitration_id
        self._flags[i] = ((_EXT if msg.is_extended_id else 0) | (_FD if msg.is_fd else 0)
                          | (_BRS if msg.bitrate_switch else 0) | (_ESI if msg.error_state_indicator else 0)
                          | (_RTR if msg.is_remote_frame else 0) | (_ERR if msg.is_error_frame else 0)
                          | (_RX if (msg.is_rx if rx is None else rx) else 0))
        self._dlc[i] = msg.dlc
        d = msg.data
        self._len[i] = len(d)
        self._data[i] = bytes(d)
        self._i = i + 1
        self.frames += 1

    def _hand_over(self) -> None:
        """The full chunk to the helper thread (to its file), the spare one in use."""
        if self._error is not None:
            raise self._error
        full = self._cur
        path = self.dir / f"spool-{len(self._files):05d}.npy"
        self._files.append(path)
        spare, self._spare = self._spare, None
        self._use(spare if spare is not None else _touched(np.empty(CHUNK, DTYPE)))
        self._todo.put((full, path))

    def _write_chunks(self) -> None:
        """The helper thread: each chunk to its file, unbuffered, so that the writes run without the
        interpreter (numpy's own writers hold it for the whole chunk: measured, 5 ms)."""
        while (job := self._todo.get()) is not None:
            chunk, path = job
            try:
                with open(path, "wb", buffering=0) as f:
                    np.lib.format.write_array_header_1_0(f, np.lib.format.header_data_from_array_1_0(chunk))
                    view = memoryview(chunk).cast("B")
                    for start in range(0, len(view), WRITE_BYTES):
                        f.write(view[start:start + WRITE_BYTES])
            except OSError as exc:
                exc.filename = exc.filename or str(path)
                self._failed[path] = chunk      # kept in memory for the replay (not reused)
                with contextlib.suppress(OSError):
                    path.unlink()               # the partial file: its blocks back to a full disk
                self._error = exc
                continue
            self._spare = chunk         # written: its memory serves again

    def _join(self) -> None:
        if self._writer is not None:
            self._todo.put(None)
            self._writer.join()
            self._writer = None
        if self._error is not None:
            raise self._error

    def __len__(self) -> int:
        return self.frames

    @property
    def failed(self) -> OSError | None:
        """The error of a chunk that could not be written (its frames are kept for the replay)."""
        return self._error

    def replay(self, batch: int = 4096) -> Iterator[list[can.Message]]:
        """The frames in order, in lists of at most ``batch`` (a chunk that could not be written
        from memory); each chunk file is removed once read (OSError: a chunk file cannot be read)."""
        with contextlib.suppress(OSError):      # the error was said when it happened (``failed``)
            self._join()
        for path in self._files:
            arr = self._failed.pop(path, None)
            if arr is None:
                arr = np.load(path, mmap_mode="r")
            for start in range(0, CHUNK, batch):
                yield _messages(arr[start:start + batch])
            del arr
            with contextlib.suppress(OSError):
                path.unlink()
        self._files.clear()
        for start in range(0, self._i, batch):
            yield _messages(self._cur[start:min(self._i, start + batch)])
        self._i = 0
        with contextlib.suppress(OSError):
            self.dir.rmdir()

    def discard(self) -> None:
        """Remove the chunk files without reading them."""
        with contextlib.suppress(OSError):
            self._join()
        for path in self._files:
            with contextlib.suppress(OSError):
                path.unlink()
        self._files.clear()
        self._i = 0
        with contextlib.suppress(OSError):
            self.dir.rmdir()


def _touched(chunk: np.ndarray) -> np.ndarray:
    """``chunk`` with every page faulted in now, not in the loop (a fresh 2 MB huge page can take
    milliseconds to fault in: measured here, 6 ms)."""
    chunk.view(np.uint8)[:] = 0
    return chunk


def _messages(rows: np.ndarray) -> list[can.Message]:
    out = []
    for ts, aid, fl, dlc, n, data in zip(rows["ts"].tolist(), rows["aid"].tolist(), rows["flags"].tolist(),
                                         rows["dlc"].tolist(), rows["len"].tolist(), rows["data"].tolist(),
                                         strict=True):
        out.append(can.Message(timestamp=ts, arbitration_id=aid, is_extended_id=bool(fl & _EXT),
                               is_fd=bool(fl & _FD), bitrate_switch=bool(fl & _BRS),
                               error_state_indicator=bool(fl & _ESI), is_remote_frame=bool(fl & _RTR),
                               is_error_frame=bool(fl & _ERR), is_rx=bool(fl & _RX), dlc=dlc,
                               data=data[:n].ljust(n, b"\0"), check=False))
    return out
