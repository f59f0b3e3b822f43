"""``hil run``: an experiment (or a sweep) in one process, in lockstep virtual time."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from hil.cli.options import add_run_options, check_run_args, write_report_unless
from hil.cli.sweep_options import add_sweep_options, check_sweep_args


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``hil run``."""
    r = sub.add_parser("run", help="run an experiment in one process (lockstep virtual time)")
    r.add_argument("experiment", help="experiment TOML file or preset name (see 'hil list')")
    add_run_options(r, "--out", "--trace-format", "--signals-format", "--seed", "--duration")
    r.add_argument("--bus", choices=["hil_virtual", "virtual"], default="hil_virtual",
                   help="python-can in-process interface (default hil_virtual: the virtual bus "
                        "with a cheaper copy; virtual: python-can's stock one)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_run_options(r, "--no-figures", "--no-report")
    add_sweep_options(r)
    r.set_defaults(func=cmd_run)
    return r


def cmd_run(a: argparse.Namespace) -> int:
    """Run the experiment or sweep, write the report, print a summary."""
    from hil import load_experiment
    from hil.running.inprocess import run_experiment
    exp = load_experiment(a.experiment)
    out = check_run_args(a, exp)
    check_sweep_args(a, exp)
    kw = dict(trace_format=a.trace_format, seed=a.seed, signals_format=a.signals_format,
              duration=a.duration, interface=a.bus, figures=not a.no_figures)
    if exp.is_sweep:
        return _run_sweep(a, exp, out, kw)
    t_run = time.perf_counter()
    res = run_experiment(exp, out, progress=not a.no_progress and sys.stderr.isatty(), **kw)
    t_report = time.perf_counter()
    write_report_unless(a, out)
    _print_summary(exp.name, res.metrics)
    _print_process(res.metrics.get("process", {}), t_run, t_report)
    print(f"  wrote {res.trace}, {res.signals_path}, {out / 'metrics.json'}, {out / 'run.json'}")
    return 0


def _print_process(p: dict[str, float], t_run: float, t_report: float) -> None:
    """Where the command's wall time went: start-up (imports, the experiment loaded), building the
    nodes (the kernels loaded), the loop, the results (signals, metrics, figures), the report."""
    from hil import T_START
    now = time.perf_counter()
    if p:
        print(f"  process {now - T_START:.2f} s: start-up {t_run - T_START:.2f}, build {p['build_s']:.2f}, "
              f"loop {p['loop_s']:.2f}, results {p.get('results_s', 0.0):.2f} (figures "
              f"{p.get('figures_s', 0.0):.2f}), report {now - t_report:.2f}")


def _run_sweep(a: argparse.Namespace, exp: Any, out: Any, kw: dict[str, Any]) -> int:
    """A sweep on the executor the options ask for; status 1 when a variant failed."""
    from hil.cli.sweep_options import make_executor
    from hil.running.sweep import run_sweep
    print(f"{exp.name}: sweep of {exp.n_variants} runs into {out}")
    executor = make_executor(a, exp.n_variants)
    try:
        ex = executor.describe()
        if ex["mode"] != "in-process":
            dash = executor.dashboard
            workers = f"{ex['workers']} worker{'s' if ex['workers'] > 1 else ''}"
            print(f"  on a Dask {ex['mode']} at {ex['address']} with {workers}"
                  + (f"; dashboard {dash}" if dash else "") + f"; files {ex['storage']}")
        sys.stdout.flush()
        res = run_sweep(exp, out, executor=executor, progress=not a.no_progress and sys.stderr.isatty(), **kw)
    finally:
        executor.close()
    write_report_unless(a, out)
    for w in res.summary["execution"]["warnings"]:
        print(f"  warning: {w}", file=sys.stderr)
    print(f"  wrote {out / 'metrics.json'} ({res.summary['wall_time_s']:.1f} s)")
    if res.failed:
        print(f"hil: {len(res.failed)} of {exp.n_variants} runs failed: "
              + "; ".join(f"{r['label']}: {r['error']}" for r in res.failed[:5])
              + ("; ..." if len(res.failed) > 5 else "") + " (their NN_label/error.txt)", file=sys.stderr)
        return 1
    return 0


def _print_summary(name: str, m: dict[str, Any]) -> None:
    """The metrics of one run in four lines; the bus warnings on stderr."""
    st = m["speed_tracking"].get("steady", {})
    bus = m["bus"]
    tt = m["target_timing"]
    print(f"{name}: {m['samples']} samples, {m['sim_time_s']:.3f} s simulated in "
          f"{m['wall_time_s']:.2f} s (real-time factor {m['real_time_factor']:.2f})")
    if st.get("n"):
        print(f"  speed tracking error (steady): rms {st['rms']:.3f} rad/s, max {st['max_abs']:.3f} rad/s")
    print(f"  target turnaround p50 {tt.get('turnaround_us_p50', 0):.1f} us, p99 "
          f"{tt.get('turnaround_us_p99', 0):.1f} us of {tt.get('budget_us', 0):.0f} us; "
          f"overruns {tt.get('overruns', 0)}")
    b = bus.get("budget", {})
    print(f"  CAN layout {bus.get('layout')}; telemetry and truth {b.get('logging', '?')}; "
          + ("wire time emulated" if bus.get("wire_time") else "no wire time (an ideal bus)"))
    bt = m.get("bus_timing") or {}
    meas = b.get("meas", "BENCH_Adc")
    for name, c in bus.get("channels", {}).items():
        w = bt.get("channels", {}).get(name)
        line = (f"  channel {name} {c['bitrates']}: load {100 * c['load_worst_case']:.0f} % (hot path "
                f"{100 * c['hot_path_load_worst_case']:.0f} %) worst-case stuffing")
        if w:
            hot = [f"{f} p99 {v['latency_us_p99']:.0f} us, worst {v['worst_response_us']:.0f} us"
                   for f, v in w["by_frame"].items() if f in (meas, "TGT_Pwm")]
            line += f"; on the wire {100 * w['load']:.0f} % (worst 10 ms {100 * w['load_10ms'].get('max', 0):.0f} %)"
            line += "".join(f"; {h}" for h in hot)
        print(line)
    if bt:
        nodes = m.get("nodes", {}).get("bench", {})
        print(f"  loop latency {b.get('latency_us', 0):.1f} us: duties in force {b.get('delay_periods', 1)} "
              f"period(s) after their sample; {nodes.get('pwm_deferred', 0)} of {m['samples']} came after their "
              f"PWM update")
    from hil.results import xcp
    for line in xcp.summary_lines(m):
        print(line)
    sys.stdout.flush()
    from hil.results.report import plugin_warnings
    for w in bus["warnings"] + plugin_warnings(m) + xcp.warnings(m):
        print(f"  warning: {w}", file=sys.stderr)
    sys.stderr.flush()

