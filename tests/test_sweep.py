"""Sweeps (variants and grids in one experiment file) and the figures."""

from __future__ import annotations

import json

import pytest

from hil import Experiment, ExperimentError
from hil.running.sweep import run_sweep


def small_experiment(**over):
    """The current model on the HGO paper's motor, 0.3 s: a sweep's base that runs in about a second."""
    d = {"name": "sw", "board": "DS1104", "motor": "wang2016", "duration": 0.3,
         "target": {"fluxing_time": 0.05, "estimators": ["current_model"], "report_timing": False},
         "metrics": {"windows": {"w": [0.2, 0.3]}},
         "schedule": [{"t": 0.0, "mode": "RUN", "flux": 0.5578, "speed": 0.0}, {"t": 0.1, "speed": 10.0}]}
    d.update(over)
    return d


def test_variants_and_grid_expand_and_validate():
    exp = Experiment.from_dict(small_experiment(sweep={
        "variants": [{"label": "noisy", "set": {"sensors.current_noise": 0.01}}],
        "grid": {"target.estimator_options.current_model.detune.R_R": [1.0, 2.0]}}))
    labels = [label for label, _, _ in exp.variants()]
    assert labels == ["noisy", "R_R=1.0", "R_R=2.0"]
    v = exp.variants()[2][2]
    assert v.config["target"]["estimator_options"]["current_model"]["detune"]["R_R"] == 2.0
    assert v.name == "sw[R_R=2.0]" and not v.is_sweep
    with pytest.raises(ExperimentError, match=r"\[sweep\] 'bad'.*\[sensors\] current_nose: unknown key"):
        Experiment.from_dict(small_experiment(
            sweep={"variants": [{"label": "bad", "set": {"sensors.current_nose": 1}}]}))
    with pytest.raises(ExperimentError, match="distinct"):
        Experiment.from_dict(small_experiment(
            sweep={"variants": [{"label": "a", "set": {}}, {"label": "a", "set": {}}]}))
    with pytest.raises(ExperimentError, match="non-empty array"):
        Experiment.from_dict(small_experiment(sweep={"grid": {"seed": 3}}))
    with pytest.raises(ExperimentError, match=r"windows.*after the end"):
        Experiment.from_dict(small_experiment(metrics={"windows": {"w": [0.2, 0.5]}}))


def test_a_large_grid_validates_each_value_at_load_and_the_rest_as_it_runs(monkeypatch):
    """Up to VALIDATE_ALL runs, every run is validated when the sweep is loaded; a larger grid (13^3
    = 2197 points here) has each value of each key validated once, and its last point, so that it
    loads at once; a value that cannot run is still refused before anything runs."""
    from hil.experiment.sweeps import VALIDATE_ALL
    calls = []
    real = Experiment.variant
    monkeypatch.setattr(Experiment, "variant", lambda self, label, st: calls.append(st) or real(self, label, st))
    values = [1.0 + 0.01 * i for i in range(13)]
    keys = [f"target.estimator_options.current_model.detune.{k}" for k in ("R_R", "R_s", "L_M")]
    big = {"grid": dict.fromkeys(keys, values)}
    exp = Experiment.from_dict(small_experiment(sweep=big))
    assert exp.n_variants == 13 ** 3 > VALIDATE_ALL
    assert len(calls) == 3 * 13 + 1
    assert {st[k] for st in calls for k in keys} == set(values)
    assert calls[-1] == dict.fromkeys(keys, values[-1])
    calls.clear()
    small = {"grid": dict.fromkeys(keys, values[:10])}
    Experiment.from_dict(small_experiment(sweep=small))
    assert len(calls) == 1000                                   # every run
    bad = {"grid": {**big["grid"], "sensors.current_noise": [0.0, 0.01, -1.0]}}
    with pytest.raises(ExperimentError, match=r"current_noise=-1.0.*expected a number >= 0"):
        Experiment.from_dict(small_experiment(sweep=bad))
    # the limit counts points, not runs: 1000 points of 3 draws each are all validated (draw 0)
    calls.clear()
    mc = {"n": 3, "seed": 1, "vary": {"sensors.current_noise": {"uniform": [0.0, 0.02]}}}
    Experiment.from_dict(small_experiment(sweep={**small, "monte_carlo": mc}))
    assert len(calls) == 1000 and all("sensors.current_noise" in st for st in calls)
    # a Monte Carlo study of many draws and no other point still has its first draw validated
    for n in (VALIDATE_ALL, VALIDATE_ALL + 1):
        with pytest.raises(ExperimentError, match=r"\[sweep\] '#0+'.*as_built"):
            Experiment.from_dict(small_experiment(sweep={"monte_carlo": {
                "n": n, "seed": 1, "vary": {"bench.as_built.R_RR": {"uniform": [0.9, 1.1]}}}}))


@pytest.mark.slow
def test_sweep_runs_every_variant_and_summarises(tmp_path):
    exp = Experiment.from_dict(small_experiment(
        sweep={"grid": {"target.estimator_options.current_model.detune.R_R": [1.0, 2.0]}}, paper={"source": "test"}))
    res = run_sweep(exp, tmp_path, figures=True, log=lambda *a: None)
    summary = json.loads((tmp_path / "metrics.json").read_text())
    assert summary == json.loads(json.dumps(res.summary, default=float))
    rows = summary["rows"]
    assert [r["label"] for r in rows] == ["R_R=1.0", "R_R=2.0"] and summary["paper"] == {"source": "test"}
    for r in rows:
        assert (tmp_path / r["dir"] / "trace.blf").exists() and (tmp_path / r["dir"] / "speed.png").exists()
    # A detuned rotor resistance makes the current model's flux estimate wrong: the sweep shows it.
    nominal, detuned = (r["errors"]["current_model"]["flux_mean"] for r in rows)
    assert abs(detuned) > 10 * abs(nominal)
    assert (tmp_path / "sweep.png").stat().st_size > 10_000


def test_a_shortened_sweep_that_ends_before_its_window_reports_the_steady_state(tmp_path):
    """``--duration`` shorter than the summary's window: the variants run, the summary says
    which statistics it has (the steady state), no traceback."""
    exp = Experiment.from_dict(small_experiment(sweep={"variants": [{"label": "a", "set": {}},
                                                         {"label": "b", "set": {"seed": 2}}]}))
    res = run_sweep(exp, tmp_path, log=lambda *a: None, duration=0.15)
    rows = res.summary["rows"]
    assert len(rows) == 2 and all(r["window"] == "steady" and r["errors"] for r in rows)
    assert res.summary["window"] == "steady"
