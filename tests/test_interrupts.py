"""Ctrl-C and SIGTERM outside the sample loop: during the results (held until they are written;
a second one abandons them and run.json says so) and before the first sample (run.json says the
run stopped, not that it is running)."""

from __future__ import annotations

import json
import os
import signal

import pytest

from hil import Experiment, load_experiment
from hil.errors import Terminated, on_sigterm
from hil.results import rundir
from hil.running.inprocess import run_experiment


def _quiet(name: str, duration: float) -> Experiment:
    d = load_experiment(name).truncated(duration).to_dict()
    d["target"]["report_timing"] = False
    return Experiment.from_dict(d)


def _signal_on_call(monkeypatch, owner: object, name: str, *sigs: int) -> None:
    """Send ``sigs`` to this process when ``owner.name`` is called (then call it)."""
    real = getattr(owner, name)

    def call(*a, **k):
        for s in sigs:
            os.kill(os.getpid(), s)
        return real(*a, **k)
    monkeypatch.setattr(owner, name, call)


def _signal_in_metrics(monkeypatch, *sigs: int) -> None:
    """Send ``sigs`` while the run computes its metrics (the results phase)."""
    _signal_on_call(monkeypatch, rundir.metrics, "summary", *sigs)


@pytest.mark.parametrize("sig, exc", [(signal.SIGINT, KeyboardInterrupt), (signal.SIGTERM, Terminated)])
def test_a_signal_during_the_results_waits_for_them(tmp_path, monkeypatch, capsys, sig, exc):
    old = signal.signal(signal.SIGTERM, on_sigterm)         # as the hil command sets it
    try:
        _signal_in_metrics(monkeypatch, sig)
        with pytest.raises(exc):
            run_experiment(_quiet("eckf_sensored_step", 0.05), tmp_path)
    finally:
        signal.signal(signal.SIGTERM, old)
    run = json.loads((tmp_path / "run.json").read_text())
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert run["ended"] == m["ended"] == "completed" and "results" not in run
    assert m["samples"] == 500 and (tmp_path / "signals.npz").is_file()
    assert "writing the run's results" in capsys.readouterr().err


def test_a_second_ctrl_c_abandons_the_results_and_run_json_says_so(tmp_path, monkeypatch):
    _signal_in_metrics(monkeypatch, signal.SIGINT, signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        run_experiment(_quiet("eckf_sensored_step", 0.05), tmp_path)
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["ended"] == "completed" and run["results"].startswith("not written: interrupted")
    assert not (tmp_path / "metrics.json").exists()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler      # handlers restored


def test_a_run_stopped_before_its_first_sample_says_so(tmp_path, monkeypatch):
    from hil.running import inprocess

    def build(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(inprocess, "_InProcessRun", build)
    with pytest.raises(KeyboardInterrupt):
        run_experiment(_quiet("eckf_sensored_step", 0.05), tmp_path)
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["ended"] == "interrupted" and "before its first sample" in run["results"]


def _signal_after_the_loop(monkeypatch, *sigs: int) -> None:
    """Send ``sigs`` as the run winds down after its last sample (the manager's end)."""
    from hil.running.manager import ExperimentManager
    _signal_on_call(monkeypatch, ExperimentManager, "finish", *sigs)


def test_a_ctrl_c_right_after_the_loop_still_closes_the_trace_and_writes_the_results(tmp_path, monkeypatch):
    from hil.traces.readers import read_frames
    _signal_after_the_loop(monkeypatch, signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        run_experiment(_quiet("eckf_sensored_step", 0.05), tmp_path)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["ended"] == "completed"
    assert len(list(read_frames(tmp_path / "trace.blf"))) == m["nodes"]["recorder"]["frames"]


def test_a_second_ctrl_c_after_the_loop_still_closes_the_trace(tmp_path, monkeypatch):
    from hil.traces.readers import read_frames
    _signal_after_the_loop(monkeypatch, signal.SIGINT, signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        run_experiment(_quiet("eckf_sensored_step", 0.05), tmp_path)
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["ended"] == "completed" and run["results"].startswith("not written")
    assert not (tmp_path / "metrics.json").exists()
    assert len(list(read_frames(tmp_path / "trace.blf"))) > 0       # closed: readable to its end
