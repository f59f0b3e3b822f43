"""python-can's in-process ``virtual`` bus, made cheap enough for 40 k frames per second.

:class:`LockstepVirtualBus` *is* a :class:`can.interfaces.virtual.VirtualBus`: it joins the
same named channels (stock ``virtual`` buses on the channel receive its frames and it
receives theirs), every other bus on the channel receives each frame, own messages come
back on request, and timestamps are preserved on request. Three changes matter at tens
of thousands of frames per second in one process:

- ``send`` builds one immutable copy of the frame (payload as ``bytes``, ``channel`` left
  unset so that trace writers use their own channel number without parsing a name) shared
  by all receivers, instead of a ``deepcopy`` per receiver; own-message copies are separate
  so that ``is_rx`` stays right;
- its receive queue is a ``collections.deque`` (atomic append/popleft in CPython) instead
  of a lock-and-condition ``queue.Queue``; a blocking ``recv(timeout)`` polls it;
- ``recv`` without filters skips :meth:`can.BusABC.recv`'s per-frame logging and filter
  bookkeeping.

Receivers must not mutate received frames (python-can's own consumers do not). It is
registered as the python-can interface ``hil_virtual``; ``tests/test_rig.py`` checks that
a run on it gives the same frames as on the stock ``virtual`` interface.
"""

from __future__ import annotations

import queue
import time
from collections import deque
from typing import Any

from can import Message
from can.interfaces.virtual import VirtualBus, channels_lock


class _DequeQueue:
    """The subset of ``queue.Queue`` that VirtualBus and its peers use, on a deque."""

    __slots__ = ("d", "maxlen")

    def __init__(self, maxsize: int = 0) -> None:
        self.d: deque[Message] = deque()
        self.maxlen = maxsize

    def put(self, item: Message, block: bool = True, timeout: float | None = None) -> None:
        if self.maxlen and len(self.d) >= self.maxlen:
            raise queue.Full
        self.d.append(item)

    put_nowait = put

    def get(self, block: bool = True, timeout: float | None = None) -> Message:
        d = self.d
        if d:
            return d.popleft()
        if block:
            end = None if timeout is None else time.monotonic() + timeout
            while not d:
                if end is not None and time.monotonic() >= end:
                    break
                time.sleep(50e-6)
            if d:
                return d.popleft()
        raise queue.Empty

    def get_nowait(self) -> Message:
        return self.get(block=False)

    def qsize(self) -> int:
        return len(self.d)

    def empty(self) -> bool:
        return not self.d


class LockstepVirtualBus(VirtualBus):
    def __init__(self, channel: Any = None, *args: Any, rx_queue_size: int = 0, **kwargs: Any) -> None:
        super().__init__(channel, *args, rx_queue_size=rx_queue_size, **kwargs)
        # Swap our queue for the deque-backed one, in the channel's list too.
        with channels_lock:
            old = self.queue
            self.queue = _DequeQueue(rx_queue_size)   # type: ignore[assignment]
            chan = self.channel
            chan[chan.index(old)] = self.queue

    def send(self, msg: Message, timeout: float | None = None) -> None:
        self._check_if_open()
        ts = msg.timestamp if self.preserve_timestamps else time.time()
        data = bytes(msg.data)
        shared = None
        own = self.queue
        for q in self.channel:
            if q is own:
                if not self.receive_own_messages:
                    continue
                q.put_nowait(self._copy(msg, ts, data, is_rx=False))
            else:
                if shared is None:
                    shared = self._copy(msg, ts, data, is_rx=True)
                q.put_nowait(shared)

    @staticmethod
    def _copy(msg: Message, ts: float, data: bytes, is_rx: bool) -> Message:
        return Message(timestamp=ts, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                       is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=data, is_fd=msg.is_fd,
                       bitrate_switch=msg.bitrate_switch,
                       error_state_indicator=msg.error_state_indicator, is_rx=is_rx, check=False)

    def recv(self, timeout: float | None = None) -> Message | None:
        if self._filters is None and timeout == 0:
            self._check_if_open()
            d = self.queue.d
            return d.popleft() if d else None
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        self._check_if_open()
        try:
            return self.queue.get(block=timeout != 0, timeout=timeout), False
        except queue.Empty:
            return None, False
