"""The run directory of a finished or interrupted run: signals, metrics.json, run.json, figures.

Whoever ran the experiment (one process, :mod:`hil.running.inprocess`; several,
:mod:`hil.running.multiproc`) hands over one :class:`RunRecord`; :func:`write_results` writes
the same files from it.
"""

from __future__ import annotations

import contextlib
import json
import platform
import re
import shutil
import signal
import sys
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dbc import DBC_PATH
from dbc.codec import RigCodec
from hil.errors import OutputError, Terminated
from hil.results import metrics
from hil.results.figure_worker import FigureWorker, FigureWorkerError
from hil.results.figures import RUN_FIGURES
from hil.results.signals import SignalTable, write_signals
from hil.running.plan import RunPlan
from hil.traces.recorder import signals_held

if TYPE_CHECKING:
    from firmware_model.task_timing import TimingHistogram


@dataclass
class RunResult:
    out_dir: Path
    trace: Path
    signals_path: Path | None
    metrics: dict[str, Any]
    run: dict[str, Any]
    signals: Mapping[str, np.ndarray] = field(repr=False, default_factory=dict)



def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("sensorless-hil-rig", "python-can", "cantools", "numpy", "scipy"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out



@dataclass
class RunRecord:
    """What a run leaves for the results, whoever ran it (one process or several)."""

    tables: Mapping[str, tuple[tuple[str, ...], Any]]    # rows: a 2-D array or a ColumnTable
    frame_ids: dict[int, int]
    samples: int
    planned: int
    wall: float
    ended: str
    started: float
    turnarounds: TimingHistogram | np.ndarray        # us
    overruns: int
    slots: tuple[str, ...]
    estimator_ns: Mapping[str, TimingHistogram | np.ndarray]    # ns
    nodes: dict[str, Any]
    bus: dict[str, Any]
    extra: dict[str, Any] = field(default_factory=dict)
    error: str | None = None
    cpu: float | None = None     # CPU time of the loop's process (one process only), s


def _one_bus_warning(plan: Any, interface: str) -> str:
    """Across processes every channel of the layout is the one bus given: what its hot path would
    take on one physical channel at the first channel's bit rates."""
    from dataclasses import replace

    from hil.experiment.bus import run_budget
    c = plan.can
    one = replace(c.layout, channels=c.layout.channels[:1], route={}, logging_route={})
    ch = run_budget(plan.exp.config, any(e.ramp > 0 for e in plan.exp.schedule), layout=one).channels[0]
    return (f"across processes the {len(c.layout.channels)} channels of layout {c.layout.name} are the one bus given "
            f"({interface}), which has no bit time of its own here; on one physical CAN FD channel at {ch.rates} its "
            f"hot path would take {ch.hot_load:.0%} of the period and all its frames {ch.total_load:.0%}")


def _bus(rec: RunRecord, sizes: dict, names: dict, sim_time: float, plan: Any) -> dict[str, Any]:
    """The bus section: the loads of the frames sent on the plan's layout, its budget, and what the
    emulated wires measured (with their warnings: frames dropped on a full transmit queue)."""
    c = plan.can
    out = metrics.bus_metrics(rec.frame_ids, sizes, names, sim_time, c.layout, c.logging)
    out["wire_time"] = "bus_timing" in rec.extra
    out["budget"] = c.budget.as_dict()
    out["warnings"] = c.budget.warnings() + out["warnings"]
    if rec.bus.get("process") == "separate" and len(c.layout.channels) > 1:
        out["warnings"].append(_one_bus_warning(plan, rec.bus.get("interface", "?")))
    bt = rec.extra.get("bus_timing")
    if bt and bt["tx_dropped"]:
        out["warnings"].append("frames dropped on a full transmit queue (the bus could not carry them): "
                               + ", ".join(f"{k} x{n}" for k, n in bt["tx_dropped"].items()))
    return out


def write_results(out: Path, plan: RunPlan, rec: RunRecord, codec: RigCodec, trace: Path,
                  trace_format: str, signals_format: str = "npz", figures: bool = False,
                  dbc_path: str | Path = DBC_PATH, drawer: FigureWorker | None = None) -> RunResult:
    """Signals, metrics.json, run.json (and the figures) of a finished or interrupted run.

    With a ``drawer`` (:mod:`hil.results.figure_worker`), the figures are drawn in its process
    from the signals file while the metrics are computed here. A Ctrl-C or SIGTERM meanwhile waits
    for the results (:func:`results_held`)."""
    with results_held(out, rec.ended):
        return _write_results(out, plan, rec, codec, trace, trace_format, signals_format, figures, dbc_path,
                              drawer)


def _write_results(out: Path, plan: RunPlan, rec: RunRecord, codec: RigCodec, trace: Path, trace_format: str,
                   signals_format: str, figures: bool, dbc_path: str | Path,
                   drawer: FigureWorker | None) -> RunResult:
    t0 = time.perf_counter()
    exp, board, n_done = plan.exp, plan.board, rec.samples
    T_s = board.T_s
    sig = SignalTable(rec.tables, T_s, n_done, plan.calibration, dbc=dbc_path)   # columns built on demand
    sig_path, sig_error = _signals(out, sig, signals_format) if n_done else (None, None)
    if (draw := figures and n_done > 1) and drawer is not None and sig_path is not None:
        drawer.ask(sig_path, out, rec.slots, exp.name)
    settle, sim_time = plan.metrics.settle, n_done * T_s
    sizes = {c.frame_id: (c.length, c.is_fd) for c in codec.by_name.values()}
    names = {c.frame_id: c.name for c in codec.by_name.values()}
    m: dict[str, Any] = {
        "experiment": exp.name,
        "ended": rec.ended,
        **({"error": rec.error} if rec.error else {}),
        "samples": n_done,
        "sim_time_s": sim_time,
        "wall_time_s": rec.wall,
        "cpu_time_s": rec.cpu,
        "real_time_factor": sim_time / rec.wall if rec.wall > 0 else None,
        **(metrics.summary(sig, settle, rec.slots, plan.metrics.windows, plan.metrics.transient_band)
           if n_done else {"speed_tracking": {}, "estimation": {}}),
        "bus": _bus(rec, sizes, names, sim_time, plan),
        "sequence": sig.sequence() if n_done else {},
        "target_timing": metrics.timing(rec.turnarounds, T_s, rec.overruns, rec.estimator_ns),
        # TGT_Telemetry carries two estimators (the feedback one first): the others run (their step
        # times above, their variables over XCP) but their estimates are in no frame
        "telemetry_slots": list(rec.slots),
        "nodes": rec.nodes,
        **rec.extra,
    }
    _xcp(out, plan, rec, m)
    run = _run_json(plan, rec, trace, trace_format, sig_path, dbc_path)
    t_fig = time.perf_counter()
    by = _figures(sig, out, rec.slots, exp.name, (run, m), drawer) if draw else None
    if "process" in m:      # where the results' time went (the report's comes after: the CLI says it)
        m["process"].update(figures_s=time.perf_counter() - t_fig, results_s=time.perf_counter() - t0,
                            figures_by=by)
    if sig_error:
        run["signals_error"] = m["signals_error"] = sig_error
    write_run_json(out, run)            # first: into the space reserved at the start
    _write_metrics(out, m)
    if sig_error and rec.ended != "write_error":    # (a run stopped by a write error says that first)
        raise OutputError(f"writing the signals: {sig_error}; the trace and run.json are in {out}")
    return RunResult(out, trace, sig_path, m, run, sig)


def _run_json(plan: RunPlan, rec: RunRecord, trace: Path, trace_format: str, sig_path: Path | None,
              dbc_path: str | Path) -> dict[str, Any]:
    """run.json's content: what was run, on what, how it ended."""
    exp, board, n_done = plan.exp, plan.board, rec.samples
    return {
        "experiment": exp.to_dict(),
        "source": exp.source,
        "seed": exp.seed,
        "board": {"name": board.name, "f_s": board.f_s, "source": board.source},
        "motor": plan.motor.__dict__,
        "dbc": str(Path(dbc_path).resolve()),
        "trace": trace.name,
        "trace_format": trace_format,
        "signals": sig_path.name if sig_path else None,
        "started": rec.started,
        "ended": rec.ended,
        **({"error": rec.error} if rec.error else {}),
        "samples_done": n_done,
        "samples_planned": rec.planned,
        "versions": versions(),
        "command": sys.argv,
        "bus": rec.bus,
    }


def _xcp(out: Path, plan: RunPlan, rec: RunRecord, m: dict[str, Any]) -> None:
    """With [xcp]: the slave's record (accepted writes, errors, DAQ) as ``xcp``, and the A2L beside it
    (NAME.a2l, the run's name as GET_ID type 1 says it)."""
    if not plan.xcp.enabled:
        return
    from firmware_model.xcp.a2l import a2l_name
    from hil.running.xcp_a2l import a2l_for
    m["xcp"] = {**(rec.nodes.get("target", {}).pop("xcp", None) or {}), **m.pop("xcp_session", {})}
    name = f"{a2l_name(plan.name)}.a2l"     # the name GET_ID type 1 gives a master that looks for it
    try:
        (out / name).write_text(a2l_for(plan))
        m["xcp"]["a2l"] = name
    except OSError as exc:
        m["xcp"]["a2l_error"] = f"{out / name}: {exc.strerror or exc}"


def _write_metrics(out: Path, m: dict[str, Any]) -> None:
    try:
        (out / "metrics.json").write_text(json.dumps(m, indent=2, default=float) + "\n")
    except OSError as exc:
        raise OutputError(f"{out / 'metrics.json'}: {exc.strerror or exc} (run.json was written: "
                          f"the run ended {m['ended']})") from None


def _signals(out: Path, sig: SignalTable, fmt: str) -> tuple[Path | None, str | None]:
    """The signals file, or the reason it could not be written (the disk full: the trace and
    run.json still say what was run)."""
    try:
        return write_signals(out / "signals", sig, fmt), None
    except OSError as exc:
        return None, f"{exc.filename or out / 'signals'}: {exc.strerror or exc}"


def _figures(sig: SignalTable, out: Path, slots: tuple[str, ...], name: str, into: tuple[dict, ...],
             drawer: FigureWorker | None = None) -> str:
    """The figures: the drawer's if it drew them, else drawn here; an OSError goes into run.json.
    Who drew them: "worker" or "run" (metrics.json's process.figures_by)."""
    by = "run"
    try:
        if drawer is not None:
            try:
                drawer.collect()
                return "worker"
            except FigureWorkerError as exc:
                by = f"run (the worker: {str(exc)[:200]})"
        from hil.results.figures import run_figures
        run_figures(sig, out, slots, name)
    except OSError as exc:
        for d in into:
            d["figures_error"] = f"{exc.filename or out}: {exc.strerror or exc}"
    return by


RUN_JSON_RESERVE = 256 << 10        # bytes run.json holds from the start (the disk may fill up later)


def reserve_run_json(out: Path, exp: Any) -> None:
    """run.json at the start of a run: ``"ended": "running"``, padded to RUN_JSON_RESERVE bytes, so
    that the run's end can be written into space already held even if the disk fills up during the
    run (:func:`write_run_json`), and a run killed outright leaves a run.json that says it did not end."""
    head = json.dumps({"experiment": exp.name, "source": exp.source, "ended": "running",
                       "command": sys.argv}, indent=2, default=str)
    (out / "run.json").write_text(head + "\n" + " " * max(0, RUN_JSON_RESERVE - len(head) - 2) + "\n")


def write_run_json(out: Path, run: dict[str, Any]) -> None:
    """The final run.json, over the reserved one where it fits (no new disk space needed)."""
    path = out / "run.json"
    text = (json.dumps(run, indent=2, default=str) + "\n").encode()
    try:
        with signals_held():        # a Ctrl-C never leaves it half written
            _write_over(path, text)
    except OSError as exc:
        raise OutputError(f"{path}: {exc.strerror or exc} (the run ended {run.get('ended')})") from None


def _write_over(path: Path, text: bytes) -> None:
    """``text`` into the space already held where it fits, else whole or not at all."""
    if path.is_file() and path.stat().st_size >= len(text):
        with open(path, "r+b") as f:
            f.write(text)
            f.truncate()
    else:                   # longer than the reserve: whole or not at all
        tmp = path.with_name("run.json.tmp")
        tmp.write_bytes(text)
        tmp.replace(path)


def mark_run_json(out: Path, ended: str, note: str) -> None:
    """run.json of a run whose results will not be written (interrupted before its first sample,
    or during its results): ``ended`` where it still says ``running``, and ``results`` = ``note``.
    Best effort: the run is being stopped, and an error here must not hide why."""
    try:
        run = json.loads((out / "run.json").read_text())
        if not isinstance(run, dict):
            run = {}
    except (OSError, ValueError):
        run = {}
    if run.get("ended", "running") == "running":
        run["ended"] = ended
    run["results"] = note
    with contextlib.suppress(OutputError):
        write_run_json(out, run)


_HOLDING: list[bool] = []     # results_held is active (it nests: the inner one does nothing)


@contextlib.contextmanager
def results_held(out: Path, ended: str) -> Iterator[None]:
    """The end of a run whose samples have ended (``ended``): closing its trace and writing its
    results. A first Ctrl-C or SIGTERM meanwhile waits until they are done (it is said on stderr)
    and is delivered again after them, to the handler that was in place, so that the run stops
    with its trace closed and its metrics, signals and run.json written; a second one abandons
    the results, and run.json says so (``results``). A signal set to be ignored stays ignored.
    Only in the main thread (a sweep's Dask workers keep their own handling)."""
    if _HOLDING or threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []

    def hold(signum: int, frame: object) -> None:
        if caught:
            raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt
        caught.append(signum)
        print("hil: closing the trace and writing the run's results (signals, metrics, figures) first; "
              "Ctrl-C again to leave the results unwritten", file=sys.stderr, flush=True)

    old = {s: signal.signal(s, hold) for s in (signal.SIGINT, signal.SIGTERM)
           if signal.getsignal(s) not in (signal.SIG_IGN, None)}
    _HOLDING.append(True)
    try:
        yield
    except KeyboardInterrupt:
        mark_run_json(out, ended, "not written: interrupted while they were written (the trace is closed)")
        raise
    finally:
        _HOLDING.pop()
        for s, h in old.items():
            signal.signal(s, h)
        for s in dict.fromkeys(caught):     # after the results, or beside an error raised in them
            signal.raise_signal(s)


#: What a run (single or sweep) writes at the top of its directory, besides trace.*, signals.* and
#: a sweep's figures (hil.results.sweep_figures.SWEEP_FIGURES).
RUN_FILES = ("metrics.json", "run.json", "report.html", "experiment.json", *RUN_FIGURES, "error.txt")
_VARIANT_DIR = re.compile(r"^\d{2,}_")
#: The files of hil rig's node processes (hil.running.handoff, hil.running.node*).
NODE_FILES = frozenset({f"node-{r}{x}" for r in ("bench", "target", "manager", "bench+manager")
                        for x in (".json", ".json.tmp", ".started", ".error", ".prof", ".listening", ".sent",
                                  ".writing")}
                       | {"node-pids.json", "node-target-turnaround.npy", "node-target-estimators.npz",
                          "node-manager-tables.npz"})
#: The directory of the manager's decoded rows (hil.traces.columns.ColumnStore.keep).
NODE_DIRS = frozenset({"node-manager-tables", "node-manager-spool"})


def clear_outputs(out: Path) -> list[str]:
    """Remove what an earlier run left in ``out`` that this run might not overwrite (a trace or
    signals file of another format, a sweep's variant directories under a single run, figures
    a run without figures would not redraw, the node processes' files). Only where ``out`` holds
    the rig's own run.json, and then only the rig's own outputs: the files it names, and the
    variant directories that the old sweep's run.json lists. Returns the names removed."""
    from hil.results.formats import FORMATS
    from hil.results.sweep_figures import SWEEP_FIGURES
    from hil.traces.recorder import TRACE_FORMATS
    try:
        old = json.loads((out / "run.json").read_text())
    except (OSError, ValueError):
        return []               # not a run directory of the rig's: nothing is touched
    if not isinstance(old, dict) or "command" not in old or "ended" not in old:
        return []
    names = set(RUN_FILES) | set(SWEEP_FIGURES) | {f"trace{x}" for x in TRACE_FORMATS.values()} | NODE_FILES
    names |= {f"signals{f.SUFFIX}" for f in FORMATS.values()}
    names |= {f"signals{x}" for f in FORMATS.values() for x in f.SIDECARS}
    variants = {str(v) for v in old.get("variants", ()) if isinstance(v, str)}
    gone = []
    for p in sorted(out.iterdir()):
        if p.is_dir() and not p.is_symlink():
            if (p.name in variants and _VARIANT_DIR.match(p.name) and (p / "run.json").is_file()) or (
                    p.name in NODE_DIRS):
                shutil.rmtree(p)
                gone.append(p.name + "/")
        elif p.name in names:
            p.unlink()
            gone.append(p.name)
    return gone
