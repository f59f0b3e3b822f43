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
- ``recv(0)`` skips :meth:`can.BusABC.recv`'s per-frame logging and filter bookkeeping:
  the bus's filters (``can_filters``, ``set_filters``) act when a frame is delivered to its
  queue, as a CAN controller's acceptance filter or SocketCAN's kernel filter does, so a
  node that filters never sees the frames it does not want;
- :meth:`LockstepVirtualBus.drain` takes every waiting frame at once (the recorder's way);
- :meth:`LockstepVirtualBus.post_to` gives a sender a direct path to one receiver for the frames
  only it takes (the recorder's telemetry and truth): :mod:`hil.interfaces.posted`.

With a :class:`~hil.interfaces.wire.Wires` registered for its channel (:data:`WIRES`, by the
in-process run), ``send`` queues the frame on its physical channel instead, and the frame reaches
the receivers at its end of frame in emulated time (:mod:`hil.interfaces.wire`), stamped then and
with ``channel`` set to its physical channel's number (0-based, as python-can's writers expect).

Receivers must not mutate received frames (python-can's own consumers do not). It is
registered as the python-can interface ``hil_virtual``; ``tests/test_rig.py`` checks that
a run on it gives the same frames as on the stock ``virtual`` interface.
"""

from __future__ import annotations

import queue
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from can import Message
from can.interfaces.virtual import VirtualBus, channels_lock

from hil.interfaces.posted import posted_type

if TYPE_CHECKING:
    from dbc.codec import MessageCodec


class _DequeQueue:
    """The subset of ``queue.Queue`` that VirtualBus and its peers use, on a deque, with the
    receiving bus's acceptance filter (``match``: python-can's ``_matches_filters`` of the
    bus, memoised per (ID, extended)) applied when a frame is delivered."""

    __slots__ = ("accepts", "d", "match", "maxlen")

    def __init__(self, maxsize: int = 0) -> None:
        self.d: deque[Message] = deque()
        self.maxlen = maxsize
        self.match: Callable[[Message], bool] | None = None
        #: None without filters, else the memo: frame key (:func:`_key`) -> accepted.
        self.accepts: dict[int, bool] | None = None

    def wants(self, msg: Message) -> bool:
        """Whether the receiving bus's filters accept ``msg`` (always, without filters)."""
        memo = self.accepts
        if memo is None:
            return True
        key = _key(msg)
        ok = memo.get(key)
        if ok is None:
            ok = memo[key] = bool(self.match(msg))   # type: ignore[misc]
        return ok

    def put(self, item: Message, block: bool = True, timeout: float | None = None) -> None:
        if self.accepts is not None and not self.wants(item):
            return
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


_new_message = Message.__new__

#: Channel name -> the wire-time emulation of its physical channels (registered by the run).
WIRES: dict[str, Any] = {}


def _key(msg: Message) -> int:
    """What a filter decides on: the ID and the extended flag (as bit 29)."""
    return msg.arbitration_id | (0x20000000 if msg.is_extended_id else 0)


def _copy(msg: Message, ts: float, data: bytes, is_rx: bool) -> Message:
    """A received copy of ``msg``: every slot set directly (``Message.__init__``'s argument
    handling and checks cost more than the copy itself; the sender's frame was valid)."""
    m = _new_message(Message)
    m.timestamp = ts
    m.arbitration_id = msg.arbitration_id
    m.is_extended_id = msg.is_extended_id
    m.is_remote_frame = msg.is_remote_frame
    m.is_error_frame = msg.is_error_frame
    m.channel = None
    m.dlc = msg.dlc
    m.data = data
    m.is_fd = msg.is_fd
    m.is_rx = is_rx
    m.bitrate_switch = msg.bitrate_switch
    m.error_state_indicator = msg.error_state_indicator
    return m


class LockstepVirtualBus(VirtualBus):
    def __init__(self, channel: Any = None, *args: Any, rx_queue_size: int = 0, **kwargs: Any) -> None:
        super().__init__(channel, *args, rx_queue_size=rx_queue_size, **kwargs)
        # Swap our queue for the deque-backed one, in the channel's list too.
        with channels_lock:
            old = self.queue
            self.queue = _DequeQueue(rx_queue_size)   # type: ignore[assignment]
            chan = self.channel
            chan[chan.index(old)] = self.queue
        self._apply_filters(self._filters)      # can_filters given to the constructor
        self.wire = WIRES.get(self.channel_id)
        self._deliver_to = self._deliver       # bound once: the wire calls it for every frame
        self._posters: dict[int, Callable[[float, bytes], None]] = {}

    def send(self, msg: Message, timeout: float | None = None) -> None:
        if not self._open:
            self._check_if_open()
        ts = msg.timestamp if self.preserve_timestamps else time.time()
        data = bytes(msg.data)
        wire = self.wire
        if wire is not None:
            wire.submit(self, self._deliver_to, _copy(msg, ts, data, True), data, ts)
            return
        self._fanout(msg, ts, data, None)

    def post_to(self, receiver: LockstepVirtualBus, codecs: list[MessageCodec]) -> None:
        """Send the frames of ``codecs`` to ``receiver`` alone, as posted frames
        (:mod:`hil.interfaces.posted`): on the wire like any frame where there is one, else straight
        into its queue. For frames no other bus on the channel takes (the caller knows); the
        senders get the path from :meth:`trace_poster`."""
        append, wire = receiver.queue.d.append, self.wire
        for c in codecs:
            frame = posted_type(c)
            if wire is not None:
                self._posters[c.frame_id] = self._wired_poster(frame, append)
            else:
                self._posters[c.frame_id] = lambda ts, data, frame=frame: append(frame(ts, data))

    def _wired_poster(self, frame: type, append: Callable[[Any], None]) -> Callable[[float, bytes], None]:
        submit = self.wire.submit

        def post(ts: float, data: bytes) -> None:
            submit(self, append, frame(ts, data), data, ts)
        return post

    def trace_poster(self, c: MessageCodec) -> Callable[[float, bytes], None] | None:
        """``post(timestamp, payload)`` for the frames of ``c`` if :meth:`post_to` gave them a
        direct path, else None (send them as messages)."""
        return self._posters.get(c.frame_id)

    def _deliver(self, shared: Message) -> None:
        """A frame at its end of frame on the wire: to every receiver (``shared`` is stamped)."""
        if self._open:
            self._fanout(shared, shared.timestamp, shared.data, shared)

    def _fanout(self, msg: Message, ts: float, data: bytes, shared: Message | None) -> None:
        own = self.queue
        key = msg.arbitration_id | (0x20000000 if msg.is_extended_id else 0)    # as _key()
        for q in self.channel:
            if q is own:
                if self.receive_own_messages:
                    c = _copy(msg, ts, data, False)
                    c.channel = msg.channel if shared is not None else None
                    q.put_nowait(c)
                continue
            if type(q) is not _DequeQueue:        # a stock VirtualBus peer
                if shared is None:
                    shared = _copy(msg, ts, data, True)
                q.put_nowait(shared)
                continue
            memo = q.accepts
            if memo is not None:                # the receiver's acceptance filter
                ok = memo.get(key)
                if ok is None:
                    ok = q.wants(msg)
                if not ok:
                    continue
            if q.maxlen and len(q.d) >= q.maxlen:
                raise queue.Full
            if shared is None:
                shared = _copy(msg, ts, data, True)
            q.d.append(shared)

    def _apply_filters(self, filters: Any) -> None:
        """The filters act where the frame is delivered (as a CAN controller's acceptance
        filter does), so the receive side has nothing left to filter."""
        q = getattr(self, "queue", None)
        if isinstance(q, _DequeQueue):      # not yet during VirtualBus.__init__
            q.match = self._matches_filters if filters else None
            q.accepts = {} if filters else None

    def recv(self, timeout: float | None = None) -> Message | None:
        if timeout == 0:
            if not self._open:
                self._check_if_open()
            d = self.queue.d
            return d.popleft() if d else None
        return super().recv(timeout)

    def drain(self, out: list[Message]) -> None:
        """Move every frame waiting in the receive queue to ``out`` (the recorder's way).
        Frames that arrive meanwhile stay for the next call."""
        if not self._open:
            self._check_if_open()
        d = self.queue.d
        pop = d.popleft
        for _ in range(len(d)):
            out.append(pop())

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        self._check_if_open()
        try:
            return self.queue.get(block=timeout != 0, timeout=timeout), True   # filtered on delivery
        except queue.Empty:
            return None, True
