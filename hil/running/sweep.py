"""Sweeps: one experiment file, several runs (noise on/off, a detuning grid, estimator sets).

``[sweep] variants`` lists labelled settings, ``[sweep] grid`` a dotted key and its values;
each variant runs as a full experiment in ``OUT/NN_label/`` (trace, signals, metrics), and
``OUT/metrics.json`` gathers one summary row per variant: the estimation errors of each
estimator over the experiment's first ``[metrics] windows`` entry (or the steady samples),
the task timing, and the paper's reference figures from ``[paper]`` beside them.
"""

from __future__ import annotations

import json
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.errors import HilError, OutputError
from hil.experiment import Experiment
from hil.results.rundir import clear_outputs, reserve_run_json, versions, write_run_json
from hil.running.inprocess import run_experiment


@dataclass
class SweepResult:
    out_dir: Path
    summary: dict[str, Any]


def slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", label).strip("_")[:60] or "variant"


def summary_row(label: str, settings: dict[str, Any], run_dir: Path, m: dict[str, Any],
                window: str | None) -> dict[str, Any]:
    est = m["estimation"]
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
    return {"label": label, "set": settings, "dir": run_dir.name, "window": window or "steady",
            "errors": errors,
            "transients": est.get("transients", []),
            "speed_tracking_rms": m["speed_tracking"].get("steady", {}).get("rms"),
            "turnaround_us_p50": tt.get("turnaround_us_p50"), "turnaround_us_mean": tt.get("turnaround_us_mean"),
            "estimator_step_us": {k: v["step_us_mean"] for k, v in tt.get("estimators", {}).items()},
            "overruns": tt.get("overruns"), "real_time_factor": m["real_time_factor"], "ended": m["ended"]}


def run_sweep(exp: Experiment, out_dir: str | Path, *, figures: bool = False, log=print,
              **kw: Any) -> SweepResult:
    if not exp.is_sweep:
        raise HilError(f"{exp.source}: not a sweep (no [sweep] variants or grid)")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        clear_outputs(out)          # a single run's trace and signals, an earlier sweep's variants
        reserve_run_json(out, exp)
    except OSError as exc:
        raise HilError(f"cannot create the output directory {out}: {exc}") from None
    windows = exp.windows
    window = windows[0] if windows else None
    rows = []
    t0 = time.perf_counter()
    variants = exp.variants()
    for i, (label, st, v) in enumerate(variants):
        d = out / f"{i:02d}_{slug(label)}"
        r = run_experiment(v, d, figures=figures, **kw)
        rows.append(summary_row(label, st, d, r.metrics, window))
        log(f"  [{i + 1}/{len(variants)}] {label}: " + "; ".join(
            f"{n} speed err {e['speed_mean']:+.3f}+-{e['speed_std']:.3f} rad/s, "
            f"flux err {e['flux_mean']:+.4f}+-{e['flux_std']:.4f} Wb"
            for n, e in rows[-1]["errors"].items() if e["speed_mean"] is not None))
    used = {r["window"] for r in rows}     # the window the rows could use (a shortened run: steady)
    summary = {"experiment": exp.name, "sweep": True, "source": exp.source,
               "window": used.pop() if len(used) == 1 else (window or "steady"),
               "paper": exp.paper, "rows": rows, "wall_time_s": time.perf_counter() - t0}
    run = {"experiment": exp.to_dict(), "source": exp.source, "ended": "completed",
           "variants": [Path(r["dir"]).name for r in rows], "versions": versions(), "command": sys.argv}
    write_run_json(out, run)
    try:
        (out / "metrics.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    except OSError as exc:
        raise OutputError(f"{out / 'metrics.json'}: {exc.strerror or exc}") from None
    if figures:
        from hil.results.figures import sweep_figure
        sweep_figure(rows, out / "sweep.png", exp.name)
    return SweepResult(out, summary)
