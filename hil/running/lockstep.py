"""The sample schedule of the lockstep: what happens, in which order, in one sample k.

The bench is the time master. In one process (``hil run``) one sample k is:

    manager.tick(k)    references / parameter changes of sample k      (HIL_Ref, HIL_Param)
    bench.poll()       ... which the bench takes before sampling (as the target does)
    bench.sample(k)    sensors at t_k                        (BENCH_Adc [+ BENCH_Aux], BENCH_Truth)
    target.poll()      the task of sample k: duties for [t_k+1, t_k+2] (TGT_Pwm, TGT_Telemetry)
    target.tick(k)     the board's sample timer: a missing measurement is counted
    bench.advance(k)   plant over [t_k, t_k+1] with the duties of k-1
    bench.poll()       duties of k stored for the next period
    recorder.poll()    every frame to the trace (every 32 samples: the frames wait in its queue)

Across processes (``hil rig``, :mod:`hil.running.node`) each node runs its own share of the
same sample: the bench ``sample(k)``, ``advance(k)`` and waits for the duties of k; the
target's task runs when the measurement frame of k arrives; the manager ticks ahead of the bench.

With wire time (:mod:`hil.interfaces.wire`, the default of ``hil run``) the frames take bus
time, and one sample k is (:meth:`Lockstep.run_wired`):

    wires.run_until(t_k)   frames that end by t_k are delivered (the duties of k-1 if in time)
    target.tick(k-1)       the board's timer: the measurement of k-1 has come, or is missing
    manager.tick(k+L)      the frames of sample k+L, queued at t_k (L samples ahead, >= 1 ms)
    bench.poll()           the duties and references delivered by t_k
    bench.sample(k)        sensors at t_k, frames queued at t_k
    bench.advance(k)       plant over [t_k, t_k+1] with the newest duties arrived by t_k
    the measurement's channel up to its delivery, then target.poll(): the task of sample k
                           (its frames queued at the delivery plus the board's task time)

An XCP master's session (:mod:`hil.running.xcp_session`) puts its frames on the bus at the
start of each sample, stamped t_k (``inject``), in both schedules.

Faults (``[[faults]]``) are a hook on this schedule, :class:`FaultHook`: it tells each node's
:class:`~hil.running.faults.FaultyBus` the sample, stops a node at its stop time, and makes
the bench poll and the recorder log every sample (a delayed frame may come due at any).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from firmware_model.target_node import TargetNode
from hil.running.faults import FaultSpec, FaultyBus
from hil.running.manager import ExperimentManager
from host.bench_node import BenchNode


class FaultHook:
    """Fault injection on the schedule: the faulty buses' sample clock and the nodes' stop times."""

    def __init__(self, wrapped: dict[str, FaultyBus], faults: list[FaultSpec], T_s: float) -> None:
        self.wrapped = wrapped
        self.buses = list(wrapped.values())
        self.stop_at = {f.node: round(f.t / T_s) for f in faults if f.kind == "stop"}

    def at(self, k: int) -> None:
        for w in self.buses:
            w.set_sample(k)

    def stops(self, n: int) -> tuple[int, int, int]:
        """The first sample each node no longer runs (manager, bench, target)."""
        return tuple(self.stop_at.get(x, n) for x in ("hil", "bench", "target"))


class Lockstep:
    """The three nodes and the recorder in one process, one sample at a time."""

    def __init__(self, manager: ExperimentManager, bench: BenchNode, target: TargetNode,
                 recorder_poll: Callable[[], object], hook: FaultHook | None = None,
                 inject: Callable[[float], object] | None = None) -> None:
        self.manager, self.bench, self.target = manager, bench, target
        self.recorder_poll = recorder_poll
        self.hook = hook
        #: a tool's frames (an XCP master's) put on the bus at the start of each sample, stamped t_k
        self.inject = inject
        self.k = 0          # the next sample to run (= samples done)

    def run(self, n: int, progress: Callable[[int], object] | None = None) -> int:
        """Run samples ``self.k`` .. n-1 (``self.k`` follows, so an interruption leaves the
        samples done in it); ``progress(k)`` about 200 times. Returns the samples done."""
        man, hook = self.manager, self.hook
        tick, tpoll, ttick = man.tick, self.target.poll, self.target.tick
        sample, advance, bpoll = self.bench.sample, self.bench.advance, self.bench.poll
        rpoll = self.recorder_poll
        s_hil, s_bench, s_tgt = hook.stops(n) if hook is not None else (n, n, n)
        rec_mask = 0 if hook is not None else 31    # with faults the recorder takes every sample
        every = max(1, n // 200)
        inject, T_s = self.inject, self.bench.T_s
        for k in range(self.k, n):
            self.k = k
            if hook is not None:
                hook.at(k)
            if inject is not None:
                inject(k * T_s)
            sent = man.frames_sent
            if k < s_hil:
                tick(k)
            if k < s_bench:
                if hook is not None or man.frames_sent != sent:
                    bpoll()      # references and parameters of sample k reach the bench before it samples
                sample(k)
            if k < s_tgt:
                tpoll()
                ttick(k)
            if k < s_bench:
                advance(k)
                bpoll()
            if not k & rec_mask:
                rpoll()
            if progress is not None and k % every == 0:
                progress(k)
        self.k = n
        return n

    def run_wired(self, n: int, wires: Any, meas_channel: int, meas_id: int, lead: int, t0: float = 0.0,
                  progress: Callable[[int], object] | None = None) -> int:
        """Run samples ``self.k`` .. n-1 on a bus with wire time (``wires``: a
        :class:`~hil.interfaces.wire.Wires`; the measurement frame ``meas_id`` on channel
        ``meas_channel``; the manager ``lead`` samples ahead). Returns the samples done; the
        frames still on the wires are left for :meth:`drain`."""
        man, hook, T_s = self.manager, self.hook, self.bench.T_s
        tick, tpoll, ttick = man.tick, self.target.poll, self.target.tick
        sample, advance, bpoll = self.bench.sample, self.bench.advance, self.bench.poll
        mch = wires.channels[meas_channel]
        run_until, run_meas, rpoll = wires.run_until, mch.run, self.recorder_poll
        s_hil, s_bench, s_tgt = hook.stops(n) if hook is not None else (n, n, n)
        rec_mask = 0 if hook is not None else 31
        every = max(1, n // 200)
        inject = self.inject
        for k in range(self.k, n):
            self.k = k
            t = t0 + k * T_s
            if hook is not None:
                hook.at(k)
            if inject is not None:
                inject(t)
            run_until(t)
            if 0 < k <= s_tgt:
                ttick(k - 1)
            if not k & rec_mask:
                rpoll()
            if k < s_hil:
                for j in range(k + lead if k else 0, min(k + lead + 1, n)):
                    tick(j, t)
            if k < s_bench:
                bpoll()
                sample(k)
                advance(k)
            if k < s_tgt:
                t1, got = t0 + (k + 1) * T_s, False     # as run_until computes t_k+1
                while run_meas(t1, meas_id):
                    tpoll()
                    got = True
                    if not mch.pending and mch.inflight is None:
                        break       # nothing else on the channel before t1
                if not got:     # no measurement: the other frames still reach the task (heartbeats)
                    tpoll()
            if progress is not None and k % every == 0:
                progress(k)
        self.k = n
        return n

    def drain(self, wires: Any) -> None:
        """Deliver what is still on the wires (and the target's answers to it) at the end; a node
        a fault stopped stays stopped."""
        _, s_bench, s_tgt = self.hook.stops(self.k + 1) if self.hook is not None else (0, self.k + 1, self.k + 1)
        for _ in range(4):
            wires.run_until(math.inf)
            if s_tgt > self.k:
                self.target.poll()
            if s_bench > self.k:
                self.bench.poll()
            if not wires.backlog():
                break
        self.recorder_poll()
