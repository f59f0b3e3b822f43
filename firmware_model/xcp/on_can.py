"""XCP on CAN for the target node: the slave's packets in and out of CAN frames.

One identifier each way (``XCP_Cmd`` master -> slave, ``XCP_Res`` slave -> master, from the
DBC); a slave packet is padded to 8 bytes on classic CAN and to the next CAN FD length on
CAN FD (XCP on CAN: the DLC may be larger than the packet). Responses are stamped at the
command's timestamp (the board answers between two tasks), DTOs with the task's frames.

The hold (``[xcp] hold``): the board's first task waits until the master starts DAQ, so that
the DAQ of a lockstep run starts at sample 0 whatever the master's timing (the measurements
that come meanwhile are kept and run in order once DAQ starts, or after ``hold_timeout``
seconds of wall time, which the run's results then say).
"""

from __future__ import annotations

import time
from bisect import bisect_left
from typing import Any

import can

from firmware_model.xcp.slave import XcpSlave

FD_LENGTHS = (8, 12, 16, 20, 24, 32, 48, 64)


def padded(payload: bytes, fd: bool) -> bytes:
    """A packet padded with zeros to 8 bytes (classic) or to a CAN FD length."""
    n = 8 if len(payload) <= 8 or not fd else FD_LENGTHS[bisect_left(FD_LENGTHS, len(payload))]
    return payload + bytes(n - len(payload))


class XcpOnCan:
    """The slave on ``bus``: ``cmd_id`` in, ``res_id`` out; ``fd``: CAN FD frames (with BRS)."""

    def __init__(self, bus: can.BusABC, slave: XcpSlave, cmd_id: int, res_id: int, fd: bool, *,
                 hold: bool = False, hold_timeout: float = 60.0) -> None:
        self.bus, self.slave = bus, slave
        self.cmd_id, self.res_id, self.fd = cmd_id, res_id, fd
        self._msg = can.Message(arbitration_id=res_id, is_extended_id=False, is_fd=fd, bitrate_switch=fd, dlc=8)
        self._out: list[bytes] = []
        self.writes: list[dict[str, Any]] = []      # every accepted calibration write
        slave.on_write = self._logged
        self.hold = hold
        self.hold_timeout = hold_timeout
        self.hold_started: float | None = None
        self.hold_result: str | None = None          # "daq started", "timed out" (None: no hold)
        self.hold_waited = 0.0                       # s of wall time the task waited
        self.hold_in_wall_time = True                # the run's wall time includes the wait (across processes)
        self.held: list[can.Message] = []
        self.frames_sent = 0
        #: wall time (the bus's time stamps) from which the board serves; a command received before it
        #: came while the board was starting, and its master has given up on it: answering it late
        #: would put the master one answer behind (XCP on CAN has no counter), so it is dropped, as a
        #: controller not yet on the bus never sees it. None: no such check (lockstep stamps).
        self.serving_since: float | None = None
        self.stale = 0

    def _logged(self, k: int, name: str, old: float, new: float) -> None:
        self.writes.append({"sample": k, "t": k * self.slave.T_s, "name": name, "old": old, "new": new})

    def _send(self, payload: bytes, ts: float) -> None:
        m = self._msg
        m.timestamp = ts
        m.data = bytearray(padded(payload, self.fd))
        m.dlc = len(m.data)
        self.bus.send(m)
        self.frames_sent += 1

    def on_command(self, msg: can.Message) -> None:
        """A command frame: the response, if the standard wants one."""
        if self.serving_since is not None and msg.timestamp < self.serving_since:
            self.stale += 1
            return
        res = self.slave.command(bytes(msg.data))
        if res is not None:
            self._send(res, msg.timestamp)

    def after_task(self, k: int, ts: float) -> None:
        """The DTOs of sample ``k``'s events, stamped ``ts``."""
        out = self._out
        self.slave.sample(k, out)
        if out:
            for p in out:
                self._send(p, ts)
            out.clear()

    # -- the hold ------------------------------------------------------------------------------
    def holding(self) -> bool:
        """Whether the task still waits for the master (the hold on, DAQ not started, not timed out)."""
        if not self.hold or self.hold_result is not None:
            return False
        now = time.monotonic()
        if self.hold_started is None:
            self.hold_started = now
        if self.slave.daq_running:
            self.hold_result = "daq started"
        elif now - self.hold_started >= self.hold_timeout:
            self.hold_result = "timed out"
        self.hold_waited = now - self.hold_started
        return self.hold_result is None

    def stats(self) -> dict[str, Any]:
        out = {**self.slave.stats(), "frames_sent": self.frames_sent, "fd": self.fd, "stale_commands": self.stale,
               "writes_log": list(self.writes)}
        if self.hold:
            out["hold"] = {"result": self.hold_result or "still held", "waited_s": round(self.hold_waited, 3),
                           "timeout_s": self.hold_timeout, "in_wall_time": self.hold_in_wall_time}
        return out
