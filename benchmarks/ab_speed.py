"""Per-sample CPU cost of two checkouts, interleaved in one run (issue 13's "within 5 %").

    python benchmarks/ab_speed.py /path/to/old/checkout [--rounds 5] [--duration 2] [PRESET ...]

Each round runs ``hil run PRESET --duration D`` once with the old checkout first on
``PYTHONPATH`` and once with this one, alternating, and reads the sample loop's CPU time
(``cpu_time_s`` in metrics.json: the loop alone, start-up and results excluded). Prints, per
preset, the best and the median us/sample of each and their ratio (new/old). CPU time of one
process, interleaved rounds: a busy machine slows both alike. The runs start in a temporary
directory: started in a checkout, ``python -m hil`` would import that checkout's code for both.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent


def _env(root: Path) -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(root))


def check_root(root: Path, tmp: Path) -> None:
    """SystemExit unless ``python -m hil`` started as :func:`one` starts it imports ``root``'s code."""
    r = subprocess.run([sys.executable, "-c", "import hil; print(hil.__file__)"], env=_env(root), cwd=tmp,
                       capture_output=True, text=True, check=True)
    got = Path(r.stdout.strip()).resolve()
    if root not in got.parents:
        raise SystemExit(f"ab_speed: {root} is not the code that runs (hil comes from {got}): is it a checkout?")


def one(root: Path, preset: str, duration: float, tmp: Path) -> float:
    env = _env(root)
    out = tmp / f"{preset}-{root.name}"
    # cwd: not a checkout, whose directory ``python -m`` would put before PYTHONPATH on sys.path
    subprocess.run([sys.executable, "-m", "hil", "run", preset, "--duration", str(duration), "--out", str(out),
                    "--no-figures", "--no-report", "--no-progress"], env=env, check=True, capture_output=True, cwd=tmp)
    m = json.loads((out / "metrics.json").read_text())
    return 1e6 * m["cpu_time_s"] / m["samples"]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("old", type=Path)
    p.add_argument("presets", nargs="*", default=["eckf_exp_fig7", "hgo_fig3_4"])
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--duration", type=float, default=2.0)
    a = p.parse_args()
    old = a.old.resolve()           # PYTHONPATH is read in the runs' directory, not this one
    res: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for root in (old, HERE):
            check_root(root, Path(tmp))
        for r in range(a.rounds):
            for preset in a.presets:
                for tag, root in (("old", old), ("new", HERE)):
                    res.setdefault(preset, {}).setdefault(tag, []).append(one(root, preset, a.duration, Path(tmp)))
            print(f"round {r + 1}/{a.rounds} done", file=sys.stderr)
    for preset, d in res.items():
        bo, bn = min(d["old"]), min(d["new"])
        mo, mn = statistics.median(d["old"]), statistics.median(d["new"])
        print(f"{preset}: best {bo:.1f} -> {bn:.1f} us/sample (x{bn / bo:.3f}), "
              f"median {mo:.1f} -> {mn:.1f} (x{mn / mo:.3f}); old {[round(x, 1) for x in d['old']]}, "
              f"new {[round(x, 1) for x in d['new']]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
