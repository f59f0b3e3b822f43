"""Headline metrics of a run (``metrics.json``), computed a block of samples at a time.

The signal table is read block by block (:meth:`hil.results.signals.SignalTable.blocks`, or
slices of a plain mapping's columns): a pass over the references finds the samples where one
changes, the main pass accumulates every statistic (mean and variance merged block by
block, Chan et al.'s pairwise update), so that the memory this takes does not grow with the run.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from typing import Any

import numpy as np

from dbc.busload import bus_load, frame_time
from dbc.layouts import CanLayout
from hil.results.stats import Mean as _Mean
from hil.results.stats import Stats

RUN_STATE = 2
REFS = ("Ref_Mode", "Ref_Speed", "Ref_Flux", "Ref_Load")
SLOT_COLUMNS = (("Tel_SpeedEst", "Tel_FluxEst"), ("Tel_SpeedEst2", "Tel_FluxEst2"))
_PIECE = 1 << 16          # samples a block of a plain mapping holds


def _blocks(sig: Mapping[str, np.ndarray], keys: Iterable[str]) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """(k0, {key: its samples from k0}) a block at a time, for the keys the table has."""
    keys = [k for k in keys if k in sig]
    if hasattr(sig, "blocks"):
        yield from sig.blocks(keys)
        return
    n = len(sig["t"])
    for k0 in range(0, n, _PIECE):
        yield k0, {k: np.asarray(sig[k])[k0:k0 + _PIECE] for k in keys}


def _length(sig: Mapping[str, np.ndarray]) -> int:
    return int(sig.n) if hasattr(sig, "n") else len(sig["t"])


def change_indices(sig: Mapping[str, np.ndarray], refs: Iterable[str] = REFS) -> np.ndarray:
    """Samples at which any of the references ``refs`` changes (with sample 0)."""
    idx = [0]
    last: dict[str, float] = {}
    for k0, blk in _blocks(sig, refs):
        for c, x in blk.items():
            x = np.nan_to_num(x, nan=-1e9)
            prev = last.get(c)
            d = np.flatnonzero(np.diff(x if prev is None else np.r_[prev, x]) != 0)
            idx.extend((d + (k0 + 1 if prev is None else k0)).tolist())
            if len(x):
                last[c] = float(x[-1])
    return np.unique(np.array(idx, dtype=np.int64))


def change_times(sig: Mapping[str, np.ndarray]) -> np.ndarray:
    """Times at which any reference (mode, speed, flux, load) changes."""
    ix = change_indices(sig)
    if not _length(sig):
        return np.empty(0)
    return np.unique(np.concatenate([blk["t"][ix[(ix >= k0) & (ix < k0 + len(blk["t"]))] - k0]
                                     for k0, blk in _blocks(sig, ("t",))]))


def _steady(blk: Mapping[str, np.ndarray], ch: np.ndarray, settle: float) -> np.ndarray:
    """Samples of a block in the RUN state and at least ``settle`` s after the last reference change."""
    t = blk["t"]
    mask = np.ones(t.shape, dtype=bool)
    if "Tel_State" in blk:
        mask &= blk["Tel_State"] == RUN_STATE
    last = ch[np.clip(np.searchsorted(ch, t, side="right") - 1, 0, None)]
    mask &= (t - last) >= settle
    return mask


def steady_mask(sig: Mapping[str, np.ndarray], settle: float) -> np.ndarray:
    """Samples in the RUN state and at least ``settle`` s after the last reference change (the
    whole mask: for tests and short tables; the metrics build it a block at a time)."""
    ch = change_times(sig)
    parts = [_steady(blk, ch, settle) for _, blk in _blocks(sig, ("t", "Tel_State"))]
    return np.concatenate(parts) if parts else np.ones(0, bool)


class _Errors:
    """The estimation errors (true minus estimated) of the telemetry slots over a mask."""

    def __init__(self, slots: tuple[str, ...]) -> None:
        self.slots = slots
        self.encoder = Stats()
        self.speed = {s: Stats() for s in slots}
        self.flux = {s: Stats() for s in slots}
        self.w_true = {s: _Mean() for s in slots}
        self.p_true = {s: _Mean() for s in slots}
        self.seen: set[str] = set()

    def add(self, blk: Mapping[str, np.ndarray], mask: np.ndarray) -> None:
        if "Tru_Speed" not in blk:
            return
        true = blk["Tru_Speed"][mask]
        if "Tel_SpeedMeas" in blk:
            self.seen.add("encoder")
            self.encoder.add(true - blk["Tel_SpeedMeas"][mask])
        for name, (w, psi) in zip(self.slots, SLOT_COLUMNS, strict=False):
            if w in blk:
                self.seen.add(name)
                flux = blk["Tru_FluxMag"][mask]
                self.speed[name].add(true - blk[w][mask])
                self.flux[name].add(flux - blk[psi][mask])
                self.w_true[name].add(np.abs(true))
                self.p_true[name].add(flux)

    def result(self) -> dict:
        out: dict = {}
        if "encoder" in self.seen:
            out["encoder_speed_error"] = self.encoder.result()
        for name in self.slots:
            if name not in self.seen:
                continue
            d = {"speed_error": self.speed[name].result(), "flux_error": self.flux[name].result()}
            # The paper's "mean error (%)": mean error relative to the mean true value.
            w_true, p_true = self.w_true[name].value(), self.p_true[name].value()
            if d["speed_error"].get("n") and w_true > 0:
                d["speed_error"]["mean_percent"] = float(100 * d["speed_error"]["mean"] / w_true)
            if d["flux_error"].get("n") and p_true > 0:
                d["flux_error"]["mean_percent"] = float(100 * d["flux_error"]["mean"] / p_true)
            out[name] = d
        return out


def _columns(slots: Iterable[str]) -> tuple[str, ...]:
    est = [c for _, pair in zip(slots, SLOT_COLUMNS, strict=False) for c in pair]
    return ("t", "Tel_State", "Tru_Speed", "Tru_FluxMag", "Tel_SpeedMeas", *REFS, *est)


def speed_tracking(sig: Mapping[str, np.ndarray], settle: float) -> dict:
    """Reference minus true speed: over all steady samples, and per reference segment."""
    return _summary(sig, settle, (), {}, 2.0)["speed_tracking"]


class _Summary:
    """The main pass: every statistic of speed_tracking and estimation, block by block (then the
    times of the transients' ends, from ``t``)."""

    def __init__(self, sig: Mapping[str, np.ndarray], settle: float, slots: tuple[str, ...],
                 windows: Mapping[str, Iterable[float]], band: float) -> None:
        self.sig, self.settle, self.slots, self.band = sig, settle, slots, band
        self.windows = {k: tuple(v) for k, v in windows.items()}
        self.ch = change_times(sig)                                 # any reference
        tracked = "Ref_Speed" in sig and "Tru_Speed" in sig
        self.tr = change_indices(sig, ("Ref_Speed",))[1:] if tracked else np.empty(0, np.int64)
        self.err, self.segs, self.first = Stats(), [Stats() for _ in self.ch], {}
        self.steady = _Errors(slots)
        self.win = {k: _Errors(slots) for k in self.windows}
        self.ends = np.r_[self.tr[1:], _length(sig)].astype(np.int64) if len(self.tr) else np.empty(0, np.int64)
        self.bad = {(i, s): -1 for i in range(len(self.tr)) for s in slots}   # last sample out of band
        self.refs: dict[int, float] = {}        # Ref_Speed at the samples around each change
        self.t_at: dict[int, float] = {}

    def run(self) -> None:
        for k0, blk in _blocks(self.sig, _columns(self.slots)):
            t = blk["t"]
            k1 = k0 + len(t)
            mask = _steady(blk, self.ch, self.settle)
            if "Ref_Speed" in blk and "Tru_Speed" in blk:
                self._tracking(blk, mask, k0)
                self._transients(blk, k0, k1)
            self.steady.add(blk, mask)
            for name, (t0, t1) in self.windows.items():
                self.win[name].add(blk, (t >= t0) & (t < t1))
            for i in (0, 1, _length(self.sig) - 1):
                if k0 <= i < k1:
                    self.t_at[i] = float(t[i - k0])

    def _tracking(self, blk: Mapping[str, np.ndarray], mask: np.ndarray, k0: int) -> None:
        err = blk["Ref_Speed"] - blk["Tru_Speed"]
        self.err.add(err[mask])
        seg = np.searchsorted(self.ch, blk["t"], side="right") - 1
        for j in np.unique(seg[mask]).tolist():
            m = mask & (seg == j)
            self.segs[j].add(err[m])
            if j not in self.first:
                self.first[j] = float(blk["Ref_Speed"][np.flatnonzero(m)[0]])

    def _transients(self, blk: Mapping[str, np.ndarray], k0: int, k1: int) -> None:
        """The changes whose interval [a, next change) meets the block: only those (a ramp has a
        change every ms; a block holds 65536 samples)."""
        ref = np.nan_to_num(blk["Ref_Speed"], nan=-1e9)
        near = self.tr[(self.tr >= k0) & (self.tr <= k1)]
        for a in near.tolist():
            for i in (a - 1, a):
                if k0 <= i < k1:
                    self.refs[i] = float(ref[i - k0])
        first = max(0, int(np.searchsorted(self.tr, k0, side="right")) - 1)
        last = int(np.searchsorted(self.tr, k1, side="left"))
        for i in range(first, last):
            a, b = int(self.tr[i]), int(self.ends[i])
            lo, hi = max(a, k0), min(b, k1)
            if lo >= hi:
                continue
            true = blk["Tru_Speed"][lo - k0:hi - k0]
            for name, (w, _) in zip(self.slots, SLOT_COLUMNS, strict=False):
                if w in blk:
                    bad = np.flatnonzero(np.abs(true - blk[w][lo - k0:hi - k0]) > self.band)
                    if bad.size:
                        self.bad[(i, name)] = lo + int(bad[-1]) - a

    def transient_rows(self) -> list[dict]:
        want = {}
        for i, a in enumerate(self.tr.tolist()):
            for name in self.slots:
                bad = self.bad[(i, name)]
                if 0 <= bad < self.ends[i] - a - 1:
                    want[(i, name)] = a + bad + 1
        times = _times(self.sig, {*want.values(), *self.tr.tolist()})
        out = []
        est = [n for n, (w, _) in zip(self.slots, SLOT_COLUMNS, strict=False) if w in self.sig]
        for i, a in enumerate(self.tr.tolist()):
            row: dict = {"t": times[a], "from": self.refs[a - 1], "to": self.refs[a]}
            for name in est:
                bad = self.bad[(i, name)]
                never = bad == self.ends[i] - a - 1
                row[name] = 0.0 if bad < 0 else None if never else times[want[(i, name)]] - times[a]
            out.append(row)
        return out

    def tracking(self) -> dict:
        if "Ref_Speed" not in self.sig or "Tru_Speed" not in self.sig:
            return {}
        n = _length(self.sig)
        step = self.t_at[1] - self.t_at[0] if n > 1 else 0.0
        ends = [*self.ch[1:].tolist(), self.t_at[n - 1] + step]
        segs = []
        for j, s in enumerate(self.segs):
            if j in self.first:
                r = s.result()
                segs.append({"t_start": float(self.ch[j]), "t_end": float(ends[j]), "speed_ref": self.first[j],
                             "error_mean": r.get("mean"), "error_max_abs": r.get("max_abs")})
        return {"settle_s": self.settle, "steady": self.err.result(), "segments": segs}


def _times(sig: Mapping[str, np.ndarray], at: set[int]) -> dict[int, float]:
    """t at the samples ``at``."""
    out: dict[int, float] = {}
    idx = np.array(sorted(at), dtype=np.int64)
    for k0, blk in _blocks(sig, ("t",)):
        t = blk["t"]
        sel = idx[(idx >= k0) & (idx < k0 + len(t))]
        out.update(zip(sel.tolist(), t[sel - k0].tolist(), strict=True))
    return out


def _summary(sig: Mapping[str, np.ndarray], settle: float, slots: Iterable[str],
             windows: Mapping[str, Iterable[float]] | None, band: float) -> dict:
    """speed_tracking and estimation from one pass over the table."""
    s = _Summary(sig, settle, tuple(slots), windows or {}, band)
    if _length(sig):
        s.run()
    est = {"steady": s.steady.result(), "transient_band": band, "transients": s.transient_rows()}
    for name, (t0, t1) in s.windows.items():
        est.setdefault("windows", {})[name] = {"t0": t0, "t1": t1, **s.win[name].result()}
    return {"speed_tracking": s.tracking(), "estimation": est}


def summary(sig: Mapping[str, np.ndarray], settle: float, slots: Iterable[str],
            windows: Mapping[str, Iterable[float]] | None = None, band: float = 2.0) -> dict:
    """``{"speed_tracking": ..., "estimation": ...}`` in one pass (what a run's metrics.json has)."""
    return _summary(sig, settle, slots, windows, band)


def estimation(sig: Mapping[str, np.ndarray], settle: float, slots: Iterable[str],
               windows: Mapping[str, Iterable[float]] | None = None, band: float = 2.0) -> dict:
    """Estimation errors (true minus estimated, the papers' sign) of the telemetry slots.

    ``slots`` names the estimators in telemetry slots 1 and 2 (Tel_SpeedEst/FluxEst,
    Tel_SpeedEst2/FluxEst2). ``steady``: over the steady samples (see steady_mask); and over
    each named window [t0, t1) of the experiment's ``[metrics] windows``; ``transients``: after
    each speed-reference change, how long until each estimator's speed error stays within
    +-band until the next change (None: it never does).
    """
    return _summary(sig, settle, slots, windows, band)["estimation"]


def transients(sig: Mapping[str, np.ndarray], slots: Iterable[str], band: float) -> list[dict]:
    """After each speed-reference change: how long until each estimator's speed error
    (true - estimated) stays within +-band until the next change (None: it never does)."""
    return _summary(sig, 0.0, slots, None, band)["estimation"]["transients"]


def bus_metrics(frame_ids: Mapping[int, int], sizes: Mapping[int, tuple[int, bool]],
                names: Mapping[int, str], duration: float, layout: CanLayout, logging: str) -> dict:
    """Bus load of the frames the run sent, per channel of the layout at its bit rates (worst-case
    stuffing, and none), in all and on the hot path (the measurement and duty frames)."""
    hot_names = (layout.meas, "TGT_Pwm")
    chans: dict[str, dict[str, Any]] = {}
    for c in layout.channels:
        ids = [i for i in frame_ids if i in sizes and layout.channel_of(names.get(i, ""), logging) == c.name]
        hot = [i for i in ids if names.get(i) in hot_names]

        def load(sel: Iterable[int], stuffing: bool = True, c=c) -> float:
            frames: dict[tuple[int, bool], int] = {}
            for i in sel:
                frames[sizes[i]] = frames.get(sizes[i], 0) + frame_ids[i]
            return bus_load(frames, duration, c.nominal_bitrate, c.data_bitrate, stuffing)
        chans[c.name] = {
            "bitrates": c.rates(), "transceiver": c.transceiver,
            "load_worst_case": load(ids), "load_no_stuffing": load(ids, False),
            "hot_path_load_worst_case": load(hot),
            "frame_time_us": {names.get(i, hex(i)): 1e6 * frame_time(sizes[i][0], sizes[i][1], c.nominal_bitrate,
                                                                     c.data_bitrate) for i in sorted(ids)}}
    out = {
        "layout": layout.name, "logging": logging, "channels": chans,
        "load_worst_case": max(c["load_worst_case"] for c in chans.values()),
        "hot_path_load_worst_case": max(c["hot_path_load_worst_case"] for c in chans.values()),
        "frames": {names.get(i, hex(i)): int(frame_ids[i]) for i in sorted(frame_ids)},
    }
    warnings = []
    for name, c in chans.items():
        if c["load_worst_case"] > 1.0:
            warnings.append(f"channel {name}: bus load {100 * c['load_worst_case']:.0f} % (worst-case stuffing) at "
                            f"{c['bitrates']} exceeds 100 %: a physical CAN FD bus could not carry this traffic")
    out["warnings"] = warnings
    return out


def timing(turnarounds_us: Any, T_s: float, overruns: int, estimator_ns: Mapping[str, Any] | None = None) -> dict:
    """Task turnaround statistics and, per estimator, its step time inside the task. The times
    are arrays, or streaming histograms (:class:`firmware_model.task_timing.TimingHistogram`:
    ``count``, ``mean``, ``max``, ``quantiles``) whose quantiles are within 0.5 % of the exact ones."""
    a = _timing(turnarounds_us)
    if a is None:
        return {"samples": 0}
    count, mean, mx, (p50, p99) = a
    out = {"samples": count, "turnaround_us_p50": p50, "turnaround_us_p99": p99, "turnaround_us_max": mx,
           "turnaround_us_mean": mean, "budget_us": T_s * 1e6, "overruns": int(overruns)}
    est = {}
    for name, ns in (estimator_ns or {}).items():
        e = _timing(ns)
        if e is not None:
            _, e_mean, _, (q50, q99) = e
            est[name] = {"step_us_p50": q50 * 1e-3, "step_us_p99": q99 * 1e-3, "step_us_mean": e_mean * 1e-3}
    if est:
        out["estimators"] = est
    return out


def _timing(x: Any) -> tuple[int, float, float, tuple[float, float]] | None:
    """(count, mean, max, (p50, p99)) of an array or a histogram; None if empty."""
    if hasattr(x, "quantiles"):
        if not x.count:
            return None
        q50, q99 = x.quantiles([50, 99])
        return int(x.count), float(x.mean), float(x.max), (float(q50), float(q99))
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return None
    p50, p99 = np.percentile(a, [50, 99])
    return int(a.size), float(a.mean()), float(a.max()), (float(p50), float(p99))
