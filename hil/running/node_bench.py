"""The bench as a process of ``hil rig``: the time master, lockstep or paced by the wall clock.

Per sample k it runs its share of the lockstep schedule (:mod:`hil.running.lockstep`):
take what came in (the duties of k-1, references), ``sample(k)``, ``advance(k)``, and, in
lockstep, wait for the duties of k; it never runs ahead of the manager's schedule horizon
(``HilSts_Sample``). On the wall clock it paces the samples on absolute deadlines (sleep, then
spin) and does not wait: duties that miss their period count as missing.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import can

from dbc.protocol import BenchFault, ManagerState
from hil.running import nodes
from hil.running.node import (
    EXIT_DONE,
    EXIT_PEER_LOST,
    EXIT_STOPPED,
    PWM_WAIT,
    WALL_PWM_TIMEOUT,
    NodeProcess,
    SharedBus,
)
from hil.running.realtime import Lateness, collector_off, heap_frozen
from host.bench_node import DONE, SAFE

#: The messages the bench reads (the others are filtered out before they reach it).
BENCH_READS = ("TGT_Pwm", "TGT_Status", "HIL_Status", "HIL_Ref", "HIL_Param")
SPIN = 150e-6               # s, the hybrid wait spins (yielding the CPU) for the last 150 us


def wait_until(deadline: float, spin: float = SPIN, yield_: bool = True) -> float:
    """Hybrid wait: sleep until ``spin`` s before the deadline, then spin, with sched_yield
    (``yield_``: so that the other nodes on a 2-core machine still get the CPU); returns the
    lateness (s)."""
    now = time.perf_counter()
    if deadline - now > spin:
        time.sleep(deadline - now - spin)
    if yield_:
        sched_yield = os.sched_yield
        while (now := time.perf_counter()) < deadline:
            sched_yield()
    else:
        clock = time.perf_counter
        while (now := clock()) < deadline:
            pass
    return now - deadline


class BenchProcess(NodeProcess):
    role = "bench"

    def __init__(self, a, shared: can.BusABC | None = None) -> None:
        super().__init__(a)
        self.wall = a.clock == "wall"
        pwm_timeout = self.plan.bench_node.pwm_timeout
        if self.wall:
            # Python on a shared 2-core machine misses single periods (GC, scheduling); on the wall
            # clock the bench holds the last duties and goes safe only after WALL_PWM_TIMEOUT s.
            pwm_timeout = max(pwm_timeout, round(WALL_PWM_TIMEOUT / self.plan.T_s))
        # Its own socket, reading only its messages; or (``shared``) the logger's socket in the
        # same process (:mod:`hil.running.node_bench_logger`), its sends counted as its own.
        self.bus = (self.open_bus(only=BENCH_READS) if shared is None
                    else SharedBus(shared, self.counted(shared.uncounted_send)))
        self.node = nodes.bench_node(self.plan, self.bus, self.codec, pwm_timeout=pwm_timeout)
        self._hil_sts, self._tgt_sts = self.codec["HIL_Status"], self.codec["TGT_Status"]
        self._from_target = self.ids_of("TGT_")
        self._from_manager = self.ids_of("HIL_")
        self.horizon = -1               # the last sample the manager has scheduled
        self.seen_target = self.seen_manager = False
        self.timing = Lateness(self.plan.T_s)     # wall clock: each sample's start lateness and work
        #: s spent per stage over the run: taking what came in, sample (sensors, frames out), advance (plant)
        self.stage_s = [0.0, 0.0, 0.0]
        self.overruns = 0
        #: Wall clock: what the process does while it waits for a sample's deadline, called with the
        #: deadline (the logger and the schedule of :mod:`hil.running.node_bench_logger`); True: stop.
        self.idle: Callable[[float], bool] | None = None
        self.spin, self.spin_yield = SPIN, True
        #: takes and handles what has come before a sample (the logger's process: records it too)
        self.take: Callable[[], None] = self._take
        #: handles a frame received while it waits (lockstep; the logger's process: records it too)
        self.receive: Callable[[can.Message], None] = self.handle
        self.extra_stats: dict = {}     # written with the node's statistics (gc, realtime, ...)
        self.extra_stages: dict[str, float] = {}    # s per stage measured elsewhere (the logger's)

    def handle(self, msg: can.Message) -> None:
        aid = msg.arbitration_id
        if aid == self._hil_sts.frame_id:
            f = self._hil_sts.decode(msg.data)
            if f.HilSts_State == ManagerState.RUNNING:
                self.seen_manager = True
                self.horizon = max(self.horizon, f.HilSts_Sample)
        elif aid == self._tgt_sts.frame_id:
            self.seen_target = True
        else:
            self.node.handle(msg)

    def _start(self) -> int:
        """Announce, wait for the manager's RUNNING and the target's heartbeat (0: go)."""
        if not self.wait_logger():
            self.bus.shutdown()
            return EXIT_STOPPED if self.stopped else EXIT_PEER_LOST
        t0 = time.monotonic()
        last = 0.0
        while not (self.seen_target and self.seen_manager):
            if self.stopped or self.start_over(t0, "target", "manager"):
                self.node.go_safe(BenchFault.STOPPED)
                self.node.send_status()
                self.bus.shutdown()
                return EXIT_STOPPED if self.stopped else EXIT_PEER_LOST
            if time.monotonic() - last > 0.05:
                self.node.send_status(0)
                last = time.monotonic()
            msg = self.bus.recv(0.01)
            if msg is not None:
                self.handle(msg)
        (self.dir / "node-bench.started").touch()      # for the supervisor and the tests
        return 0

    def run(self) -> int:
        t_start = time.perf_counter()
        code = self._start()
        if code:
            return code
        self.node.send_timing = self.wall   # BENCH_Timing with the heartbeat: jitter and overruns on the bus
        k, gc_record = 0, {}
        try:
            with collector_off(gc_record) if self.wall else heap_frozen():
                self.deadline = time.perf_counter()     # after the collection that precedes the loop
                k, code = self._loop()
        finally:
            if gc_record:
                self.extra_stats["gc"] = gc_record
            self._finish(code, k, time.perf_counter() - t_start)
        return code

    def _loop(self) -> tuple[int, int]:
        """The samples; returns (samples done, exit code)."""
        node, n, clock = self.node, self.plan.n, time.perf_counter
        for k in range(n):
            if self.stopped:
                node.go_safe(BenchFault.STOPPED)
                return k, EXIT_STOPPED
            if not self.wall:
                if not self._wait_horizon(min(k, n - 1)):     # never outrun the manager's schedule
                    node.go_safe(BenchFault.STOPPED if self.stopped else BenchFault.MANAGER_LOST)
                    return k, EXIT_STOPPED if self.stopped else EXIT_PEER_LOST
            elif self._pace():
                node.go_safe(BenchFault.STOPPED)
                return k, EXIT_STOPPED
            t0 = clock()
            self.take()                 # what came in (the duties of k-1, references)
            t1 = clock()
            node.sample(k)
            t2 = clock()
            node.advance(k)
            st = self.stage_s
            st[0] += t1 - t0
            st[1] += t2 - t1
            st[2] += clock() - t2
            if node.state == SAFE:
                return k, EXIT_PEER_LOST
            if not self.wall and not self._wait_duties(k):
                node.go_safe(BenchFault.STOPPED if self.stopped else BenchFault.PWM_TIMEOUT)
                return k, EXIT_STOPPED if self.stopped else EXIT_PEER_LOST
        return n, EXIT_DONE

    def _take(self) -> None:
        while (msg := self.bus.recv(0.0)) is not None:
            self.handle(msg)

    def _wait_horizon(self, k: int) -> bool:
        """Lockstep: wait until the manager has scheduled sample k (False: the manager is gone,
        :meth:`NodeProcess.peer_gone`, or this node is stopped)."""
        return self._wait(lambda: self.horizon >= k, "manager", self._from_manager)

    def _wait_duties(self, k: int) -> bool:
        """Lockstep: wait for the duties of sample k (False: the target is gone,
        :meth:`NodeProcess.peer_gone`, or this node is stopped). A live target that a busy
        machine starves is waited for: that makes the run slower, not a fault."""
        return self._wait(lambda: self.node.has_duties_for(k), "target", self._from_target)

    def _wait(self, done, peer: str, ids: frozenset[int]) -> bool:
        """Take frames until ``done()``; every PWM_WAIT s look at the peer (its silence counts
        from its own last frame: other traffic on the bus does not keep it alive)."""
        quiet = checked = time.monotonic()
        while not done():
            msg = self.bus.recv(PWM_WAIT)
            now = time.monotonic()
            if msg is not None:
                if msg.arbitration_id in ids:
                    quiet = now
                self.receive(msg)
            if msg is None or now - checked >= PWM_WAIT:
                checked = now
                if self.stopped or self.peer_gone(peer, now - quiet):
                    return False
        return True

    def _pace(self) -> bool:
        """Wall clock: wait for this sample's deadline; True if the overrun strategy says stop."""
        node, T_s = self.node, self.plan.T_s
        busy = time.perf_counter() - self.deadline      # the last sample's work, from its deadline
        self.deadline += T_s
        if self.idle is not None and self.idle(self.deadline - self.spin):
            return True
        late = wait_until(self.deadline, self.spin, self.spin_yield)
        self.timing.add(late, busy if self.timing.late.count else None)
        node.jitter_us = late * 1e6
        node.jitter_max_us = max(node.jitter_max_us, node.jitter_us)
        if late > T_s:
            self.overruns += 1
            node.overruns = self.overruns
            if self.a.overrun == "stop" and self.overruns >= self.a.max_overruns:
                return True
            if self.a.overrun == "count":
                self.deadline = time.perf_counter()      # realign: skip the missed periods
        return False

    def _finish(self, code: int, k: int, wall_s: float) -> None:
        node = self.node
        node.send_status(SAFE if code else DONE)
        stats = node.stats()
        stats.update({"exit": code, "samples_done": k, "wall_s": wall_s, "clock": self.a.clock})
        stats.update(self.extra_stats)
        if self.realtime:
            stats["realtime"] = self.realtime
        if self.timing.late.count:
            stats["wall_clock"] = self.timing.record(self.overruns, self.a.overrun, node.stats())
            stages = dict(zip(("take", "sample", "advance"), self.stage_s, strict=True))
            stages.update(self.extra_stages)
            stats["wall_clock"]["stages_us_mean"] = {kk: 1e6 * v / max(k, 1) for kk, v in stages.items()}
        self.write_stats(stats)
        time.sleep(0.05)
        self.bus.shutdown()
