"""One variant of a sweep as a task: what a Dask worker (or this process) runs, and what it returns.

A task is plain data (the variant's experiment and its run options) and its result is plain
data (its summary row, or its error; with transferred storage, the files of its directory as
bytes), so it pickles to any worker. Nothing here imports Dask.
"""

from __future__ import annotations

import os
import shutil
import socket
import tempfile
import threading
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.errors import HilError
from hil.experiment import Experiment

#: keys of a summary row that are measured times, not results: they differ from run to run
#: and from machine to machine, so comparisons of sweeps leave them out (:func:`comparable`)
TIMING_KEYS = ("turnaround_us_p50", "turnaround_us_mean", "estimator_step_us", "overruns", "real_time_factor")


@dataclass(frozen=True)
class VariantTask:
    """Run ``index`` of a sweep: its label, settings, group and draw, and the experiment to run."""

    index: int
    label: str
    settings: dict[str, Any]
    where: dict[str, Any]
    experiment: Experiment | None      # None: the run's settings were refused (``error``)
    dir_name: str
    window: str | None
    run_kw: dict[str, Any] = field(default_factory=dict)
    error: str | None = None


@dataclass
class VariantResult:
    """What a task gives back: the row, or the error (with its traceback for ``error.txt``)."""

    index: int
    row: dict[str, Any] | None = None
    error: str | None = None
    detail: str = ""
    files: dict[str, bytes] | None = None     # transferred storage: relative path -> content
    host: str = ""


def summary_row(task: VariantTask, m: dict[str, Any]) -> dict[str, Any]:
    """The summary row of a finished run from its metrics.json."""
    est = m["estimation"]
    window = task.window
    if window and window not in est.get("windows", {}):
        window = None       # a shortened run (--duration) ends before the window: its steady state
    src = est["windows"][window] if window else est["steady"]
    errors = {}
    for name, d in src.items():
        if not isinstance(d, dict) or "speed_error" not in d:
            continue
        w, p = d["speed_error"], d["flux_error"]
        errors[name] = {"speed_mean": w.get("mean"), "speed_std": w.get("std"), "speed_rms": w.get("rms"),
                        "speed_max_abs": w.get("max_abs"), "speed_mean_percent": w.get("mean_percent"),
                        "flux_mean": p.get("mean"), "flux_std": p.get("std"),
                        "flux_mean_percent": p.get("mean_percent")}
    tt = m["target_timing"]
    tgt = m.get("nodes", {}).get("target", {})
    return {"label": task.label, "set": task.settings, **task.where, "dir": task.dir_name,
            "window": window or "steady", "errors": errors,
            "trips": [t["fault"] for t in tgt.get("trips", [])],
            "divergences": {k: v for k, v in tgt.get("estimator_divergences", {}).items() if v},
            "transients": est.get("transients", []),
            "speed_tracking_rms": m["speed_tracking"].get("steady", {}).get("rms"),
            "turnaround_us_p50": tt.get("turnaround_us_p50"), "turnaround_us_mean": tt.get("turnaround_us_mean"),
            "estimator_step_us": {k: v["step_us_mean"] for k, v in tt.get("estimators", {}).items()},
            "overruns": tt.get("overruns"), "real_time_factor": m["real_time_factor"], "ended": m["ended"]}


def error_row(task: VariantTask, error: str) -> dict[str, Any]:
    """The summary row of a run that failed: its error in place of its results."""
    return {"label": task.label, "set": task.settings, **task.where, "dir": task.dir_name,
            "window": None, "errors": {}, "ended": "failed", "error": error}


_ONE_RUN = threading.Lock()


def run_variant(task: VariantTask, out_dir: str | None) -> VariantResult:
    """Run ``task`` into ``out_dir/dir_name`` (storage the client shares), or with ``out_dir``
    None into a temporary directory whose files come back in the result. A failure of the run
    is the result's error (the other variants go on); Ctrl-C is not caught."""
    from hil.running.inprocess import run_experiment
    host = f"{socket.gethostname()}:{os.getpid()}"
    if task.experiment is None:
        return VariantResult(task.index, error=task.error or "no experiment", host=host)
    tmp = None
    if out_dir is None:
        tmp = Path(tempfile.mkdtemp(prefix="hil-variant-"))
        d = tmp / task.dir_name
    else:
        d = Path(out_dir) / task.dir_name
    try:
        try:
            with _ONE_RUN:      # a worker of several threads: the in-process bus registry is per process
                r = run_experiment(task.experiment, d, progress=False, **task.run_kw)
            res = VariantResult(task.index, row=summary_row(task, r.metrics), host=host)
        except HilError as exc:
            res = VariantResult(task.index, error=" ".join(str(exc).split()), host=host)
        except Exception as exc:    # a defect or a resource: reported with its traceback, the sweep goes on
            res = VariantResult(task.index, error=f"{type(exc).__name__}: {exc}", detail=traceback.format_exc(),
                                host=host)
        if res.error is not None:
            write_error(d, res)
        if tmp is not None:
            res.files = {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}
        return res
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def write_error(d: Path, res: VariantResult, overwrite: bool = True) -> None:
    """``d/error.txt`` of a run that failed: its error, where it ran, its traceback. The client
    writes one only where the worker could not (``overwrite=False``)."""
    p = d / "error.txt"
    if not overwrite and p.exists():
        return
    try:
        d.mkdir(parents=True, exist_ok=True)
        where = f"(on {res.host})\n" if res.host else ""
        p.write_text(f"{res.error}\n{where}" + (f"\n{res.detail}" if res.detail else ""))
    except OSError:
        pass        # the row still carries the error


def probe_storage(out_dir: str, token: str) -> str:
    """On a worker: write ``out_dir/.hil-probe-TOKEN-HOST-PID`` (the client then checks that it
    sees the file: the directory is shared) and return its name; raise with the reason if the
    worker cannot write there."""
    name = f".hil-probe-{token}-{socket.gethostname()}-{os.getpid()}"
    try:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / name).write_text("probe\n")
    except OSError as exc:
        raise HilError(f"cannot write to {out_dir}: {exc.strerror or exc}") from None
    return name


def worker_versions() -> dict[str, str]:
    """The worker's versions of the project and its main packages (hil.results.rundir.versions)."""
    import importlib.util

    from hil.results.rundir import versions
    out = versions()
    out["kernels"] = (os.environ.get("HIL_KERNELS") or
                      ("numba" if importlib.util.find_spec("numba") else "python"))
    return out


def comparable(summary: dict[str, Any]) -> dict[str, Any]:
    """A sweep's summary without what is measured time or says where it ran: two sweeps of the
    same file and seeds give equal ``comparable`` summaries, in process or on any cluster."""
    out = {k: v for k, v in summary.items() if k not in ("wall_time_s", "execution")}
    out["rows"] = [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in summary["rows"]]
    return out
