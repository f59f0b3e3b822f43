"""Figures of a run, like the papers' (PNG, matplotlib with the Agg backend).

``run_figures`` draws, from a run's signal table: speed (reference, true, encoder, the
estimators) and the speed estimation errors; flux magnitude (true, estimated) and its
errors; the stator currents; the load torque (true, torque sensor) and T_e; the duties and
the target's turnaround time. ``compare_figures`` overlays several runs. Long runs are
decimated for drawing only (at most ``max_points`` per line).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.results.metrics import SLOT_COLUMNS

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def _plt() -> Any:
    """matplotlib's pyplot, on the Agg backend (no display)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


class Strided(Mapping):
    """Every ``step``-th sample of a :class:`~hil.results.signals.SignalTable`'s columns, built a
    block at a time (a figure of an hour's run never holds a whole column)."""

    def __init__(self, sig: Any, step: int) -> None:
        self.sig, self.step = sig, step
        self.T_s = sig.T_s
        self._cache: dict[str, np.ndarray] = {}

    def __getitem__(self, key: str) -> np.ndarray:
        col = self._cache.get(key)
        if col is None:
            if key not in self.sig:
                raise KeyError(key)
            parts = [blk[key][(-k0) % self.step::self.step] for k0, blk in self.sig.blocks((key,))]
            col = self._cache[key] = np.concatenate(parts) if parts else np.empty(0)
        return col

    def __iter__(self) -> Iterator[str]:
        return iter(self.sig)

    def __len__(self) -> int:
        return len(self.sig)


def _dec(sig: Mapping[str, np.ndarray], max_points: int) -> tuple[Mapping[str, np.ndarray], slice, np.ndarray]:
    """The table to draw (every (n // max_points)-th sample), the slice to take of its columns, and
    its times; a SignalTable is strided a block at a time (:class:`Strided`)."""
    n = int(sig.n) if hasattr(sig, "blocks") else len(sig["t"])
    step = max(1, n // max_points)
    if hasattr(sig, "blocks"):
        view = Strided(sig, step)
        return view, slice(None), view["t"]
    sl = slice(0, n, step)
    return sig, sl, sig["t"][sl]


def _period(sig: Mapping[str, np.ndarray]) -> float:
    """The sample period of the table (of the table strided, when it is)."""
    if hasattr(sig, "T_s"):
        return float(sig.T_s)
    return float(sig["t"][1] - sig["t"][0]) if len(sig["t"]) > 1 else 0.0


def run_figures(sig: Mapping[str, np.ndarray], out_dir: str | Path, slots: Sequence[str],
                title: str = "", max_points: int = 20000) -> list[Path]:
    """The figures of one run (at most its first two estimator slots) as PNGs in ``out_dir``:
    speed.png, flux.png, currents.png, torque.png, and duties.png if the run has the duties."""
    plt = _plt()
    out = Path(out_dir)
    sig, sl, t = _dec(sig, max_points)
    slots = list(slots)[:2]
    has = [n for n, (w, _) in zip(slots, SLOT_COLUMNS, strict=False) if w in sig]
    paths = [_save(plt, _speed_figure(plt, sig, sl, t, has), out / "speed.png", title),
             _save(plt, _flux_figure(plt, sig, sl, t, has), out / "flux.png", title),
             _save(plt, _currents_figure(plt, sig, sl, t), out / "currents.png", title),
             _save(plt, _torque_figure(plt, sig, sl, t), out / "torque.png", title)]
    if "Pwm_DutyA" in sig:
        paths.append(_save(plt, _duties_figure(plt, sig, sl, t), out / "duties.png", title))
    return paths


def _save(plt: Any, fig: Figure, p: Path, title: str, fontsize: int = 10) -> Path:
    """Title, lay out, write and close one figure; its path."""
    fig.suptitle(title, fontsize=fontsize)
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _speed_figure(plt: Any, sig: Mapping[str, np.ndarray], sl: slice, t: np.ndarray, has: list[str]) -> Figure:
    """Speed (reference, true, encoder, estimates) and its estimation errors (e = true - estimated)."""
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    if "Ref_Speed" in sig:
        ax[0].plot(t, sig["Ref_Speed"][sl], "k--", lw=1, label="reference")
    ax[0].plot(t, sig["Tru_Speed"][sl], "k", lw=1.2, label="true")
    if "Tel_SpeedMeas" in sig:
        ax[0].plot(t, sig["Tel_SpeedMeas"][sl], color="0.6", lw=0.8, label="encoder")
    for name, (w, _) in zip(has, SLOT_COLUMNS, strict=False):
        ax[0].plot(t, sig[w][sl], lw=0.9, label=f"{name} estimate")
        ax[1].plot(t, (sig["Tru_Speed"] - sig[w])[sl], lw=0.8, label=f"{name}")
    ax[0].set_ylabel("speed (rad/s)")
    ax[0].legend(fontsize=8)
    ax[1].set_ylabel("speed error (rad/s)")
    ax[1].set_xlabel("t (s)")
    if has:
        ax[1].legend(fontsize=8)
    return fig


def _flux_figure(plt: Any, sig: Mapping[str, np.ndarray], sl: slice, t: np.ndarray, has: list[str]) -> Figure:
    """Flux magnitude (true, reference, estimates) and its estimation errors."""
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax[0].plot(t, sig["Tru_FluxMag"][sl], "k", lw=1.2, label="true |psi_R|")
    if "Ref_Flux" in sig:
        ax[0].plot(t, sig["Ref_Flux"][sl], "k--", lw=1, label="reference")
    for name, (_, psi) in zip(has, SLOT_COLUMNS, strict=False):
        ax[0].plot(t, sig[psi][sl], lw=0.9, label=f"{name} estimate")
        ax[1].plot(t, (sig["Tru_FluxMag"] - sig[psi])[sl], lw=0.8, label=name)
    ax[0].set_ylabel("flux (Wb)")
    ax[0].legend(fontsize=8)
    ax[1].set_ylabel("flux error (Wb)")
    ax[1].set_xlabel("t (s)")
    return fig


def _currents_figure(plt: Any, sig: Mapping[str, np.ndarray], sl: slice, t: np.ndarray) -> Figure:
    """Stator currents (alpha, beta): true and measured."""
    fig, ax = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    ax[0].plot(t, sig["Tru_IsA"][sl], lw=0.8, label="i_alpha true")
    if "Meas_Ia" in sig:
        ax[0].plot(t, sig["Meas_Ia"][sl], lw=0.5, alpha=0.7, label="i_alpha measured")
    ax[1].plot(t, sig["Tru_IsB"][sl], lw=0.8, label="i_beta true")
    ax[0].set_ylabel("A")
    ax[1].set_ylabel("A")
    ax[1].set_xlabel("t (s)")
    ax[0].legend(fontsize=8)
    ax[1].legend(fontsize=8)
    return fig


def _torque_figure(plt: Any, sig: Mapping[str, np.ndarray], sl: slice, t: np.ndarray) -> Figure:
    """Torques: the torque sensor, the true load torque and T_e."""
    fig, ax = plt.subplots(1, 1, figsize=(8, 3.5))
    if "Meas_Torque" in sig:
        ax.plot(t, sig["Meas_Torque"][sl], color="0.6", lw=0.6, label="torque sensor")
    ax.plot(t, sig["Tru_Load"][sl], "k", lw=1.2, label="load torque")
    ax.plot(t, sig["Tru_Te"][sl], lw=0.8, label="T_e")
    ax.set_ylabel("N m")
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=8)
    return fig


def _duties_figure(plt: Any, sig: Mapping[str, np.ndarray], sl: slice, t: np.ndarray) -> Figure:
    """The duties and the target's turnaround time (against the sample period)."""
    fig, ax = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for c in "ABC":
        ax[0].plot(t, sig[f"Pwm_Duty{c}"][sl], lw=0.6, label=f"d_{c.lower()}")
    ax[0].set_ylabel("duty")
    ax[0].legend(fontsize=8)
    if "Tel_Turnaround" in sig:
        ax[1].plot(t, sig["Tel_Turnaround"][sl], lw=0.5, color="0.3")
        ax[1].axhline(1e6 * _period(sig),
                      color="r", lw=0.8, ls="--", label="sample period")
        ax[1].legend(fontsize=8)
    ax[1].set_ylabel("turnaround (us)")
    ax[1].set_xlabel("t (s)")
    return fig


def compare_figures(runs: Sequence[tuple[str, Mapping[str, np.ndarray], Sequence[str]]],
                    out_dir: str | Path, max_points: int = 20000) -> list[Path]:
    """Several runs overlaid: speed, speed error, flux, flux error of each run's first estimator
    (or the encoder), labelled by run."""
    plt = _plt()
    out = Path(out_dir)
    fig, ax = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    for label, sig, slots in runs:
        sig, sl, t = _dec(sig, max_points)
        ax[0].plot(t, sig["Tru_Speed"][sl], lw=1.0, label=f"{label}: true")
        w, psi = ("Tel_SpeedEst", "Tel_FluxEst") if slots else ("Tel_SpeedMeas", None)
        name = slots[0] if slots else "encoder"
        if w in sig:
            ax[0].plot(t, sig[w][sl], lw=0.8, ls="--", label=f"{label}: {name}")
            ax[1].plot(t, (sig["Tru_Speed"] - sig[w])[sl], lw=0.8, label=f"{label}: {name}")
        ax[2].plot(t, sig["Tru_FluxMag"][sl], lw=1.0, label=f"{label}: true")
        if psi and psi in sig:
            ax[2].plot(t, sig[psi][sl], lw=0.8, ls="--", label=f"{label}: {name}")
            ax[3].plot(t, (sig["Tru_FluxMag"] - sig[psi])[sl], lw=0.8, label=f"{label}: {name}")
    for a, y in zip(ax, ("speed (rad/s)", "speed error (rad/s)", "flux (Wb)", "flux error (Wb)"), strict=True):
        a.set_ylabel(y)
        a.legend(fontsize=7)
    ax[3].set_xlabel("t (s)")
    fig.tight_layout()
    p = out / "compare.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return [p]


def signal_figure(sig: Mapping[str, np.ndarray], names: Sequence[str], out: str | Path,
                  title: str = "", max_points: int = 50000) -> Path:
    """Chosen signals of a decoded trace against the experiment's time, one axis each."""
    plt = _plt()
    sig, sl, t = _dec(sig, max_points)
    fig, ax = plt.subplots(len(names), 1, figsize=(8, 2.2 * len(names) + 0.6), sharex=True, squeeze=False)
    for a, n in zip(ax[:, 0], names, strict=True):
        a.plot(t, sig[n][sl], lw=0.8)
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
