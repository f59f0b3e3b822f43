"""python-can's BLF writer, fed a batch of CAN FD frames at a time.

:class:`can.BLFWriter` packs every frame with four ``struct`` calls and a few list appends
(about 5 us a frame here, a fifth of the one-process rig's cost at 10 kHz). The rig's
frames are CAN FD data frames whose BLF objects (``CAN_FD_MESSAGE``, 116 bytes) all have
the same size, so :meth:`BatchBLFWriter.write_batch` builds a whole batch of them with one
numpy structured array, appends it to the writer's own buffer and lets the writer's own
``_flush`` cut, compress and write the log containers. Any other kind of frame (classic
CAN, remote, error) makes the batch go through :meth:`can.BLFWriter.on_message_received`
frame by frame.

The file is byte for byte the one the stock writer makes from the same frames
(``tests/test_recorder.py``): same object layout, the same float arithmetic for the
nanosecond timestamps, the same container boundaries.
"""

from __future__ import annotations

from collections.abc import Sequence
from operator import attrgetter

import can
import numpy as np
from can.io import blf as _blf

from hil.interfaces.posted import as_message

# One CAN_FD_MESSAGE object: base header, V1 object header, CAN_FD_MSG_STRUCT (no padding).
_FD_OBJ = np.dtype({
    "names": ["magic", "header_size", "header_version", "obj_size", "obj_type",
              "time_flags", "client", "obj_version", "timestamp",
              "channel", "flags", "dlc", "arb_id", "frame_length", "bit_count", "fd_flags",
              "valid_bytes", "data"],
    "formats": ["S4", "<u2", "<u2", "<u4", "<u4", "<u4", "<u2", "<u2", "<u8",
                "<u2", "u1", "u1", "<u4", "<u4", "u1", "u1", "u1", ("u1", 64)],
    "offsets": [0, 4, 6, 8, 12, 16, 20, 22, 24, 32, 34, 35, 36, 40, 44, 45, 46, 52],
    "itemsize": 116,
})
_HEADER_SIZE = _blf.OBJ_HEADER_BASE_STRUCT.size + _blf.OBJ_HEADER_V1_STRUCT.size
assert _HEADER_SIZE + _blf.CAN_FD_MSG_STRUCT.size == _FD_OBJ.itemsize
assert _blf.CAN_FD_MSG_STRUCT.size % 4 == 0      # no padding after the object
# CAN FD payload length -> DLC code (python-can's len2dlc, as a table).
_LEN2DLC = np.array([can.util.len2dlc(n) for n in range(65)], dtype=np.uint8)
_TS, _RX, _AID, _EXT, _BRS, _ESI, _DATA, _DLC, _FD, _ERR, _RTR = (attrgetter(a) for a in (
    "timestamp", "is_rx", "arbitration_id", "is_extended_id", "bitrate_switch",
    "error_state_indicator", "data", "dlc", "is_fd", "is_error_frame", "is_remote_frame"))
_CH = attrgetter("channel")


def _channels(msgs: Sequence[can.Message], own: int) -> np.ndarray:
    """Each frame's BLF channel: ``msg.channel + 1`` where it is an int, else the writer's."""
    return np.fromiter((c + 1 if type(c) is int else own for c in map(_CH, msgs)), dtype=np.int64, count=len(msgs))


class BatchBLFWriter(can.BLFWriter):
    """A :class:`can.BLFWriter` with :meth:`write_batch`. A frame is logged on the writer's
    ``channel``, or on ``msg.channel + 1`` where that is an int (the 0-based physical channel
    the emulated wire set, numbered from 1 in BLF as python-can's writer does)."""

    def write_batch(self, msgs: Sequence[can.Message], ts: np.ndarray | None = None,
                    aid: np.ndarray | None = None, data: list | None = None) -> None:
        """Log ``msgs`` in order, as ``on_message_received`` would one by one. ``ts``,
        ``aid`` and ``data`` (their timestamps, IDs and payloads) may be given if known."""
        m = len(msgs)
        if not m:
            return
        if not all(map(_FD, msgs)) or any(map(_ERR, msgs)) or any(map(_RTR, msgs)):
            for x in msgs:
                if type(x.channel) is not int:
                    x.channel = None
                self.on_message_received(as_message(x))
            return
        if ts is None:
            ts = np.fromiter(map(_TS, msgs), dtype=np.float64, count=m)
        if self.start_timestamp is None:
            self.start_timestamp = int(float(ts[0]) * 1000) / 1000
        self.stop_timestamp = float(ts[-1])
        rel = ((ts - self.start_timestamp) * 1e9).astype(np.int64)
        np.maximum(rel, 0, out=rel)
        obj = np.zeros(m, dtype=_FD_OBJ)
        obj["magic"] = b"LOBJ"
        obj["header_size"] = _HEADER_SIZE
        obj["header_version"] = 1
        obj["obj_size"] = _FD_OBJ.itemsize
        obj["obj_type"] = _blf.CAN_FD_MESSAGE
        obj["time_flags"] = _blf.TIME_ONE_NANS
        obj["timestamp"] = rel
        obj["channel"] = _channels(msgs, self.channel)
        rx = np.fromiter(map(_RX, msgs), dtype=bool, count=m)
        obj["flags"] = np.where(rx, 0, _blf.DIR)
        if aid is None:
            aid = np.fromiter(map(_AID, msgs), dtype=np.uint32, count=m)
        aid = aid.astype(np.uint32)
        ext = np.fromiter(map(_EXT, msgs), dtype=bool, count=m)
        obj["arb_id"] = np.where(ext, aid | np.uint32(_blf.CAN_MSG_EXT), aid)
        brs = np.fromiter(map(_BRS, msgs), dtype=bool, count=m)
        esi = np.fromiter(map(_ESI, msgs), dtype=bool, count=m)
        obj["fd_flags"] = _blf.EDL | np.where(brs, _blf.BRS, 0) | np.where(esi, _blf.ESI, 0)
        if data is None:
            data = list(map(_DATA, msgs))
        size = np.fromiter(map(len, data), dtype=np.int64, count=m)
        obj["valid_bytes"] = size
        dlc = np.fromiter(map(_DLC, msgs), dtype=np.int64, count=m)
        obj["dlc"] = _LEN2DLC[np.minimum(dlc, 64)]
        payload = obj["data"]
        lo, hi = int(size.min()), int(size.max())
        if lo == hi:            # one payload size (the usual batch of one frame ID)
            payload[:, :lo] = np.frombuffer(b"".join(data), dtype=np.uint8).reshape(m, lo)
        else:                   # a few sizes: one block each
            for n in np.unique(size).tolist():
                idx = np.flatnonzero(size == n)
                if n:
                    payload[idx, :n] = np.frombuffer(b"".join([data[i] for i in idx.tolist()]),
                                                     dtype=np.uint8).reshape(len(idx), n)
        self._buffer.append(obj.tobytes())
        self._buffer_size += m * _FD_OBJ.itemsize
        self.object_count += m
        while self._buffer_size >= self.max_container_size:
            self._flush()
