"""Monte Carlo statistics: per group of draws and per estimator, the spread of the estimation errors.

A draw has *lost the loop* for an estimator when its run did not complete (a lost node), the
target's protection tripped, the estimator was flagged as diverged, or its speed error over the
summary window exceeds ``lost_speed_error`` (rad/s) in absolute value, or is not finite. The error statistics are over
the draws that kept it; the lost rate is over the draws that ran (a run that failed with an
error is counted apart, as ``failed``). ``ci95`` is the 95 % confidence interval of the mean
by Student's t, mean +- t(0.975, n - 1) std / sqrt(n) (None below 2 draws).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

#: the per-run errors summarised over the draws (keys of a summary row's ``errors``)
QUANTITIES = ("speed_mean", "speed_rms", "speed_max_abs", "flux_mean", "flux_std")
PERCENTILES = (5, 25, 50, 75, 95)


def describe(values: Sequence[float]) -> dict[str, Any]:
    """mean, std (n - 1), min, max, the percentiles and the 95 % interval of the mean."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return {"n": 0}
    from scipy.stats import t as student_t
    mean = float(x.mean())
    std = float(x.std(ddof=1)) if x.size > 1 else 0.0
    out: dict[str, Any] = {"n": int(x.size), "mean": mean, "std": std, "min": float(x.min()), "max": float(x.max())}
    out.update({f"p{p}": float(v) for p, v in zip(PERCENTILES, np.percentile(x, PERCENTILES), strict=True)})
    if x.size > 1:
        half = float(student_t.ppf(0.975, x.size - 1)) * std / math.sqrt(x.size)
        out["ci95"] = [mean - half, mean + half]
    else:
        out["ci95"] = None
    return out


def lost(row: dict[str, Any], name: str, lost_speed_error: float) -> bool:
    """Whether the run of ``row`` lost the loop for estimator ``name`` (see the module)."""
    if row.get("ended") != "completed" or row.get("trips") or (row.get("divergences") or {}).get(name):
        return True
    e = row["errors"].get(name) or {}
    w = e.get("speed_max_abs")
    return w is None or not math.isfinite(w) or abs(w) > lost_speed_error


def statistics(rows: Sequence[dict[str, Any]], lost_speed_error: float) -> list[dict[str, Any]]:
    """One entry per group (variant) in the order of the rows: its draws, failures, and per
    estimator the lost rate and the statistics of :data:`QUANTITIES` over the kept draws."""
    groups: dict[Any, list[dict[str, Any]]] = {}
    for r in rows:                  # by the variant's index: two labels may be equal
        groups.setdefault(r.get("point"), []).append(r)
    out = []
    for rs in groups.values():
        group = rs[0].get("group")
        ran = [r for r in rs if not r.get("error")]
        names = sorted({n for r in ran for n in r["errors"]})
        est = {}
        for name in names:
            kept = [r for r in ran if not lost(r, name, lost_speed_error)]
            est[name] = {"lost": len(ran) - len(kept), "lost_rate": (len(ran) - len(kept)) / len(ran) if ran else None,
                         **{q: describe([r["errors"][name][q] for r in kept
                                         if r["errors"][name].get(q) is not None]) for q in QUANTITIES}}
        out.append({"group": group, "point": rs[0].get("point"), "draws": len(rs), "failed": len(rs) - len(ran),
                    "estimators": est})
    return out
