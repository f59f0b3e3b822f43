"""A cross-process CAN FD bus on Unix-domain datagram sockets, as a python-can interface.

For machines without SocketCAN (macOS, containers, CI kernels without CAN): every bus
object on channel NAME binds a datagram socket in the directory ``$TMPDIR/hil-uds-NAME/``
and sends each frame to every other socket there. No IP traffic at all. Registered as the
python-can interface ``hil_uds``, so ``can_logger -i hil_uds -c NAME``, ``can_viewer`` and
``cantools monitor -i hil_uds -c NAME`` work with it.

SocketCAN semantics where they matter: every other node on the channel receives each frame;
own frames come back only with ``receive_own_messages=True``; frames are timestamped on
receipt (``time.time()``); classic and FD frames with BRS/ESI, up to 64 bytes; receive
filters of exact IDs (``can_filters`` with a full mask and ``extended`` given) act as SocketCAN's kernel filters: a
bus publishes them beside its socket (``.ids``) and the senders do not send it what it refuses,
so it is not woken for them (other filters are python-can's, on receipt). Reliable and
ordered per sender: a Unix datagram socket keeps order and never drops, but a receiver's
queue is short (``net.unix.max_dgram_qlen``, 10 datagrams on some kernels), so a sender never
blocks on it: frames a receiver cannot take yet wait in a per-receiver backlog, in order, and
are flushed on every later send and receive call (and while waiting in ``recv``). Only a
receiver that stops reading for good loses frames: past ``backlog_limit`` frames (100 000)
its oldest are dropped and counted in ``dropped``, as SocketCAN drops for a socket that does
not read, instead of freezing the bus; so are the frames a peer that has gone away did not take,
and those still waiting when the bus shuts down after 2 s of trying (logged as a warning). A
peer that has gone away (its socket file refuses) is removed.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import select
import socket
import struct
import tempfile
import time
from collections import deque
from pathlib import Path
from typing import Any

from can import BusABC, CanInitializationError, CanOperationError, Message

# timestamp (sender, f64), arbitration id (u32), flags (u8), dlc (u8), length (u8), data
_log = logging.getLogger("can.hil_uds")
_HDR = struct.Struct("<dIBBB")
_AID = struct.Struct("<I")     # the arbitration id, at offset 8 (the flags at 12)
_EXT, _FD, _BRS, _ESI, _RTR, _ERR = 1, 2, 4, 8, 16, 32


def channel_dir(channel: str, root: str | None = None) -> Path:
    if not channel or "/" in channel or channel.startswith("."):
        raise CanInitializationError(f"hil_uds: bad channel name {channel!r}")
    return Path(root or os.environ.get("HIL_UDS_DIR") or tempfile.gettempdir()) / f"hil-uds-{channel}"


def _read_ids(sock_path: str) -> frozenset[int] | None:
    """The IDs a peer accepts (its ``.ids`` file beside its socket), None: all (no file, or unreadable)."""
    try:
        return frozenset(int(x) for x in Path(sock_path + ".ids").read_text().split())
    except (OSError, ValueError):
        return None


class UdsBus(BusABC):
    def __init__(self, channel: Any = "hil", receive_own_messages: bool = False, fd: bool = True,
                 root: str | None = None, rcvbuf: int = 4 << 20, backlog_limit: int = 100_000,
                 **kwargs: Any) -> None:
        self.channel_info = f"hil_uds channel {channel}"
        self.channel = str(channel)
        self._dir = channel_dir(self.channel, root)
        self._dir_s = str(self._dir)
        try:
            self._dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CanInitializationError(f"hil_uds: cannot create {self._dir}: {exc}") from None
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self.backlog_limit = int(backlog_limit)
        self._backlog: dict[str, deque[bytes]] = {}
        self.dropped = 0
        with contextlib.suppress(OSError):
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self._path = str(self._dir / f"{os.getpid()}-{id(self):x}.sock")
        try:
            self._sock.bind(self._path)
        except OSError as exc:
            raise CanInitializationError(f"hil_uds: cannot bind {self._path}: {exc}") from None
        self.receive_own_messages = receive_own_messages
        self._own: deque[Message] = deque()
        self._ids: frozenset[int] | None = None     # exact-ID receive filters (set_filters)
        self._accepts: dict[str, frozenset[int] | None] = {}     # each peer's published filters
        self._peers: list[str] = []
        self._dir_mtime = -1.0
        self._refresh()
        super().__init__(channel=channel, **kwargs)

    def _refresh(self) -> None:
        try:
            mt = os.stat(self._dir_s).st_mtime_ns
        except FileNotFoundError:
            mt = -1
        if mt == self._dir_mtime:
            return
        self._dir_mtime = mt
        try:
            self._peers = [e.path for e in os.scandir(self._dir)
                           if e.name.endswith(".sock") and e.path != self._path]
        except FileNotFoundError:
            self._peers = []
        self._accepts = {p: _read_ids(p) for p in self._peers}

    def send(self, msg: Message, timeout: float | None = None) -> None:
        flags = ((_EXT if msg.is_extended_id else 0) | (_FD if msg.is_fd else 0)
                 | (_BRS if msg.bitrate_switch else 0) | (_ESI if msg.error_state_indicator else 0)
                 | (_RTR if msg.is_remote_frame else 0) | (_ERR if msg.is_error_frame else 0))
        data = bytes(msg.data)
        aid = msg.arbitration_id
        pkt = _HDR.pack(time.time(), aid, flags, msg.dlc, len(data)) + data
        if self._backlog:
            self._flush()
        self._refresh()
        key = aid | (flags & _EXT) << 29
        accepts = self._accepts
        for peer in list(self._peers):
            ids = accepts.get(peer)
            if ids is not None and key not in ids:
                continue            # its filters refuse it: not delivered, the receiver not woken
            try:
                self._sendto(pkt, peer)
            except (FileNotFoundError, ConnectionRefusedError):
                # A node that has gone away: forget it (and its files if nobody listens).
                self._peers.remove(peer)
                with contextlib.suppress(OSError):
                    os.unlink(peer + ".ids")
                if not os.path.exists(peer):
                    continue
                with contextlib.suppress(OSError):
                    os.unlink(peer)
            except OSError as exc:
                if exc.errno in (errno.ENOENT, errno.ECONNREFUSED):
                    continue
                raise CanOperationError(f"hil_uds: send to {peer} failed: {exc}") from None
        if self.receive_own_messages:
            self._own.append(self._message(pkt, is_rx=False))

    def _sendto(self, pkt: bytes, peer: str) -> None:
        q = self._backlog.get(peer)
        if q:                                  # keep the order behind what is still waiting
            q.append(pkt)
            if len(q) > self.backlog_limit:
                q.popleft()
                self.dropped += 1
            return
        try:
            self._sock.sendto(pkt, peer)
        except BlockingIOError:
            self._backlog.setdefault(peer, deque()).append(pkt)

    def _flush(self) -> None:
        """Send what waits in the backlogs, in order, as far as the receivers take it."""
        for peer, q in list(self._backlog.items()):
            try:
                while q:
                    self._sock.sendto(q[0], peer)
                    q.popleft()
            except BlockingIOError:
                continue
            except OSError:                    # the peer has gone away: what it did not take is dropped
                self.dropped += len(q)
                q.clear()
            if not q:
                del self._backlog[peer]

    def _message(self, pkt: bytes, is_rx: bool) -> Message:
        _ts, aid, flags, dlc, n = _HDR.unpack_from(pkt)
        return Message(timestamp=time.time(), arbitration_id=aid, is_extended_id=bool(flags & _EXT),
                       is_fd=bool(flags & _FD), bitrate_switch=bool(flags & _BRS),
                       error_state_indicator=bool(flags & _ESI), is_remote_frame=bool(flags & _RTR),
                       is_error_frame=bool(flags & _ERR), dlc=dlc, data=pkt[_HDR.size:_HDR.size + n],
                       channel=self.channel, is_rx=is_rx, check=False)

    def _apply_filters(self, filters: Any) -> None:
        """Exact 11- or 29-bit IDs (mask all ones) are filtered before a frame becomes a Message, as
        SocketCAN's kernel filters do; any other filter is left to python-can's (in software)."""
        ids: set[int] | None = set()
        for f in filters or ():
            full = 0x1FFFFFFF if f.get("extended") else 0x7FF
            if "extended" not in f or f.get("can_mask", 0) & full != full:
                ids = None          # (without "extended" python-can matches both widths)
                break
            ids.add((f["can_id"] & full) | (1 << 29 if f.get("extended") else 0))
        self._ids = frozenset(ids) if ids and filters else None
        # Published beside the socket, so that the senders do not send what this bus refuses
        # (as SocketCAN's kernel filters keep such a frame off the socket: no wake-up for it).
        ids_path = self._path + ".ids"
        try:
            if self._ids is None:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(ids_path)
            else:
                tmp = ids_path + ".tmp"
                Path(tmp).write_text(" ".join(map(str, sorted(self._ids))))
                os.replace(tmp, ids_path)
        except OSError:
            pass                    # the senders send all: this bus still filters on receipt

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        if self._own:
            return self._own.popleft(), False
        ids = self._ids
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            if self._backlog:
                self._flush()
            try:
                pkt = self._sock.recv(_HDR.size + 64)
            except BlockingIOError:
                pkt = None
            except OSError as exc:
                raise CanOperationError(f"hil_uds: receive failed: {exc}") from None
            if pkt is not None:
                if ids is None or (_AID.unpack_from(pkt, 8)[0] | (pkt[12] & _EXT) << 29) in ids:
                    return self._message(pkt, is_rx=True), ids is not None
                continue                    # not for this node: dropped before it costs a Message
            if timeout == 0:
                return None, False
            wait = None if end is None else end - time.monotonic()
            if wait is not None and wait <= 0:
                return None, False
            if self._backlog:               # while frames wait in a backlog, wake up every ms to flush them
                wait = 1e-3 if wait is None else min(wait, 1e-3)
            try:
                select.select([self._sock], [], [], wait)
            except OSError as exc:
                raise CanOperationError(f"hil_uds: receive failed: {exc}") from None

    def fileno(self) -> int:
        return self._sock.fileno()

    def flush_tx_buffer(self) -> None:
        """Block (up to 2 s) until every backlog is delivered."""
        end = time.monotonic() + 2.0
        while self._backlog and time.monotonic() < end:
            self._flush()
            if self._backlog:
                time.sleep(1e-4)

    def shutdown(self) -> None:
        with contextlib.suppress(Exception):
            self.flush_tx_buffer()
        left = sum(len(q) for q in self._backlog.values())
        if left:        # receivers that did not read for 2 s: counted, and said
            self.dropped += left
            _log.warning("hil_uds %s: %d frames not delivered at shutdown (receivers not reading)",
                         self.channel, left)
        super().shutdown()
        with contextlib.suppress(OSError):
            self._sock.close()
        with contextlib.suppress(OSError):
            os.unlink(self._path + ".ids")
        with contextlib.suppress(OSError):
            os.unlink(self._path)
        with contextlib.suppress(OSError):
            self._dir.rmdir()        # only when empty: the last node out tidies up
