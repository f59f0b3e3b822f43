"""The run directory (issue 15): what an earlier run left is cleared, a disk that fills up during
the run stops it with the file named, the trace so far readable and run.json saying how it ended."""

from __future__ import annotations

import json
import resource
import signal
import subprocess
import sys

import pytest

from hil.results.rundir import RUN_JSON_RESERVE, clear_outputs, reserve_run_json, write_run_json
from hil.traces.readers import read_frames


def test_clear_outputs_removes_only_the_rigs_own_files(tmp_path):
    for name in ("trace.asc", "signals.csv", "metrics.json", "report.html", "speed.png",
                 "node-bench.json", "node-notes.txt", "notes.txt", "trace.txt", "my_signals.csv"):
        (tmp_path / name).write_text("x")
    for d in ("00_a", "2024_baseline"):                 # a listed variant; a user's run that is not
        (tmp_path / d).mkdir()
        (tmp_path / d / "run.json").write_text("{}")
    (tmp_path / "01_mine").mkdir()
    (tmp_path / "run.json").write_text(json.dumps({"ended": "completed", "command": ["hil"],
                                                   "variants": ["00_a"]}))
    gone = clear_outputs(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["01_mine", "2024_baseline", "my_signals.csv",
                                                          "node-notes.txt", "notes.txt", "trace.txt"]
    assert "00_a/" in gone and "trace.asc" in gone and "run.json" in gone
    assert clear_outputs(tmp_path / "absent") == []


def test_clear_outputs_touches_nothing_without_the_rigs_run_json(tmp_path):
    for name in ("trace.blf", "metrics.json", "report.html"):
        (tmp_path / name).write_text("x")
    (tmp_path / "run.json").write_text('{"mine": true}')     # somebody else's run.json
    assert clear_outputs(tmp_path) == []
    assert len(list(tmp_path.iterdir())) == 4


def test_a_single_run_after_a_sweep_leaves_no_variant_behind(tmp_path):
    from hil import Experiment, load_experiment
    from hil.running.inprocess import run_experiment
    from hil.running.sweep import run_sweep
    d = load_experiment("hgo_theta").truncated(0.02).to_dict()
    d["sweep"] = {"grid": {"target.estimator_options.hgo.theta": [20.0, 40.0]}}
    d["metrics"]["windows"] = {}
    run_sweep(Experiment.from_dict(d), tmp_path, log=lambda *a: None)
    assert len([p for p in tmp_path.iterdir() if p.is_dir()]) == 2
    run_experiment(load_experiment("hgo_sensored_step").truncated(0.01), tmp_path)
    assert not [p for p in tmp_path.iterdir() if p.is_dir()]
    assert json.loads((tmp_path / "run.json").read_text())["ended"] == "completed"


def test_a_new_trace_format_leaves_no_old_trace_behind(tmp_path):
    from hil import load_experiment
    from hil.running.inprocess import run_experiment
    exp = load_experiment("hgo_sensored_step").truncated(0.01)
    run_experiment(exp, tmp_path, trace_format="asc", signals_format="csv")
    assert (tmp_path / "trace.asc").exists() and (tmp_path / "signals.csv").exists()
    run_experiment(exp, tmp_path)
    names = {p.name for p in tmp_path.iterdir()}
    assert "trace.blf" in names and "signals.npz" in names
    assert not names & {"trace.asc", "signals.csv"}


def test_run_json_is_reserved_at_the_start_and_rewritten_in_place(tmp_path):
    class Exp:
        name, source = "x", "preset"
    reserve_run_json(tmp_path, Exp())
    path = tmp_path / "run.json"
    assert path.stat().st_size == RUN_JSON_RESERVE and json.loads(path.read_text())["ended"] == "running"
    ino = path.stat().st_ino
    write_run_json(tmp_path, {"ended": "completed", "samples_done": 3})
    assert json.loads(path.read_text()) == {"ended": "completed", "samples_done": 3}
    assert path.stat().st_ino == ino                    # the same file, its reserved blocks


def _limit_file_size() -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)       # a write past the limit fails with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (1_000_000, 1_000_000))


@pytest.mark.slow
def test_a_full_disk_stops_the_run_names_the_file_and_keeps_the_trace(tmp_path):
    """Every file limited to 1 MB (RLIMIT_FSIZE, as a full disk would refuse the next block):
    the trace fills up during the run. The run stops with a clear error naming trace.blf (exit 2,
    no traceback), the trace written so far is readable, and run.json says write_error with the
    sample reached."""
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "hil", "run", "eckf_sensored_step", "--duration", "3",
                        "--out", str(out), "--no-report", "--no-figures"], preexec_fn=_limit_file_size,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and "Traceback" not in r.stdout + r.stderr, r.stderr
    assert "trace.blf" in r.stderr and "File too large" in r.stderr and "run.json" in r.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["ended"] == "write_error" and "trace.blf" in run["error"]
    assert 0 < run["samples_done"] < 30000
    m = json.loads((out / "metrics.json").read_text())
    rec = m["nodes"]["recorder"]
    assert rec["frames_unwritten"] > 0 and "trace.blf" in rec["write_error"]
    frames = list(read_frames(out / "trace.blf"))     # readable: at least what the recorder confirmed
    assert len(frames) >= rec["frames"] > 0


@pytest.mark.slow
def test_a_full_disk_stops_a_rig_run_too(tmp_path):
    """The same on hil rig (three processes, the limit inherited by each): the manager, which
    writes the trace, stops at the error; the supervisor says write_error, names the file and
    exits 2, and the trace so far is readable."""
    import uuid
    out = tmp_path / "rig"
    r = subprocess.run([sys.executable, "-m", "hil", "rig", "eckf_sensored_step", "--bus",
                        f"hil_uds:w{uuid.uuid4().hex[:8]}", "--duration", "3", "--out", str(out), "--no-report",
                        "--no-figures"], preexec_fn=_limit_file_size, capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and "Traceback" not in r.stdout + r.stderr, r.stderr
    assert "trace.blf" in r.stderr and "File too large" in r.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["ended"] == "write_error" and "trace.blf" in run["error"]
    m = json.loads((out / "metrics.json").read_text())
    assert m["nodes"]["recorder"]["frames_unwritten"] > 0 and m["nodes"]["exit_codes"]["manager"] == 5
    assert 0 < sum(1 for _ in read_frames(out / "trace.blf")) <= m["nodes"]["recorder"]["frames"]
