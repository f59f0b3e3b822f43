"""The bench as built, through the experiment format and in the closed loop (issue 12): ideal by
default, realism profiles, the motor as built, no load mounted, shaft ripple, sensor errors,
bad values, and the firmware's compensation against the uncompensated run."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest

from hil import Experiment, ExperimentError, load_experiment
from hil.cli import main
from hil.running import build
from hil.running.inprocess import run_experiment
from host.bench import Bench, BenchConfig
from host.motor_params import get_motor

BASE = {"name": "realism", "board": "DS1103", "motor": "alonge2014", "duration": 1.6, "seed": 3,
        "target": {"estimators": ["eckf"], "feedback": "eckf"},
        "bench": {"load": "brake"},
        "metrics": {"windows": {"low": [1.2, 1.6]}},
        "schedule": [{"t": 0.0, "mode": "RUN", "flux": 1.0, "speed": 0.0}, {"t": 0.7, "speed": 5.0}]}


def exp_with(**tables) -> Experiment:
    d = copy.deepcopy(BASE)
    for dotted, value in tables.items():
        *parents, last = dotted.split("__")
        node = d
        for p in parents:
            node = node.setdefault(p, {})
        node[last] = value
    return Experiment.from_dict(d)


def test_the_default_bench_is_the_ideal_one():
    """Every realism key at its default: the motor's own averaged, lossless path (no power stage),
    at the nameplate parameters, as before."""
    exp = exp_with()
    cfg = build.bench_config(exp)
    assert Bench(cfg).stage is None and Bench(cfg).thermal is None
    assert cfg.motor == get_motor("alonge2014")
    assert build.target_config(exp).inverter_model.compensate is False
    assert Bench(build.bench_config(exp_with(bench__inverter={"dead_time": 1e-6}))).stage is not None


def test_a_profile_sets_the_realistic_bench_and_the_experiment_wins():
    exp = exp_with(profile="ds1103_realistic")
    b = exp.config["bench"]
    assert b["inverter"]["dead_time"] == 2e-6 and b["thermal"]["enabled"] and b["saturation"]["enabled"]
    assert exp.config["sensors"]["ia_gain_error"] == 0.005
    exp2 = exp_with(profile="ds1103_realistic", bench__inverter={"dead_time": 3e-6})
    assert exp2.config["bench"]["inverter"]["dead_time"] == 3e-6
    assert exp2.config["bench"]["inverter"]["v_on"] == 1.5          # the rest of the profile stays
    # a resolved experiment (run.json, a sweep variant) revalidates to itself
    assert Experiment.from_dict(exp2.to_dict()).to_dict() == exp2.to_dict()
    with pytest.raises(ExperimentError, match="profile: unknown profile 'nope'"):
        exp_with(profile="nope")


def test_the_bench_motor_as_built_differs_from_the_firmwares_model():
    exp = exp_with(bench__as_built={"L_M": 0.95, "R_s": 1.1})
    p = get_motor("alonge2014")
    bench_motor = build.bench_config(exp).motor
    assert bench_motor.L_M == pytest.approx(0.95 * p.L_M) and bench_motor.R_s == pytest.approx(1.1 * p.R_s)
    fw = build.target_config(exp).model
    assert fw.L_M == pytest.approx(p.L_M) and fw.R_s == pytest.approx(p.R_s)      # the nameplate


def test_no_load_mounted_has_no_brake_and_no_drag_and_the_shaft_ripple_is_on_the_shaft():
    p = get_motor("wang2016")
    b = Bench(BenchConfig(motor=p, T_s=2.5e-4, load_model="none", shaft_ripple=0.02, shaft_ripple_order=1))
    b.motor.reset(w_m=40.0)
    for _ in range(100):
        b.advance(0.5, 0.5, 0.5, 0, 5.0)            # a brake command: no brake mounted
    assert b.T_c == 0.0
    th = b.motor.theta_m
    assert b.load_torque() == pytest.approx(0.02 * math.sin(th))
    assert b.shaft_torque() == pytest.approx(0.02 * math.sin(th))
    # coasting with gates off: only friction and the ripple slow the shaft (no 0.04 N m drag)
    w0 = b.motor.w_m
    for _ in range(400):
        b.advance(0.5, 0.5, 0.5, 0, 0.0)
    dw = w0 - b.motor.w_m
    assert dw == pytest.approx(p.F / p.J * w0 * 0.1, rel=0.1)


def test_per_phase_gain_and_offset_errors_reach_the_adc():
    exp = exp_with(sensors={"ia_gain_error": 0.01, "ib_offset": 0.05})
    b = Bench(build.bench_config(exp))
    b.motor.reset(i_s=2.0 + 0j)
    ia, ib, *_ = b.sample()
    lsb = 20.0 / 65536
    assert ia * lsb == pytest.approx(1.01 * 2.0, abs=lsb)
    assert ib * lsb == pytest.approx(-1.0 + 0.05, abs=lsb)


@pytest.mark.parametrize(("tables", "fragment"), [
    ({"bench__inverter": {"dead_time": -1e-6}}, "[bench.inverter] dead_time: expected a number >= 0"),
    ({"bench__inverter": {"dead_time": 6e-5}}, "[bench] inverter.dead_time: 6e-05 s is not shorter than half"),
    ({"bench__inverter": {"f_pwm": 15e3}}, "[bench] inverter.f_pwm: the board's PWM unit makes carriers"),
    ({"bench__inverter": {"model": "ideal"}}, "[bench.inverter] model: expected one of averaged, switching"),
    ({"bench__inverter": {"min_pulse": 1e-4}}, "[bench] inverter.min_pulse"),
    ({"bench__dc_link": {"capacitance": 1e-3}}, "[bench] dc_link.r_source must be > 0"),
    ({"bench__thermal": {"R_th_stator": 0.0}}, "[bench.thermal] R_th_stator: expected a number > 0"),
    ({"bench__inverter": {"dead_tme": 1e-6}}, "[bench.inverter] dead_tme: unknown key"),
    ({"target__inverter_model": {"dead_time": 1e-4}}, "[target.inverter_model] dead_time: 0.0001 s is not shorter"),
    ({"bench__load": "free"}, "[bench] load: expected one of brake, active, none"),
])
def test_bad_values_name_the_key(tables, fragment):
    with pytest.raises(ExperimentError) as exc:
        exp_with(**tables)
    assert fragment in str(exc.value)


def test_a_bad_inverter_value_is_one_cli_error_line(tmp_path: Path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text('name = "x"\nboard = "DS1104"\nmotor = "wang2016"\nduration = 0.1\n'
                 '[bench.inverter]\ndead_time = 2e-4\n')
    capsys.readouterr()
    rc = main(["run", str(f), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    lines = [x for x in err.splitlines() if x]
    assert len(lines) == 1 and "inverter.dead_time" in lines[0] and "0.000125 s" in lines[0], err


@pytest.mark.slow
def test_compensation_shrinks_the_low_speed_error(tmp_path: Path):
    """5 rad/s sensorless on the ECKF with a 2 us dead time (12.4 V per phase against R_s |i_s|
    ~ 33 V): uncompensated the estimate is several rad/s off and the shaft lags the reference;
    with the firmware's compensation (same seed, same noise) the error shrinks to a fraction."""
    out = {}
    for comp in (False, True):
        exp = exp_with(bench__inverter={"dead_time": 2e-6}, sensors={"current_noise": 0.03},
                       target__inverter_model={"compensate": comp, "dead_time": 2e-6})
        r = run_experiment(exp, tmp_path / str(comp))
        w = r.metrics["estimation"]["windows"]["low"]["eckf"]["speed_error"]
        k = slice(12000, 16000)
        out[comp] = (w["rms"], float(np.mean(r.signals["Tru_Speed"][k])))
    (rms_off, w_off), (rms_on, w_on) = out[False], out[True]
    assert rms_off > 1.0                 # the dead time is felt: > 20 % of the speed
    assert rms_on < 0.3 * rms_off
    assert abs(w_on - 5.0) < 0.5 < abs(w_off - 5.0)


def test_the_switching_inverter_runs_in_the_loop(tmp_path: Path):
    """The switching preset (carrier, dead time on every edge, ADC sample 2 us after the
    valley, the firmware compensating) closes the sensorless loop and holds 15 rad/s."""
    exp = load_experiment("eckf_exp_fig9_switching").truncated(1.8)
    r = run_experiment(exp, tmp_path)
    assert r.run["ended"] == "completed"
    assert r.run["experiment"]["bench"]["inverter"]["model"] == "switching"
    w = r.signals["Tru_Speed"][-3000:]          # 1.5-1.8 s, 0.5 s after the 15 rad/s step
    assert abs(float(np.mean(w)) - 15.0) < 1.5
    plant = r.metrics["nodes"]["bench"]["plant"]  # what the power stage went through
    assert plant["inverter"] == "switching" and 0.0 < plant["E_inverter_J"] < plant["E_dc_J"]
    assert plant["u_dc_end"] < 620.0 and abs(plant["T_stator_end"] - 40.0) < 0.5    # sags; minutes to warm
    assert plant["R_s_end"] > get_motor("alonge2014").R_s
