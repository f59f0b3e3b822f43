"""Same signals before and after a refactoring: a digest of every shipped preset's short run.

    python benchmarks/equivalence.py --json digest.json [--duration 0.4] [--rig] [PRESET ...]
    python benchmarks/equivalence.py --compare before.json after.json

Each preset (``experiments/*.toml``) is copied with ``[target] report_timing = false`` (the
turnaround time is wall-clock and would differ from run to run), run with ``hil run``
(``--rig``: also ``hil rig --bus hil_uds:...``, the nodes as processes) for ``--duration``
simulated seconds, and every frame of every trace it writes (a sweep writes one per variant)
is decoded with cantools from ``dbc/rig.dbc``, independently of the rig's own decoder. The
digest holds, per trace, the number of frames, a SHA-256 per message over (timestamp, every
decoded signal in the DBC's order) and one over the values alone, and the SHA-256 of each
column of ``signals.npz``. ``hil run`` traces must match exactly; ``hil rig`` traces in their
values and signal table (their timestamps and start-up heartbeats follow the wall clock and
differ between two runs of the same code). ``--compare`` prints the differences and exits 1 if there are any.

The script uses only the command line and the DBC, so it measures an old checkout the same
way: ``PYTHONPATH=/old/checkout python /new/benchmarks/equivalence.py --root /old/checkout``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import struct
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _dump_toml(d: dict) -> str:
    """A minimal TOML writer (inline tables): enough for the experiment files."""
    return "".join(f"{json.dumps(k)} = {_toml_value(v)}\n" for k, v in d.items())


def _digest_trace(path: Path, db) -> dict:
    import can
    per: dict[str, hashlib._Hash] = {}
    values: dict[str, hashlib._Hash] = {}
    n = 0
    with can.LogReader(str(path)) as reader:
        for m in reader:
            n += 1
            try:
                msg = db.get_message_by_frame_id(m.arbitration_id)
            except KeyError:
                name, vals = f"0x{m.arbitration_id:x}", [bytes(m.data).hex()]
            else:
                name = msg.name
                sig = msg.decode(bytes(m.data), decode_choices=False, scaling=True)
                vals = [sig.get(s.name) for s in msg.signals]
            h = per.setdefault(name, hashlib.sha256())
            h.update(struct.pack("<d", round(m.timestamp, 9)))
            h.update(repr(vals).encode())
            values.setdefault(name, hashlib.sha256()).update(repr(vals).encode())
    return {"frames": n, "messages": {k: v.hexdigest() for k, v in sorted(per.items())},
            "values": {k: v.hexdigest() for k, v in sorted(values.items())}}


def _digest_signals(path: Path) -> dict:
    import numpy as np
    with np.load(path) as z:
        return {k: hashlib.sha256(np.ascontiguousarray(z[k]).tobytes()).hexdigest() for k in sorted(z.files)}


def _run(cmd: list[str], env: dict, cwd: str) -> None:
    # cwd: not a checkout, whose directory ``python -m`` would put before PYTHONPATH on sys.path
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=cwd)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stderr[-2000:]}")


def digest(root: Path, presets: list[str], duration: float, rig: bool) -> dict:
    import cantools
    db = cantools.database.load_file(str(root / "dbc" / "rig.dbc"))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(root)] + [str(Path(q).resolve()) for q in
                                                        env.get("PYTHONPATH", "").split(os.pathsep) if q])
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        r = subprocess.run([sys.executable, "-c", "import hil; print(hil.__file__)"], env=env, cwd=tmp,
                           capture_output=True, text=True, check=True)
        if root not in Path(r.stdout.strip()).resolve().parents:
            raise SystemExit(f"equivalence: {root} is not the code that runs (hil comes from {r.stdout.strip()})")
        for name in presets:
            data = tomllib.loads((root / "experiments" / f"{name}.toml").read_text())
            data.setdefault("target", {})["report_timing"] = False
            exp = Path(tmp) / f"{name}.toml"
            exp.write_text(_dump_toml(data))
            modes = [("run", ["run", "--no-figures", "--no-report", "--no-progress"])]
            if rig and "sweep" not in data:
                modes.append(("rig", ["rig", "--bus", f"hil_uds:eq{os.getpid()}"]))
            for mode, args in modes:
                run_dir = Path(tmp) / f"{name}.{mode}"
                _run([sys.executable, "-m", "hil", args[0], str(exp), "--out", str(run_dir),
                      "--duration", str(duration), *args[1:]], env, tmp)
                for trace in sorted(run_dir.rglob("trace.blf")):
                    key = f"{name}:{mode}:{trace.parent.relative_to(run_dir)}"
                    entry = _digest_trace(trace, db)
                    npz = trace.parent / "signals.npz"
                    if npz.exists():
                        entry["signals"] = _digest_signals(npz)
                    out[key] = entry
                print(f"{name} ({mode}): {sum(1 for k in out if k.startswith(f'{name}:{mode}:'))} trace(s)",
                      file=sys.stderr)
    return out


def compare(a: dict, b: dict) -> list[str]:
    diffs = []
    for key in sorted(set(a) | set(b)):
        if key not in a or key not in b:
            diffs.append(f"{key}: only in {'after' if key not in a else 'before'}")
            continue
        x, y = a[key], b[key]
        if ":rig:" in key:
            # Across processes the trace's timestamps and the heartbeats sent while the nodes
            # wait for each other at start-up depend on the wall clock (two runs of the same
            # code differ there): compare the values of every other message, in order.
            xm = {m: h for m, h in x["values"].items() if not m.endswith("_Status")}
            ym = {m: h for m, h in y["values"].items() if not m.endswith("_Status")}
        else:
            xm, ym = x["messages"], y["messages"]
            if x["frames"] != y["frames"]:
                diffs.append(f"{key}: {x['frames']} frames before, {y['frames']} after")
        for m in sorted(set(xm) | set(ym)):
            if xm.get(m) != ym.get(m):
                diffs.append(f"{key}: message {m} differs")
        xs = {c: h for c, h in x.get("signals", {}).items() if not c.startswith("__")}
        ys = {c: h for c, h in y.get("signals", {}).items() if not c.startswith("__")}
        for c in sorted(set(xs) | set(ys)):
            if xs.get(c) != ys.get(c):
                diffs.append(f"{key}: signals.npz column {c} " + ("differs" if c in xs and c in ys
                                                                  else "only " + ("after" if c in ys else "before")))
    return diffs


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("presets", nargs="*")
    p.add_argument("--root", type=Path, default=HERE, help="checkout whose experiments and DBC to use")
    p.add_argument("--duration", type=float, default=0.4)
    p.add_argument("--rig", action="store_true", help="also run each preset with hil rig (processes)")
    p.add_argument("--json", type=Path)
    p.add_argument("--compare", nargs=2, type=Path, metavar=("BEFORE", "AFTER"))
    a = p.parse_args()
    if a.compare:
        before, after = (json.loads(f.read_text()) for f in a.compare)
        diffs = compare(before, after)
        n_msgs = sum(len(v["messages"]) for v in before.values())
        n_cols = sum(len(v.get("signals", {})) for v in before.values())
        print(f"{len(before)} traces, {sum(v['frames'] for v in before.values())} frames, "
              f"{n_msgs} message digests, {n_cols} signal columns compared: "
              + ("identical" if not diffs else f"{len(diffs)} differences"))
        for d in diffs:
            print("  " + d)
        return 1 if diffs else 0
    root = a.root.resolve()         # PYTHONPATH is read in the runs' directory, not this one
    presets = a.presets or sorted(p.stem for p in (root / "experiments").glob("*.toml"))
    result = digest(root, presets, a.duration, a.rig)
    text = json.dumps(result, indent=1, sort_keys=True)
    if a.json:
        a.json.write_text(text)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
