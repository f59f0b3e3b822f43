"""What every node of the CAN matrix does with its frames: the shared I/O of the bench and the target.

:class:`BusNode` holds a node's message templates, the end-to-end receive checks of the
frames it acts on (:mod:`dbc.e2e`), the references and parameter changes waiting for their
sample (:mod:`dbc.seq`), polling, and its heartbeat. The bench (``host.bench_node``) and the
target (``firmware_model.target_node``) subclass it; they never import each other.

Frames are told apart by their message (frame ID on receive, record type once decoded:
``type(frame) is HilRef``), never by their length.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import can

from dbc.codec import FrameDecodeError, MessageCodec, RigCodec
from dbc.e2e import Protector, RxMonitor
from dbc.protocol import HilRef, ParamId
from dbc.seq import PendingBySeq, seq_ahead

#: Param_Id -> parameter name, from the DBC's value table.
PARAM_NAMES: dict[int, str] = {int(p): p.name for p in ParamId}


def template(c: MessageCodec) -> can.Message:
    """A reusable message of the codec's frame (standard ID, CAN FD with bit-rate switch when the
    DBC says so); the sender sets ``timestamp`` and ``data``."""
    return can.Message(arbitration_id=c.frame_id, is_extended_id=False, is_fd=c.is_fd,
                       bitrate_switch=c.is_fd, dlc=c.length)


class BusNode:
    """A node's bus I/O.

    ``node_id``: the node's ``Param_Node`` value (HIL_Param frames for other nodes are
    ignored); ``status``: its heartbeat message; ``hot``: the per-sample frame it receives (its
    sequence counter counts frames, so a jump is a loss); ``timed``: the frames whose counter
    names the sample they take effect at (``HIL_Ref``, ``HIL_Param``).
    Subclasses implement :meth:`on_ref` and :meth:`on_param` and keep ``self.k`` (the last
    sample begun, -1 before the first).
    """

    def __init__(self, bus: can.BusABC, codec: RigCodec, T_s: float, *, node_id: int, status: str,
                 hot: str, timed: tuple[str, ...] = ("HIL_Ref", "HIL_Param"), seq_bits: int = 16) -> None:
        self.bus = bus
        self.T_s = T_s
        self.node_id = int(node_id)
        self.k = -1
        sts = codec[status]
        self._enc_sts, self._sts_msg = sts.encode, template(sts)
        self.status_every = max(1, round(0.01 / T_s))
        self.rx: dict[str, RxMonitor] = {
            name: RxMonitor(name, codec[name].length, Protector(codec[name].frame_id, codec[name].length),
                            timed=name != hot, seq_bits=seq_bits if name == hot else 16)
            for name in (hot, *timed)}
        self._ref, self._param = codec["HIL_Ref"], codec["HIL_Param"]
        self._id_ref, self._id_param = self._ref.frame_id, self._param.frame_id
        self._rx_ref, self._rx_param = self.rx["HIL_Ref"].check, self.rx["HIL_Param"].check
        self.pending = PendingBySeq()   # HIL_Ref / HIL_Param frames waiting for their sample
        self.bad_frames = 0
        self.params_refused = 0         # HIL_Param frames for this node with an unknown ID or bad value

    # -- receive -----------------------------------------------------------------------------
    def poll(self) -> int:
        """Handle every frame waiting on the bus; return how many were handled."""
        n = 0
        recv = self.bus.recv
        handle = self.handle
        while True:
            msg = recv(0.0)
            if msg is None:
                return n
            n += 1
            handle(msg)

    def handle(self, msg: can.Message) -> None:
        """One received frame (subclasses handle their hot frame first, then call this)."""
        aid = msg.arbitration_id
        try:
            if aid == self._id_ref:
                if self._rx_ref(msg.data):
                    self._at_seq(self._ref.decode(msg.data))
            elif aid == self._id_param:
                if self._rx_param(msg.data):
                    f = self._param.decode(msg.data)
                    if f.Param_Node == self.node_id:
                        self._at_seq(f)
            else:
                self.on_other(msg)
        except FrameDecodeError:
            self.bad_frames += 1

    def on_other(self, msg: can.Message) -> None:
        """A frame that is neither the hot frame nor a reference or parameter (default: ignored)."""

    def _at_seq(self, frame: Any) -> None:
        """A reference or parameter frame: now if its sample is the next one (or past), else later."""
        if seq_ahead(frame[0], self.k + 1) <= 0:
            self.apply(frame)
        else:
            self.pending.add(frame[0], frame)

    def apply_due(self, k: int) -> None:
        """Apply the held frames whose sample ``k`` has come."""
        if self.pending.items:
            for f in self.pending.due(k):
                self.apply(f)

    def apply(self, frame: Any) -> None:
        if type(frame) is HilRef:
            self.on_ref(frame)
        else:
            name = PARAM_NAMES.get(frame.Param_Id)
            if name is None or not self.on_param(name, frame.Param_Value):
                self.params_refused += 1

    def on_ref(self, f: HilRef) -> None:
        raise NotImplementedError

    def on_param(self, name: str, value: float) -> bool:
        """Apply a parameter change; False if refused (counted)."""
        raise NotImplementedError

    # -- send --------------------------------------------------------------------------------
    def evaluation_sender(self, c: MessageCodec) -> Callable[[float, bytes], None]:
        """``send(timestamp, payload)`` for an evaluation frame of ``c``, one that no node receives
        (telemetry, truth): the bus's direct path to the trace where it has one (an in-process
        run's recorder takes them, :mod:`hil.interfaces.posted`), else a message of ``c`` sent."""
        get = getattr(self.bus, "trace_poster", None)
        post = get(c) if get is not None else None
        if post is not None:
            return post
        msg = template(c)

        def send(ts: float, data: bytes) -> None:
            msg.timestamp = ts
            msg.data = bytearray(data)
            self.bus.send(msg)
        return send

    def heartbeat(self, t: float, k: int, state: int, fault: int) -> None:
        """The node's status frame of sample ``k`` (its Seq, the sample, state and fault code)."""
        s = self._sts_msg
        s.timestamp = t
        s.data = bytearray(self._enc_sts(k & 0xFFFF, k & 0xFFFFFFFF, state, fault))
        self.bus.send(s)

    def rx_stats(self) -> dict[str, dict[str, int]]:
        return {name: {**m.c.as_dict(), "last_seq": m.last} for name, m in self.rx.items()}
