"""Memory of long runs: peak and curve of the resident set of ``hil run`` for several durations.

    python benchmarks/memory.py [--preset eckf_sensored_step] [--minutes 1 10 60] [--json OUT]

Each duration is one ``hil run PRESET --duration 60*M --no-figures --no-report`` in its own
process; its resident set (``VmRSS`` of /proc) is sampled every second, and its peak is the
kernel's (``ru_maxrss`` from ``wait4``). Reported per run: the peak, the resident set at 10 %,
50 % and 90 % of the wall time, the sizes of the trace and of the signals, and the wall time.
Bounded memory means the peak does not grow with the duration (issue 15: a 10-minute run at
10 kHz under 400 MB).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def rss_mb(pid: int) -> float | None:
    """The resident set of a process (MB), None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def measure(cmd: list[str], every: float = 1.0) -> dict:
    """Run ``cmd``; its peak resident set (MB), the curve [(s, MB)], the wall time and exit code."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    curve = []
    while True:
        pid, status, usage = os.wait4(p.pid, os.WNOHANG)
        if pid:
            break
        r = rss_mb(p.pid)
        if r is not None:
            curve.append((round(time.perf_counter() - t0, 1), round(r, 1)))
        time.sleep(every)
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    return {"peak_mb": usage.ru_maxrss / 1024, "curve": curve, "wall_s": wall, "exit": p.returncode,
            "stderr": p.stderr.read().decode(errors="replace")[-2000:]}


def at(curve: list[tuple[float, float]], frac: float) -> float | None:
    """The resident set at a fraction of the run's wall time."""
    if not curve:
        return None
    t_end = curve[-1][0]
    return next((mb for t, mb in curve if t >= frac * t_end), curve[-1][1])


def one(preset: str, minutes: float, out: Path) -> dict:
    cmd = [sys.executable, "-m", "hil", "run", preset, "--duration", f"{60 * minutes:g}", "--out", str(out),
           "--no-figures", "--no-report", "--no-progress"]
    r = measure(cmd)
    sizes = {p.name: p.stat().st_size for p in out.glob("*") if p.name.startswith(("trace", "signals"))}
    return {"minutes": minutes, "peak_mb": round(r["peak_mb"], 1),
            "rss_mb_at": {f"{int(100 * f)}%": at(r["curve"], f) for f in (0.1, 0.5, 0.9)},
            "wall_s": round(r["wall_s"], 1), "exit": r["exit"], "files_bytes": sizes, "curve": r["curve"],
            **({"stderr": r["stderr"]} if r["exit"] else {})}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="eckf_sensored_step")
    ap.add_argument("--minutes", type=float, nargs="+", default=[1.0, 10.0])
    ap.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" / "memory.json")
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for m in a.minutes:
            r = one(a.preset, m, Path(tmp) / f"run{m:g}")
            rows.append(r)
            f = r["files_bytes"]
            trace = next((v for k, v in f.items() if k.startswith("trace")), 0)
            sig = next((v for k, v in f.items() if k.startswith("signals")), 0)
            print(f"{a.preset} {m:g} min: peak {r['peak_mb']:.0f} MB (at 10/50/90 % of the wall time: "
                  f"{', '.join(f'{v:.0f}' for v in r['rss_mb_at'].values() if v is not None)} MB), "
                  f"trace {trace / 1e6:.1f} MB, signals {sig / 1e6:.1f} MB, {r['wall_s']:.0f} s, exit {r['exit']}",
                  flush=True)
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps({"preset": a.preset, "python": sys.version.split()[0], "runs": rows}, indent=1) + "\n")
    print(f"wrote {a.json}")
    return 0 if all(r["exit"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
