"""The figures of a sweep's summary: errors against a one-key grid (``sweep.png``), a heat map of
a two-key grid (``heatmap.png``), and for Monte Carlo the CDFs of the errors (``mc_cdf.png``),
the errors against each varied parameter (``mc_scatter.png``) and, with several variants, the
errors per variant with their spread and confidence bands (``mc_bands.png``)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hil.results.figures import _plt, _save, sweep_figure

#: the files this module may write into a sweep's directory
SWEEP_FIGURES = ("sweep.png", "heatmap.png", "mc_bands.png", "mc_cdf.png", "mc_scatter.png")
ERRORS = (("speed_mean", "speed error (rad/s)"), ("flux_mean", "flux error (Wb)"))
MAX_CURVES = 8


def draw_sweep_figures(summary: Mapping[str, Any], out: Path) -> list[Path]:
    """Every figure that fits the summary's design; the paths written."""
    rows = [r for r in summary["rows"] if not r.get("error")]
    title = summary["experiment"]
    mc = summary.get("monte_carlo")
    done = []
    if not mc:
        done += [sweep_figure(rows, out / "sweep.png", title), heatmap(rows, out / "heatmap.png", title)]
    else:
        stats = mc["statistics"]
        lost = mc["lost_speed_error"]
        done += [cdf(rows, lost, out / "mc_cdf.png", title), scatter(rows, mc, lost, out / "mc_scatter.png", title)]
        if len(stats) > 1:
            done.append(bands(stats, out / "mc_bands.png", title))
            done.append(heatmap(_means(rows, mc), out / "heatmap.png", f"{title}: means over the draws"))
    return [p for p in done if p is not None]


def _means(rows: list[Mapping[str, Any]], mc: Mapping[str, Any]) -> list[dict[str, Any]]:
    """One row per variant of a Monte Carlo study: its own settings (not the drawn ones) and
    each estimator's mean errors over the draws that kept the loop (a two-key grid's heat map)."""
    drawn = set(mc["vary"]) | {"seed"}
    by = {s.get("point"): s for s in mc["statistics"]}
    out, seen = [], set()
    for r in rows:
        if r.get("point") in seen or r.get("point") not in by:
            continue
        seen.add(r.get("point"))
        est = by[r["point"]]["estimators"]
        out.append({"set": {k: v for k, v in r["set"].items() if k not in drawn},
                    "errors": {n: {q: e[q].get("mean") for q, _ in ERRORS} for n, e in est.items()}})
    return out


def _names(rows: list[Mapping[str, Any]]) -> list[str]:
    return sorted({n for r in rows for n in r.get("errors", {})})


def _value(r: Mapping[str, Any], name: str, q: str) -> float:
    v = (r.get("errors", {}).get(name) or {}).get(q)
    return np.nan if v is None else float(v)


def heatmap(rows: list[Mapping[str, Any]], out: Path, title: str) -> Path | None:
    """A grid over exactly two numeric keys: each estimator's mean errors over the grid."""
    keys = {tuple(r["set"]) for r in rows}
    if len(keys) != 1 or len(next(iter(keys))) != 2:
        return None
    kx, ky = next(iter(keys))
    xs = sorted({r["set"][kx] for r in rows})
    ys = sorted({r["set"][ky] for r in rows})
    if not all(isinstance(v, (int, float)) for v in xs + ys):
        return None
    names = _names(rows)
    if not names:
        return None
    plt = _plt()
    fig, ax = plt.subplots(len(names), 2, figsize=(9, 3.4 * len(names)), squeeze=False)
    for i, n in enumerate(names):
        for j, (q, label) in enumerate(ERRORS):
            z = np.full((len(ys), len(xs)), np.nan)
            for r in rows:
                z[ys.index(r["set"][ky]), xs.index(r["set"][kx])] = _value(r, n, q)
            im = ax[i, j].imshow(z, origin="lower", aspect="auto", cmap="RdBu_r",
                                 vmin=-np.nanmax(np.abs(z)) if np.isfinite(z).any() else None,
                                 vmax=np.nanmax(np.abs(z)) if np.isfinite(z).any() else None)
            ax[i, j].set_xticks(range(len(xs)), [f"{x:g}" for x in xs], fontsize=7)
            ax[i, j].set_yticks(range(len(ys)), [f"{y:g}" for y in ys], fontsize=7)
            ax[i, j].set_xlabel(kx, fontsize=8)
            ax[i, j].set_ylabel(ky, fontsize=8)
            ax[i, j].set_title(f"{n}: {label}", fontsize=9)
            fig.colorbar(im, ax=ax[i, j])
    return _save(plt, fig, out, title)


def cdf(rows: list[Mapping[str, Any]], lost_speed_error: float, out: Path, title: str) -> Path | None:
    """Empirical CDFs of each estimator's errors over the draws that kept the loop, one curve
    per variant (the first :data:`MAX_CURVES`)."""
    from hil.results.sweep_stats import lost
    names = _names(rows)
    if not names:
        return None
    groups = list(dict.fromkeys(r.get("point") for r in rows))[:MAX_CURVES]
    group_of = {r.get("point"): r.get("group") for r in rows}
    plt = _plt()
    fig, ax = plt.subplots(len(names), 2, figsize=(9, 3.2 * len(names)), squeeze=False)
    for i, n in enumerate(names):
        for j, (q, label) in enumerate(ERRORS):
            for g in groups:
                x = np.sort([_value(r, n, q) for r in rows if r.get("point") == g and not lost(r, n, lost_speed_error)])
                if x.size:
                    ax[i, j].step(x, np.arange(1, x.size + 1) / x.size, where="post", label=group_of[g] or "all draws")
            ax[i, j].set_xlabel(label, fontsize=8)
            ax[i, j].set_ylabel("fraction of draws", fontsize=8)
            ax[i, j].set_title(n, fontsize=9)
            ax[i, j].grid(alpha=0.3)
        if len(groups) > 1 or group_of[groups[0]]:
            ax[i, 0].legend(fontsize=6)
    return _save(plt, fig, out, f"{title}: CDF of the errors over the draws")


def scatter(rows: list[Mapping[str, Any]], mc: Mapping[str, Any], lost_speed_error: float, out: Path,
            title: str) -> Path | None:
    """Each estimator's errors against each varied parameter (of the first variant's draws when
    there are several variants); lost draws as crosses."""
    from hil.results.sweep_stats import lost
    keys = list(mc["vary"])
    names = _names(rows)
    if not keys or not names:
        return None
    first = rows[0].get("group")
    rs = [r for r in rows if r.get("point") == rows[0].get("point")]
    plt = _plt()
    fig, ax = plt.subplots(len(keys), 2, figsize=(9, 2.8 * len(keys)), squeeze=False)
    for i, k in enumerate(keys):
        for j, (q, label) in enumerate(ERRORS):
            for n in names:
                ok = [r for r in rs if not lost(r, n, lost_speed_error)]
                bad = [r for r in rs if lost(r, n, lost_speed_error)]
                pts = ax[i, j].plot([r["set"][k] for r in ok], [_value(r, n, q) for r in ok], ".", ms=4, label=n)
                if bad:
                    ax[i, j].plot([r["set"][k] for r in bad], [_value(r, n, q) for r in bad], "x",
                                  color=pts[0].get_color(), ms=5)
            ax[i, j].set_xlabel(k, fontsize=8)
            ax[i, j].set_ylabel(label, fontsize=8)
            ax[i, j].grid(alpha=0.3)
    ax[0, 0].legend(fontsize=7)
    return _save(plt, fig, out, f"{title}: errors against the drawn parameters" + (f" ({first})" if first else ""))


def bands(stats: list[Mapping[str, Any]], out: Path, title: str) -> Path | None:
    """Per variant: each estimator's mean error over the draws, the 5-95 % band of the draws
    and the 95 % confidence interval of the mean."""
    names = sorted({n for s in stats for n in s["estimators"]})
    if not names:
        return None
    x = np.arange(len(stats))
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(max(6, 0.45 * len(stats) + 2), 7), sharex=True)
    for j, (q, label) in enumerate(ERRORS):
        for n in names:
            d = [s["estimators"].get(n, {}).get(q, {}) for s in stats]
            mean = np.array([v.get("mean", np.nan) for v in d])
            line = ax[j].plot(x, mean, "o-", ms=3, label=f"{n} mean")[0]
            ax[j].fill_between(x, [v.get("p5", np.nan) for v in d], [v.get("p95", np.nan) for v in d],
                               color=line.get_color(), alpha=0.18, label=f"{n} 5-95 % of draws")
            ci = np.array([v.get("ci95") or [np.nan, np.nan] for v in d], dtype=float)
            ax[j].fill_between(x, ci[:, 0], ci[:, 1], color=line.get_color(), alpha=0.45, label=f"{n} 95 % CI")
        ax[j].set_ylabel(label)
        ax[j].grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    ax[1].set_xticks(x, [str(s["group"]) for s in stats], rotation=60, ha="right", fontsize=7)
    n_draws = max(s["draws"] for s in stats)
    return _save(plt, fig, out, f"{title}: {n_draws} draws per variant")
