"""A wall-clock run's timing, in words: the lines ``hil rig``/``hil bench`` print and the rows of
the report's "Wall clock" section, from the ``wall_clock`` and ``realtime`` records of
metrics.json (:meth:`hil.running.realtime.Lateness.record`)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def _bins(w: Mapping[str, Any]) -> list[tuple[str, int]]:
    """(label, count) per bin of the lateness histogram, labels in % of the period and us."""
    h = w.get("lateness_histogram") or {}
    edges, counts = h.get("edges_of_period", []), h.get("counts", [])
    period = w.get("period_us", 0.0)
    out = []
    for i, c in enumerate(counts):
        lo = edges[i]
        hi = edges[i + 1] if i + 1 < len(edges) else None
        span = (f"{lo * 100:g}-{hi * 100:g} %" if hi is not None else f">= {lo * 100:g} %")
        us = (f"{lo * period:.0f}-{hi * period:.0f} us" if hi is not None else f">= {lo * period:.0f} us")
        out.append((f"{span} ({us})", int(c)))
    return out


def summary_lines(m: Mapping[str, Any]) -> list[str]:
    """The timing summary of a wall-clock run (empty for a lockstep one)."""
    w = m.get("wall_clock")
    if not w:
        return []
    lines = [f"  wall clock: period {w['period_us']:.0f} us; sample start lateness p50 {w['jitter_us_p50']:.1f} us, "
             f"p99 {w['jitter_us_p99']:.1f} us ({100 * w.get('jitter_p99_of_period', 0):.0f} % of the period), "
             f"p99.9 {w.get('jitter_us_p999', 0):.1f} us, max {w['jitter_us_max']:.1f} us; "
             f"{w.get('missed_periods', w['overruns'])} missed periods of {w.get('samples', 0)}"]
    d = w.get("late_duties")
    if d:
        lines.append(f"  late duties: {d['late']} of {d['pwm_updates']} PWM updates ({100 * d['fraction']:.2f} %) "
                     f"did not latch the duties of the sample before ({d['missing']} had none new, "
                     f"{d['deferred']} older ones that came late)")
    work = w.get("sample_work_us")
    if work:
        lines.append(f"  bench work per sample (from its deadline): p50 {work['p50']:.0f} us, "
                     f"p99 {work['p99']:.0f} us, max {work['max']:.0f} us")
    stages = w.get("stages_us_mean")
    if stages:
        lines.append("  bench stages, mean per sample: " + ", ".join(f"{k} {v:.1f} us" for k, v in stages.items()))
    tt = m.get("target_timing") or {}
    if "turnaround_us_p50" in tt:
        lines.append(f"  target task, measurement in to duties out: p50 {tt['turnaround_us_p50']:.0f} us, "
                     f"p99 {tt['turnaround_us_p99']:.0f} us, max {tt['turnaround_us_max']:.0f} us")
    bins = _bins(w)
    if bins:
        lines.append("  lateness histogram: " + ", ".join(f"{lab.split(' (')[0]}: {c}" for lab, c in bins if c))
    rt = m.get("realtime") or {}
    granted = rt.get("granted") or {}
    if granted:
        polling = rt.get("polling") or {}
        proc_of = {r: p for p, rs in (rt.get("processes") or {}).items() for r in rs}
        parts = [f"{r} cpu {g.get('cpu') if g.get('cpu') is not None else 'any'}, {g.get('scheduler')}, "
                 f"{'polling' if polling.get(proc_of.get(r, r)) else 'sleeping'}" for r, g in granted.items()]
        lines.append("  processes: " + "; ".join(parts))
        lines += [f"  note: {r}: {msg}" for r, g in granted.items() for msg in g.get("messages", [])]
    after = (m.get("nodes", {}).get("recorder", {}).get("logger") or {}).get("trace_written_after_s")
    if after is not None:
        lines.append(f"  the trace was written from the loop's spool after the run, in {after:.2f} s")
    return lines


def report_rows(m: Mapping[str, Any]) -> tuple[list[list[Any]], list[list[Any]]]:
    """The report's rows: (summary rows, histogram rows)."""
    w = m.get("wall_clock") or {}
    rows: list[list[Any]] = [[k, w[k]] for k in ("period_us", "samples", "jitter_us_p50", "jitter_us_p99",
                                                  "jitter_us_p999", "jitter_us_max", "missed_periods",
                                                  "overruns", "overrun_strategy") if k in w]
    d = w.get("late_duties")
    if d:
        rows += [["late duties", f"{d['late']} of {d['pwm_updates']} ({100 * d['fraction']:.2f} %)"],
                 ["  of which none new", d["missing"]], ["  of which older, late", d["deferred"]]]
    work = w.get("sample_work_us")
    if work:
        rows.append(["bench work per sample p50 / p99 / max (us)",
                     f"{work['p50']:.0f} / {work['p99']:.0f} / {work['max']:.0f}"])
    for k, v in (w.get("stages_us_mean") or {}).items():
        rows.append([f"bench stage {k}, mean per sample (us)", f"{v:.1f}"])
    for r, g in ((m.get("realtime") or {}).get("granted") or {}).items():
        rows.append([f"{r} process", f"cpu {g.get('cpu')}, {g.get('scheduler')}"
                     + "".join(f"; {x}" for x in g.get("messages", []))])
    return rows, [[lab, c] for lab, c in _bins(w)]
