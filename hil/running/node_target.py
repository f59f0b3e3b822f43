"""The target as a process of ``hil rig``: the board's task runs on each ``BENCH_Meas`` frame.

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


class TargetProcess(NodeProcess):
    role = "target"

    def __init__(self, a) -> None:
        super().__init__(a)
        self.bus = self.open_bus()
        self.node = nodes.target_node(self.plan, self.bus, self.codec)
        #: how long a silence is before a look at the bench: lockstep, PWM_WAIT then its process
        self.wait = PWM_WAIT if self.lockstep else HEARTBEAT_TIMEOUT

    def run(self) -> int:
        node, app = self.node, self.node.app
        code = EXIT_DONE
        started = False
        last = 0.0
        if not self.wait_logger():
            self.bus.shutdown()
            return EXIT_STOPPED if self.stopped else EXIT_PEER_LOST
        t0 = quiet = checked = time.monotonic()
        from_bench = self.ids_of("BENCH_")
        try:
            while True:
                if self.stopped:
                    app.safe_state(TargetFault.STOPPED)
                    code = EXIT_STOPPED
                    break
                if not started and time.monotonic() - last > 0.05:
                    node.send_status(0)
                    last = time.monotonic()
                msg = self.bus.recv(0.01 if not started else self.wait)
                now = time.monotonic()
                if msg is not None:
                    if msg.arbitration_id in from_bench:
                        quiet = now
                    node.handle(msg)
                    started = started or node.k >= 0
                    if node.done:
                        code = EXIT_DONE if node.bench_state == BenchState.DONE else EXIT_PEER_LOST
                        break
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
                    code = EXIT_PEER_LOST
                    break
        finally:
            self._finish(code)
        return code

    def _finish(self, code: int) -> None:
        node, app = self.node, self.node.app
        node.send_status(k=max(node.k, 0))
        handoff.write_target_arrays(
            self.dir, node.turnarounds, {e.name: ts for e, ts in zip(app.estimators, app.est_times, strict=True)})
        stats = node.stats()
        stats.update({"exit": code, "overruns": node.overruns, "slots": list(app.telemetry_slots())})
        self.write_stats(stats)
        time.sleep(0.05)
        self.bus.shutdown()
