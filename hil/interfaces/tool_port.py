"""A tool's port on the in-process bus: a python-can bus an XCP master (pyxcp) runs on, in its
own thread, while the rig runs in lockstep virtual time.

It is a stock python-can ``virtual`` bus on the run's channel with two changes:

- what it sends waits in an outbox until the lockstep takes it at the next sample (or, while
  the run holds before its first sample or after its last, at once) and puts it on the bus,
  stamped then: the tool's frames enter the emulated bus in experiment time, arbitrate and take
  wire time like any other, and a run stays one thread on its side;
- its receive queue keeps only the frames it accepts (``ids``: XCP's response identifier), so a
  run's 40 000 frames a second do not wake the tool's thread.

Its ``recv`` blocks in a ``queue.Queue`` (a condition, not a poll), so a waiting tool costs the
rig nothing.
"""

from __future__ import annotations

import queue
from collections import deque
from collections.abc import Iterable
from typing import Any

from can import Message
from can.interfaces.virtual import VirtualBus, channels_lock


class _AcceptQueue(queue.Queue):
    """A receive queue that keeps the frames of some identifiers only (an acceptance filter)."""

    def __init__(self, ids: Iterable[int]) -> None:
        super().__init__()
        self.ids = frozenset(ids)

    def put(self, item: Message, block: bool = True, timeout: float | None = None) -> None:
        if item.arbitration_id in self.ids:
            super().put(item, block, timeout)

    def put_nowait(self, item: Message) -> None:
        self.put(item, False)


class ToolPort(VirtualBus):
    """The port of an external tool on in-process channel ``channel``, receiving ``ids``."""

    def __init__(self, channel: str, ids: Iterable[int], **kwargs: Any) -> None:
        super().__init__(channel, preserve_timestamps=True, **kwargs)
        with channels_lock:
            old = self.queue
            self.queue = _AcceptQueue(ids)
            self.channel[self.channel.index(old)] = self.queue
        self.outbox: deque[Message] = deque()
        self.sent = 0

    def send(self, msg: Message, timeout: float | None = None) -> None:
        self._check_if_open()
        self.outbox.append(Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                                   is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch, data=bytes(msg.data),
                                   check=True))
        self.sent += 1

    def take(self) -> list[Message]:
        """The frames the tool has sent since the last call, in order."""
        out = []
        box = self.outbox
        while box:
            out.append(box.popleft())
        return out


class _Sink:
    """A receive queue that keeps nothing (a bus that only sends)."""

    def put(self, item: Message, block: bool = True, timeout: float | None = None) -> None:
        pass

    put_nowait = put

    def qsize(self) -> int:
        return 0

    def empty(self) -> bool:
        return True


def send_only(bus: VirtualBus) -> VirtualBus:
    """``bus`` (an in-process virtual bus) made send-only: what the channel carries is not kept for
    it (a bus nobody reads would hold every frame of the run)."""
    with channels_lock:
        old = bus.queue
        bus.queue = _Sink()      # type: ignore[assignment]
        bus.channel[bus.channel.index(old)] = bus.queue
    return bus
