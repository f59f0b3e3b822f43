"""The rig's benchmark suite (issue 8): one command, a table on stdout and JSON.

    python benchmarks/suite.py [--quick] [--repeat N] [--only SECTIONS] [--json FILE]

Sections (``--only rtf,processes,split,estimators,scaling,peers,whole``; all by default):

- ``rtf``: real-time factor (simulated s per wall s) of the ECKF bench (``eckf_exp_fig7``:
  DS1103, 10 kHz, the sensorless loop closed on the ECKF) and of the HGO bench
  (``hgo_fig3_4``: DS1104, 4 kHz, HGO and adaptive observer beside the encoder loop), in one
  process with every frame through the ``hil_virtual`` bus, coded with the DBC and logged
  to BLF, with the compiled kernels (if numba is installed) and with the pure-Python ones;
  and a plain loop of the same objects without bus, codec or logging. Best of ``--repeat``.
- ``processes``: the same benches across processes (``hil rig``, three node processes on
  the ``hil_uds`` bus, lockstep): the whole run's wall time and the bench loop's.
- ``split``: the per-sample cost split from a cProfile of each bench, by category (plant,
  bench node, target task, each estimator, target node, codec + E2E, bus, logging,
  manager + loop, other), the profile's shares scaled to the unprofiled us/sample of the
  ``rtf`` run. Built-in functions are charged to their callers' categories.
- ``estimators``: one step of each estimator (ECKF in both forms, EKF5, HGO, adaptive),
  alone, with each kernel; and the step time the target measured inside its task.
- ``scaling``: the ECKF bench for 1, 10 and 60 simulated seconds, each in a fresh process:
  wall time, RTF, peak RSS, trace size, and per simulated minute.
- ``peers``: motulator and gym-electric-motor, if installed (``benchmarks/peers.py``), in the
  same run, against the rig's sensored drive (``eckf_sensored_step``) and the ECKF bench.
- ``whole`` (issue 19): every single-run preset as a whole ``hil run`` process with its default
  outputs, the start-up split, and the figures and report of a 10 s run
  (``benchmarks/whole_process.py``); with ``--before DIR`` an older checkout in the same run, in
  alternation. ``--quick``: the README's main job only.

The ``rtf`` table and ``whole`` say whether issue 19's goals are met (``TARGETS`` here, the
``GOAL_*`` constants of ``whole_process.py``).

``PYTHONPATH=/path/to/an/old/checkout python benchmarks/suite.py --only rtf,split`` measures
an older version of the rig with the same methods (how the "before" figures were taken).
"""

from __future__ import annotations

import argparse
import cProfile
import datetime
import json
import math
import os
import platform
import pstats
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

BENCHES = {"eckf": "eckf_exp_fig7", "hgo": "hgo_fig3_4"}
SECTIONS = ("rtf", "processes", "split", "estimators", "scaling", "peers", "whole")
#: Issue 19's goals for the loop in one process (every frame on the bus, coded, checked and
#: logged): the ECKF bench at 4x real time with the compiled kernels, 2x in plain Python; the
#: HGO bench at 10x and 5x. (Issue 8's were 2x and 5x with either kernel.)
TARGETS = {("eckf", "numba"): 4.0, ("eckf", "python"): 2.0, ("hgo", "numba"): 10.0, ("hgo", "python"): 5.0}


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import numba
        nb = numba.__version__
    except ImportError:
        nb = None
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "implementation": platform.python_implementation(), "os": platform.platform(terse=True),
            "numba": nb, "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds")}


def _kernels_available() -> list[str]:
    import importlib.util
    if importlib.util.find_spec("firmware_model.estimators.kernels") is None:
        return ["python"]    # an older checkout: no kernels
    from fastpath import numba_available
    return ["numba", "python"] if numba_available() else ["python"]


def _exp(bench: str, duration: float | None):
    from hil import load_experiment
    exp = load_experiment(BENCHES.get(bench, bench))
    if duration is not None and duration < exp.duration:
        exp = exp.truncated(duration)
    elif duration is not None and duration > exp.duration:
        exp = exp.with_changes(duration=duration)
    return exp


def _run(exp, kernel: str):
    from hil.running.inprocess import run_experiment
    os.environ["HIL_KERNELS"] = "auto" if kernel == "numba" else "python"
    with tempfile.TemporaryDirectory() as tmp:
        return run_experiment(exp, tmp).metrics


# -- rtf -------------------------------------------------------------------------------------------
def section_rtf(duration: float, repeat: int) -> list[dict]:
    from realtime import plain_loop

    from firmware_model.boards import get_board
    rows = []
    for bench in BENCHES:
        exp = _exp(bench, duration)
        f_s = get_board(exp.board).f_s
        for kernel in _kernels_available():
            best = min((_run(exp, kernel) for _ in range(repeat)), key=lambda m: m["wall_time_s"])
            n = best["samples"]
            est = best["target_timing"].get("estimators", {})
            rows.append({
                "bench": bench, "preset": exp.name, "f_s": f_s, "kernel": kernel, "sim_s": exp.duration,
                "rtf": best["real_time_factor"], "us_per_sample": 1e6 * best["wall_time_s"] / n,
                "frames_per_sample": sum(best["bus"]["frames"].values()) / n,
                "turnaround_us_p50": best["target_timing"]["turnaround_us_p50"],
                "turnaround_us_p99": best["target_timing"]["turnaround_us_p99"],
                "budget_us": best["target_timing"]["budget_us"],
                "estimator_step_us_p50": {k: v["step_us_p50"] for k, v in est.items()},
                "target_rtf": TARGETS[bench, kernel]})
        os.environ["HIL_KERNELS"] = "python"
        plain = min(plain_loop(exp) for _ in range(repeat))
        rows.append({"bench": bench, "preset": exp.name, "f_s": f_s, "kernel": "plain loop (python)",
                     "sim_s": exp.duration, "rtf": exp.duration / plain,
                     "us_per_sample": 1e6 * plain / round(exp.duration * f_s)})
    os.environ.pop("HIL_KERNELS", None)
    return rows


# -- processes ---------------------------------------------------------------------------------------
def section_processes(duration: float) -> list[dict]:
    from hil.running.multiproc import run_rig
    rows = []
    for bench in BENCHES:
        exp = _exp(bench, duration)
        with tempfile.TemporaryDirectory() as tmp:
            m = run_rig(exp, Path(tmp) / "r", f"hil_uds:s{uuid.uuid4().hex[:6]}", log=lambda *x: None).metrics
        loop = m["nodes"]["bench"].get("wall_s")
        rows.append({"bench": bench, "preset": exp.name, "sim_s": m["sim_time_s"],
                     "rtf_whole_run": m["real_time_factor"], "wall_s": m["wall_time_s"],
                     "bench_loop_s": loop, "rtf_bench_loop": m["sim_time_s"] / loop if loop else None,
                     "ended": m["ended"]})
    return rows


# -- split --------------------------------------------------------------------------------------------
CATEGORIES = ("plant", "bench node", "target task", "estimator: eckf", "estimator: ekf5",
              "estimator: hgo", "estimator: adaptive", "target node", "codec + E2E", "bus",
              "logging", "manager + loop", "other")
_KERNEL_OF = {"eckf_step": "estimator: eckf", "hgo_step": "estimator: hgo",
              "adaptive_step": "estimator: adaptive"}


def _category(func: tuple) -> str | None:
    """The category of a profiled function, None for a built-in (charged to its callers)."""
    path, _, name = func
    p = path.replace("\\", "/")
    if path == "~":
        return None
    if p.startswith("<codec ") or "/dbc/" in p:
        return "codec + E2E"
    if "/host/" in p:
        return "bench node" if p.endswith("bench_node.py") else "plant"
    if "/firmware_model/" in p:
        if p.endswith("target_node.py"):
            return "target node"
        for est in ("eckf", "ekf5", "hgo", "adaptive"):
            if p.endswith(f"/estimators/{est}.py"):
                return f"estimator: {est}"
        if p.endswith("/estimators/kernels.py"):
            return _KERNEL_OF.get(name, "target task")
        return "target task"
    # (the paths of the code before and after issue 13's restructuring)
    if p.endswith(("/hil/recorder.py", "/hil/blf_batch.py", "/hil/columns.py")) or "/hil/traces/" in p \
            or "/can/io/" in p:
        return "logging"
    if p.endswith(("/hil/inproc.py", "/hil/interfaces/virtual.py")) or "/can/" in p:
        return "bus"
    if p.endswith(("/hil/rig.py", "/hil/manager.py", "/hil/progress.py", "/hil/faults.py")) or "/hil/running/" in p:
        return "manager + loop"
    if p.endswith("random.py"):
        return "plant"           # the sensors' noise
    if "/numpy/" in p:
        return "logging"
    return "other"


def profile_split(stats: pstats.Stats) -> dict[str, float]:
    """Seconds per category; a built-in's time goes to its callers' categories in proportion."""
    out = dict.fromkeys(CATEGORIES, 0.0)
    for func, (_cc, _nc, tt, _ct, callers) in stats.stats.items():   # type: ignore[attr-defined]
        cat = _category(func)
        if cat is not None:
            out[cat] += tt
            continue
        total = sum(v[2] for v in callers.values()) or 0.0
        if not callers or total <= 0.0:
            out["other"] += tt
            continue
        for caller, v in callers.items():
            out[_category(caller) or "other"] += tt * v[2] / total
    return out


def _profiled(exp) -> tuple[dict[str, float], int]:
    from hil.running.inprocess import run_experiment
    with tempfile.TemporaryDirectory() as tmp:
        pr = cProfile.Profile()
        pr.enable()
        m = run_experiment(exp, tmp).metrics
        pr.disable()
    return profile_split(pstats.Stats(pr)), m["samples"]


def section_split(duration: float, rtf_rows: list[dict]) -> list[dict]:
    """A long and a short profiled run: their difference is the sample loop alone (start-up,
    the DBC, the results and figures cancel)."""
    rows = []
    for bench in BENCHES:
        for kernel in _kernels_available():
            os.environ["HIL_KERNELS"] = "auto" if kernel == "numba" else "python"
            long_, n_long = _profiled(_exp(bench, duration))
            short, n_short = _profiled(_exp(bench, duration / 10))
            secs = {c: max(long_[c] - short[c], 0.0) for c in CATEGORIES}
            total = sum(secs.values())
            ref = next((r["us_per_sample"] for r in rtf_rows
                        if r["bench"] == bench and r["kernel"] == kernel), None)
            us = ref if ref is not None else 1e6 * total / (n_long - n_short)
            rows.append({"bench": bench, "kernel": kernel, "us_per_sample": us,
                         "profiled_us_per_sample": 1e6 * total / (n_long - n_short),
                         "share": {c: secs[c] / total for c in CATEGORIES},
                         "us": {c: us * secs[c] / total for c in CATEGORIES}})
    os.environ.pop("HIL_KERNELS", None)
    return rows


# -- estimators ---------------------------------------------------------------------------------------
def section_estimators(n: int = 20000) -> list[dict]:
    from firmware_model.estimators import make_estimator
    from hil.running.build import firmware_model_of
    from host.motor_params import get_motor
    cases = [("eckf", "alonge2014", 1e-4, {}), ("eckf (dense)", "alonge2014", 1e-4, {"form": "dense"}),
             ("ekf5", "alonge2014", 1e-4, {}), ("hgo", "wang2016", 2.5e-4, {}),
             ("adaptive", "wang2016", 2.5e-4, {})]
    rows = []
    for label, motor, T_s, opts in cases:
        name = label.split()[0]
        model = firmware_model_of(get_motor(motor), {})
        for kernel in _kernels_available():
            try:
                e = make_estimator(name, model, T_s, **opts, kernel=kernel)
            except (TypeError, ValueError):
                if kernel != "python":
                    continue
                try:             # an older checkout: no kernel option (a dense-only ECKF, a Python EKF5)
                    e = make_estimator(name, model, T_s, **opts)
                except (TypeError, ValueError):
                    continue
            used = getattr(e, "kernel", "python")
            if used != kernel:
                continue
            step = e.step
            w = 2 * math.pi * 30.0 * T_s
            t0 = time.perf_counter()
            for k in range(n):
                c, s = math.cos(w * k), math.sin(w * k)
                step(2.0 * c, 2.0 * s, 200.0 * c, 200.0 * s, 0.0, 0.0)
            dt = time.perf_counter() - t0
            rows.append({"estimator": label, "kernel": kernel, "step_us": 1e6 * dt / n,
                         "f_s": 1.0 / T_s, "share_of_period": dt / n / T_s})
    # in the target's task (the step time the target measures), from short runs
    from hil.running.inprocess import run_experiment
    for preset, sec in (("eckf_sim_fig3_6", 1.0), ("hgo_fig3_4", 1.0)):
        exp = _exp(preset, sec)
        for kernel in _kernels_available():
            os.environ["HIL_KERNELS"] = "auto" if kernel == "numba" else "python"
            with tempfile.TemporaryDirectory() as tmp:
                m = run_experiment(exp, tmp).metrics
            t = m["target_timing"]
            for est, v in t.get("estimators", {}).items():
                rows.append({"estimator": est, "kernel": kernel, "in_task": preset,
                             "step_us_p50": v["step_us_p50"], "step_us_p99": v["step_us_p99"],
                             "turnaround_us_p50": t["turnaround_us_p50"], "budget_us": t["budget_us"]})
    os.environ.pop("HIL_KERNELS", None)
    return rows


# -- scaling ------------------------------------------------------------------------------------------
_CHILD = """
import json, os, resource, sys, tempfile, time
sys.path.insert(0, {here!r})
from suite import _exp
import hil.running.inprocess as rig
loop = {{}}
write_results = rig.write_results
def _write_results(*a, **k):     # the peak so far: the sample loop's, before the results
    loop["rss"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t0 = time.perf_counter()
    out = write_results(*a, **k)
    loop["results_s"] = time.perf_counter() - t0
    return out
rig.write_results = _write_results
exp = _exp({bench!r}, {dur!r})
with tempfile.TemporaryDirectory() as tmp:
    r = rig.run_experiment(exp, tmp)
    size = os.path.getsize(r.trace)
    sig = os.path.getsize(r.signals_path)
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print("SUITE " + json.dumps({{"sim_s": r.metrics["sim_time_s"], "wall_s": r.metrics["wall_time_s"],
      "rtf": r.metrics["real_time_factor"], "peak_rss_bytes": rss, "trace_bytes": size,
      "signals_bytes": sig, "frames": r.metrics["nodes"]["recorder"]["frames"],
      "loop_peak_rss_bytes": loop["rss"], "results_s": loop["results_s"]}}))
"""


def section_scaling(durations: tuple[float, ...], bench: str = "eckf") -> list[dict]:
    rows = []
    for d in durations:
        code = _CHILD.format(here=str(HERE), bench=bench, dur=float(d))
        with tempfile.TemporaryDirectory() as cwd:     # not the checkout: PYTHONPATH decides
            p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False,
                               env=dict(os.environ), cwd=cwd)
        line = next((x for x in p.stdout.splitlines() if x.startswith("SUITE ")), None)
        if line is None:
            rows.append({"sim_s": d, "failed": (p.stderr or p.stdout).strip().splitlines()[-1:]})
            continue
        r = json.loads(line[6:])
        per_min = 60.0 / r["sim_s"]
        r.update({"bench": bench, "wall_per_sim_s": r["wall_s"] / r["sim_s"],
                  "trace_bytes_per_sim_min": r["trace_bytes"] * per_min,
                  "signals_bytes_per_sim_min": r["signals_bytes"] * per_min})
        rows.append(r)
    ok = [r for r in rows if "failed" not in r]
    for r in ok:
        r["cost_vs_first"] = r["wall_per_sim_s"] / ok[0]["wall_per_sim_s"]
        r["rss_vs_first"] = r["peak_rss_bytes"] / ok[0]["peak_rss_bytes"]
        r["loop_rss_vs_first"] = r["loop_peak_rss_bytes"] / ok[0]["loop_peak_rss_bytes"]
    return rows


# -- peers ---------------------------------------------------------------------------------------------
def section_peers(duration: float, repeat: int, rtf_rows: list[dict]) -> dict:
    import peers
    out: dict = {"rows": [], "skipped": {}}
    for name, env_var, default in (("motulator", "MOTULATOR_PYTHON",
                                    sys.executable if sys.version_info >= (3, 12) else None),
                                   ("gem", "GEM_PYTHON", sys.executable)):
        py, why = peers.peer_python(None, env_var, default, f"set {env_var} to an interpreter with it")
        res = peers.run_worker(name, py, duration, repeat) if py else {"skipped": why}
        if "skipped" in res or "failed" in res:
            out["skipped"][name] = res
            continue
        rows = [res] if name == "motulator" else [
            {**g, "tool": res["tool"], "version": res["version"], "f_s": res["f_s"], "sim_s": res["sim_s"],
             "scenario": f"{res['env_id']}, {g['action']} action"} for g in res["rows"]]
        for r in rows:
            r = dict(r)
            r.setdefault("tool", name)
            r["rtf"] = r["sim_s"] / r["wall_s"]
            r["us_per_sample"] = 1e6 * r["wall_s"] / r["samples"]
            out["rows"].append(r)
    sensored = section_rtf_sensored(duration, repeat)
    out["rig"] = sensored
    for r in out["rows"]:
        r["rig_sensored_x_per_sample"] = r["us_per_sample"] / sensored["us_per_sample"]
        eckf = next((x for x in rtf_rows if x["bench"] == "eckf" and x["kernel"] != "plain loop (python)"), None)
        if eckf:
            r["rig_eckf_bench_x_per_sample"] = r["us_per_sample"] / eckf["us_per_sample"]
    return out


def section_rtf_sensored(duration: float, repeat: int) -> dict:
    """The rig's drive closest to the peers' (closed on the measured speed, no observer)."""
    exp = _exp("eckf_sensored_step", duration)
    kernel = _kernels_available()[0]
    best = min((_run(exp, kernel) for _ in range(repeat)), key=lambda m: m["wall_time_s"])
    os.environ.pop("HIL_KERNELS", None)
    return {"preset": exp.name, "f_s": 10000.0, "sim_s": exp.duration, "kernel": kernel,
            "rtf": best["real_time_factor"], "us_per_sample": 1e6 * best["wall_time_s"] / best["samples"]}


# -- output ---------------------------------------------------------------------------------------------
def print_tables(res: dict) -> None:
    m = res["machine"]
    print(f"machine: {m['cpu']}, {m['cores']} cores, {m['implementation']} {m['python']}, "
          f"numba {m['numba'] or 'not installed'}; {m['date']}")
    if "rtf" in res:
        print("\none process, every frame on the bus, DBC-coded and logged (best of "
              f"{res['args']['repeat']}):")
        print(f"  {'bench':5s} {'preset':15s} {'f_s':>6s} {'kernel':21s} {'RTF':>6s} {'us/sample':>9s} "
              f"{'frames/sample':>13s} {'task p50/p99 us':>16s}  target")
        for r in res["rtf"]:
            task = (f"{r['turnaround_us_p50']:.1f}/{r['turnaround_us_p99']:.1f}" if "turnaround_us_p50" in r else "")
            tgt = (f">= {r['target_rtf']:g}: {'met' if r['rtf'] >= r['target_rtf'] else 'NOT met'}"
                   if "target_rtf" in r else "")
            print(f"  {r['bench']:5s} {r['preset']:15s} {r['f_s']:6.0f} {r['kernel']:21s} {r['rtf']:6.2f} "
                  f"{r['us_per_sample']:9.1f} {r.get('frames_per_sample', 0):13.2f} {task:>16s}  {tgt}")
    if "processes" in res:
        print("\nacross processes (hil rig, hil_uds, lockstep):")
        for r in res["processes"]:
            loop = f"{r['rtf_bench_loop']:.2f}" if r.get("rtf_bench_loop") else "-"
            print(f"  {r['bench']:5s} {r['preset']:15s} RTF whole run {r['rtf_whole_run']:.2f}, "
                  f"bench loop {loop} ({r['ended']})")
    if "split" in res:
        print("\nper-sample cost split (us/sample, profile shares scaled to the unprofiled run):")
        cols = [c for c in CATEGORIES if any(r["us"][c] >= 0.05 for r in res["split"])]
        print("  " + f"{'category':20s}" + "".join(f"{r['bench'] + '/' + r['kernel']:>14s}" for r in res["split"]))
        for c in cols:
            print("  " + f"{c:20s}" + "".join(f"{r['us'][c]:14.1f}" for r in res["split"]))
        print("  " + f"{'total':20s}" + "".join(f"{r['us_per_sample']:14.1f}" for r in res["split"]))
    if "estimators" in res:
        print("\nestimator step (alone, 20000 steps; and inside the target's task):")
        for r in res["estimators"]:
            if "step_us" in r:
                print(f"  {r['estimator']:13s} {r['kernel']:7s} {r['step_us']:6.2f} us  "
                      f"({100 * r['share_of_period']:.1f} % of the {1e6 / r['f_s']:.0f} us period)")
            else:
                print(f"  {r['estimator']:13s} {r['kernel']:7s} in {r['in_task']}: p50 {r['step_us_p50']:.2f} us, "
                      f"p99 {r['step_us_p99']:.2f} us; task p50 {r['turnaround_us_p50']:.1f} "
                      f"of {r['budget_us']:.0f} us")
    if "scaling" in res:
        print("\nrun length (ECKF bench, a fresh process each):")
        for r in res["scaling"]:
            if "failed" in r:
                print(f"  {r['sim_s']:5.0f} s: failed: {r['failed']}")
                continue
            print(f"  {r['sim_s']:5g} s sim: loop {r['wall_s']:6.2f} s (RTF {r['rtf']:.2f}, cost per sim. s "
                  f"x{r.get('cost_vs_first', 1):.2f}), results {r['results_s']:5.2f} s; peak RSS: loop "
                  f"{r['loop_peak_rss_bytes'] / 2**20:5.1f} MiB (x{r.get('loop_rss_vs_first', 1):.2f}), "
                  f"all {r['peak_rss_bytes'] / 2**20:5.1f} MiB (x{r.get('rss_vs_first', 1):.2f}); per sim. "
                  f"minute: trace {r['trace_bytes_per_sim_min'] / 1e6:.1f} MB, "
                  f"signals {r['signals_bytes_per_sim_min'] / 1e6:.0f} MB")
    if "whole" in res:
        import whole_process
        whole_process.print_tables(res["whole"])
    if "peers" in res:
        p = res["peers"]
        rig = p["rig"]
        print(f"\npeers (same run; rig sensored {rig['preset']}, {rig.get('kernel', 'python')} kernels: "
              f"RTF {rig['rtf']:.2f}, {rig['us_per_sample']:.1f} us/sample):")
        for r in p["rows"]:
            print(f"  {r['tool']:10s} {r.get('scenario', ''):28s} {r['f_s']:6.0f} Hz RTF {r['rtf']:5.2f} "
                  f"{r['us_per_sample']:7.1f} us/sample; rig sensored x{r['rig_sensored_x_per_sample']:.1f}, "
                  f"ECKF bench x{r.get('rig_eckf_bench_x_per_sample', float('nan')):.1f} cheaper per sample")
        for name, why in p["skipped"].items():
            print(f"  {name}: {next(iter(why))}: {next(iter(why.values()))}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs (a smoke test, not the figures)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each RTF figure; the best counts (default 3)")
    ap.add_argument("--duration", type=float, default=4.0, help="simulated seconds of the RTF runs (default 4)")
    ap.add_argument("--only", default=",".join(SECTIONS), help=f"sections, comma-separated ({','.join(SECTIONS)})")
    ap.add_argument("--json", type=Path, default=HERE / "results" / "suite.json")
    ap.add_argument("--before", type=Path, help="section whole: an older checkout, measured in the same run")
    a = ap.parse_args()
    only = [s.strip() for s in a.only.split(",") if s.strip()]
    bad = [s for s in only if s not in SECTIONS]
    if a.before is not None and not (a.before / "hil" / "__init__.py").is_file():
        ap.error(f"--before {a.before}: not a checkout of the rig (no hil/__init__.py)")
    if bad or a.repeat < 1 or not a.duration > 0:
        ap.error(f"unknown section(s) {', '.join(bad)} (expected {', '.join(SECTIONS)})" if bad
                 else "--repeat must be >= 1 and --duration > 0")
    dur = 0.5 if a.quick else a.duration
    rep = 1 if a.quick else a.repeat
    res: dict = {"machine": machine(), "args": {"repeat": rep, "duration": dur, "quick": a.quick}}
    t0 = time.perf_counter()
    for s in only:
        print(f"[{time.perf_counter() - t0:6.1f} s] {s} ...", file=sys.stderr, flush=True)
        if s == "rtf":
            res["rtf"] = section_rtf(dur, rep)
        elif s == "processes":
            res["processes"] = section_processes(0.5 if a.quick else 2.0)
        elif s == "split":
            res["split"] = section_split(0.3 if a.quick else 1.5, res.get("rtf", []))
        elif s == "estimators":
            res["estimators"] = section_estimators(2000 if a.quick else 20000)
        elif s == "scaling":
            res["scaling"] = section_scaling((0.5, 1.0) if a.quick else (1.0, 10.0, 60.0))
        elif s == "peers":
            res["peers"] = section_peers(0.5 if a.quick else 3.0, rep, res.get("rtf", []))
        elif s == "whole":
            import whole_process
            res["whole"] = whole_process.measure(whole_process.versions_of(a.before), rep,
                                                 ["eckf_sensored_step"] if a.quick else None)
    res["suite_wall_s"] = time.perf_counter() - t0
    print_tables(res)
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(res, indent=2, default=str) + "\n")
    print(f"\nwrote {a.json} ({res['suite_wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
