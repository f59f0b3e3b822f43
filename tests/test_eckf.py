"""The ECKF (Alonge et al. 2014) and the 5th-order EKF: algebra, behaviour, closed loop."""

from __future__ import annotations

import cmath
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from firmware_model.estimators import eckf, ekf5
from firmware_model.estimators.eckf import ECKF
from firmware_model.estimators.ekf5 import EKF5
from hil import Experiment, load_experiment
from hil.running.build import firmware_model_of
from hil.running.inprocess import run_experiment
from host.motor import InductionMotor
from host.motor_params import get_motor

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from opcount import count_eckf, count_ekf5

T_S = 1e-4
MODEL = firmware_model_of(get_motor("alonge2014"), {})


def _g(x, u, c):
    """The Euler model (21)/(23) written independently from the filter's code."""
    a11t, f1t, a22, a21t, T = c
    x1, x2, x3 = x
    return np.array([a11t * x1 + f1t * (a22 - 1j * x3) * x2 + f1t * u,
                     a21t * x1 + (1 - T * (a22 - 1j * x3)) * x2, x3])


def test_time_update_is_the_euler_model_and_F_its_jacobian():
    f = ECKF(MODEL, T_S)
    rng = np.random.default_rng(0)
    x0 = np.array([1.2 - 0.3j, 0.8 + 0.5j, 290.0 + 0j])
    u = 150 - 80j
    x = list(x0)
    P = [[0j] * 3 for _ in range(3)]
    eckf.time_update(x, P, u, f.c, (0.0, 0.0, 0.0))
    assert np.allclose(x, _g(x0, u, f.c), rtol=1e-14)
    # F from P' = F P F^H with P = e_j e_j^H picks column j: compare with complex finite differences
    # of g (holomorphic in each state, the speed treated as a complex variable as in the paper).
    h = 1e-6
    F_fd = np.array([(_g(x0 + h * np.eye(3)[j], u, f.c) - _g(x0 - h * np.eye(3)[j], u, f.c)) / (2 * h)
                     for j in range(3)]).T
    A = rng.normal(size=(3, 3)) + 1j * rng.normal(size=(3, 3))
    P0 = A @ A.conj().T
    x = list(x0)
    P = [list(r) for r in P0]
    eckf.time_update(x, P, u, f.c, f.Q)
    assert np.allclose(np.array(P), F_fd @ P0 @ F_fd.conj().T + np.diag(f.Q), rtol=1e-7, atol=1e-9)


def test_measurement_update_matches_the_kalman_formula():
    f = ECKF(MODEL, T_S)
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 3)) + 1j * rng.normal(size=(3, 3))
    P0 = A @ A.conj().T
    x0 = rng.normal(size=3) + 1j * rng.normal(size=3)
    y = 0.7 - 0.2j
    H = np.array([[1.0, 0, 0]])
    K = P0 @ H.T / (H @ P0 @ H.T + f.R)
    x, P = list(x0), [list(r) for r in P0]
    eckf.measurement_update(x, P, y, f.R)
    assert np.allclose(x, x0 + (K * (y - x0[0])).ravel(), rtol=1e-12)
    assert np.allclose(np.array(P), P0 - K @ H @ P0, rtol=1e-12)
    # The innovation covariance H P H^T + R is real: the diagonal of a Hermitian P is real
    # (Remark 2.2 holds, whatever P's off-diagonal entries are).
    assert abs((H @ P0 @ H.T).imag).max() < 1e-12


def test_ekf5_algebra_against_numpy():
    f = EKF5(MODEL, T_S)
    rng = np.random.default_rng(2)
    A = rng.normal(size=(5, 5))
    P0 = A @ A.T
    x0 = np.array([1.2, -0.3, 0.8, 0.5, 290.0])
    u = (150.0, -80.0)
    x, P = list(x0), [list(r) for r in P0]
    ekf5.time_update(x, P, *u, f.c, f.Q)
    xc = _g(np.array([x0[0] + 1j * x0[1], x0[2] + 1j * x0[3], x0[4]]), u[0] + 1j * u[1], f.c)
    assert np.allclose(x, [xc[0].real, xc[0].imag, xc[1].real, xc[1].imag, x0[4]], rtol=1e-13)

    def g5(v):
        z = _g(np.array([v[0] + 1j * v[1], v[2] + 1j * v[3], v[4]]), u[0] + 1j * u[1], f.c)
        return np.array([z[0].real, z[0].imag, z[1].real, z[1].imag, v[4]])
    h = 1e-6
    F = np.array([(g5(x0 + h * e) - g5(x0 - h * e)) / (2 * h) for e in np.eye(5)]).T
    assert np.allclose(np.array(P), F @ P0 @ F.T + np.diag(f.Q), rtol=1e-7, atol=1e-8)
    H = np.hstack([np.eye(2), np.zeros((2, 3))])
    x, P = list(x0), [list(r) for r in P0]
    y = np.array([0.4, 0.1])
    ekf5.measurement_update(x, P, *y, f.R)
    K = P0 @ H.T @ np.linalg.inv(H @ P0 @ H.T + f.R * np.eye(2))
    assert np.allclose(x, x0 + K @ (y - x0[:2]), rtol=1e-12)
    assert np.allclose(np.array(P), P0 - K @ H @ P0, rtol=1e-10, atol=1e-12)


def _offline(T_s: float, seconds: float, w_m: float = 148.0):
    """Both filters on the same true currents of the plant held at w_m with sinusoidal voltage,
    started at the true state at 0.3 s (as after a converged start)."""
    mp = get_motor("alonge2014")
    m = InductionMotor(mp, T_s, n_sub=4, w_m_fixed=w_m)
    e, f = ECKF(MODEL, T_s), EKF5(MODEL, T_s)
    ws, U = 2 * math.pi * 48.0, 330.0
    rows = []
    for k in range(round(seconds / T_s)):
        t = k * T_s
        u = U * cmath.exp(1j * ws * (t + T_s / 2)) * (1 - math.exp(-t / 0.05))
        i = m.i_s
        if k == round(0.3 / T_s):
            e.x = [i, m.psi_R, complex(2 * w_m, 0)]
            f.x = [i.real, i.imag, m.psi_R.real, m.psi_R.imag, 2 * w_m]
        e.step(i.real, i.imag, u.real, u.imag, 0.0, 0.0)
        f.step(i.real, i.imag, u.real, u.imag, 0.0, 0.0)
        if t > 0.5 * seconds:
            rows.append((abs(m.psi_R), abs(complex(e.psi_alpha, e.psi_beta)), e.w_m_hat,
                         abs(complex(f.psi_alpha, f.psi_beta)), f.w_m_hat))
        m.step(u)
    return np.array(rows), e


def test_eckf_and_ekf5_track_each_other_and_their_bias_is_euler():
    """Same data, same Q and R: the two filters agree to within the Euler discretization bias of
    the paper's model, which both carry differently and which halves with T_s (first order).

    Measured at 148 rad/s, 10 kHz: ECKF flux error -0.017 Wb, speed -0.011 rad/s; EKF5 flux
    -0.027 Wb, speed +0.71 rad/s; at 20 kHz all halve.
    """
    r1, e1 = _offline(1e-4, 0.8)
    r2, _ = _offline(5e-5, 0.8)
    bias = lambda r: np.array([np.mean(r[:, 0] - r[:, 1]), np.mean(148.0 - r[:, 2]),  # noqa: E731
                               np.mean(r[:, 0] - r[:, 3]), np.mean(148.0 - r[:, 4])])
    b1, b2 = bias(r1), bias(r2)
    assert np.all(np.abs(b1[[0, 2]]) < 0.03)               # flux within 3 % of 0.97 Wb
    assert abs(b1[1]) < 0.05 and abs(b1[3]) < 1.0            # speed within 0.05 / 1 rad/s
    assert np.max(np.abs(r1[:, 2] - r1[:, 4])) < 1.0         # the two speed estimates: < 1 rad/s apart
    assert np.max(np.abs(r1[:, 1] - r1[:, 3])) < 0.02        # the two flux estimates: < 0.02 Wb apart
    ratio = b2 / b1
    assert np.all((ratio > 0.4) & (ratio < 0.6)), ratio      # first order in T_s
    # P is not real (the paper's Remark 2.4 says it is): Im P reaches 0.4 % of the largest entry
    # here (5 % in the closed loop of Figs. 3-6), far above rounding.
    assert e1.max_imag_P > 1e-3


def test_operation_counts_favour_the_eckf():
    """One sample of each filter on counting scalars (deterministic): the ECKF needs fewer real
    operations, with dense matrix formulas (every product paid) and with structural zeros skipped."""
    for dense in (False, True):
        a, b = count_eckf(MODEL, T_S, dense), count_ekf5(MODEL, T_S, dense)
        assert a["div"] == b["div"] == 1                      # one scalar division each (the 2x2 inverse too)
        assert 0.6 < a["total"] / b["total"] < 0.8, (dense, a, b)


def test_bad_estimator_options_are_reported(tmp_path):
    from hil.errors import HilError
    d = load_experiment("eckf_sensored_step").to_dict()
    d["target"]["estimators"] = ["eckf"]
    d["target"]["estimator_options"] = {"eckf": {"Qx": [1, 1, 1]}}
    with pytest.raises(HilError, match=r"eckf.*Qx"):
        run_experiment(Experiment.from_dict(d), tmp_path)
    d["target"]["estimator_options"] = {"eckf": {"detune": {"L_m": 2.0}}}
    with pytest.raises(HilError, match="detune"):
        run_experiment(Experiment.from_dict(d), tmp_path)


@pytest.fixture(scope="module")
def closed_loop(tmp_path_factory):
    """Figs. 3-6 of the paper up to 4 s: sensorless on the ECKF from x0 = 0."""
    d = load_experiment("eckf_sim_fig3_6").truncated(4.0).to_dict()
    d["metrics"]["windows"] = {"observable": [2.0, 3.0], "loaded": [3.5, 4.0]}
    d["target"]["estimators"] = ["eckf"]
    return run_experiment(Experiment.from_dict(d), tmp_path_factory.mktemp("eckf"))


@pytest.mark.slow
def test_sensorless_loop_on_the_eckf_converges_at_100_rad_s_rated_load(closed_loop):
    """From x0 = 0 the ECKF converges and the sensorless drive holds 100 rad/s, also under the
    rated 3 N m. Tolerances: estimation within 0.1 rad/s and 0.03 Wb (the Euler bias at 100
    rad/s is ~0.01 Wb), tracking within 0.5 rad/s."""
    s = closed_loop.signals
    w = closed_loop.metrics["estimation"]["windows"]
    for name in ("observable", "loaded"):
        e = w[name]["eckf"]
        assert abs(e["speed_error"]["mean"]) < 0.1 and e["speed_error"]["max_abs"] < 0.2, name
        assert abs(e["flux_error"]["mean"]) < 0.03, name
    late = s["t"] > 3.5
    assert np.max(np.abs(s["Ref_Speed"][late] - s["Tru_Speed"][late])) < 0.5
    assert np.mean(s["Tru_Load"][late]) == pytest.approx(3.0)
    assert closed_loop.metrics["target_timing"]["estimators"]["eckf"]["step_us_mean"] > 0


@pytest.mark.slow
def test_unobservable_set_degrades_the_estimates(tmp_path):
    """Theorem 1: at zero stator frequency under load (DC currents and flux) the state is not
    observable. Measured: at 100 rad/s the ECKF is within 0.013 rad/s and 0.012 Wb; held at
    -3.58 rad/s (DC) both filters settle on a wrong point, ~1.2 rad/s (a third of the speed)
    and ~0.056 Wb off. Asserted: a speed error above 10 % of the true speed and a flux error
    at least 2x the observable one, for both filters."""
    r = run_experiment(load_experiment("eckf_unobservable_dc"), tmp_path)
    w = r.metrics["estimation"]["windows"]
    obs, unobs = w["observable"], w["unobservable"]
    for name in ("eckf", "ekf5"):
        assert abs(obs[name]["speed_error"]["mean"]) < 0.01 * 100.0        # < 1 % at 100 rad/s
        assert abs(unobs[name]["speed_error"]["mean"]) > 0.1 * 3.58, name   # > 10 % at -3.58 rad/s
        assert abs(unobs[name]["flux_error"]["mean"]) > 2 * abs(obs[name]["flux_error"]["mean"]), name


@pytest.mark.slow
def test_table2_mean_errors_near_zero(tmp_path):
    """Table 2 at 150 rad/s and rated load, sensorless on the ECKF, without and with 0.03 A rms
    Hall noise: mean speed error within 0.05 % of the speed (the paper: 0 %), mean flux error
    within 2.5 % (measured -1.8 %: the Euler bias of the paper's discretized model, see
    test_eckf_and_ekf5_track_each_other_and_their_bias_is_euler); noise raises the std."""
    exp = load_experiment("eckf_table2_150")
    stats = {}
    for label, _, v in exp.variants()[:2]:
        d = v.to_dict()
        d["duration"] = 3.0
        d["metrics"]["windows"] = {"table2": [2.5, 3.0]}
        r = run_experiment(Experiment.from_dict(d), tmp_path / label.replace(" ", "_"))
        e = r.metrics["estimation"]["windows"]["table2"]["eckf"]
        assert abs(e["speed_error"]["mean_percent"]) < 0.05, label
        assert abs(e["flux_error"]["mean_percent"]) < 2.5, label
        stats[label] = e
    assert stats["noise 0.03 A"]["speed_error"]["std"] > 5 * stats["no noise"]["speed_error"]["std"]
    assert stats["noise 0.03 A"]["flux_error"]["std"] > 5 * stats["no noise"]["flux_error"]["std"]


def test_hermitian_form_is_the_dense_form_to_rounding():
    """The default (unrolled, upper triangle of P) and the paper's dense formulas, on the same
    data from x0 = 0 through convergence and a speed step: the same filter to rounding."""
    mp = get_motor("alonge2014")
    m = InductionMotor(mp, T_S, n_sub=4, w_m_fixed=50.0)
    h, d = ECKF(MODEL, T_S), ECKF(MODEL, T_S, form="dense")
    assert h.form == "hermitian" and d.form == "dense"
    ws, U = 2 * math.pi * 17.0, 120.0
    worst = 0.0
    for k in range(6000):
        t = k * T_S
        if k == 3000:
            m = InductionMotor(mp, T_S, n_sub=4, w_m_fixed=120.0)
            ws, U = 2 * math.pi * 40.0, 280.0
        u = U * cmath.exp(1j * ws * (t + T_S / 2))
        i = m.i_s
        for f in (h, d):
            f.step(i.real, i.imag, u.real, u.imag, 0.0, 0.0)
        m.step(u)
        scale_x = max(abs(v) for v in d.x)
        worst = max(worst, max(abs(a - b) for a, b in zip(h.x, d.x, strict=True)) / scale_x)
        Ph, Pd = np.array(h.P), np.array(d.P)
        assert np.allclose(Ph, Ph.conj().T)                  # Hermitian by construction
        assert np.max(np.abs(Ph - Pd)) <= 1e-9 * np.max(np.abs(Pd)), k
    assert worst < 1e-9
    assert abs(h.w_m_hat - d.w_m_hat) < 1e-8 * abs(d.w_m_hat)
    assert h.max_imag_P == pytest.approx(d.max_imag_P, rel=1e-6, abs=1e-12)
    with pytest.raises(ValueError, match="form"):
        ECKF(MODEL, T_S, form="sparse")
