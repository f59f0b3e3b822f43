"""Self-contained HTML reports of runs and sweeps, and side-by-side comparisons.

``write_report(run_dir)`` writes ``run_dir/report.html``: one page that opens from disk
without a server (the figures are embedded as base64 PNG), with the experiment's
configuration, the figures, the metrics tables (tracking, estimation per window, step
transients, timing, bus load) and, for the paper presets, the paper's figures from the
experiment's ``[paper]`` table beside the run's. A sweep directory gets its summary table.
``write_comparison(run_dirs, out)`` overlays several runs with their metrics side by side.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from hil.errors import HilError
from hil.results.figures import RUN_FIGURES
from hil.results.signals import read_signals

FIGURES = (*RUN_FIGURES, "sweep.png", "compare.png")

_CSS = """body{font-family:system-ui,sans-serif;margin:2em;max-width:1100px;color:#222}
h1{font-size:1.5em}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}td,th{border:1px solid #ccc;padding:.25em .6em;
text-align:right}th{background:#f3f3f3}td.l,th.l{text-align:left}img{max-width:100%;margin:.5em 0}
pre{background:#f7f7f7;padding:.8em;overflow:auto;font-size:.8em}.warn{color:#a40}"""


def plugin_warnings(m: dict[str, Any]) -> list[str]:
    """A line per plug-in estimator that failed in the run (raised, or gave a non-finite estimate),
    and one for the estimators that ran without a telemetry slot (TGT_Telemetry has two)."""
    tgt = m.get("nodes", {}).get("target", {})
    out = []
    slots = m.get("telemetry_slots")
    extra = [e for e in (m.get("target_timing", {}).get("estimators") or {}) if slots is not None and e not in slots]
    if extra:
        out.append(f"estimator(s) {', '.join(extra)} ran without a telemetry slot (TGT_Telemetry carries two: "
                   f"{', '.join(slots)}): their estimates are in no frame, so not in the trace, the signals or "
                   f"the estimation metrics (their step times are; XCP can measure their variables)")
    for name, r in (tgt.get("plugins") or {}).items():
        if r.get("errors"):
            f = r.get("first_error") or {}
            out.append(f"estimator {name!r} ({r.get('source')}) failed in {r['errors']} samples, first at sample "
                       f"{f.get('sample')}: {f.get('error')}")
    return out


def _load(run_dir: Path, name: str) -> dict[str, Any]:
    try:
        d = json.loads((run_dir / name).read_text())
    except FileNotFoundError:
        raise HilError(f"{run_dir}: no {name} (is this a run directory of hil run or hil rig?)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise HilError(f"{run_dir / name}: cannot read: {exc}") from None
    except ValueError as exc:
        raise HilError(f"{run_dir / name}: not valid JSON: {exc}") from None
    if not isinstance(d, dict):
        raise HilError(f"{run_dir / name}: expected a JSON object, got {type(d).__name__}")
    return d


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


def _table(header: Sequence[str], rows: Iterable[Sequence[Any]], cls: str = "") -> str:
    h = "".join(f'<th class="{"l" if i == 0 else ""}">{html.escape(c)}</th>' for i, c in enumerate(header))
    body = "".join("<tr>" + "".join(f'<td class="{"l" if i == 0 else ""}">{_fmt(c)}</td>'
                                    for i, c in enumerate(r)) + "</tr>" for r in rows)
    return f'<table class="{cls}"><tr>{h}</tr>{body}</table>'


def _ensure_figures(run_dir: Path, run: dict, metrics: dict) -> None:
    if (run_dir / "speed.png").exists() or not run.get("signals"):
        return
    from hil.results.figures import run_figures
    sig = read_signals(run_dir / run["signals"])
    slots = [k for k in metrics.get("estimation", {}).get("steady", {}) if k != "encoder_speed_error"]
    run_figures(sig, run_dir, slots, metrics.get("experiment", ""))


def _estimation_rows(est: dict) -> list[list[Any]]:
    rows = []
    windows = {"steady": est.get("steady", {}), **{k: v for k, v in est.get("windows", {}).items()}}
    for wname, w in windows.items():
        for name, d in w.items():
            if not isinstance(d, dict) or "speed_error" not in d:
                continue
            se, fe = d["speed_error"], d["flux_error"]
            rows.append([f"{wname}: {name}", se.get("mean"), se.get("std"), se.get("max_abs"),
                         se.get("mean_percent"), fe.get("mean"), fe.get("std"), fe.get("mean_percent")])
    return rows


def _bus_section(m: dict) -> str:
    """The CAN layout's channels: the budget, the load of the frames sent, what the emulated wires
    measured; the hot frames' latency and worst-case response; the duties that came late."""
    bus, bt = m.get("bus", {}), m.get("bus_timing", {})
    b = bus.get("budget", {})
    rows = []
    for name, c in bus.get("channels", {}).items():
        w = bt.get("channels", {}).get(name, {})
        rows.append([name, c.get("bitrates"), b.get("channels", {}).get(name, {}).get("total_load"),
                     c.get("load_worst_case"), w.get("load"), w.get("load_10ms", {}).get("max"),
                     w.get("error_frames")])
    out = (f"<h2>CAN bus: layout {html.escape(str(bus.get('layout')))}</h2>"
           f"<p>Telemetry and truth {html.escape(str(b.get('logging')))}; "
           + (f"wire time emulated; loop latency {_fmt(b.get('latency_us'))} us: the duties take effect "
              f"{b.get('delay_periods')} period(s) after their sample; "
              f"{m.get('nodes', {}).get('bench', {}).get('pwm_deferred', 0)} of {m.get('samples')} came after "
              f"their PWM update.</p>" if bus.get("wire_time") else
              "no wire time (an ideal bus): the duties take effect one period after their sample.</p>"))
    out += _table(["channel", "bit rates", "budget load", "frames sent, worst case", "measured", "worst 10 ms",
                   "error frames"], rows, "metrics")
    frames = [[f"{ch}: {n}", v.get("count"), v.get("wire_us_mean"), v.get("latency_us_p50"),
               v.get("latency_us_p99"), v.get("worst_response_us")]
              for ch, c in bt.get("channels", {}).items() for n, v in c.get("by_frame", {}).items()]
    if frames:
        out += _table(["frame", "count", "wire (us)", "latency p50 (us)", "p99 (us)", "worst response (us)"],
                      frames, "metrics")
    return out


def _run_sections(run_dir: Path, run: dict, m: dict) -> list[str]:
    parts = []
    exp = run.get("experiment", {})
    st = m.get("speed_tracking", {})
    tt = m.get("target_timing", {})
    bus = m.get("bus", {})
    parts.append("<h2>Summary</h2>" + _table(["", "value"], [
        ["ended", m.get("ended")], ["samples", m.get("samples")], ["simulated (s)", m.get("sim_time_s")],
        ["wall (s)", m.get("wall_time_s")], ["real-time factor", m.get("real_time_factor")],
        ["speed tracking rms, steady (rad/s)", st.get("steady", {}).get("rms")],
        ["speed tracking max, steady (rad/s)", st.get("steady", {}).get("max_abs")],
        ["target turnaround p50 / p99 / max (us)",
         f"{_fmt(tt.get('turnaround_us_p50'))} / {_fmt(tt.get('turnaround_us_p99'))} / "
         f"{_fmt(tt.get('turnaround_us_max'))} of {_fmt(tt.get('budget_us'))}"],
        ["overruns", tt.get("overruns")],
        ["bus load of the busiest channel, worst case (1 = 100 %)", bus.get("load_worst_case")],
        ["hot-path bus load, busiest channel", bus.get("hot_path_load_worst_case")],
    ], "metrics"))
    parts.append(_bus_section(m))
    for w in bus.get("warnings", []) + plugin_warnings(m):
        parts.append(f'<p class="warn">{html.escape(w)}</p>')
    rows = _estimation_rows(m.get("estimation", {}))
    if rows:
        parts.append("<h2>Estimation errors (true - estimated)</h2>" + _table(
            ["window: estimator", "speed mean", "speed std", "speed max", "speed mean %", "flux mean",
             "flux std", "flux mean %"], rows, "metrics"))
    tr = m.get("estimation", {}).get("transients", [])
    names = sorted({k for t in tr for k in t if k not in ("t", "from", "to")})
    if tr and names:
        parts.append(f"<h2>Transients: time until the speed error stays within "
                     f"{_fmt(m['estimation'].get('transient_band'))} rad/s (s)</h2>" + _table(
                         ["step at (s)", "from", "to", *names],
                         [[t["t"], t["from"], t["to"], *(t.get(n) for n in names)] for t in tr], "metrics"))
    plugins = m.get("nodes", {}).get("target", {}).get("plugins") or {}
    if plugins:
        parts.append("<h2>Plug-in estimators</h2>" + _table(
            ["estimator", "source", "failed samples", "first failure"],
            [[n, r.get("source"), r.get("errors"),
              "" if not r.get("first_error") else f"sample {r['first_error']['sample']}: {r['first_error']['error']}"]
             for n, r in plugins.items()], "metrics"))
    est = tt.get("estimators", {})
    if est:
        parts.append("<h2>Estimator step time inside the task (us)</h2>" + _table(
            ["estimator", "mean", "p50", "p99"],
            [[n, v["step_us_mean"], v["step_us_p50"], v["step_us_p99"]] for n, v in est.items()], "metrics"))
    if "wall_clock" in m:
        from hil.results.wallclock import report_rows
        rows, hist = report_rows(m)
        parts.append("<h2>Wall clock</h2>" + _table(["", "value"], rows, "metrics")
                     + "<h3>Sample start lateness (share of the period)</h3>"
                     + _table(["lateness", "samples"], hist, "metrics"))
    if exp.get("paper"):
        parts.append("<h2>The paper's figures</h2>" + _table(
            ["item", "paper"], [[k, v] for k, v in exp["paper"].items()], "paper"))
    for f in FIGURES:
        if (run_dir / f).exists():
            parts.append(f"<h2>{html.escape(f[:-4])}</h2>" + _img(run_dir / f, f))
    parts.append("<h2>Configuration</h2><pre>" + html.escape(json.dumps(exp, indent=2)) + "</pre>")
    return parts


def _sweep_sections(run_dir: Path, m: dict) -> list[str]:
    parts = []
    ex = m.get("execution") or {}
    if ex:
        parts.append(f"<p>{m.get('done', len(m['rows']))} of {m.get('runs', len(m['rows']))} runs "
                     f"({html.escape(str(m.get('ended', 'completed')))}), {html.escape(str(ex.get('mode')))} "
                     f"with {ex.get('workers')} worker(s), {m.get('wall_time_s', 0):.1f} s.</p>")
    if m.get("failed"):
        parts.append(f"<p class='warn'>{len(m['failed'])} run(s) failed: "
                     f"{html.escape(', '.join(m['failed'][:20]))}; their errors are in the table and in "
                     f"NN_label/error.txt.</p>")
    if m.get("monte_carlo"):
        parts += _monte_carlo_sections(m["monte_carlo"])
    rows = []
    for r in m["rows"]:
        if r.get("error"):
            rows.append([r["label"], "FAILED", r["error"], *[""] * 7])
        for name, e in r["errors"].items():
            rows.append([r["label"], name, e.get("speed_mean"), e.get("speed_std"), e.get("speed_mean_percent"),
                         e.get("flux_mean"), e.get("flux_std"), e.get("flux_mean_percent"),
                         r.get("turnaround_us_mean"), r.get("estimator_step_us", {}).get(name)])
    parts.append(f"<h2>Runs (errors over window {html.escape(str(m.get('window')))})</h2>" + _table(
        ["variant", "estimator", "speed mean", "speed std", "speed mean %", "flux mean", "flux std",
         "flux mean %", "turnaround mean (us)", "estimator step (us)"], rows, "metrics"))
    if m.get("paper"):
        parts.append("<h2>The paper's figures</h2>" + _table(
            ["item", "paper"], [[k, v] for k, v in m["paper"].items()], "paper"))
    from hil.results.sweep_figures import SWEEP_FIGURES
    for f in SWEEP_FIGURES:
        if (run_dir / f).exists():
            parts.append(_img(run_dir / f, f[:-4]))
    links = "".join(f'<li><a href="{html.escape(r["dir"])}/report.html">{html.escape(r["label"])}</a></li>'
                    for r in m["rows"] if (run_dir / r["dir"] / "report.html").exists())
    if links:
        parts.append(f"<h2>Variant reports</h2><ul>{links}</ul>")
    return parts


def _monte_carlo_sections(mc: dict) -> list[str]:
    """The draws' design and, per variant and estimator, the statistics of the errors."""
    vary = ", ".join(f"{k} ~ {next(iter(d))}{next(iter(d.values()))}" for k, d in mc["vary"].items())
    head = (f"<h2>Monte Carlo: {mc['n']} draws, seed {mc['seed']}</h2><p>{html.escape(vary or 'the seed only')}"
            f"{'; each draw its own noise seed' if mc['vary_seed'] else ''}; a draw loses the loop past "
            f"{mc['lost_speed_error']:g} rad/s of speed error or when its run does not complete.</p>")
    rows = []
    for g in mc["statistics"]:
        for name, e in g["estimators"].items():
            w, p = e["speed_mean"], e["flux_mean"]
            rows.append([g["group"] or "all", name, g["draws"], g["failed"], e["lost_rate"],
                         w.get("mean"), w.get("std"), w.get("p5"), w.get("p95"),
                         e["speed_rms"].get("p95"), p.get("mean"), p.get("std"), p.get("p5"), p.get("p95")])
    return [head + _table(["variant", "estimator", "draws", "failed", "lost rate", "speed mean", "speed std",
                           "speed p5", "speed p95", "speed rms p95", "flux mean", "flux std", "flux p5",
                           "flux p95"], rows, "montecarlo")]


def _page(title: str, parts: list[str]) -> str:
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>{''.join(parts)}</body></html>\n")


def write_report(run_dir: str | Path, draw_missing: bool = True) -> Path:
    """Write ``run_dir/report.html`` (a run of hil run / hil rig, or a sweep) and return it;
    with ``draw_missing`` the figures are drawn from the signals if the run has none."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise HilError(f"{run_dir}: no such run directory")
    m = _load(run_dir, "metrics.json")
    if m.get("sweep"):
        from hil.results.sweep_figures import SWEEP_FIGURES, draw_sweep_figures
        if draw_missing and not any((run_dir / f).exists() for f in SWEEP_FIGURES):
            draw_sweep_figures(m, run_dir)
        for r in m["rows"]:
            if (run_dir / r["dir"] / "metrics.json").exists():
                write_report(run_dir / r["dir"], draw_missing)
        parts = _sweep_sections(run_dir, m)
        run = _load(run_dir, "run.json")
        parts.append("<h2>Configuration</h2><pre>" + html.escape(json.dumps(run.get("experiment"), indent=2))
                     + "</pre>")
        title = f"{m['experiment']}: sweep of {len(m['rows'])} runs"
    else:
        run = _load(run_dir, "run.json")
        if draw_missing:
            _ensure_figures(run_dir, run, m)
        desc = run.get("experiment", {}).get("description", "")
        parts = ([f"<p>{html.escape(' '.join(desc.split()))}</p>"] if desc else []) + _run_sections(run_dir, run, m)
        title = f"{m.get('experiment', run_dir.name)}"
    out = run_dir / "report.html"
    out.write_text(_page(title, parts))
    return out


def write_comparison(run_dirs: Sequence[str | Path], out: str | Path) -> Path:
    """Overlay several runs (figures) with their metrics side by side; writes an HTML page."""
    from hil.results.figures import compare_figures
    if len(run_dirs) < 2:
        raise HilError("hil compare needs at least two run directories")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    runs, cols = [], []
    for d in map(Path, run_dirs):
        m, run = _load(d, "metrics.json"), _load(d, "run.json")
        if m.get("sweep"):
            raise HilError(f"{d}: a sweep directory; compare its variant directories instead")
        if not run.get("signals"):
            raise HilError(f"{d}: the run has no signals (it ended before its first sample?)")
        sig = read_signals(d / run["signals"])
        slots = [k for k in m.get("estimation", {}).get("steady", {}) if k != "encoder_speed_error"]
        runs.append((d.name, sig, slots))
        cols.append((d.name, m, slots))
    figs = compare_figures(runs, out.parent, file_name=out.with_suffix(".png").name)     # beside the page, named as it
    keys = [("real-time factor", lambda m, s: m.get("real_time_factor")),
            ("speed tracking rms (rad/s)", lambda m, s: m.get("speed_tracking", {}).get("steady", {}).get("rms")),
            ("estimator", lambda m, s: s[0] if s else "encoder"),
            ("speed error mean (rad/s)", lambda m, s: _est(m, s, "speed_error", "mean")),
            ("speed error std (rad/s)", lambda m, s: _est(m, s, "speed_error", "std")),
            ("speed error max (rad/s)", lambda m, s: _est(m, s, "speed_error", "max_abs")),
            ("flux error mean (Wb)", lambda m, s: _est(m, s, "flux_error", "mean")),
            ("flux error std (Wb)", lambda m, s: _est(m, s, "flux_error", "std")),
            ("turnaround p50 (us)", lambda m, s: m.get("target_timing", {}).get("turnaround_us_p50")),
            ("bus load", lambda m, s: m.get("bus", {}).get("load_worst_case"))]
    rows = [[k, *(f(m, s) for _, m, s in cols)] for k, f in keys]
    parts = ["<h2>Metrics (steady samples)</h2>" + _table(["", *(c[0] for c in cols)], rows, "metrics")]
    parts += [_img(p, p.name) for p in figs]
    out.write_text(_page("Comparison: " + ", ".join(c[0] for c in cols), parts))
    return out


def _est(m: dict, slots: Sequence[str], kind: str, stat: str) -> Any:
    st = m.get("estimation", {}).get("steady", {})
    name = slots[0] if slots else "encoder_speed_error"
    d = st.get(name, {})
    if name == "encoder_speed_error":
        return d.get(stat) if kind == "speed_error" else None
    return d.get(kind, {}).get(stat)
