"""What a node process of a wall-clock run asks of the OS to keep the board's rate.

- **CPU affinity**: each node on its own core (``--cpus``; by default the bench process on the
  highest allowed core and the target on the next one down), so that the two busy processes do
  not share one and the scheduler does not move them about.
- **Polling** (``--wait``): a process with a core of its own polls its socket instead of sleeping
  in it (:func:`waits`).
- **SCHED_FIFO** (``--realtime``): the node runs before every ordinary process on its core and its
  sleeps end without the 50 us timer slack of SCHED_OTHER. It needs root, CAP_SYS_NICE or an
  ``rtprio`` limit (``/etc/security/limits.conf``); where the OS refuses, the node says so and runs
  on as an ordinary process (the run's ``realtime`` record says what each node got).
- **Timer slack** of 1 ns for an ordinary process (Linux ``PR_SET_TIMERSLACK``): a sleep that
  should end 50 us before a deadline no longer ends at it.
- **The garbage collector out of the loop**: the objects built before the loop are frozen
  (``gc.freeze``) and the collector is off while the samples run; the hot path makes no reference
  cycles, so nothing accumulates (the count left at the end is reported) and it is switched back
  on after the loop.

A measured floor on this project's 2-core VM (docs/performance.md, "Real time"): a bare Python
loop that only sleeps to 100 us deadlines wakes with a p99 lateness of 6 us under SCHED_FIFO on
the second core, but is still held up 100 us or more a few times a minute by the hypervisor.
"""

from __future__ import annotations

import bisect
import contextlib
import ctypes
import gc
import os
import sys
from collections.abc import Iterator, Mapping
from typing import Any

FIFO_PRIORITY = 50          # the middle of Linux's 1..99: above ordinary work, below the kernel's threads
PR_SET_TIMERSLACK = 29


def parse_cpus(spec: str) -> tuple[int, ...] | None:
    """``auto`` -> None (the default placement), ``none`` -> () (no affinity), ``0,1`` -> (0, 1)."""
    s = spec.strip().lower()
    if s == "auto":
        return None
    if s == "none":
        return ()
    try:
        cpus = tuple(int(x) for x in s.split(","))
    except ValueError:
        raise ValueError(f"--cpus {spec!r}: expected auto, none or a list of CPU numbers such as 0,1") from None
    if any(c < 0 for c in cpus) or len(set(cpus)) != len(cpus):
        raise ValueError(f"--cpus {spec!r}: CPU numbers must be distinct and not negative")
    allowed = allowed_cpus()
    bad = [c for c in cpus if allowed is not None and c not in allowed]
    if bad:
        raise ValueError(f"--cpus {spec!r}: CPU {bad[0]} is not one this process may use "
                         f"(allowed: {','.join(map(str, sorted(allowed or ())))})")
    return cpus


def allowed_cpus() -> set[int] | None:
    """The CPUs this process may run on (None where the OS cannot say: no affinity there)."""
    try:
        return set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None


def placement(processes: tuple[str, ...], cpus: tuple[int, ...] | None) -> dict[str, int | None]:
    """The core of each node process: ``cpus`` in order, or (None) the allowed cores from the
    highest down, where there are at least as many as processes (else no pinning: sharing is the
    scheduler's). The highest first: Linux takes most interrupts on CPU 0, and an isolated core
    (``isolcpus``) is usually a high one; the bench, the time master, gets it."""
    if cpus is None:
        allowed = sorted(allowed_cpus() or (), reverse=True)
        cpus = tuple(allowed[:len(processes)]) if len(allowed) >= len(processes) else ()
    return {p: (cpus[i] if i < len(cpus) else None) for i, p in enumerate(processes)}


WAITS = ("auto", "poll", "sleep")


def waits(cpu_of: dict[str, int | None], wait: str, fifo: bool) -> dict[str, bool]:
    """Whether each process polls its socket while it waits (True) or sleeps in it. ``auto``:
    poll where the process has a core of its own and is not SCHED_FIFO (a SCHED_FIFO process
    that never sleeps is throttled by the kernel: 50 ms of every second, ``sched_rt_runtime_us``).
    Measured on this project's 2-core VM (docs/performance.md): polling takes the late duties at
    4 kHz from 13-16 % to under 2 %, because a process sleeping on an idle virtual CPU wakes
    50-100 us late."""
    if wait not in WAITS:
        raise ValueError(f"--wait {wait!r}: expected one of {', '.join(WAITS)}")
    if wait == "sleep":
        return {p: False for p in cpu_of}
    if wait == "poll":
        return {p: True for p in cpu_of}
    return {p: c is not None and not fifo for p, c in cpu_of.items()}


def apply(cpu: int | None, fifo: bool) -> dict:
    """Pin this process to ``cpu`` and ask for SCHED_FIFO (``fifo``); what it got, as a record with
    a ``messages`` list of what the OS refused and why."""
    got: dict = {"cpu": None, "scheduler": "other", "timer_slack_ns": None, "messages": []}
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            got["cpu"] = cpu
        except (AttributeError, OSError) as exc:
            got["messages"].append(f"cannot pin to CPU {cpu}: {exc}")
    if fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
            got["scheduler"] = f"fifo:{FIFO_PRIORITY}"
        except AttributeError:
            got["messages"].append("SCHED_FIFO: this OS has no POSIX real-time scheduling; running as an "
                                   "ordinary process")
        except PermissionError:
            got["messages"].append("SCHED_FIFO refused (needs root, CAP_SYS_NICE, or an rtprio limit in "
                                   "/etc/security/limits.conf, e.g. '@audio - rtprio 95'); running as an "
                                   "ordinary process")
        except OSError as exc:
            got["messages"].append(f"SCHED_FIFO refused: {exc}; running as an ordinary process")
    if got["scheduler"] == "other" and sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            if ctypes.CDLL(None, use_errno=True).prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0:
                got["timer_slack_ns"] = 1
    return got


@contextlib.contextmanager
def collector_off(record: dict) -> Iterator[None]:
    """The garbage collector frozen and off for the loop; ``record['gc_pending']`` the objects
    it would have looked at when the loop ended, ``record['gc_collected']`` what a collection then
    freed (0: the loop made no cycles)."""
    was = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        record["gc_pending"] = int(sum(gc.get_count()))
        gc.unfreeze()
        record["gc_collected"] = int(gc.collect(0))
        if was:
            gc.enable()


@contextlib.contextmanager
def heap_frozen() -> Iterator[None]:
    """The objects built before a lockstep loop frozen for it (``gc.freeze``), the collector left
    on. A full collection walks every object of the process, about 130,000 after the imports
    (numba's, cantools', numpy's) and the build: 25 ms on this project's VM, about every 0.7 s of
    a 10 kHz run, some 6 % of its loop (docs/performance.md). Frozen, they are out of its way;
    the young generations are collected as before, so a cycle the loop makes is still freed.
    Unfrozen after the loop (a process that runs again, a sweep's, collects them as before)."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


#: The lateness histogram's bin edges, in periods (the last bin is open).
LATENESS_EDGES = (0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)


class Lateness:
    """A wall-clock run's timing, in memory that does not grow with the run: each sample's start
    lateness and its work in streaming histograms
    (:class:`~firmware_model.task_timing.TimingHistogram`, 0.5 % relative accuracy, exact count
    and max), the lateness also counted exactly in the bins of :data:`LATENESS_EDGES` and against
    the period (missed periods)."""

    def __init__(self, T_s: float) -> None:
        from firmware_model.task_timing import TimingHistogram
        self.T_s = T_s
        self.late, self.busy = TimingHistogram(), TimingHistogram()
        self._edges = [e * T_s for e in LATENESS_EDGES]
        self.bins = [0] * len(LATENESS_EDGES)
        self.missed = 0

    def add(self, late_s: float, busy_s: float | None = None) -> None:
        """One sample: its start lateness (s) and the work of the sample before (s, None: none)."""
        self.late.add(late_s)
        self.bins[bisect.bisect_right(self._edges, late_s) - 1] += 1
        if late_s > self.T_s:
            self.missed += 1
        if busy_s is not None:
            self.busy.add(busy_s)

    def record(self, overruns: int, strategy: str, bench: Mapping[str, Any]) -> dict:
        """The ``wall_clock`` record of metrics.json: the start lateness (percentiles, missed
        periods, the histogram in shares of the period), the sample's work, and the PWM updates
        that did not latch the duties of the sample before (``bench``: the bench node's
        statistics: missing, no new duties at all; deferred, older duties that came late).
        ``samples`` counts the paced sample starts: on an early end (SAFE, a stop) the start of
        the sample that ended the run is among them, one more than the samples done."""
        period_us = self.T_s * 1e6
        n = self.late.count
        p50, p99, p999 = (1e6 * x for x in self.late.quantiles([50, 99, 99.9])) if n else (0.0, 0.0, 0.0)
        work = ({k: 1e6 * v for k, v in zip(("p50", "p99"), self.busy.quantiles([50, 99]), strict=True)}
                | {"max": 1e6 * self.busy.max} if self.busy.count else {})
        missing, deferred = int(bench.get("pwm_missing", 0)), int(bench.get("pwm_deferred", 0))
        return {"period_us": period_us, "samples": n, "sample_work_us": work, "jitter_us_p50": p50,
                "jitter_us_p99": p99, "jitter_us_p999": p999, "jitter_us_max": 1e6 * self.late.max if n else 0.0,
                "jitter_p99_of_period": p99 / period_us, "overruns": int(overruns),
                "missed_periods": self.missed, "overrun_strategy": strategy,
                "lateness_histogram": {"edges_of_period": list(LATENESS_EDGES), "counts": list(self.bins)},
                "late_duties": {"pwm_updates": n, "missing": missing, "deferred": deferred,
                                "late": missing + deferred, "fraction": (missing + deferred) / n if n else 0.0}}
