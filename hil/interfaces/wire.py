"""Wire time on the in-process bus: CAN channels that take bit time, arbitrate and deliver late.

A :class:`Wires` holds the physical channels of a CAN layout. A frame sent on the in-process
bus (:class:`~hil.interfaces.virtual.LockstepVirtualBus` with a wire) is queued on its channel
(by frame ID) at its ``timestamp``, the instant its sender queued it in experiment time. Each
channel is a CAN bus:

- it carries one frame at a time, for the frame's bit time at the channel's nominal and data
  rates with the actual stuff bits of its identifier and payload (:class:`dbc.bitstream.FrameTimer`:
  SOF to intermission, ISO 11898-1);
- when it goes idle, the frames queued by then arbitrate: the lowest identifier wins (equal
  identifiers: the first queued); a frame in flight is never pre-empted;
- a frame is delivered to every receiver at its end of frame (after the intermission), with that
  instant as its timestamp, so the trace shows the bus as it was.

A frame hit by a bit error (:meth:`Wires.hit_next`, the ``error_frame`` fault) is sent up to its
CRC delimiter, where the receivers' CRC check fails; an error frame follows (error flag 6 bits,
the other nodes' echo up to 6 more, delimiter 8, intermission 3: 23 bits at the nominal rate,
ISO 11898-1 clause 10.4.4), delivered to every receiver as python-can's error frame, and the
frame is transmitted again, arbitrating anew (automatic retransmission).

Each sender has a transmit queue of :data:`TX_DEPTH` frames per channel (a CAN controller's TX
FIFO, SocketCAN's ``txqueuelen``); a frame sent to a full queue is dropped and counted
(:attr:`Wires.dropped`), never silently.

Time advances only when the lockstep asks: :meth:`Wires.run_until` decides the frames that
start before ``t`` and delivers those that end by ``t``. Frames queued at ``t`` itself therefore
take part in the arbitration at ``t``.

Each channel keeps, in memory that does not grow with the frames, what the bus metrics need
(:func:`hil.results.bustiming.bus_timing`): per frame ID the count, the summed and largest
latency (queued to end of frame: queueing plus wire time) and a histogram of it in 1 us bins
(for percentiles; the last bin holds the rest), the summed wire time; and the busy time in each
10 ms window (a frame counts in the window it starts in, as can-utils' canbusload counts frames
per interval). The per-frame figures are appended to a flat buffer on the hot path and folded
into the per-ID statistics with numpy every :data:`FOLD` frames and when they are read.

The hot path is lean on purpose (it runs 40,000 times a simulated second at 10 kHz): a queue
entry is a short list, a frame that starts and ends before the time asked is started and
delivered in one step, a sender's transmit queue is counted only when the channel's queue could
hold :data:`TX_DEPTH` of its frames, and the stuff bits are counted through linked tables, a
subscript a byte (:class:`dbc.bitstream.FrameTimer`). A numba kernel for the stuff bits was tried
twice and is not used: in the rig it was no faster than the table walk (docs/performance.md).
"""

from __future__ import annotations

import math
from array import array
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from can import Message

from dbc.bitstream import TAIL_BITS as FRAME_TAIL_BITS
from dbc.bitstream import FrameTimer
from dbc.layouts import CanChannel

TX_DEPTH = 32
WINDOW = 0.01           # s, the bus-load window
HIST_BINS = 20000       # 1 us bins: latencies up to 20 ms
FOLD = 8192             # frames between two folds of the per-frame buffer into the statistics

# An entry of a channel's queue: [ready, can_id, deliver, msg, sender, errors], with its end
# appended once on the wire; errors: bit errors still to come (-1: an error frame itself).
_READY, _ID, _DELIVER, _MSG, _SENDER, _ERRORS, _END = range(7)
ERROR_FRAME_BITS = 23       # error flag 6 + echo up to 6 + delimiter 8 + intermission 3, nominal rate
# the frame's tail after the CRC delimiter (ACK slot, ACK delimiter, EOF 7, intermission 3): not sent
# before the error frame
TAIL_BITS = FRAME_TAIL_BITS - 1


def _arbitrate(pending: list[list[Any]], busy_until: float) -> tuple[list[Any], float]:
    """The frame that wins the bus when it next goes idle, and that instant: the lowest ID among
    the frames queued by then (equal IDs: the first queued, which is the first in the queue)."""
    ready = min([e[_READY] for e in pending])
    s = ready if ready > busy_until else busy_until
    win = None
    for e in pending:
        if e[_READY] <= s and (win is None or e[_ID] < win[_ID]):
            win = e
    return win, s


class WireChannel:
    """One physical channel: its queue, its clock and its log."""

    __slots__ = ("_stats", "busy_cum", "busy_until", "channel", "error_frames", "index", "inflight", "log",
                 "marks", "next_mark", "now", "pending", "seconds", "timer")

    def __init__(self, index: int, channel: CanChannel) -> None:
        self.index = index
        self.channel = channel
        self.timer = FrameTimer(channel.nominal_bitrate, channel.data_bitrate)
        self.pending: list[list[Any]] = []
        self.inflight: list[Any] | None = None     # the entry on the wire, with its end appended
        self.busy_until = -1e300
        self.now = -1e300               # decisions are made up to here
        #: frame ID -> [count, summed latency, largest latency, summed wire time, histogram (1 us bins,
        #: up to the largest latency's; the last of HIST_BINS holds the rest)]
        self._stats: dict[int, list[Any]] = {}
        self.log = array("d")           # (ID, latency, wire time) per frame since the last fold
        # busy time: the running sum, and its value at each WINDOW boundary crossed (from t = 0)
        self.busy_cum = 0.0
        self.marks = array("d")
        self.next_mark = WINDOW
        self.error_frames = 0
        self.seconds = self.timer.seconds

    @property
    def stats(self) -> dict[int, list[Any]]:
        """Per frame ID: [count, summed latency, largest latency, summed wire time, histogram]."""
        self.fold()
        return self._stats

    @property
    def busy(self) -> array:
        """Busy time in each WINDOW from t = 0 up to the last transmission (a transmission counts in
        the window it starts in; empty if there was none)."""
        out, prev = array("d"), 0.0
        if not self.busy_cum:
            return out
        for m in self.marks:
            out.append(m - prev)
            prev = m
        out.append(self.busy_cum - prev)
        return out

    def fold(self) -> None:
        """Fold the per-frame buffer into the per-ID statistics (and empty it)."""
        if not self.log:
            return
        a = np.frombuffer(self.log, dtype=np.float64).reshape(-1, 3)
        fids, inv = np.unique(a[:, 0].astype(np.int64), return_inverse=True)
        lat, dur = a[:, 1], a[:, 2]
        bins = np.minimum((lat * 1e6).astype(np.int64), HIST_BINS - 1)
        for j, fid in enumerate(fids.tolist()):
            sel = inv == j
            st = self._stats.get(fid)
            if st is None:
                st = self._stats[fid] = [0, 0.0, 0.0, 0.0, np.zeros(0, dtype=np.int64)]
            lj = lat[sel]
            st[0] += int(lj.size)
            st[1] += float(lj.sum())
            st[2] = max(st[2], float(lj.max()))
            st[3] += float(dur[sel].sum())
            h = np.bincount(bins[sel])          # up to the largest latency's bin: a few hundred
            if h.size > st[4].size:
                st[4] = np.concatenate([st[4], np.zeros(h.size - st[4].size, dtype=np.int64)])
            st[4][:h.size] += h
        del a
        self.log = array("d")

    def run(self, t: float, stop_id: int = -1) -> bool:
        """Start the frames that start before ``t``, deliver those that end by ``t``. With
        ``stop_id``, return True right after delivering a frame of that ID."""
        if self.inflight is not None:
            done = self._land(t, stop_id)
            if done is not None:
                return done
        pending = self.pending
        while pending:
            busy_until = self.busy_until
            if len(pending) == 1:
                win = pending[0]
                s = win[_READY]
                if s < busy_until:
                    s = busy_until
                if s >= t:
                    break
            else:
                win, s = _arbitrate(pending, busy_until)
                if s >= t:
                    break
            self.now = s
            msg = win[_MSG]
            dur = self.seconds(win[_ID], msg.data, msg.is_fd, msg.bitrate_switch, msg.is_extended_id)
            if s >= self.next_mark:
                self._mark(s)
            if win[_ERRORS] > 0:        # a bit error: up to the CRC delimiter, then the error frame
                win[_ERRORS] -= 1
                win = self._error_frame(win, s, dur)
                end = win[_END]
                self.busy_cum += end - s
            else:
                if len(pending) == 1:
                    pending.clear()
                else:
                    pending.remove(win)
                end = s + dur
                self.busy_cum += dur
                self.log.extend((win[_ID], end - win[_READY], dur))
                if len(self.log) >= 3 * FOLD:
                    self.fold()
            self.busy_until = end
            if end > t:             # on the wire at t (t > s, finite): decided up to t
                win.append(end)
                self.inflight = win
                self.now = t
                return False
            msg = win[_MSG]
            msg.timestamp = end
            win[_DELIVER](msg)
            if win[_ID] == stop_id and win[_ERRORS] >= 0:
                return True
        if t > self.now and t != math.inf:  # a frame queued later "in the past" is queued at t
            self.now = t
        return False

    def _land(self, t: float, stop_id: int) -> bool | None:
        """The frame on the wire: delivered if it ends by ``t`` (None: go on; True: it was a
        ``stop_id`` frame), else the channel is decided up to ``t`` (False)."""
        f = self.inflight
        end = f[_END]
        if end > t:
            if t > self.now and t != math.inf:
                self.now = t
            return False
        self.inflight = None
        msg = f[_MSG]
        msg.timestamp = end
        f[_DELIVER](msg)
        return True if f[_ID] == stop_id and f[_ERRORS] >= 0 else None

    def _mark(self, s: float) -> None:
        """Windows crossed before a transmission that starts at ``s``: their busy sums so far."""
        while s >= self.next_mark:
            self.marks.append(self.busy_cum)
            self.next_mark += WINDOW

    def _error_frame(self, win: list[Any], s: float, dur: float) -> list[Any]:
        """The failed attempt of ``win`` and the error frame after it, as a queue entry on the wire
        (delivered as python-can's error frame on this channel)."""
        self.error_frames += 1
        nom = self.channel.nominal_bitrate
        end = s + dur - TAIL_BITS / nom + ERROR_FRAME_BITS / nom
        err = Message(timestamp=end, is_error_frame=True, arbitration_id=0, dlc=0, check=False)
        err.channel = self.index
        err.is_rx = True
        return [s, win[_ID], win[_DELIVER], err, win[_SENDER], -1, end]

    def queued_by(self, key: int) -> int:
        """Frames of sender ``key`` queued or on the wire (its transmit queue)."""
        n = sum(1 for e in self.pending if e[_SENDER] == key)
        f = self.inflight
        return n + (f is not None and f[_SENDER] == key and f[_ERRORS] >= 0)


class Wires:
    """The channels of a layout; ``route``: frame ID -> channel number (0-based; IDs not in it go
    on channel 0)."""

    def __init__(self, channels: Sequence[CanChannel], route: Mapping[int, int]) -> None:
        self.channels = [WireChannel(i, c) for i, c in enumerate(channels)]
        self.route = dict(route)
        self._chan = {i: self.channels[c] for i, c in self.route.items()}    # frame ID -> its channel
        self.dropped: Counter = Counter()       # (sender name, frame ID) -> frames dropped on a full TX queue
        self.names: dict[int, str] = {}         # sender id -> a name for reports
        self._hits: Counter = Counter()         # (sender id, frame ID) -> bit errors for its next frame

    def channel_of(self, can_id: int) -> int:
        return self.route.get(can_id, 0)

    def hit_next(self, sender: Any, can_id: int) -> None:
        """The next frame ``sender`` queues with ``can_id`` gets a bit error on the wire (and is
        retransmitted after the error frame)."""
        self._hits[(id(sender), can_id)] += 1

    def submit(self, sender: Any, deliver: Callable[[Any], None], msg: Any, data: bytes, ready: float) -> bool:
        """Queue ``msg`` (a copy the receivers will share, its payload ``data``; ``deliver`` hands
        it to them; its ``channel`` is set to the channel's number) at ``ready``. False if the
        sender's transmit queue on that channel is full (dropped, counted)."""
        can_id = msg.arbitration_id
        ch = self._chan.get(can_id) or self.channels[0]
        msg.channel = ch.index
        pending = ch.pending
        key = id(sender)
        if len(pending) >= TX_DEPTH - 1 and ch.queued_by(key) >= TX_DEPTH:
            self.dropped[(self.names.get(key, "?"), can_id)] += 1
            return False
        if ready < ch.now:          # sent "in the past" (a frame held back by a fault): queued now
            ready = ch.now
        errors = self._hits.pop((key, can_id), 0) if self._hits else 0
        pending.append([ready, can_id, deliver, msg, key, errors])
        return True

    def run_until(self, t: float) -> None:
        """Every channel up to ``t``."""
        for ch in self.channels:
            if ch.inflight is not None or ch.pending:
                ch.run(t)
            elif ch.now < t != math.inf:      # idle: run to t at once
                ch.now = t

    def run_channel(self, index: int, t: float, stop_id: int) -> bool:
        """One channel up to ``t``, stopping right after a frame of ``stop_id`` is delivered (the
        lockstep binds ``channels[index].run`` directly)."""
        return self.channels[index].run(t, stop_id)

    def backlog(self) -> int:
        """Frames queued or on the wire, all channels."""
        return sum(len(c.pending) + (c.inflight is not None) for c in self.channels)

    def log(self) -> list[dict[str, Any]]:
        """Per channel: its name and bit rates, the per-ID statistics and the busy time per window."""
        return [{"name": c.channel.name, "nominal_bitrate": c.channel.nominal_bitrate,
                 "data_bitrate": c.channel.data_bitrate, "stats": c.stats, "busy": c.busy,
                 "error_frames": c.error_frames} for c in self.channels]
