"""[target.estimator_options] refused when the experiment is loaded (hil.experiment.estimator_options),
a sweep's bad value before its first run."""

from __future__ import annotations

import pytest

from hil import Experiment, ExperimentError, load_experiment
from hil.cli import main


def _with_options(preset: str, options: dict, **extra) -> dict:
    d = load_experiment(preset).to_dict()
    d["target"]["estimator_options"] = options
    d.update(extra)
    return d


@pytest.mark.parametrize(("options", "fragment"), [
    ({"hgo": {"thetaa": 20.0}}, "unexpected keyword argument 'thetaa'"),
    ({"hgo": {"theta": "x"}}, "'>' not supported"),
    ({"hgo": {"theta": -1.0}}, "theta must be > 0"),
    ({"hgo": {"kernel": "gpu"}}, "kernel must be one of auto, python, numba"),
    ({"hgo": {"detune": {"R_s": "x"}}}, "detune must map some of R_s, R_R, L_M, L_sigma to positive factors"),
    ({"hgo": {"detune": {"L_m": 2.0}}}, "detune must map"),
    ({"adaptive": {"K_p": 20.0, "k": "fast"}}, "'>=' not supported"),
    ({"hgo": {"n_sub": float("inf")}}, "OverflowError"),       # not a ValueError: still the experiment's
    ({"hgo": {"name": "hgo2"}}, "'name' is not an option"),
])
def test_a_refused_option_is_an_error_of_the_experiment(options, fragment):
    with pytest.raises(ExperimentError) as e:
        Experiment.from_dict(_with_options("hgo_fig3_4", options), "x.toml")
    name = next(iter(options))
    assert str(e.value).startswith(f"x.toml: [target.estimator_options] {name}: ")
    assert fragment in str(e.value)


def test_good_options_load():
    exp = Experiment.from_dict(_with_options("hgo_fig3_4", {"hgo": {"theta": 40.0, "detune": {"R_s": 1.2}},
                                                            "adaptive": {"K_p": 10.0}}))
    assert exp.config["target"]["estimator_options"]["hgo"]["theta"] == 40.0


def test_a_sweep_value_an_estimator_refuses_stops_the_sweep_at_load():
    d = _with_options("hgo_fig3_4", {}, sweep={"grid": {"target.estimator_options.hgo.theta": [20.0, -5.0]}})
    with pytest.raises(ExperimentError) as e:
        Experiment.from_dict(d, "sweep.toml")
    assert "[sweep] 'theta=-5.0': [target.estimator_options] hgo: theta must be > 0" in str(e.value)


def test_the_cli_says_so_before_it_runs(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text('name = "bad"\nboard = "DS1104"\nmotor = "wang2016"\nduration = 1.0\n'
                 '[target]\nestimators = ["hgo"]\n[target.estimator_options.hgo]\ntheta = "fast"\n')
    for cmd in (["run", str(f), "--out", str(tmp_path / "out")], ["budget", str(f)]):
        assert main(cmd) == 2
        err = capsys.readouterr().err
        assert "[target.estimator_options] hgo:" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()
