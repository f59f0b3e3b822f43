"""An XCP master's session on the in-process rig: ``run_experiment(exp, out, xcp_client=f)``.

``f(bus)`` runs in a thread of its own with a python-can bus (:class:`~hil.interfaces.tool_port.ToolPort`)
to hand to the master, e.g. ``pyxcp.master.Master("can", config, transport_layer_interface=bus)``.
While the rig runs, the master's frames enter the bus at the next sample boundary of experiment
time and take wire time like any other. Before the first sample, with ``[xcp] hold``, and after
the last, until ``f`` returns, the board serves the master at once with the bus's wire time set
aside (as a board serves ControlDesk while no experiment runs): the frames of these phases are
in the trace at the experiment's first and last instants.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import can

from dbc.codec import RigCodec
from firmware_model.target_node import TargetNode
from hil.interfaces.tool_port import ToolPort, send_only

XcpClient = Callable[[can.BusABC], Any]


class XcpSession:
    """The tool's port, the bus its frames are put on, its thread, and the phases it is served in."""

    def __init__(self, client: XcpClient, channel: str, interface: str, codec: RigCodec, target: TargetNode,
                 buses: list[can.BusABC]) -> None:
        if target.xcp is None:
            raise ValueError("the experiment's [xcp] is not enabled: the target has no XCP slave")
        self.port = ToolPort(channel, [codec["XCP_Res"].frame_id])
        self.bus = send_only(can.Bus(interface=interface, channel=channel, preserve_timestamps=True))
        self.target = target
        self.buses = [*buses, self.bus]     # the buses whose wire time is set aside while served at once
        self.error: BaseException | None = None
        self.result: Any = None
        self.thread = threading.Thread(target=self._run, args=(client,), name="xcp-client", daemon=True)
        self.end: str | None = None

    def _run(self, client: XcpClient) -> None:
        try:
            self.result = client(self.port)
        except BaseException as exc:    # the run re-raises it once its results are written
            self.error = exc

    def start(self) -> None:
        self.thread.start()

    def inject(self, t: float) -> None:
        """The tool's frames onto the bus, stamped ``t`` (the lockstep calls it every sample)."""
        if self.port.outbox:
            send = self.bus.send
            for m in self.port.take():
                m.timestamp = t
                send(m)

    def serve(self, t: float, done: Callable[[], bool], timeout: float) -> tuple[str, float]:
        """Serve the tool at once at experiment time ``t`` until ``done()``, the tool's thread ends or
        ``timeout`` s of wall time pass; (what ended it, the seconds it took)."""
        saved = [(b, getattr(b, "wire", None)) for b in self.buses]
        for b, _ in saved:
            if hasattr(b, "wire"):
                b.wire = None
        t0 = time.monotonic()
        try:
            while True:
                self.inject(t)
                self.target.poll()
                if done():
                    return "daq started", time.monotonic() - t0
                if not self.thread.is_alive() and not self.port.outbox:
                    return "client ended", time.monotonic() - t0
                if time.monotonic() - t0 >= timeout:
                    return "timed out", time.monotonic() - t0
                time.sleep(100e-6)
        finally:
            for b, w in saved:
                if hasattr(b, "wire"):
                    b.wire = w

    def hold(self, timeout: float) -> None:
        """Before the first sample: until the master starts DAQ (``[xcp] hold``)."""
        x = self.target.xcp
        assert x is not None
        x.hold_started = time.monotonic()
        x.hold_result, x.hold_waited = self.serve(0.0, lambda: x.slave.daq_running, timeout)
        x.hold_in_wall_time = False         # the in-process run's clock starts after it

    def finish(self, t: float, timeout: float) -> float:
        """After the last sample: until the master's session ends, then the port closes; the
        seconds it waited (not the run's)."""
        self.end, waited = self.serve(t, lambda: False, timeout)
        self.port.shutdown()
        self.thread.join(1.0)
        self.bus.shutdown()
        return waited

    def stats(self) -> dict[str, Any]:
        return {"frames_from_tool": self.port.sent, "session_end": self.end,
                **({"client_error": f"{type(self.error).__name__}: {self.error}"} if self.error else {})}
