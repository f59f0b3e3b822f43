"""What a user waits for (issue 19): every single-run preset as a whole ``hil run`` process with
its default outputs (trace, signals, metrics, figures, report), and the start-up split; this
checkout against an older one (``--before DIR``), in the same run, in alternation.

    python benchmarks/whole_process.py [--before DIR] [--repeat N] [--only PRESET,...] [--json FILE]

Each figure is the fastest of ``--repeat`` fresh processes (this VM's speed swings by 10-30 %
from minute to minute; the versions alternate, so a slow minute hits both). A version is a
directory put first on PYTHONPATH (this checkout by default), so an older checkout (``git
worktree add /tmp/before COMMIT``) runs with the same interpreter and packages.

Start-up split, in fresh processes: the interpreter alone; importing what ``hil run`` imports;
building a bench and a target (numba's initialisation and the kernels loaded from its cache, or
nothing without numba); and a 10 ms run as a whole process. The figures and the report of a
10 s run are timed inside its ``hil run`` process (the run's figure step: drawing them, or
waiting for the process that draws them; then the report), by the same wrappers in both
versions. A 20 ms run of each preset in each version first fills numba's cache of that checkout.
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
BUILD = ("from hil import load_experiment; from hil.running.plan import RunPlan; from dbc.codec import RigCodec; "
         "from dbc import DBC_PATH; from hil.running import nodes; import time; "
         "p = RunPlan.of(load_experiment('eckf_sensored_step'), RigCodec(DBC_PATH), emulated=True); "
         "t = time.perf_counter(); nodes.bench(p); nodes.application(p); print(time.perf_counter() - t)")


def single_run_presets() -> list[tuple[str, float]]:
    """(name, simulated seconds) of every shipped preset that is not a sweep."""
    from experiments import presets as shipped
    from hil import load_experiment
    out = []
    for name in sorted(shipped()):
        exp = load_experiment(name)
        if not exp.is_sweep:
            out.append((name, float(exp.duration)))
    return out


def _env(version: Path) -> dict[str, str]:
    env = dict(os.environ)
    # a user's interpreter keeps the compiled modules (__pycache__); a shell that says not to
    # (PYTHONDONTWRITEBYTECODE, as this project's sandbox does) would add 0.25 s of compiling
    # every module from source to every start-up measured
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPATH"] = str(version) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _timed(cmd: list[str], version: Path, cwd: Path) -> tuple[float, str]:
    t = time.perf_counter()
    r = subprocess.run(cmd, env=_env(version), cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} ({version}): status {r.returncode}: {r.stderr.strip()[-800:]}")
    return wall, r.stdout


def _hil_run(preset: str, version: Path, tmp: Path, *extra: str) -> tuple[float, dict]:
    out = tmp / "runs" / preset     # (not in the cwd: a directory named as the preset would shadow it)
    wall, _ = _timed([sys.executable, "-m", "hil", "run", preset, "--out", str(out), "--no-progress", *extra],
                     version, tmp)
    return wall, json.loads((out / "metrics.json").read_text())


def _best(fn, versions: dict[str, Path], repeat: int) -> dict[str, float]:
    """The fastest of ``repeat`` calls of fn(version) per version, the versions alternating."""
    best = dict.fromkeys(versions, float("inf"))
    for _ in range(repeat):
        for name, v in versions.items():
            best[name] = min(best[name], fn(v))
    return best


def presets(versions: dict[str, Path], repeat: int, only: list[str] | None) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for preset, sim in single_run_presets():
            if only and preset not in only:
                continue
            loop: dict[str, float] = {}

            def one(v: Path, preset: str = preset, loop: dict = loop) -> float:
                wall, m = _hil_run(preset, v, tmp)
                loop[str(v)] = min(loop.get(str(v), float("inf")), m["wall_time_s"])
                return wall

            best = _best(one, versions, repeat)
            row = {"preset": preset, "sim_s": sim}
            for name, v in versions.items():
                row[name] = {"wall_s": best[name], "rtf_whole": sim / best[name],
                             "rtf_loop": sim / loop[str(v)]}
            rows.append(row)
            print("  " + preset + ": " + ", ".join(f"{n} {row[n]['rtf_whole']:.2f}x ({row[n]['wall_s']:.2f} s)"
                                                   for n in versions), file=sys.stderr, flush=True)
    return rows


def warm_up(versions: dict[str, Path], only: list[str] | None) -> None:
    """A 20 ms run of each preset in each version: numba compiles a checkout's kernels into its
    own cache on their first use, which is no part of what a user waits for after that."""
    with tempfile.TemporaryDirectory() as d:
        for preset, _ in single_run_presets():
            if not only or preset in only or preset == "eckf_sensored_step":
                for v in versions.values():
                    _hil_run(preset, v, Path(d), "--duration", "0.02", "--no-figures", "--no-report")


def start_up(versions: dict[str, Path], repeat: int) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {n: {} for n in versions}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        parts = {
            "interpreter_s": lambda v: _timed([sys.executable, "-c", "pass"], v, tmp)[0],
            "imports_s": lambda v: _timed([sys.executable, "-c", "import hil.cli, hil.running.inprocess"], v, tmp)[0],
            "build_nodes_s": lambda v: float(_timed([sys.executable, "-c", BUILD], v, tmp)[1].split()[-1]),
            "run_10ms_whole_s": lambda v: _hil_run("eckf_sensored_step", v, tmp, "--duration", "0.01")[0],
        }
        for key, fn in parts.items():
            for name, val in _best(fn, versions, repeat).items():
                out[name][key] = val
    return out


PHASE = """
import sys, time, contextlib, io
import hil.results.rundir as rd, hil.results.report as rp
spent = {"figures": 0.0, "report": 0.0}
def timed(mod, name, key):
    f = getattr(mod, name)
    def w(*a, **k):
        t = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            spent[key] += time.perf_counter() - t
    setattr(mod, name, w)
timed(rd, "_figures", "figures")
timed(rp, "write_report", "report")
from hil.cli import main
with contextlib.redirect_stdout(io.StringIO()):
    rc = main(sys.argv[1:])
print(rc, spent["figures"], spent["report"])
"""


def results_phase(versions: dict[str, Path], repeat: int, duration: float = 10.0) -> dict[str, dict[str, float]]:
    """Figures and report of a ``duration`` s ECKF-bench run, timed inside the ``hil run`` process:
    the run's own figure step (drawing them, or waiting for the process that draws them) and
    writing the report; the same functions in both versions."""
    out: dict[str, dict[str, float]] = {n: {"figures_s": float("inf"), "report_s": float("inf")} for n in versions}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        cmd = [sys.executable, "-c", PHASE, "run", "eckf_exp_fig7", "--duration", str(duration), "--out",
               str(tmp / "runs" / "p"), "--no-progress"]
        for _ in range(repeat):
            for name, v in versions.items():
                rc, fig, rep = _timed(cmd, v, tmp)[1].split()
                if rc != "0":
                    raise RuntimeError(f"{name}: hil run exited {rc}")
                o = out[name]
                o["figures_s"], o["report_s"] = min(o["figures_s"], float(fig)), min(o["report_s"], float(rep))
    for o in out.values():
        o["figures_and_report_s"] = o["figures_s"] + o["report_s"]
    return out


#: Issue 19's goals: whole process (simulated s per wall s) of every single-run preset, the
#: README's main job's; start-up (imports and kernel load, s); figures and report of a 10 s run (s).
GOAL_WHOLE, GOAL_MAIN_JOB, MAIN_JOB = 1.5, 2.0, "eckf_sensored_step"
GOAL_START_UP_S, GOAL_RESULTS_S = 0.5, 1.0


def _verdict(value: float, goal: float, below: bool = False) -> str:
    return "met" if (value < goal if below else value >= goal) else "NOT met"


def print_tables(res: dict) -> None:
    names = list(res["versions"])
    last = names[-1]
    print(f"\nwhole process, simulated s per wall s (fastest of {res['repeat']}), and the loop alone:")
    print(f"  {'preset':26s} {'sim s':>6s} " + " ".join(f"{n + ' whole':>14s} {n + ' loop':>12s}" for n in names)
          + "  goal (whole)")
    for r in res.get("presets", []):
        goal = GOAL_MAIN_JOB if r["preset"] == MAIN_JOB else GOAL_WHOLE
        print(f"  {r['preset']:26s} {r['sim_s']:6.1f} "
              + " ".join(f"{r[n]['rtf_whole']:13.2f}x {r[n]['rtf_loop']:11.2f}x" for n in names)
              + f"  >= {goal:g}: {_verdict(r[last]['rtf_whole'], goal)}")
    print("\nstart-up (s):")
    for key in ("interpreter_s", "imports_s", "build_nodes_s", "run_10ms_whole_s"):
        print(f"  {key:22s} " + " ".join(f"{n}: {res['start_up'][n][key]:.3f}" for n in names))
    su = res["start_up"][last]
    up = su["imports_s"] + su["build_nodes_s"]
    print(f"  imports + kernel load ({last}): {up:.3f} s, goal < {GOAL_START_UP_S:g}: "
          f"{_verdict(up, GOAL_START_UP_S, below=True)}")
    print("\nfigures and report of a 10 s run (s):")
    for n in names:
        r = res["results_phase"][n]
        print(f"  {n}: {r['figures_and_report_s']:.2f} (figures {r['figures_s']:.2f}, report {r['report_s']:.2f})"
              + (f", goal < {GOAL_RESULTS_S:g}: {_verdict(r['figures_and_report_s'], GOAL_RESULTS_S, True)}"
                 if n == last else ""))


def measure(versions: dict[str, Path], repeat: int, only: list[str] | None = None,
            with_presets: bool = True) -> dict:
    """The whole measurement (what :func:`main` and ``benchmarks/suite.py --only whole`` run)."""
    res: dict = {"versions": {n: str(v) for n, v in versions.items()}, "repeat": repeat}
    t0 = time.perf_counter()
    warm_up(versions, only)
    res["start_up"] = start_up(versions, max(repeat, 3))
    res["results_phase"] = results_phase(versions, repeat)
    if with_presets:
        res["presets"] = presets(versions, repeat, only)
    res["wall_s"] = time.perf_counter() - t0
    return res


def versions_of(before: Path | None) -> dict[str, Path]:
    """This checkout ("after"), after an older one ("before") if given."""
    return {"after": ROOT} if before is None else {"before": before.resolve(), "after": ROOT}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, help="an older checkout to measure in the same run")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--only", help="presets, comma-separated (default: every single-run preset)")
    ap.add_argument("--no-presets", action="store_true", help="only the start-up and the results phase")
    ap.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" / "whole_process.json")
    a = ap.parse_args()
    if a.repeat < 1 or (a.before is not None and not (a.before / "hil" / "__init__.py").is_file()):
        ap.error("--repeat must be >= 1 and --before a checkout of the rig (with hil/__init__.py)")
    only = [s.strip() for s in a.only.split(",")] if a.only else None
    before = a.before.resolve() if a.before is not None else None   # PYTHONPATH is read in the runs' cwd
    res = measure(versions_of(before), a.repeat, only, not a.no_presets)
    print_tables(res)
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(res, indent=2) + "\n")
    print(f"\nwrote {a.json} ({res['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
