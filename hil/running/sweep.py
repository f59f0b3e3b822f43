"""Sweeps: one experiment file, several runs (noise on/off, a detuning grid, Monte Carlo draws).

``[sweep] variants`` lists labelled settings, ``[sweep] grid`` dotted keys and their values,
``[sweep] monte_carlo`` draws (:mod:`hil.experiment.monte_carlo`); each run is a full experiment
in ``OUT/NN_label/`` (trace, signals, metrics), and ``OUT/metrics.json`` gathers one summary row
per run (the estimation errors of each estimator over the experiment's first ``[metrics]
windows`` entry, or the steady samples; the task timing; the paper's figures from ``[paper]``)
and, for Monte Carlo, the statistics over the draws (:mod:`hil.results.sweep_stats`).

The runs go in this process or on Dask (:mod:`hil.running.sweep_exec`); the summary is the
same either way (:func:`hil.running.sweep_tasks.comparable`).
"""

from __future__ import annotations

import json
import re
import shutil
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.errors import ExperimentError, HilError, OutputError, interruption
from hil.experiment import Experiment
from hil.experiment.sweeps import runs as sweep_runs
from hil.results.rundir import clear_outputs, reserve_run_json, versions, write_run_json
from hil.running.progress import Progress
from hil.running.sweep_exec import InProcess, OnDask
from hil.running.sweep_tasks import VariantResult, VariantTask, error_row, run_variant, write_error

Executor = InProcess | OnDask


@dataclass
class SweepResult:
    out_dir: Path
    summary: dict[str, Any]

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.summary["rows"] if r.get("error")]


def slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", label).strip("_")[:60] or "variant"


def tasks(exp: Experiment, window: str | None, run_kw: dict[str, Any]) -> Iterator[VariantTask]:
    """The sweep's runs as tasks, built one at a time; directories ``NN_label`` (as many digits
    as the last run's number, at least 2). A run whose settings are refused (a draw out of its
    key's range) is a task that fails with the refusal."""
    width = max(2, len(str(exp.n_variants - 1)))
    for i, (label, st, where) in enumerate(sweep_runs(exp.config["sweep"])):
        d = f"{i:0{width}d}_{slug(label)}"
        try:
            yield VariantTask(i, label, st, where, exp.variant(label, st), d, window, run_kw)
        except ExperimentError as exc:
            yield VariantTask(i, label, st, where, None, d, window, run_kw, error=" ".join(str(exc).split()))


def run_sweep(exp: Experiment, out_dir: str | Path, *, figures: bool = False, log: Callable[[str], None] = print,
              executor: Executor | None = None, progress: bool = False, **kw: Any) -> SweepResult:
    """Run every variant of ``exp`` into ``out_dir`` (on ``executor``, default this process) and
    write the summary. A variant that fails is reported in its row and in ``NN_label/error.txt``,
    and the others run; Ctrl-C writes the summary of the runs done, then raises."""
    if not exp.is_sweep:
        raise HilError(f"{exp.source}: not a sweep (no [sweep] variants, grid or monte_carlo)")
    exp = _with_seed(exp, kw)
    out = Path(out_dir)
    executor = executor or InProcess()
    warnings = executor.check(out) if isinstance(executor, OnDask) else []     # before anything is removed
    try:
        out.mkdir(parents=True, exist_ok=True)
        clear_outputs(out)          # a single run's trace and signals, an earlier sweep's variants
        reserve_run_json(out, exp)
    except OSError as exc:
        raise HilError(f"cannot create the output directory {out}: {exc}") from None
    windows = exp.windows
    window = windows[0] if windows else None
    n = exp.n_variants
    rows: dict[int, dict[str, Any]] = {}
    bar = Progress(n, enabled=progress, label=f"{exp.name}: runs")
    t0 = time.perf_counter()

    def on_result(res: VariantResult) -> None:
        task = pending_labels[res.index]
        if res.files is not None:
            try:
                _write_files(out / task.dir_name, res.files)
            except OutputError as exc:      # this run's files are lost: its row says so, the others go on
                res = VariantResult(res.index, error=f"its files could not be written here: {exc}")
        if res.row is None:
            write_error(out / task.dir_name, res, overwrite=False)
        rows[res.index] = res.row if res.row is not None else error_row(task, res.error or "failed")
        bar.clear()
        log(_line(len(rows), n, rows[res.index]))
        bar.update(len(rows))

    pending_labels = _Labels(tasks(exp, window, {**kw, "figures": figures}))
    ended = "completed"
    try:
        executor.map(pending_labels, out, on_result, fn=run_variant)
    except KeyboardInterrupt as exc:        # Ctrl-C, or SIGTERM (hil.errors.Terminated)
        ended = interruption(exc)
        raise
    except BaseException:
        ended = "stopped"
        raise
    finally:
        bar.close()
        summary = _summary(exp, window, [rows[i] for i in sorted(rows)], n, ended, executor, warnings,
                           time.perf_counter() - t0)
        _write_summary(out, exp, summary, pending_labels.dirs, figures and ended == "completed")
    return SweepResult(out, summary)


class _Labels:
    """The tasks, handed out once and remembered by index until their result is in."""

    def __init__(self, it: Iterator[VariantTask]) -> None:
        self._it = it
        self._by_index: dict[int, VariantTask] = {}
        self.dirs: list[str] = []       # every run handed out, done or not (run.json lists them)

    def __iter__(self) -> Iterator[VariantTask]:
        for t in self._it:
            self._by_index[t.index] = t
            self.dirs.append(t.dir_name)
            yield t

    def __getitem__(self, index: int) -> VariantTask:
        return self._by_index.pop(index)


def _with_seed(exp: Experiment, kw: dict[str, Any]) -> Experiment:
    """``--seed`` on a Monte Carlo sweep is the draws' seed (each draw has its own noise seed);
    on other sweeps, every variant's."""
    mc = exp.config["sweep"]["monte_carlo"]
    if kw.get("seed") is None or not mc:
        return exp
    return exp.with_changes(sweep={**exp.config["sweep"], "monte_carlo": {**mc, "seed": kw.pop("seed")}})


def _line(done: int, n: int, r: dict[str, Any]) -> str:
    if r.get("error"):
        return f"  [{done}/{n}] {r['label']}: FAILED: {r['error']}"
    return f"  [{done}/{n}] {r['label']}: " + "; ".join(
        f"{name} speed err {e['speed_mean']:+.3f}+-{e['speed_std']:.3f} rad/s, "
        f"flux err {e['flux_mean']:+.4f}+-{e['flux_std']:.4f} Wb"
        for name, e in r["errors"].items() if e["speed_mean"] is not None) + (
        f" ({r['ended']})" if r["ended"] != "completed" else "")


def _write_files(d: Path, files: dict[str, bytes]) -> None:
    """A transferred run's directory, replacing what an earlier run left there."""
    if d.is_dir() and not d.is_symlink():
        shutil.rmtree(d, ignore_errors=True)
    for rel, data in files.items():
        p = d / rel
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(data)
        except OSError as exc:
            raise OutputError(f"{p}: {exc.strerror or exc}") from None


def _summary(exp: Experiment, window: str | None, rows: list[dict[str, Any]], n: int, ended: str,
             executor: Executor, warnings: list[str], wall: float) -> dict[str, Any]:
    from hil.results.sweep_stats import statistics
    used = {r["window"] for r in rows if r.get("window")}    # a shortened run: steady
    mc = exp.config["sweep"]["monte_carlo"]
    summary = {"experiment": exp.name, "sweep": True, "source": exp.source,
               "window": used.pop() if len(used) == 1 else (window or "steady"),
               "paper": exp.paper, "runs": n, "done": len(rows), "ended": ended,
               "failed": [r["label"] for r in rows if r.get("error")], "rows": rows,
               "execution": {**executor.describe(), "warnings": warnings}, "wall_time_s": wall}
    if mc:
        summary["monte_carlo"] = {**mc, "statistics": statistics(rows, mc["lost_speed_error"])}
    return summary


def _write_summary(out: Path, exp: Experiment, summary: dict[str, Any], dirs: list[str], figures: bool) -> None:
    run = {"experiment": exp.to_dict(), "source": exp.source, "ended": summary["ended"],
           "variants": dirs, "versions": versions(), "command": sys.argv}
    write_run_json(out, run)
    try:
        (out / "metrics.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    except OSError as exc:
        raise OutputError(f"{out / 'metrics.json'}: {exc.strerror or exc}") from None
    if figures:
        from hil.results.sweep_figures import draw_sweep_figures
        draw_sweep_figures(summary, out)
