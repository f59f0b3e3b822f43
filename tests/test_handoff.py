"""What the node processes of hil rig hand to the supervisor (hil/running/handoff.py): a missing
or corrupt result is named and makes the run say so, never replaced by an empty default."""

from __future__ import annotations

import json

import numpy as np

from firmware_model.task_timing import TimingHistogram
from hil import Experiment
from hil.running import handoff
from hil.running.multiproc import _assemble
from hil.traces.columns import ColumnStore

EXP = {"name": "handoff", "board": "DS1104", "motor": "wang2016", "duration": 0.01, "seed": 1,
       "target": {"estimators": ["current_model"]}}


def _complete(d):
    handoff.write_stats(d, "bench", {"exit": 0, "samples_done": 40, "rx": {}})
    handoff.write_stats(d, "target", {"exit": 0, "overruns": 0, "slots": [], "rx": {}})
    handoff.write_stats(d, "manager", {"exit": 0, "frame_ids": {}})
    handoff.write_target_arrays(d, np.zeros(3), {"current_model": np.ones(3)})
    (d / handoff.TABLES_DIR).mkdir()
    store = ColumnStore({"BENCH_Adc": ("timestamp", "Adc_Seq")}, directory=d / handoff.TABLES_DIR)
    store.tables["BENCH_Adc"].append([np.arange(3.0), np.arange(3.0)])
    store.keep()


def test_a_complete_handoff_reads_back(tmp_path):
    _complete(tmp_path)
    r = handoff.read_results(tmp_path)
    assert r.problems == []
    assert len(r.tables["BENCH_Adc"]) == 3 and list(r.tables["BENCH_Adc"].column(1)) == [0.0, 1.0, 2.0]
    assert r.bench["samples_done"] == 40 and r.target["slots"] == []
    assert (r.turnarounds.count, r.turnarounds.max) == (3, 0.0)
    assert list(r.estimator_ns) == ["current_model"]
    assert (r.estimator_ns["current_model"].count, r.estimator_ns["current_model"].mean) == (3, 1.0)


def test_the_target_hands_over_histograms_not_samples(tmp_path):
    """The timings cross as histograms (bounded size); a raw sample array (the format before)
    is not mistaken for one."""
    h = TimingHistogram()
    h.extend(np.linspace(1.0, 50.0, 100_000))
    handoff.write_target_arrays(tmp_path, h, {"eckf": h})
    assert (tmp_path / handoff.TURNAROUND).stat().st_size < 20_000
    r = handoff.read_results(tmp_path)
    assert r.turnarounds.count == 100_000 and r.turnarounds.quantiles([50, 99]) == h.quantiles([50, 99])
    assert r.estimator_ns["eckf"].to_dict() == h.to_dict()
    np.save(tmp_path / handoff.TURNAROUND, np.linspace(1.0, 50.0, 100))
    problems = handoff.read_results(tmp_path).problems
    assert any(p.startswith(f"{handoff.TURNAROUND} is corrupt") for p in problems), problems


def test_every_missing_file_is_named(tmp_path):
    r = handoff.read_results(tmp_path)
    assert sorted(r.problems) == sorted(
        [f"node-{x}.json is missing" for x in handoff.ROLES]
        + [f"{n} is missing" for n in (handoff.TURNAROUND, handoff.ESTIMATORS, handoff.TABLES_DIR)])


def test_corrupt_files_are_named(tmp_path):
    _complete(tmp_path)
    (tmp_path / "node-bench.json").write_text('{"exit": 0, "samp')             # cut short
    (tmp_path / "node-target.json").write_text(json.dumps({"exit": 0}))        # lacks its keys
    (tmp_path / handoff.TABLES_DIR / "manifest.json").write_text('{"BENCH_Adc": {"names": ')    # cut short
    problems = handoff.read_results(tmp_path).problems
    assert len(problems) == 3, problems
    assert problems[0].startswith("node-target.json is corrupt") and "lacks overruns, slots, rx" in problems[0]
    assert problems[1].startswith("node-bench.json is corrupt")
    assert problems[2].startswith(f"{handoff.TABLES_DIR} is corrupt")


def test_the_supervisor_makes_the_run_say_so(tmp_path):
    _complete(tmp_path)
    (tmp_path / "node-manager.json").unlink()
    exp = Experiment.from_dict(EXP)
    res = _assemble(tmp_path, exp, "hil_uds", "x", "lockstep", "blf", "npz", False,
                    {"manager": 0, "target": 0, "bench": 0}, "completed", 0.0, 1.0)
    assert res.metrics["ended"] == "fault"
    assert "node-manager.json is missing" in res.metrics["error"]
    assert json.loads((tmp_path / "run.json").read_text())["error"] == res.metrics["error"]
