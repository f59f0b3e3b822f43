"""Figures of a run, like the papers' (PNG, matplotlib with the Agg backend).

``run_figures`` draws, from a run's signal table: speed (reference, true, encoder, the
estimators) and the speed estimation errors; flux magnitude (true, estimated) and its
errors; the stator currents; the load torque (true, torque sensor) and T_e; the duties and
the target's turnaround time. ``compare_figures`` overlays several runs. Long runs are
drawn as their min/max envelope (:mod:`hil.results.envelope`: at most 2000 points a line,
the extremes kept), for drawing only.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.results.envelope import BINS, Envelope, line
from hil.results.metrics import SLOT_COLUMNS

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def _plt() -> Any:
    """matplotlib's pyplot, on the Agg backend (no display)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def warm_up() -> None:
    """Import matplotlib and draw one small figure (fonts, text layout, the PNG encoder: the
    first figure's own costs), for a process that will draw a run's figures later."""
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(2, 2), sharex=True)
    ax[0].plot([0, 1], [0, 1], "k--", lw=1, label="a")
    ax[0].legend(fontsize=8)
    ax[1].set_xlabel("t (s)")
    _save(plt, fig, io.BytesIO(), "warm-up")


RUN_FIGURES = ("speed.png", "flux.png", "currents.png", "torque.png", "duties.png")


def run_figures(sig: Mapping[str, np.ndarray], out_dir: str | Path, slots: Sequence[str],
                title: str = "", bins: int = BINS, only: Sequence[str] | None = None) -> list[Path]:
    """The figures of one run (at most its first two estimator slots) as PNGs in ``out_dir``:
    speed.png, flux.png, currents.png, torque.png, and duties.png if the run has the duties
    (those of ``only``, when given: the figure worker shares them between two processes)."""
    plt = _plt()
    out = Path(out_dir)
    env = Envelope(sig, bins)
    slots = list(slots)[:2]
    has = [n for n, (w, _) in zip(slots, SLOT_COLUMNS, strict=False) if w in env]
    draw = {"speed.png": lambda: _speed_figure(plt, env, has), "flux.png": lambda: _flux_figure(plt, env, has),
            "currents.png": lambda: _currents_figure(plt, env), "torque.png": lambda: _torque_figure(plt, env)}
    if "Pwm_DutyA" in env:
        draw["duties.png"] = lambda: _duties_figure(plt, env)
    return [_save(plt, make(), out / name, title) for name, make in draw.items() if only is None or name in only]


DPI = 110
PNG_COMPRESSION = 3     # zlib level: 0.07 s less for five figures than the default 6, files 16 % larger


def _save(plt: Any, fig: Figure, p: Any, title: str, fontsize: int = 10) -> Any:
    """Title, lay out, write and close one figure; its path.

    Fixed margins (in inches, for the tick labels, the axis labels and the title) rather than
    tight_layout, which draws the whole figure once more to measure it: a third of the time."""
    fig.suptitle(title, fontsize=fontsize)
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=0.85 / w, right=1 - 0.15 / w, bottom=0.5 / h, top=1 - 0.4 / h, hspace=0.12)
    png = isinstance(p, io.BytesIO) or str(p).lower().endswith(".png")      # hil plot may ask for SVG or PDF
    fig.savefig(p, dpi=DPI, **({"pil_kwargs": {"compress_level": PNG_COMPRESSION}} if png else {}))
    plt.close(fig)
    return p


def _speed_figure(plt: Any, env: Envelope, has: list[str]) -> Figure:
    """Speed (reference, true, encoder, estimates) and its estimation errors (e = true - estimated)."""
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    if "Ref_Speed" in env:
        line(ax[0], env, "Ref_Speed", "k--", lw=1, label="reference")
    line(ax[0], env, "Tru_Speed", "k", lw=1.2, label="true")
    if "Tel_SpeedMeas" in env:
        line(ax[0], env, "Tel_SpeedMeas", color="0.6", lw=0.8, label="encoder")
    for name, (w, _) in zip(has, SLOT_COLUMNS, strict=False):
        line(ax[0], env, w, lw=0.9, label=f"{name} estimate")
        line(ax[1], env, "Tru_Speed", minus=w, lw=0.8, label=f"{name}")
    ax[0].set_ylabel("speed (rad/s)")
    ax[0].legend(fontsize=8)
    ax[1].set_ylabel("speed error (rad/s)")
    ax[1].set_xlabel("t (s)")
    if has:
        ax[1].legend(fontsize=8)
    return fig


def _flux_figure(plt: Any, env: Envelope, has: list[str]) -> Figure:
    """Flux magnitude (true, reference, estimates) and its estimation errors."""
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    line(ax[0], env, "Tru_FluxMag", "k", lw=1.2, label="true |psi_R|")
    if "Ref_Flux" in env:
        line(ax[0], env, "Ref_Flux", "k--", lw=1, label="reference")
    for name, (_, psi) in zip(has, SLOT_COLUMNS, strict=False):
        line(ax[0], env, psi, lw=0.9, label=f"{name} estimate")
        line(ax[1], env, "Tru_FluxMag", minus=psi, lw=0.8, label=name)
    ax[0].set_ylabel("flux (Wb)")
    ax[0].legend(fontsize=8)
    ax[1].set_ylabel("flux error (Wb)")
    ax[1].set_xlabel("t (s)")
    return fig


def _currents_figure(plt: Any, env: Envelope) -> Figure:
    """Stator currents (alpha, beta): true and measured."""
    fig, ax = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    line(ax[0], env, "Tru_IsA", lw=0.8, label="i_alpha true")
    if "Meas_Ia" in env:
        line(ax[0], env, "Meas_Ia", lw=0.5, alpha=0.7, label="i_alpha measured")
    line(ax[1], env, "Tru_IsB", lw=0.8, label="i_beta true")
    ax[0].set_ylabel("A")
    ax[1].set_ylabel("A")
    ax[1].set_xlabel("t (s)")
    ax[0].legend(fontsize=8)
    ax[1].legend(fontsize=8)
    return fig


def _torque_figure(plt: Any, env: Envelope) -> Figure:
    """Torques: the torque sensor, the true load torque and T_e."""
    fig, ax = plt.subplots(1, 1, figsize=(8, 3.5))
    if "Meas_Torque" in env:
        line(ax, env, "Meas_Torque", color="0.6", lw=0.6, label="torque sensor")
    line(ax, env, "Tru_Load", "k", lw=1.2, label="load torque")
    line(ax, env, "Tru_Te", lw=0.8, label="T_e")
    ax.set_ylabel("N m")
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=8)
    return fig


def _duties_figure(plt: Any, env: Envelope) -> Figure:
    """The duties and the target's turnaround time (against the sample period)."""
    fig, ax = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for c in "ABC":
        line(ax[0], env, f"Pwm_Duty{c}", lw=0.6, label=f"d_{c.lower()}")
    ax[0].set_ylabel("duty")
    ax[0].legend(fontsize=8)
    if "Tel_Turnaround" in env:
        line(ax[1], env, "Tel_Turnaround", lw=0.5, color="0.3")
        ax[1].axhline(1e6 * env.T_s,
                      color="r", lw=0.8, ls="--", label="sample period")
        ax[1].legend(fontsize=8)
    ax[1].set_ylabel("turnaround (us)")
    ax[1].set_xlabel("t (s)")
    return fig


def compare_figures(runs: Sequence[tuple[str, Mapping[str, np.ndarray], Sequence[str]]],
                    out_dir: str | Path, bins: int = BINS, file_name: str = "compare.png") -> list[Path]:
    """Several runs overlaid: speed, speed error, flux, flux error of each run's first estimator
    (or the encoder), labelled by run; into ``out_dir / file_name``."""
    plt = _plt()
    out = Path(out_dir)
    fig, ax = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    for label, sig, slots in runs:
        env = Envelope(sig, bins)
        line(ax[0], env, "Tru_Speed", lw=1.0, label=f"{label}: true")
        w, psi = ("Tel_SpeedEst", "Tel_FluxEst") if slots else ("Tel_SpeedMeas", None)
        name = slots[0] if slots else "encoder"
        if w in env:
            line(ax[0], env, w, lw=0.8, ls="--", label=f"{label}: {name}")
            line(ax[1], env, "Tru_Speed", minus=w, lw=0.8, label=f"{label}: {name}")
        line(ax[2], env, "Tru_FluxMag", lw=1.0, label=f"{label}: true")
        if psi and psi in env:
            line(ax[2], env, psi, lw=0.8, ls="--", label=f"{label}: {name}")
            line(ax[3], env, "Tru_FluxMag", minus=psi, lw=0.8, label=f"{label}: {name}")
    for a, y in zip(ax, ("speed (rad/s)", "speed error (rad/s)", "flux (Wb)", "flux error (Wb)"), strict=True):
        a.set_ylabel(y)
        a.legend(fontsize=7)
    ax[3].set_xlabel("t (s)")
    fig.tight_layout()
    p = out / file_name
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return [p]


def signal_figure(sig: Mapping[str, np.ndarray], names: Sequence[str], out: str | Path,
                  title: str = "", bins: int = BINS) -> Path:
    """Chosen signals of a decoded trace against the experiment's time, one axis each."""
    plt = _plt()
    env = Envelope(sig, bins)
    fig, ax = plt.subplots(len(names), 1, figsize=(8, 2.2 * len(names) + 0.6), sharex=True, squeeze=False)
    for a, n in zip(ax[:, 0], names, strict=True):
        line(a, env, n, lw=0.8)
        a.set_ylabel(n, fontsize=8)
    ax[-1, 0].set_xlabel("t (s)")
    return _save(plt, fig, Path(out), title, fontsize=9)


def sweep_figure(rows: Sequence[Mapping], out: str | Path, title: str = "") -> Path | None:
    """Steady-state estimation errors against a one-key grid (the robustness figures)."""
    keys = {tuple(r["set"]) for r in rows}
    if len(keys) != 1 or len(next(iter(keys))) != 1:
        return None
    key = next(iter(keys))[0]
    xs = [r["set"][key] for r in rows]
    if not all(isinstance(x, (int, float)) for x in xs):
        return None
    plt = _plt()
    names = sorted({n for r in rows for n in r.get("errors", {})})
    fig, ax = plt.subplots(2, 1, figsize=(6, 6), sharex=True)
    for n in names:
        ax[0].plot(xs, [r["errors"].get(n, {}).get("flux_mean", np.nan) for r in rows], "o-", label=n)
        ax[1].plot(xs, [r["errors"].get(n, {}).get("speed_mean", np.nan) for r in rows], "o-", label=n)
    ax[0].set_ylabel("flux error (Wb)")
    ax[1].set_ylabel("speed error (rad/s)")
    ax[1].set_xlabel(f"{key} (factor of nominal)")
    ax[0].legend(fontsize=8)
    return _save(plt, fig, Path(out), title)
