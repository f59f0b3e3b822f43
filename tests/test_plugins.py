"""Estimator plug-ins (issue 16): entry points, ``module:Factory``, the example package, and what a
plug-in that fails does (an error naming it at load, a fault naming it at run time)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from firmware_model.estimators import EstimatorLoadError, available, make_estimator, resolve
from firmware_model.machine_model import MotorModel
from hil import load_experiment
from hil.experiment import Experiment
from hil.experiment.schema import ExperimentError
from hil.running.inprocess import run_experiment

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "hil-mras-estimator"
MODEL = MotorModel(R_s=1.0, L_sigma=0.01, L_M=0.2, R_R=1.0, p=2, J=0.01, F=0.001)

PLUGINS = '''
import math

class Good:
    def __init__(self, model, T_s, gain=1.0):
        self.gain, self.k = gain, 0
        self.w_m_hat = self.psi_alpha = self.psi_beta = 0.0
    def step(self, i_alpha, i_beta, u_alpha, u_beta, w_m_meas, theta_m_meas):
        self.k += 1
        self.w_m_hat = self.gain * w_m_meas
        self.psi_alpha, self.psi_beta = 1.0, 0.0

class NoStep:
    def __init__(self, model, T_s):
        self.w_m_hat = self.psi_alpha = self.psi_beta = 0.0

class Raises(Good):
    def step(self, *a):
        super().step(*a)
        if self.k > 200:
            raise ZeroDivisionError("the plug-in's own bug")

class GoesNaN(Good):
    def step(self, *a):
        super().step(*a)
        if self.k > 1500:
            self.w_m_hat = math.nan

def broken_factory(model, T_s):
    raise RuntimeError("cannot build")

NOT_CALLABLE = 3
'''


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    (tmp_path / "rig_test_plugins.py").write_text(PLUGINS)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "rig_test_plugins"
    sys.modules.pop("rig_test_plugins", None)


def _sensored(estimators: list[str], feedback: str = "encoder", duration: float = 0.6) -> Experiment:
    d = load_experiment("hgo_sensored_step").to_dict()
    d["target"]["estimators"] = estimators
    d["target"]["feedback"] = feedback
    d["target"]["estimator_options"] = {}
    return Experiment.from_dict(d, "plugin-test").truncated(duration)


def test_a_module_factory_is_built_wrapped_and_steps(plugins):
    e = make_estimator(f"{plugins}:Good", MODEL, 1e-4, gain=2.0)
    assert e.name == f"{plugins}:Good" and e.uses_speed_sensor is False and not e.takes_models
    e.step(1.0, 0.0, 10.0, 0.0, 50.0, 0.0)
    assert (e.w_m_hat, e.psi_alpha, e.psi_beta) == (100.0, 1.0, 0.0)
    e.reset()       # no reset of its own: built afresh from the factory
    assert e.inner.k == 0 and e.w_m_hat == 0.0


@pytest.mark.parametrize("attr, says", [
    ("NoStep", "lacks step"), ("broken_factory", "its factory raised RuntimeError: cannot build"),
    ("NOT_CALLABLE", "is not callable"), ("Missing", "has no 'Missing'")])
def test_a_bad_plugin_is_refused_at_load_naming_it(plugins, attr, says):
    with pytest.raises(ValueError, match=says) as err:
        make_estimator(f"{plugins}:{attr}", MODEL, 1e-4)
    assert f"{plugins}:{attr}" in str(err.value)


def test_unknown_and_unimportable_names_say_what_is_known():
    with pytest.raises(EstimatorLoadError, match="unknown estimator 'nope'; known: adaptive"):
        resolve("nope")
    with pytest.raises(EstimatorLoadError, match="cannot import 'no_such_module_xyz'"):
        resolve("no_such_module_xyz:F")
    with pytest.raises(ExperimentError, match=r"\[target\] estimators: .*cannot import"):
        _sensored(["no_such_module_xyz:F"])


def test_an_unknown_option_names_the_plugin(plugins):
    with pytest.raises(ValueError, match=f"estimator '{plugins}:Good'.*unexpected keyword argument 'gian'"):
        make_estimator(f"{plugins}:Good", MODEL, 1e-4, gian=1.0)


def test_a_plugin_beside_the_loop_that_raises_is_counted_not_a_traceback(plugins, tmp_path):
    name = f"{plugins}:Raises"
    res = run_experiment(_sensored([name, "hgo"]), tmp_path / "run")
    tgt = res.metrics["nodes"]["target"]
    rep = tgt["plugins"][name]
    assert rep["errors"] > 1000 and rep["first_error"]["sample"] == 200
    assert "ZeroDivisionError: the plug-in's own bug" in rep["first_error"]["error"]
    assert tgt["estimator_divergences"][name] >= 1
    assert res.metrics["ended"] == "completed" and not tgt["trips"]     # not the feedback: the drive runs on


def test_a_feedback_plugin_gone_non_finite_trips_the_drive_naming_it(plugins, tmp_path):
    name = f"{plugins}:GoesNaN"
    res = run_experiment(_sensored([name], feedback=name), tmp_path / "run")
    tgt = res.metrics["nodes"]["target"]
    assert [t["fault"] for t in tgt["trips"]][:1] == [5]        # ESTIMATOR_DIVERGED
    assert tgt["trips"][0]["sample"] == pytest.approx(1500, abs=2)
    assert "non-finite estimate" in tgt["plugins"][name]["first_error"]["error"]


def test_the_cli_says_which_plugin_is_bad_without_a_traceback(tmp_path):
    exp = tmp_path / "bad.toml"
    exp.write_text(textwrap.dedent("""
        name = "bad"
        board = "DS1104"
        motor = "wang2016"
        duration = 0.1
        [target]
        estimators = ["no_such_module_xyz:Factory"]
    """))
    p = subprocess.run([sys.executable, "-m", "hil", "run", str(exp), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    assert "no_such_module_xyz:Factory" in p.stderr and "cannot import" in p.stderr
    assert "Traceback" not in p.stderr


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The example package built and installed offline into a directory of its own (the
    environment is left as it was); PYTHONPATH to it makes it an installed distribution."""
    tmp = tmp_path_factory.mktemp("plugin")
    src = tmp / "src"
    shutil.copytree(EXAMPLE, src, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    site = tmp / "site"
    p = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                        "--no-index", "--target", str(site), str(src)], capture_output=True, text=True, timeout=300)
    if p.returncode and "setuptools" in p.stderr + p.stdout and "No module named" in p.stderr + p.stdout:
        pytest.skip("setuptools (the test extra) is not installed: the example cannot be built offline")
    assert p.returncode == 0, p.stderr
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    return site, env


def test_the_installed_example_is_listed_with_its_distribution(installed):
    _site, env = installed
    p = subprocess.run([sys.executable, "-m", "hil", "list"], capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 0, p.stderr
    line = next(x for x in p.stdout.splitlines() if x.startswith("mras "))
    assert "entry point: hil_mras:MRAS from hil-mras-estimator 0.1.0" in line


@pytest.mark.slow
def test_the_installed_example_runs_in_an_experiment_like_a_built_in(installed, tmp_path):
    """The example experiment: the MRAS by its entry-point name, beside the ECKF, on the bus (its
    estimate in telemetry slot 1), in metrics and in the report. Tolerances: the MRAS tracks the
    loaded 100 rad/s within 0.2 % on average (measured -0.1 %, max 0.35 rad/s) and the flux
    within 1 % (measured 0.4 %); a broken plug-in, a wrong voltage or a wrong sign misses by far."""
    _site, env = installed
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "hil", "run", str(EXAMPLE / "mras_beside_encoder.toml"),
                        "--out", str(out), "--no-figures"], capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr
    m = json.loads((out / "metrics.json").read_text())
    w = m["estimation"]["windows"]["loaded"]["mras"]
    assert abs(w["speed_error"]["mean_percent"]) < 0.2 and w["speed_error"]["max_abs"] < 1.0
    assert abs(w["flux_error"]["mean_percent"]) < 1.0
    assert m["nodes"]["target"]["plugins"]["mras"]["errors"] == 0
    assert "hil-mras-estimator 0.1.0" in m["nodes"]["target"]["plugins"]["mras"]["source"]
    assert "mras" in (out / "report.html").read_text()
    from hil.results.signals import read_signals
    sig = read_signals(out / "signals.npz")
    n = len(sig["Tru_Speed"])
    assert abs(sig["Tel_SpeedEst"][-200:].mean() - sig["Tru_Speed"][-200:].mean()) < 0.5 and n == 16000


def test_available_lists_the_built_ins_first():
    names = [s.name for s in available()]
    assert names[:5] == ["adaptive", "current_model", "eckf", "ekf5", "hgo"]


def test_an_entry_point_that_fails_to_load_names_its_distribution(tmp_path, monkeypatch):
    info = tmp_path / "broken_plugin-0.2.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 0.2\n")
    (info / "entry_points.txt").write_text("[hil.estimators]\nbroken = broken_plugin_mod:Est\n")
    (tmp_path / "broken_plugin_mod.py").write_text("raise ImportError('needs a library that is not here')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert any(s.name == "broken" and "broken-plugin 0.2" in s.origin for s in available())
    with pytest.raises(EstimatorLoadError, match=r"estimator 'broken' \(entry point 'broken_plugin_mod:Est' of "
                                                 r"broken-plugin 0.2\): cannot load: ImportError: needs a library"):
        resolve("broken")


def test_a_third_estimator_runs_and_the_run_says_it_has_no_telemetry_slot(tmp_path):
    """TGT_Telemetry carries two estimators: a third one runs (its step time is measured) and the
    run warns that its estimates are in no frame, instead of dropping them silently."""
    from hil.results.report import plugin_warnings
    res = run_experiment(_sensored(["hgo", "adaptive", "eckf"], duration=0.05), tmp_path / "run")
    m = res.metrics
    assert m["telemetry_slots"] == ["hgo", "adaptive"]
    assert set(m["target_timing"]["estimators"]) == {"hgo", "adaptive", "eckf"}
    w = [x for x in plugin_warnings(m) if "without a telemetry slot" in x]
    assert len(w) == 1 and w[0].startswith("estimator(s) eckf ran without a telemetry slot")
    two = run_experiment(_sensored(["hgo", "adaptive"], duration=0.05), tmp_path / "two").metrics
    assert not [x for x in plugin_warnings(two) if "telemetry slot" in x]
