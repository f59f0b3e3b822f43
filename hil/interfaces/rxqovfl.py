"""The logger's SocketCAN socket: a receive buffer sized for the run, and the kernel's drop counter.

A SocketCAN raw socket drops frames silently when its receive queue is full, and python-can
does not say so: its ``recvmsg`` asks for the receive timestamp only. :func:`watch_drops`
makes a python-can :class:`~can.interfaces.socketcan.SocketcanBus` say it:

- it asks for a receive buffer of the given size (``SO_RCVBUFFORCE`` where the process may,
  as root; else ``SO_RCVBUF``, which the kernel caps at ``net.core.rmem_max``) and reads back
  what it got (:attr:`DropWatch.rcvbuf`, with :attr:`DropWatch.capped` when it is less than
  asked: the run reports it);
- it turns on ``SO_RXQ_OVFL``: the kernel then attaches to every received frame the number of
  frames the socket has dropped so far (a 32-bit counter, ``sk_drops``), and the bus's receive
  is replaced by one that reads it beside the timestamp (:attr:`DropWatch.drops`).

The frames are built as python-can builds them (its ``dissect_can_frame``), so a received
frame is the same :class:`can.Message` as before. Linux only; elsewhere, and on other
interfaces, :func:`watch_drops` returns None.
"""

from __future__ import annotations

import select
import socket
import struct
from dataclasses import dataclass
from typing import Any

import can

SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
SO_TIMESTAMPNS = 35
_TS = struct.Struct("@ll")
_U32 = struct.Struct("@I")


@dataclass
class DropWatch:
    """What the logger's socket got and lost."""

    asked: int
    rcvbuf: int             # the receive buffer the kernel granted (bytes, as SO_RCVBUF reports it)
    drops: int = 0          # frames the kernel dropped on this socket (SO_RXQ_OVFL), so far
    truncated: int = 0      # frames whose ancillary data did not fit (never expected)

    @property
    def capped(self) -> bool:
        return self.rcvbuf < self.asked

    def as_dict(self) -> dict[str, Any]:
        return {"rcvbuf_asked": self.asked, "rcvbuf": self.rcvbuf, "capped": self.capped,
                "kernel_drops": self.drops}


def watch_drops(bus: Any, rcvbuf: int) -> DropWatch | None:
    """Size the receive buffer of a python-can SocketCAN bus and count its drops (None: not a
    SocketCAN bus, or no SO_RXQ_OVFL here)."""
    try:
        from can.interfaces.socketcan import socketcan as sc
    except ImportError:
        return None
    if not isinstance(bus, sc.SocketcanBus) or not hasattr(socket, "CMSG_SPACE"):
        return None
    sock: socket.socket = bus.socket
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, rcvbuf)
    except OSError:             # not root (CAP_NET_ADMIN): the kernel caps it at rmem_max
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
    except OSError:
        return None
    # SO_RCVBUF reports twice the size set (the kernel's bookkeeping allowance): halve it
    watch = DropWatch(rcvbuf, sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) // 2)
    anc = socket.CMSG_SPACE(_TS.size) + socket.CMSG_SPACE(_U32.size)
    mtu = sc.constants.CANFD_MTU

    def recv_internal(timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            ready, _, _ = select.select([sock], [], [], timeout)
        except OSError as error:
            raise can.CanOperationError(f"Failed to receive: {error.strerror}", error.errno) from error
        if not ready:
            return None, bus._is_filtered
        try:
            cf, ancdata, msg_flags, _addr = sock.recvmsg(mtu, anc)
        except OSError as error:
            raise can.CanOperationError(f"Error receiving: {error.strerror}", error.errno) from error
        if msg_flags & socket.MSG_CTRUNC:
            watch.truncated += 1
        ts = 0.0
        for level, kind, data in ancdata:
            if level != socket.SOL_SOCKET:
                continue
            if kind == SO_TIMESTAMPNS:
                sec, ns = _TS.unpack_from(data)
                ts = sec + ns * 1e-9
            elif kind == SO_RXQ_OVFL:
                watch.drops = _U32.unpack_from(data)[0]
        can_id, dlc, flags, payload = sc.dissect_can_frame(cf)
        ext = bool(can_id & sc.constants.CAN_EFF_FLAG)
        msg = can.Message(
            timestamp=ts, channel=bus.channel or None,
            arbitration_id=can_id & (0x1FFFFFFF if ext else 0x7FF), is_extended_id=ext,
            is_remote_frame=bool(can_id & sc.constants.CAN_RTR_FLAG),
            is_error_frame=bool(can_id & sc.constants.CAN_ERR_FLAG), is_fd=len(cf) == mtu,
            is_rx=not bool(msg_flags & socket.MSG_DONTROUTE),
            bitrate_switch=bool(flags & sc.constants.CANFD_BRS),
            error_state_indicator=bool(flags & sc.constants.CANFD_ESI), dlc=dlc, data=payload)
        return msg, bus._is_filtered

    bus._recv_internal = recv_internal
    return watch
