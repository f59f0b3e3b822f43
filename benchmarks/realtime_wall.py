"""Does the wall-clock rig hold the boards' rates? Issue 16's goals, measured.

    python benchmarks/realtime_wall.py [--duration 60] [--realtime] [--bus hil_uds:NAME]
                                       [--only floor|bench|rig] [--json FILE]

For the ECKF bench at 10 kHz (``eckf_sensored_step``) and the HGO bench at 4 kHz
(``hgo_sensored_step``), each ``--duration`` s on the wall clock:

- **bench**: ``hil bench`` (the bench, the schedule and the logger) against the smallest target
  there is, examples/foreign-target/vf_target.py (python-can and cantools, an open-loop V/f
  answering each measurement at once): the bench's own timing. Goal: no missed period, p99
  start lateness under 10 % of the period.
- **rig**: ``hil rig`` with the virtual target, the logger in the bench's process (this issue's
  design) and, as the before in the same run, in a process of its own (three processes on two
  cores). Goals: at 4 kHz no late duties, at 10 kHz under 0.1 %.

- **floor**: a loop that does nothing but keep the period (spinning to each deadline), pinned to
  each core in turn: what this machine's OS and hypervisor allow any program, with the time
  the hypervisor stole from that core meanwhile (``/proc/stat``).

Each row gives the missed periods, the start lateness (p50, p99 in us and in % of the period,
max), the late duties (PWM updates that did not latch the duties of the sample before), the
bench's stages per sample and the target's task time. ``--realtime`` asks for SCHED_FIFO (needs
root or CAP_SYS_NICE; the rows say what each process got). Writes JSON (default
benchmarks/results/realtime_wall.json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil import load_experiment  # noqa: E402
from hil.running.multiproc import run_rig  # noqa: E402

PRESETS = (("eckf_sensored_step", 10_000), ("hgo_sensored_step", 4_000))
VF = ROOT / "examples" / "foreign-target" / "vf_target.py"


def steal_ms() -> int:
    """The time the hypervisor has stolen from this machine's CPUs so far (ms, all CPUs)."""
    try:
        with open("/proc/stat") as f:
            return int(f.readline().split()[8]) * 1000 // os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0


def _row(kind: str, preset: str, m: dict) -> dict:
    w = m.get("wall_clock", {})
    d = w.get("late_duties", {})
    tt = m.get("target_timing", {})
    return {"kind": kind, "preset": preset, "ended": m["ended"], "samples": m["samples"],
            "period_us": w.get("period_us"), "missed_periods": w.get("missed_periods"),
            "late_p50_us": w.get("jitter_us_p50"), "late_p99_us": w.get("jitter_us_p99"),
            "late_p99_of_period": w.get("jitter_p99_of_period"), "late_max_us": w.get("jitter_us_max"),
            "late_duties": d.get("late"), "late_duties_fraction": d.get("fraction"),
            "stages_us_mean": w.get("stages_us_mean"), "target_task_us_p99": tt.get("turnaround_us_p99"),
            "trace_complete": m.get("trace_complete"),
            "granted": {r: f"cpu {g.get('cpu')}, {g.get('scheduler')}"
                        for r, g in (m.get("realtime", {}).get("granted") or {}).items()}}


def bench_alone(preset: str, f_s: int, duration: float, bus: str, realtime: bool) -> dict:
    """``hil bench`` (the run_rig of the manager and the bench) with the V/f target answering."""
    exp = load_experiment(preset).truncated(duration)
    s0 = steal_ms()
    vf = subprocess.Popen([sys.executable, str(VF), "--bus", bus, "--dbc", str(ROOT / "dbc" / "rig.dbc"),
                           "--fs", str(f_s), "--timeout", "30"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            r = run_rig(exp, tmp, bus, clock="wall", roles=("manager", "bench"), realtime=realtime,
                        log=lambda s: print(s, file=sys.stderr))
    finally:
        vf.wait(timeout=60)
    return {**_row("bench + V/f target", preset, r.metrics), "steal_ms": steal_ms() - s0}


def rig(preset: str, duration: float, bus: str, realtime: bool, logger_in_bench: bool) -> dict:
    exp = load_experiment(preset).truncated(duration)
    s0 = steal_ms()
    with tempfile.TemporaryDirectory() as tmp:
        r = run_rig(exp, tmp, bus, clock="wall", realtime=realtime, logger_in_bench=logger_in_bench,
                    log=lambda s: print(s, file=sys.stderr))
    return {"steal_ms": steal_ms() - s0, **_row("rig, logger in the bench" if logger_in_bench
                                                else "rig, logger apart (before)", preset, r.metrics)}


FLOOR = r"""
import json, os, sys, time
cpu, f_s, dur = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
os.sched_setaffinity(0, {cpu})
def steal():
    with open("/proc/stat") as f:
        return [int(x.split()[8]) for x in f if x.startswith(f"cpu{cpu} ")][0]
T = 1.0 / f_s
n = int(dur * f_s)
late = [0.0] * n
s0 = steal()
clock = time.perf_counter
dl = clock()
for i in range(n):
    dl += T
    while (now := clock()) < dl:
        pass
    late[i] = now - dl
s1 = steal()
late.sort()
print(json.dumps({"p50": late[n // 2], "p99": late[int(n * 0.99)], "max": late[-1],
                  "missed": sum(1 for x in late if x > T), "steal_ms": (s1 - s0) * 1000 // os.sysconf("SC_CLK_TCK")}))
"""


def floor(cpu: int, f_s: int, duration: float) -> dict:
    """The bare pacing loop on ``cpu``: lateness and missed periods, and the stolen time."""
    out = subprocess.run([sys.executable, "-c", FLOOR, str(cpu), str(f_s), str(duration)], capture_output=True,
                         text=True, check=True).stdout
    r = json.loads(out)
    T_us = 1e6 / f_s
    return {"kind": f"floor: bare loop on CPU {cpu}", "preset": f"{f_s / 1000:g} kHz", "ended": "completed",
            "samples": int(duration * f_s), "period_us": T_us, "missed_periods": r["missed"],
            "late_p50_us": 1e6 * r["p50"], "late_p99_us": 1e6 * r["p99"], "late_p99_of_period": 1e6 * r["p99"] / T_us,
            "late_max_us": 1e6 * r["max"], "late_duties": 0, "late_duties_fraction": 0.0, "stages_us_mean": {},
            "target_task_us_p99": None, "trace_complete": None, "granted": {}, "steal_ms": r["steal_ms"]}


def _print(rows: list[dict]) -> None:
    print(f"{'what':28s} {'preset':20s} {'missed':>7s} {'p50 us':>7s} {'p99 us':>8s} {'p99 %T':>7s} "
          f"{'max us':>8s} {'late duties':>12s} {'stages us (take/sample/advance/idle)':>38s} {'tgt p99':>7s} "
          f"{'steal ms':>8s}")
    for r in rows:
        st = r["stages_us_mean"] or {}
        stages = "/".join(f"{st.get(k, 0):.0f}" for k in ("take", "sample", "advance", "idle_dispatch"))
        print(f"{r['kind']:28s} {r['preset']:20s} {r['missed_periods']:7d} {r['late_p50_us']:7.1f} "
              f"{r['late_p99_us']:8.1f} {100 * r['late_p99_of_period']:6.1f}% {r['late_max_us']:8.0f} "
              f"{r['late_duties']:5d} {100 * r['late_duties_fraction']:5.2f}% {stages:>38s} "
              f"{r['target_task_us_p99'] or 0:7.0f} {r.get('steal_ms', 0):8d}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated (= wall) seconds per run")
    ap.add_argument("--realtime", action="store_true", help="SCHED_FIFO for the node processes")
    ap.add_argument("--bus", default=None, help="INTERFACE:CHANNEL (default: a fresh hil_uds channel)")
    ap.add_argument("--only", choices=["floor", "bench", "rig"], default=None)
    ap.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" / "realtime_wall.json")
    a = ap.parse_args()
    bus = a.bus or f"hil_uds:rt{uuid.uuid4().hex[:6]}"
    rows = []
    if a.only in (None, "floor"):
        for cpu in sorted(os.sched_getaffinity(0)):
            rows.append(floor(cpu, 10_000, a.duration))
        _print(rows)
    for preset, f_s in PRESETS if a.only != "floor" else ():
        if a.only in (None, "bench"):
            rows.append(bench_alone(preset, f_s, a.duration, bus, a.realtime))
        if a.only in (None, "rig"):
            rows.append(rig(preset, a.duration, bus, a.realtime, True))
            rows.append(rig(preset, a.duration, bus, a.realtime, False))
        _print(rows[-3:] if a.only is None else rows[-1:] if a.only == "bench" else rows[-2:])
        sys.stdout.flush()
    machine = {"cpu_count": os.cpu_count(), "python": platform.python_version(), "bus": bus,
               "realtime_requested": a.realtime, "duration_s": a.duration}
    print(f"\nmachine: {machine}")
    _print(rows)
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps({"machine": machine, "rows": rows}, indent=2) + "\n")
    print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
