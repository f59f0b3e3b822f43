"""Sweep scaling on Dask (issue 18): the same 8-run sweep with 1 and 2 local workers, and Dask's
per-task overhead against a run.

    python benchmarks/sweep_scaling.py [--repeats 3] [--runs 8] [--duration 3.0]

The sweep is the ECKF robustness bench of Alonge et al. Fig. 1 (DS1103, 10 kHz) as a Monte Carlo
study of ``--runs`` draws of the current sensors' noise, with the default outputs (figures, no
report). Each configuration is a fresh ``hil run`` process, in alternation, so both see the same
machine; the figures are the fastest of ``--repeats``:

- whole process: the command's wall time, start-up and the cluster's start included;
- sweep: the summary's ``wall_time_s``, from the first task to the last result.

The overhead is a no-op task's round trip on a 2-worker local cluster, against the mean run.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def sweep_file(d: Path, runs: int, duration: float) -> Path:
    text = (ROOT / "experiments" / "eckf_robustness_fig1.toml").read_text()
    noise = '"sensors.current_noise" = { uniform = [0.0, 0.02] }'
    mc = f"[sweep]\nmonte_carlo = {{ n = {runs}, seed = 1, vary = {{ {noise} }} }}\n"
    text = re.sub(r"\[sweep\].*?(?=\n\[paper\])", mc, text, flags=re.S)
    text = text.replace('name = "eckf_robustness_fig1"', 'name = "scaling"').replace(
        "duration = 3.0", f"duration = {duration}")
    p = d / "scaling.toml"
    p.write_text(text)
    return p


def one(exp: Path, out: Path, workers: int) -> tuple[float, float]:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "hil", "run", str(exp), "--out", str(out), "--workers", str(workers),
                        "--no-report", "--no-progress"], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"hil run --workers {workers} failed:\n{r.stderr}")
    return wall, json.loads((out / "metrics.json").read_text())["wall_time_s"]


def overhead(n: int = 200) -> float:
    """ms of a no-op task's round trip (submit, run, result) on a 2-worker local cluster."""
    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None,
                      silence_logs=logging.ERROR) as c, Client(c) as cl:
        cl.submit(int, 0, pure=False).result()
        t0 = time.perf_counter()
        for i in range(n):
            cl.submit(int, i, pure=False).result()
        return 1e3 * (time.perf_counter() - t0) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--duration", type=float, default=3.0, help="s simulated per run, at least the preset's 3")
    a = ap.parse_args()
    if a.duration < 3.0 or a.runs < 1 or a.repeats < 1:
        ap.error("--duration is at least 3 s (the preset's schedule and window), --runs and --repeats at least 1")
    best: dict[int, list[float]] = {1: [1e9, 1e9], 2: [1e9, 1e9]}
    pairs: list[tuple[float, float]] = []      # each repeat's (whole, sweep) speed-up
    with tempfile.TemporaryDirectory() as tmp:
        exp = sweep_file(Path(tmp), a.runs, a.duration)
        for k in range(a.repeats):
            got = {}
            for w in (1, 2):
                wall, sweep = one(exp, Path(tmp) / f"o{w}", w)
                print(f"  repeat {k + 1}, {w} worker(s): whole process {wall:.1f} s, sweep {sweep:.1f} s", flush=True)
                best[w] = [min(best[w][0], wall), min(best[w][1], sweep)]
                got[w] = (wall, sweep)
            pairs.append((got[1][0] / got[2][0], got[1][1] / got[2][1]))
    ms = overhead()
    run_s = best[1][1] / a.runs
    print(f"\n{a.runs} runs of {a.duration} s simulated (ECKF bench, 10 kHz), {os.cpu_count()} cores, "
          f"fastest of {a.repeats}:")
    print("| | 1 worker (in process) | 2 workers (local Dask cluster) | speed-up |\n|---|---|---|---|")
    print(f"| whole process | {best[1][0]:.1f} s | {best[2][0]:.1f} s | {best[1][0] / best[2][0]:.2f}x |")
    print(f"| sweep (first task to last result) | {best[1][1]:.1f} s | {best[2][1]:.1f} s | "
          f"{best[1][1] / best[2][1]:.2f}x |")
    med = [statistics.median(p[i] for p in pairs) for i in (0, 1)]
    print(f"\neach repeat's speed-up, whole process: {', '.join(f'{p[0]:.2f}' for p in pairs)} (median {med[0]:.2f}); "
          f"sweep: {', '.join(f'{p[1]:.2f}' for p in pairs)} (median {med[1]:.2f})")
    print(f"\nDask's round trip of a no-op task: {ms:.2f} ms, {100 * ms / 1e3 / run_s:.3f} % of a run "
          f"({run_s:.2f} s in process)")


if __name__ == "__main__":
    main()
