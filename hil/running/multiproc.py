"""``hil rig``: the target, the bench and the experiment manager as separate OS processes.

They meet on a named python-can bus (``--bus socketcan:vcan0``, ``--bus hil_uds:NAME`` on
machines without SocketCAN, or any other python-can interface and channel) and run the
protocol of :mod:`hil.running.node`. The supervisor here starts them, forwards Ctrl-C and SIGTERM,
notices a crashed node (the others notice too, on the bus, and go to their safe states),
makes sure every process exits (children get SIGTERM if the supervisor dies: no orphans),
and writes the same run directory as ``hil run`` from what the nodes left.
"""

from __future__ import annotations

import contextlib
import errno
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import can

from dbc.codec import RigCodec
from hil.errors import HilError, Terminated, interruption
from hil.experiment import Experiment
from hil.results.figure_worker import FigureWorker, worker_for
from hil.results.rundir import RunRecord, RunResult, clear_outputs, mark_run_json, reserve_run_json, write_results
from hil.running.children import child_env
from hil.running.handoff import ROLES, read_results, read_sent
from hil.running.loss import frame_accounting
from hil.running.node import HEARTBEAT_TIMEOUT, RX_BUFFER, START_TIMEOUT
from hil.running.plan import RunPlan
from hil.running.realtime import placement, waits
from hil.traces.recorder import TRACE_FORMATS

IN_PROCESS_ONLY = ("virtual", "hil_virtual")
SUPERVISE_WALL = 0.25       # s between the supervisor's looks at the nodes on the wall clock


def parse_bus(spec: str, *, in_process_ok: bool = False) -> tuple[str, str]:
    """'interface:channel' -> (interface, channel), checked against python-can's interfaces
    (``in_process_ok``: also python-can's in-process ``virtual`` buses, e.g. for a replay)."""
    if not isinstance(spec, str) or ":" not in spec:
        raise HilError(f"--bus {spec!r}: expected INTERFACE:CHANNEL, e.g. socketcan:vcan0 or hil_uds:rig")
    interface, channel = spec.split(":", 1)
    if not interface.strip():
        raise HilError(f"--bus {spec!r}: empty interface before ':' (expected INTERFACE:CHANNEL, "
                       f"e.g. socketcan:vcan0)")
    if interface in IN_PROCESS_ONLY and not in_process_ok:
        raise HilError(f"--bus {spec!r}: the {interface} bus does not cross processes; use hil run, "
                       f"or socketcan:vcan0 / hil_uds:NAME")
    if interface not in can.interfaces.VALID_INTERFACES:
        raise HilError(f"--bus {spec!r}: unknown python-can interface {interface!r} (known: "
                       f"{', '.join(sorted(can.interfaces.VALID_INTERFACES))})")
    if not channel or any(c.isspace() for c in channel):
        raise HilError(f"--bus {spec!r}: empty or blank channel after ':'")
    if interface == "socketcan":
        from hil.interfaces.vcan import NAME
        if not NAME.match(channel):
            raise HilError(f"--bus {spec!r}: {channel!r} is not a network interface name "
                           f"(a letter, then up to 14 letters, digits, '_' or '-')")
    return interface, channel


def check_bus_opens(spec: str, interface: str, channel: str) -> None:
    """Open and close the bus once: a clear error here instead of three crashed children."""
    try:
        can.Bus(interface=interface, channel=channel, fd=True).shutdown()
    except Exception as exc:  # python-can and its drivers raise many types
        raise HilError(bus_open_error(spec, interface, exc)) from None


def bus_open_error(spec: str, interface: str, exc: BaseException) -> str:
    """The message for a bus that does not open: python-can's reason, and what to do where the
    kernel has no SocketCAN at all (EAFNOSUPPORT: no AF_CAN sockets)."""
    msg = f"--bus {spec}: cannot open: {' '.join(str(exc).split()) or type(exc).__name__}"
    if interface == "socketcan" and (getattr(exc, "errno", None) == errno.EAFNOSUPPORT or "[Errno 97]" in msg):
        msg += ("; this kernel has no SocketCAN (no CAN sockets at all): use --bus hil_uds:NAME here, or a Linux "
                "machine with the vcan module (hil vcan up vcan0)")
    return msg


def _pdeathsig() -> None:   # pragma: no cover - runs in the child
    """Linux: the child gets SIGTERM when the supervisor dies (no orphans)."""
    with contextlib.suppress(Exception):
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)


def check_no_hold(exp: Experiment) -> None:
    """``[xcp] hold`` waits in experiment time: on the wall clock the motor would run on without
    duties (the bench goes safe), so it is refused there."""
    if exp.config["xcp"]["enabled"] and exp.config["xcp"]["hold"]:
        raise HilError(f"{exp.source}: [xcp] hold: only in lockstep (on the wall clock the bench cannot wait for "
                       f"the XCP master; start DAQ while it runs, or set hold = false)")


def _check_clock(exp: Experiment, bus: str, clock: str, realtime: bool) -> tuple[str, str]:
    """The bus's (interface, channel); a clock and real-time request that go together."""
    interface, channel = parse_bus(bus)
    if clock not in ("lockstep", "wall"):
        raise HilError(f"--clock {clock!r}: expected lockstep or wall")
    if realtime and clock != "wall":
        raise HilError("--realtime: only with --clock wall (a lockstep run keeps virtual time, whatever the OS does)")
    if clock == "wall":
        check_no_hold(exp)
    return interface, channel


def run_rig(exp: Experiment, out_dir: str | Path, bus: str, *, clock: str = "lockstep",
            trace_format: str = "blf", signals_format: str = "npz", figures: bool = False,
            overrun: str = "queue", max_overruns: int = 100, rx_buffer: int = RX_BUFFER,
            log=print, roles: tuple[str, ...] = ROLES, cpus: tuple[int, ...] | None = None,
            realtime: bool = False, logger_in_bench: bool | None = None, wait: str = "auto") -> RunResult:
    """Run ``exp`` with the nodes ``roles`` on ``bus`` into ``out_dir`` (all three: ``hil rig``;
    manager and bench: ``hil bench``, the target being somebody else's). On the wall clock the
    bench, the schedule and the logger share one process (``logger_in_bench``, default: on the
    wall clock only; :mod:`hil.running.node_bench_logger`), each process is pinned to a core
    (``cpus``: in order of the processes, None: the allowed cores in order, (): none) and, with
    ``realtime``, asks for SCHED_FIFO; ``wait`` says how a process waits for its socket
    (:func:`hil.running.realtime.waits`; :mod:`hil.running.realtime`)."""
    interface, channel = _check_clock(exp, bus, clock, realtime)
    procs_roles = processes(roles, clock, logger_in_bench)
    cpu_of = placement(tuple(procs_roles), cpus) if clock == "wall" else {}
    try:
        poll_of = waits(cpu_of, wait, realtime)
    except ValueError as exc:
        raise HilError(str(exc)) from None
    if trace_format not in TRACE_FORMATS:
        raise HilError(f"unknown trace format {trace_format!r}")
    # The bus is checked before anything is written: a bad --bus leaves an earlier run in
    # out_dir as it was.
    check_bus_opens(bus, interface, channel)
    n = RunPlan.of(exp, emulated=False).n   # a configuration the nodes would refuse: an error before any process starts
    out = _prepare(Path(out_dir), exp)
    args = ["--dir", str(out), "--interface", interface, "--channel", channel, "--clock", clock,
            "--trace-format", trace_format, "--overrun", overrun, "--max-overruns", str(max_overruns),
            "--rx-buffer", str(rx_buffer), "--wait-logger"]
    procs: dict[str, subprocess.Popen] = {}
    started, wall0 = time.time(), time.perf_counter()
    ended = "completed"
    # in lockstep, matplotlib loads beside the nodes (on the wall clock nothing may take their cores)
    drawer = worker_for(figures and clock == "lockstep", n, signals_format)
    try:
        _spawn(procs, procs_roles, args, cpu_of, realtime, poll_of, out)
        # On the wall clock the supervisor looks seldom: each wake-up takes a node's core from it.
        ended = _supervise(procs, out, START_TIMEOUT + exp.duration * 1000 + 60, wall0, log,
                           SUPERVISE_WALL if clock == "wall" else 0.02)
    except KeyboardInterrupt as exc:        # Ctrl-C, or SIGTERM (hil.errors.Terminated)
        ended = interruption(exc)
        _stop(procs, out, ended)
    finally:
        _terminate(procs)
    wall = time.perf_counter() - wall0
    codes = {r: procs[p].returncode for p, rs in procs_roles.items() if p in procs for r in rs}
    try:
        res = _assemble(out, exp, interface, channel, clock, trace_format, signals_format, figures,
                        codes, ended, started, wall, roles,
                        {"processes": {p: list(rs) for p, rs in procs_roles.items()}, "cpus": cpu_of,
                         "fifo_requested": realtime, "polling": poll_of} if clock == "wall" else None, drawer)
    finally:
        if drawer is not None:
            drawer.close()
    if ended == "terminated":
        raise Terminated
    if ended == "interrupted":
        raise KeyboardInterrupt
    return res


def _supervise(procs: dict[str, subprocess.Popen], out: Path, limit: float, wall0: float, log,
               every: float = 0.02) -> str:
    """Wait for the node processes, looking every ``every`` s: one that fails makes the others go
    safe (they notice on the bus) and, after a grace time, stopped; past ``limit`` s all are
    stopped. How the run ended."""
    first_exit: float | None = None
    ended = "completed"
    while any(p.poll() is None for p in procs.values()):
        time.sleep(every)
        codes = {r: p.poll() for r, p in procs.items()}
        if first_exit is None and any(c not in (None, 0) for c in codes.values()):
            first_exit = time.monotonic()
            bad = [r for r, c in codes.items() if c not in (None, 0)]
            cmd = "hil rig" if any("target" in r for r in codes) else "hil bench"
            why = {3: "lost its peer", 4: "stopped", 5: "could not write its files", 1: "failed"}
            said = ", ".join(f"{r} exited with {codes[r]} ({why.get(codes[r], 'an error')})" for r in bad)
            alone = cmd == "hil bench" and not (out / "node-bench.started").exists()
            hint = "; no target answered on the bus?" if alone else ""
            log(f"{cmd}: {said}; the others go safe{hint}")
        # The others notice a lost peer within HEARTBEAT_TIMEOUT once running, within
        # START_TIMEOUT while starting: give them that long to go safe and write their files.
        grace = 2 * HEARTBEAT_TIMEOUT + 3 if (out / "node-bench.started").exists() else START_TIMEOUT + 3
        if first_exit is not None and time.monotonic() - first_exit > grace and not _writing(out):
            _terminate(procs)
        if time.perf_counter() - wall0 > limit:
            ended = "timeout"
            _terminate(procs)
    return ended


def _stop(procs: dict[str, subprocess.Popen], out: Path, ended: str) -> None:
    """Ctrl-C: SIGTERM to the nodes (they go safe and write their results), up to 10 s for them,
    and as long as the bench's process writes the trace after its loop (up to 10 minutes). A
    second Ctrl-C meanwhile leaves no results, and run.json says so."""
    try:
        _stop_nodes(procs, out)
    except KeyboardInterrupt:
        mark_run_json(out, ended, "not written: interrupted again while the nodes stopped")
        raise


def _stop_nodes(procs: dict[str, subprocess.Popen], out: Path) -> None:
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    _wait(procs, 10.0)
    end = time.monotonic() + 600.0
    while _writing(out) and any(p.poll() is None for p in procs.values()) and time.monotonic() < end:
        time.sleep(0.1)


def _writing(out: Path) -> bool:
    """Whether the bench's process is writing the trace after its loop (hil.running.node_bench_logger)."""
    from hil.running.node_bench_logger import WRITING
    return (out / WRITING).exists()


def _spawn(procs: dict[str, subprocess.Popen], procs_roles: dict[str, tuple[str, ...]], args: list[str],
           cpu_of: dict[str, int | None], realtime: bool, poll_of: dict[str, bool], out: Path) -> None:
    """Start the node processes (into ``procs`` as they start) and write ``node-pids.json``."""
    for proc in procs_roles:
        own = [*args, *(["--cpu", str(cpu_of[proc])] if cpu_of.get(proc) is not None else []),
               *(["--fifo"] if realtime else []), *(["--poll"] if poll_of.get(proc) else [])]
        procs[proc] = subprocess.Popen([sys.executable, "-P", "-m", "hil.running.node", proc, *own], env=child_env(),
                                       preexec_fn=_pdeathsig if sys.platform.startswith("linux") else None)
        time.sleep(0.05)
    (out / "node-pids.json").write_text(json.dumps(
        {r: procs[p].pid for p, rs in procs_roles.items() for r in rs}) + "\n")


def processes(roles: tuple[str, ...], clock: str, logger_in_bench: bool | None = None) -> dict[str, tuple[str, ...]]:
    """The node processes to start (in this order) and the roles each holds: on the wall clock
    (or with ``logger_in_bench``) the bench and the manager in one, ``bench+manager``."""
    merge = clock == "wall" if logger_in_bench is None else logger_in_bench
    if merge and "bench" in roles and "manager" in roles:
        return {"bench+manager": ("bench", "manager"), **{r: (r,) for r in roles if r not in ("bench", "manager")}}
    return {r: (r,) for r in roles}


def _prepare(out: Path, exp: Experiment) -> Path:
    """The run directory: created, an earlier run's files (node-*, another trace format, ...)
    cleared, run.json reserved, the experiment for the nodes."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        clear_outputs(out)
        reserve_run_json(out, exp)
        (out / "experiment.json").write_text(json.dumps(exp.to_dict(), indent=2) + "\n")
    except OSError as exc:
        raise HilError(f"cannot prepare the output directory {out}: {exc}") from None
    return out


def _wait(procs: dict[str, subprocess.Popen], t: float) -> None:
    end = time.monotonic() + t
    for p in procs.values():
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(max(0.0, end - time.monotonic()))


def _terminate(procs: dict[str, subprocess.Popen]) -> None:
    for p in procs.values():
        if p.poll() is None:
            p.terminate()
    _wait(procs, 5.0)
    for p in procs.values():
        if p.poll() is None:
            p.kill()
            p.wait()


def _assemble(out: Path, exp: Experiment, interface: str, channel: str, clock: str, trace_format: str,
              signals_format: str, figures: bool, codes: dict[str, int | None], ended: str,
              started: float, wall: float, roles: tuple[str, ...] = ROLES,
              realtime: dict | None = None, drawer: FigureWorker | None = None) -> RunResult:
    codec = RigCodec()
    res = read_results(out, roles)
    bench, target, manager = res.bench, res.target, res.manager
    tables = {name: (t.names, t) for name, t in res.tables.items() if name in codec.by_name}
    ta, est = res.turnarounds, res.estimator_ns
    plan = RunPlan.of(exp, codec, emulated=False)
    n = plan.n
    done = int(bench.get("samples_done", 0))
    if ended == "completed" and (any(c != 0 for c in codes.values()) or done < n or res.problems):
        ended = "fault"
    error = "; ".join(f"node results: {p}" for p in res.problems) or None
    if manager.get("write_error"):          # the logger could not write the trace: that first
        ended = "write_error"
        error = "; ".join(x for x in (f"writing the trace: {manager['write_error']}", error) if x)
    rec = RunRecord(
        tables=tables, frame_ids={int(k): v for k, v in manager.get("frame_ids", {}).items()},
        samples=done, planned=n, wall=wall, ended=ended, started=started, turnarounds=ta,
        overruns=int(target.get("overruns", 0)), slots=tuple(target.get("slots", ())), estimator_ns=est,
        nodes={"bench": bench, "target": target, "recorder": manager, "exit_codes": codes},
        bus={"interface": interface, "channel": channel, "process": "separate", "clock": clock},
        extra={"wall_clock": bench["wall_clock"]} if "wall_clock" in bench else {}, error=error)
    rec.extra["process"] = {"nodes_s": wall}     # the node processes, started to ended (+ results, figures)
    if realtime is not None:
        rec.extra["realtime"] = {**realtime, "granted": {r: d["realtime"] for r, d in (
            ("bench", bench), ("target", target)) if d and "realtime" in d}}
    names = {c.frame_id: c.name for c in codec.by_name.values()}
    sent = {r: d.get("frames_sent") if d else None for r, d in (("bench", bench), ("target", target),
                                                                  ("manager", manager)) if r in roles}
    from_files = []
    for r in [r for r, d in sent.items() if d is None]:    # a node killed outright: its counts file
        sent[r] = read_sent(out, r)
        if sent[r] is not None:
            from_files.append(r)
    acc = frame_accounting(sent, rec.frame_ids, names, manager.get("kernel_drops"))
    if from_files:
        acc["counted_from_files"] = from_files
    rec.extra["target"] = "virtual" if "target" in roles else "external"
    if "target" not in roles:
        acc["external_target"] = ("the target is not the rig's: its frames are counted in not_from_the_rig, "
                                  "and whether the trace lost any of them cannot be known")
    rec.extra["trace_complete"] = acc["complete"]
    rec.extra["frame_loss"] = acc
    trace = out / f"trace{TRACE_FORMATS[trace_format]}"
    return write_results(out, plan, rec, codec, trace, trace_format, signals_format, figures, drawer=drawer)
