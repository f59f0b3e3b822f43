"""Frames that only the trace takes, posted to the recorder's bus without a python-can ``Message``.

In one process the telemetry and ground-truth frames (``TGT_Telemetry``, ``BENCH_Truth``) have
a single receiver: the recorder. Sent as messages, each costs a ``Message`` for the sender, a
received copy and a walk over every bus on the channel to find that no node's acceptance filter
takes it, about 3 us a frame, two frames a sample at 10 kHz.

A :class:`PostedFrame` is the received copy the recorder would have had, and nothing else: its
timestamp, payload and physical channel are its own (slots); everything else (ID, length, CAN FD
flags, received) is its message's, as class attributes of a type made once per message
(:func:`posted_type`). The recorder and the BLF writer read it as they read a received
``Message``; :meth:`PostedFrame.to_message` makes one for python-can's other writers.

The frame still takes its wire time: :meth:`hil.interfaces.virtual.LockstepVirtualBus.post_to`
queues it on its physical channel like any frame (it arbitrates, occupies the wire, is counted in
the bus timing, and reaches the trace at its end of frame); without wire time it reaches the
recorder's queue at once, where a sent message would have. The trace is byte for byte the one the
messages give (``tests/test_posted.py``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from can import Message

if TYPE_CHECKING:
    from dbc.codec import MessageCodec


class PostedFrame:
    """A received CAN (FD) data frame as the recorder reads it: ``timestamp``, ``data`` (bytes)
    and ``channel`` per frame, the rest from its message's type (:func:`posted_type`)."""

    __slots__ = ("channel", "data", "timestamp")
    arbitration_id: int = 0
    dlc: int = 0
    is_fd: bool = False
    bitrate_switch: bool = False
    is_extended_id: bool = False
    is_remote_frame = False
    is_error_frame = False
    error_state_indicator = False
    is_rx = True

    def __init__(self, timestamp: float, data: bytes, channel: Any = None) -> None:
        self.timestamp = timestamp
        self.data = data
        self.channel = channel

    def to_message(self) -> Message:
        """The same frame as a python-can ``Message`` (for writers that want one)."""
        return Message(timestamp=self.timestamp, arbitration_id=self.arbitration_id,
                       is_extended_id=self.is_extended_id, dlc=self.dlc, data=self.data,
                       is_fd=self.is_fd, bitrate_switch=self.bitrate_switch, is_rx=True,
                       channel=self.channel, check=False)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(timestamp={self.timestamp!r}, data={self.data.hex()}, channel={self.channel!r})"


def posted_type(c: MessageCodec) -> type[PostedFrame]:
    """The posted-frame type of one message: its ID, length and CAN FD flags as class attributes,
    as :func:`dbc.node.template` sets them on a message (a standard ID)."""
    return type(f"Posted{c.name}", (PostedFrame,), {
        "__slots__": (), "arbitration_id": c.frame_id, "dlc": c.length, "is_fd": c.is_fd,
        "bitrate_switch": c.is_fd, "is_extended_id": False})


def as_message(msg: Any) -> Any:
    """``msg`` as a python-can ``Message`` if it is a posted frame, else as it is."""
    return msg.to_message() if isinstance(msg, PostedFrame) else msg
