"""The target as a process of ``hil rig``: the board's task runs on each measurement frame.

It announces itself with its heartbeat until the bench starts; then every frame is handled as
it comes. The bench gone makes it go to SAFE (PWM off, fault BENCH_LOST): on the wall clock no
frame for ``HEARTBEAT_TIMEOUT`` s; in lockstep the bench's process exited, or silent for
``LOCKSTEP_SILENCE`` s (:meth:`NodeProcess.peer_gone`). SIGTERM / SIGINT to SAFE with fault
STOPPED. It ends when the bench reports
DONE (or its own safe state).
"""

from __future__ import annotations

import time

from dbc.protocol import BenchState, TargetFault
from hil.running import handoff, nodes
from hil.running.node import (
    EXIT_DONE,
    EXIT_PEER_LOST,
    EXIT_STOPPED,
    HEARTBEAT_TIMEOUT,
    PWM_WAIT,
    NodeProcess,
)
from hil.running.realtime import collector_off, heap_frozen

#: The messages the target reads besides its layout's measurement frame (the others, the bench's
#: ground truth among them, are filtered out before they reach it).
TARGET_READS = ("BENCH_Aux", "BENCH_Status", "HIL_Status", "HIL_Ref", "HIL_Param")


class TargetProcess(NodeProcess):
    role = "target"

    def __init__(self, a) -> None:
        super().__init__(a)
        xcp = ("XCP_Cmd",) if self.plan.xcp.enabled else ()
        self.bus = self.open_bus(only=(self.plan.can.layout.meas, *TARGET_READS, *xcp))
        self.node = nodes.target_node(self.plan, self.bus, self.codec)
        #: how long a silence is before a look at the bench: lockstep, PWM_WAIT then its process
        self.wait = PWM_WAIT if self.lockstep else HEARTBEAT_TIMEOUT
        #: wall clock, a core of its own: poll the socket instead of sleeping in it (a sleeping
        #: process on a virtual machine's idle core wakes 50-100 us late: measured)
        self.poll = bool(getattr(a, "poll", False)) and not self.lockstep
        self.received = 0       # frames that reached it (its receive filters passed)

    def run(self) -> int:
        if not self.wait_logger():
            self.bus.shutdown()
            return EXIT_STOPPED if self.stopped else EXIT_PEER_LOST
        code, gc_record = EXIT_DONE, {}
        try:
            with collector_off(gc_record) if not self.lockstep else heap_frozen():
                code = self._loop()
        finally:
            self._finish(code, gc_record)
        return code

    def _loop(self) -> int:
        """Every frame as it comes, until the bench is done or gone, or this node is stopped."""
        node, app = self.node, self.node.app
        if node.xcp is not None and self.a.interface == "socketcan":
            node.xcp.serving_since = time.time()    # XCP commands queued while it started are dropped
        t0 = quiet = checked = time.monotonic()
        from_bench = self.ids_of("BENCH_")
        started, last, now = False, 0.0, t0
        recv = self.bus.recv
        while True:
            if self.stopped:
                app.safe_state(TargetFault.STOPPED)
                return EXIT_STOPPED
            if not started and time.monotonic() - last > 0.05:
                node.send_status(0)
                last = time.monotonic()
            if self.poll and started:       # its core to itself: no wake-up latency
                end = now + self.wait
                while (msg := recv(0.0)) is None and time.monotonic() < end:
                    pass
            else:
                msg = recv(0.01 if not started else self.wait)
            now = time.monotonic()
            if node.xcp is not None and node.xcp.held:
                node.release_held()         # [xcp] hold: its timeout may have come
            if msg is not None:
                self.received += 1
                if msg.arbitration_id in from_bench:
                    quiet = now
                node.handle(msg)
                started = started or node.k >= 0
                if node.done:
                    return EXIT_DONE if node.bench_state == BenchState.DONE else EXIT_PEER_LOST
            if not started:
                lost = self.start_over(t0, "bench")
            elif msg is None or now - checked >= self.wait:
                checked = now
                # wall clock: HEARTBEAT_TIMEOUT of silence; lockstep: the bench's process
                lost = now - quiet >= self.wait if not self.lockstep else self.peer_gone("bench", now - quiet)
            else:
                lost = False
            if lost:
                app.safe_state(TargetFault.BENCH_LOST)      # no measurements: PWM off
                return EXIT_PEER_LOST

    def _finish(self, code: int, gc_record: dict) -> None:
        node, app = self.node, self.node.app
        node.send_status(k=max(node.k, 0))
        handoff.write_target_arrays(
            self.dir, node.turnarounds, {e.name: ts for e, ts in zip(app.estimators, app.est_times, strict=True)})
        stats = node.stats()
        stats.update({"exit": code, "overruns": node.overruns, "slots": list(app.telemetry_slots()),
                      "frames_received": self.received})
        if gc_record:
            stats["gc"] = gc_record
        if self.realtime:
            stats["realtime"] = self.realtime
        self.write_stats(stats)
        time.sleep(0.05)
        self.bus.shutdown()
