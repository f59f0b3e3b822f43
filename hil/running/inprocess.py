"""The rig in one process: bench, target and experiment manager in lockstep virtual time.

Every frame goes through a python-can bus (``virtual`` interface, one bus object per node
on a channel private to the run) and the DBC codec, and the recorder logs every frame. The
telemetry and truth frames, which only the recorder takes, go on the ``hil_virtual`` bus as posted
frames (:mod:`hil.interfaces.posted`): through the bus and its wire time all the same, without
a python-can ``Message`` for each; the trace is the same byte for byte.
The samples run on the lockstep schedule of :mod:`hil.running.lockstep`.

With ``[[faults]]`` in the experiment, each node's bus is wrapped in a
:class:`~hil.running.faults.FaultyBus` and a stopped node is no longer called; ``metrics.json`` then
has a ``faults`` section: what was injected, what each receiver detected, the reactions,
and whether the trace holds every frame that reached the bus.

A run that ends early (Ctrl-C, SIGTERM, an exception in a node) still closes the trace,
which then holds every frame sent up to that point, and writes signals, ``metrics.json``
and ``run.json`` with ``ended`` = ``interrupted``, ``terminated`` or ``crashed`` (and the
error).

The same experiment and seed give the same trace: the only non-deterministic content is
the measured task time (``Tel_Turnaround``, ``Tel_Overruns``), zero when
``[target] report_timing = false``.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
import traceback
from pathlib import Path

import can

from dbc import DBC_PATH
from dbc.codec import RigCodec
from hil.errors import HilError, OutputError, Terminated, interruption, on_sigterm
from hil.experiment import Experiment
from hil.interfaces.virtual import WIRES
from hil.interfaces.wire import Wires
from hil.results import rundir
from hil.results.bustiming import bus_timing
from hil.results.figure_worker import FigureWorker, worker_for
from hil.results.rundir import RunRecord, RunResult, clear_outputs, reserve_run_json, write_results
from hil.results.signals import check_format
from hil.running import nodes
from hil.running.fault_report import fault_report
from hil.running.faults import FaultyBus
from hil.running.lockstep import FaultHook, Lockstep
from hil.running.plan import RunPlan
from hil.running.progress import Progress
from hil.running.realtime import heap_frozen
from hil.running.xcp_session import XcpClient, XcpSession
from hil.traces.recorder import TRACE_FORMATS, TraceRecorder

IN_PROCESS_INTERFACES = ("hil_virtual", "virtual")
#: The frames only the recorder takes, the bench's and the target's, posted to it without a message
#: (_InProcessRun._post_evaluation).
POSTED = ("BENCH_Truth", "TGT_Telemetry")

__all__ = ["IN_PROCESS_INTERFACES", "NodeCrashedError", "RunRecord", "RunResult", "Terminated", "free_channel",
           "run_experiment", "write_results"]


class NodeCrashedError(HilError):
    """A node raised during the run; its results up to then are written."""


def free_channel() -> str:
    """A virtual channel name not in use in this process: hil0, hil1, ... Stable from run to
    run (so traces are reproducible) and ending in a digit, so that python-can's writers log
    it as CAN channel 1, 2, ... (BLF, ASC) and candump logs name it as an interface."""
    from can.interfaces.virtual import channels
    n = 0
    while f"hil{n}" in channels:
        n += 1
    return f"hil{n}"


def _check_args(interface: str, trace_format: str, signals_format: str) -> None:
    if interface not in IN_PROCESS_INTERFACES:
        raise HilError(f"in-process interface must be one of {', '.join(IN_PROCESS_INTERFACES)}, "
                       f"not {interface!r}")
    if trace_format not in TRACE_FORMATS:
        raise HilError(f"unknown trace format {trace_format!r} (expected one of {', '.join(TRACE_FORMATS)})")
    check_format(signals_format)    # before anything is written (a missing optional package too)


def run_experiment(exp: Experiment, out_dir: str | Path, *, trace_format: str = "blf",
                   seed: int | None = None, signals_format: str = "npz",
                   progress: bool = False, dbc_path: str | Path = DBC_PATH,
                   duration: float | None = None, interface: str = "hil_virtual",
                   figures: bool = False, xcp_client: XcpClient | None = None) -> RunResult:
    """Run an experiment in one process and write the run directory (with PNG figures if
    ``figures``).

    ``interface`` is the python-can interface of the in-process bus: ``hil_virtual``
    (default, :mod:`hil.interfaces.virtual`) or python-can's stock ``virtual``; both give the
    same trace. ``xcp_client(bus)``, with ``[xcp] enabled``, runs an XCP master's session in a
    thread beside the run (:mod:`hil.running.xcp_session`); an exception it raises is raised
    again once the run's results are written.
    """
    _check_args(interface, trace_format, signals_format)
    if duration is not None:   # a shorter run drops the schedule entries after its end
        exp = exp.truncated(duration)
    if seed is not None:
        exp = exp.with_changes(seed=seed)
    codec = RigCodec(dbc_path)
    plan = RunPlan.of(exp, codec, emulated=interface == "hil_virtual")
    if xcp_client is not None and not plan.xcp.enabled:     # before anything is written
        raise HilError(f"{exp.source}: an XCP client needs [xcp] enabled = true")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        clear_outputs(out)          # an earlier run's files this one might not overwrite
        reserve_run_json(out, exp)
    except OSError as exc:
        raise HilError(f"cannot create the output directory {out}: {exc}") from None
    # a process that loads matplotlib during the loop and draws the figures from the signals file
    drawer = worker_for(figures, plan.n, signals_format)
    try:
        t0 = time.perf_counter()
        try:
            r = _InProcessRun(plan, codec, out, interface, trace_format, xcp_client)
        except BaseException as exc:    # stopped before its first sample: run.json says so, not "running"
            ended = interruption(exc) if isinstance(exc, KeyboardInterrupt) else "failed"
            why = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            rundir.mark_run_json(out, ended, f"not written: the run stopped before its first sample ({why})")
            raise
        r.build_s = time.perf_counter() - t0
        return r.run(signals_format, figures, progress, dbc_path, drawer)
    finally:
        if drawer is not None:
            drawer.close()


class _InProcessRun:
    """The buses, nodes and recorder of one in-process run, and its end (results, how it ended)."""

    def __init__(self, plan: RunPlan, codec: RigCodec, out: Path, interface: str, trace_format: str,
                 xcp_client: XcpClient | None = None) -> None:
        self.plan, self.codec, self.out = plan, codec, out
        self.interface, self.trace_format = interface, trace_format
        plant, app = nodes.bench(plan), nodes.application(plan)   # a refused configuration: nothing opened
        self.channel = channel = free_channel()
        c = plan.can
        #: The emulated wires (hil_virtual only: python-can's stock virtual bus has no bit time).
        self.wires = Wires(c.layout.channels, c.route(codec)) if c.wire_time else None
        if self.wires is not None:
            WIRES[channel] = self.wires

        def bus(own: bool = False) -> can.BusABC:
            return can.Bus(interface=interface, channel=channel, preserve_timestamps=True,
                           receive_own_messages=own)
        self.hil_bus, self.bench_bus, self.target_bus = bus(own=True), bus(), bus()
        self.trace = out / f"trace{TRACE_FORMATS[trace_format]}"
        self.recorder = TraceRecorder(self.hil_bus, codec, self.trace, trace_format, channel)
        if self.wires is not None:
            self.recorder.sort = True
            for name, b in (("hil", self.hil_bus), ("bench", self.bench_bus), ("target", self.target_bus)):
                self.wires.names[id(b)] = name
        self._post_evaluation(xcp_client is None)
        self.wrapped: dict[str, FaultyBus] = {}
        if plan.faults:
            ids = {name: c.frame_id for name, c in codec.by_name.items()}
            for j, (node, b) in enumerate((("hil", self.hil_bus), ("bench", self.bench_bus),
                                           ("target", self.target_bus))):
                self.wrapped[node] = FaultyBus(b, [f for f in plan.faults if f.node == node], ids, plan.T_s,
                                               seed=plan.exp.seed * 3 + j + 1)
        w = self.wrapped
        self.manager = nodes.manager(plan, w.get("hil", self.hil_bus), codec)
        self.bench = nodes.bench_node(plan, w.get("bench", self.bench_bus), codec, plant)
        self.target = nodes.target_node(plan, w.get("target", self.target_bus), codec, app,
                                        wire_time=self.wires is not None)
        self._filters()
        for n in (self.bench, self.target):     # a posted frame must be one no node receives
            assert not set(n.rx_ids) & {codec[m].frame_id for m in POSTED}, "a posted frame is received"
        self.xcp = (XcpSession(xcp_client, channel, interface, codec, self.target, [self.target_bus])
                    if xcp_client is not None else None)
        if self.xcp is not None and self.wires is not None:
            self.wires.names[id(self.xcp.bus)] = "xcp master"
        self.not_run_s = 0.0        # wall time waiting for an XCP master (the hold, the session's end)
        self.build_s = 0.0          # building the nodes (kernels loaded), set by run_experiment
        x = self.target.xcp
        if x is not None and x.hold and xcp_client is None:
            # nothing can reach the in-process bus but a session function: no master to wait for
            x.hold_result = "no master (in one process only an xcp_client session can connect)"

    def _post_evaluation(self, alone: bool) -> None:
        """The telemetry and truth frames (:data:`POSTED`), which only the recorder takes, go to its
        bus as posted frames (:mod:`hil.interfaces.posted`): on hil_virtual, without faults (a
        faulty bus must see every frame it may drop or delay) and only where the run's three buses
        are the channel's (``alone``: no XCP master's session; its buses filter these frames out,
        but they are not the run's to vouch for)."""
        if self.interface == "hil_virtual" and alone and not self.plan.faults:
            for sender, name in zip((self.bench_bus, self.target_bus), POSTED, strict=True):
                sender.post_to(self.hil_bus, [self.codec[name]])

    def _filters(self) -> None:
        """Each node's acceptance filter: the frames its handle() acts on (the others, e.g. the
        truth and telemetry frames, go to the recorder only). On hil_virtual only, which filters
        on delivery; python-can's stock bus filters in recv(), where recv(0) may return None with
        a wanted frame still queued behind an unwanted one."""
        if self.interface == "hil_virtual":
            for b, node in ((self.bench_bus, self.bench), (self.target_bus, self.target)):
                b.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in node.rx_ids])

    def _close(self) -> None:
        try:
            self.recorder.close()
        finally:
            for b in (self.hil_bus, self.bench_bus, self.target_bus):
                b.shutdown()
            WIRES.pop(self.channel, None)

    def run(self, signals_format: str, figures: bool, progress: bool, dbc_path: str | Path,
            drawer: FigureWorker | None = None) -> RunResult:
        plan = self.plan
        hook = FaultHook(self.wrapped, plan.faults, plan.T_s) if self.wrapped else None
        xs = self.xcp
        loop = Lockstep(self.manager, self.bench, self.target, self.recorder.poll, hook,
                        inject=xs.inject if xs is not None else None)
        bar = Progress(plan.n, enabled=progress, label=plan.name)
        ended, error = "completed", None
        wall0, cpu0, started = time.perf_counter(), time.process_time(), time.time()
        main = threading.current_thread() is threading.main_thread()
        old_term = signal.signal(signal.SIGTERM, on_sigterm) if main else None
        try:
            with heap_frozen():
                self._samples(loop, bar)
        except Terminated:
            ended = "terminated"
        except KeyboardInterrupt:
            ended = "interrupted"
        except OutputError as exc:          # the disk full, the file too large: stop, say which file
            ended, error = "write_error", str(exc)
        except Exception as exc:   # a node crashed: keep what it did, say what happened
            ended = "crashed"
            where = traceback.format_exc(limit=-1).strip().splitlines()[-2].strip()
            error = f"{type(exc).__name__}: {exc} (at sample {loop.k}; {where})"
        finally:
            if main:
                signal.signal(signal.SIGTERM, old_term)
        # From the loop's end to the results' end a first Ctrl-C or SIGTERM waits (results_held);
        # a second one cuts the XCP session's wait short but still closes the trace.
        with rundir.results_held(self.out, ended):
            ended, error = self._wind_down(loop, ended, error, bar)
            wall, cpu = time.perf_counter() - wall0 - self.not_run_s, time.process_time() - cpu0
            t_end = time.perf_counter()
            rec = self._record(loop.k, ended, error, wall, cpu, started)
            rec.extra["process"] = {"build_s": self.build_s, "loop_s": wall,
                                    "record_s": time.perf_counter() - t_end}
            res = write_results(self.out, plan, rec, self.codec, self.trace, self.trace_format, signals_format,
                                figures, dbc_path, drawer)
        _raise_for(ended, error, plan.name, loop.k, self.out)
        if xs is not None and xs.error is not None:
            raise xs.error
        return res

    def _wind_down(self, loop: Lockstep, ended: str, error: str | None, bar: Progress) -> tuple[str, str | None]:
        """After the samples: the manager's end, the frames still on the wires, the XCP session's
        end, the trace closed. A Ctrl-C here (the second: results_held took the first) skips what
        is left of the waits but not the trace's closing; it is raised again once that is done."""
        plan, xs, stop = self.plan, self.xcp, None
        try:
            self.manager.finish(loop.k, aborted=ended != "completed")
            if self.wires is not None:       # what is still on the wires reaches the trace
                loop.drain(self.wires)
        except KeyboardInterrupt as exc:
            stop = exc
        except Exception:  # the manager itself may be what crashed
            pass
        if xs is not None:              # the master's session to its end, the port closed
            try:
                wait = 0.0 if stop is not None else plan.xcp.hold_timeout if ended == "completed" else 1.0
                self.not_run_s += xs.finish(loop.k * plan.T_s, wait)
            except KeyboardInterrupt as exc:    # the wait cut short: the port and its bus closed all the same
                stop = stop or exc
                with contextlib.suppress(Exception):
                    xs.finish(loop.k * plan.T_s, 0.0)
            except Exception:
                pass
        try:
            self._close()
        except OutputError as exc:      # the last batch or the trace's end could not be written
            if ended == "completed":
                ended = "write_error"
            error = error or str(exc)
        bar.close()
        if stop is not None:
            raise stop
        return ended, error

    def _samples(self, loop: Lockstep, bar: Progress) -> None:
        """The XCP hold (``[xcp] hold`` with a session), then the samples. ``not_run_s``: the wall
        time spent waiting for the master, which is not the run's."""
        plan, xs, wires = self.plan, self.xcp, self.wires
        if xs is not None:
            xs.start()
            if plan.xcp.hold:
                t = time.perf_counter()
                xs.hold(plan.xcp.hold_timeout)
                self.not_run_s += time.perf_counter() - t
        if wires is None:
            loop.run(plan.n, bar.update)
        else:
            meas = self.codec[plan.can.layout.meas].frame_id
            loop.run_wired(plan.n, wires, wires.channel_of(meas), meas, plan.can.lead, progress=bar.update)

    def _record(self, k: int, ended: str, error: str | None, wall: float, cpu: float, started: float) -> RunRecord:
        app, target, bench, recorder = self.target.app, self.target, self.bench, self.recorder
        rec = RunRecord(
            tables=recorder.tables(), frame_ids=dict(recorder.frame_ids), samples=k, planned=self.plan.n,
            wall=wall, cpu=cpu, ended=ended, started=started,
            turnarounds=target.turnarounds, overruns=target.overruns, slots=app.telemetry_slots(),
            estimator_ns={e.name: ts for e, ts in zip(app.estimators, app.est_times, strict=True)},
            nodes={"bench": bench.stats(), "target": target.stats(), "recorder": recorder.stats()},
            bus={"interface": self.interface, "channel": self.channel, "process": "one"}, error=error)
        if self.wires is not None:
            names = {c.frame_id: c.name for c in self.codec.by_name.values()}
            rec.extra["bus_timing"] = bus_timing(self.wires.log(), names, k * self.plan.T_s, self.wires.dropped)
        if self.xcp is not None:
            rec.extra["xcp_session"] = self.xcp.stats()
        if self.wrapped:
            rec.extra["faults"] = fault_report(self.plan.faults, self.wrapped, recorder, bench, target,
                                               self.codec, self.plan.T_s, k, self.plan.can.layout.meas)
        return rec


def _raise_for(ended: str, error: str | None, name: str, k: int, out: Path) -> None:
    """An interrupted run re-raises once its results are written; a crashed one says so."""
    if ended == "terminated":
        raise Terminated
    if ended == "interrupted":
        raise KeyboardInterrupt
    if ended == "write_error":
        raise OutputError(f"{name}: the run stopped at sample {k}: {error}; the trace written so far is "
                          f"readable, and {out / 'run.json'} says how the run ended")
    if ended == "crashed":
        raise NodeCrashedError(f"{name}: the run crashed: {error}; the trace and results up to "
                               f"sample {k} are in {out}")
