"""The estimators' kernels: the scalar kernel against the reference forms, and the optional
compiled (numba) kernel against the scalar one (skipped where numba is not installed)."""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest

import fastpath
from firmware_model.estimators import kernels
from firmware_model.estimators.adaptive import AdaptiveObserver
from firmware_model.estimators.eckf import ECKF
from firmware_model.estimators.hgo import HighGainObserver
from hil import Experiment, load_experiment
from hil.running.build import firmware_model_of
from hil.running.inprocess import run_experiment
from host.motor import InductionMotor
from host.motor_params import get_motor

HGO_MODEL = firmware_model_of(get_motor("wang2016"), {})
ECKF_MODEL = firmware_model_of(get_motor("alonge2014"), {})
needs_numba = pytest.mark.skipif(not fastpath.numba_available(), reason="numba not installed (the fast extra)")


def _random_states(n: int, seed: int = 7) -> list[list[float]]:
    rng = np.random.default_rng(seed)
    fixed = [[1.2, -0.4, 0.55, 0.2, 38.0], [2.0, 0.0, 0.0, 0.0, 0.0], [-1.5, 0.8, 0.4, -0.45, 5.0]]
    return fixed + [list(rng.normal(0, [2, 2, 0.6, 0.6, 80])) for _ in range(n)]


@pytest.mark.parametrize("rho, n_sub", [(1e-6, 1), (1e-3, 1), (1e-3, 3), (1e-1, 2)])
def test_hgo_kernel_is_the_numpy_reference(rho, n_sub):
    """hgo_step (scalar, unrolled Cholesky) against step_reference (numpy normal equations)
    from random states and inputs, the singular point among them: equal to rounding relative
    to the step (the normal equations' condition number is about 1/rho^2)."""
    h = HighGainObserver(HGO_MODEL, 2.5e-4, regularization=rho, n_sub=n_sub, kernel="python")
    rng = np.random.default_rng(3)
    for z in _random_states(200):
        i_a, i_b, u_a, u_b = rng.normal(0, [2, 2, 200, 200])
        ref = list(z)
        h.step_reference(ref, i_a, i_b, u_a, u_b)
        got = kernels.hgo_step(*z, i_a, i_b, u_a, u_b, h._prm, n_sub)
        step = np.abs(np.array(ref) - np.array(z)).max()
        tol = max(1e-10, 1e-11 / rho ** 2) * step + 1e-12 * np.abs(ref).max()
        assert np.allclose(got, ref, rtol=0, atol=tol), z
    # a non-finite state gets no correction (the drift alone), as the reference does
    got = kernels.hgo_step(1.0, 0.0, math.nan, 0.0, 0.0, 0.5, 0.0, 10.0, 0.0, h._prm, 1)
    assert math.isnan(got[2])


def test_kernel_choice_is_checked(monkeypatch):
    with pytest.raises(ValueError, match="kernel must be one of"):
        HighGainObserver(HGO_MODEL, 2.5e-4, kernel="gpu")
    monkeypatch.setattr(fastpath, "numba_available", lambda: False)
    with pytest.raises(ValueError, match="needs numba"):
        ECKF(ECKF_MODEL, 1e-4, kernel="numba")
    assert ECKF(ECKF_MODEL, 1e-4).kernel == "python"           # auto without numba
    monkeypatch.setattr(fastpath, "numba_available", lambda: True)
    monkeypatch.setenv("HIL_KERNELS", "python")
    assert fastpath.resolve("auto") == "python"                  # the environment forces it
    assert ECKF(ECKF_MODEL, 1e-4, form="dense").kernel == "python"


@needs_numba
def test_compiled_kernels_are_the_scalar_kernels():
    """The same source compiled by numba (no fastmath) against CPython: over an ECKF and an HGO
    trajectory the states agree to a few ulps (LLVM may reorder nothing here; any difference is
    rounding)."""
    mp = get_motor("alonge2014")
    m = InductionMotor(mp, 1e-4, n_sub=4, w_m_fixed=80.0)
    py, nb = ECKF(ECKF_MODEL, 1e-4, kernel="python"), ECKF(ECKF_MODEL, 1e-4, kernel="numba")
    assert (py.kernel, nb.kernel) == ("python", "numba")
    for k in range(3000):
        u = 250.0 * cmath.exp(1j * 2 * math.pi * 30.0 * k * 1e-4)
        i = m.i_s
        for f in (py, nb):
            f.step(i.real, i.imag, u.real, u.imag, 0.0, 0.0)
        m.step(u)
    assert np.allclose(py.x, nb.x, rtol=1e-12, atol=0) and np.allclose(py.P, nb.P, rtol=1e-12, atol=1e-15)
    assert py.max_imag_P == pytest.approx(nb.max_imag_P, rel=1e-12)
    hp = HighGainObserver(HGO_MODEL, 2.5e-4, kernel="python")
    hn = HighGainObserver(HGO_MODEL, 2.5e-4, kernel="numba")
    ap = AdaptiveObserver(HGO_MODEL, 2.5e-4, kernel="python")
    an = AdaptiveObserver(HGO_MODEL, 2.5e-4, kernel="numba")
    for k in range(4000):
        t = k * 2.5e-4
        args = (math.cos(60 * t), math.sin(60 * t), 150 * math.cos(62 * t), 150 * math.sin(62 * t), 0.0, 0.0)
        for f in (hp, hn, ap, an):
            f.step(*args)
    assert np.allclose(hp.z, hn.z, rtol=1e-9, atol=1e-12)
    assert (ap.i, ap.psi, ap.w, ap.I) == pytest.approx((an.i, an.psi, an.w, an.I), rel=1e-12)


@needs_numba
@pytest.mark.parametrize("preset, signals", [
    ("hgo_fig3_4", ("Tel_SpeedEst", "Tel_SpeedEst2", "Tru_Speed", "Pwm_DutyA")),
    ("eckf_exp_fig7", ("Tel_SpeedEst", "Tel_FluxEst", "Tru_Speed", "Pwm_DutyA"))])
@pytest.mark.slow
@pytest.mark.interpreter
def test_a_rig_run_is_the_same_with_either_kernel(tmp_path, monkeypatch, preset, signals):
    """Both benches in closed loop (the ECKF one sensorless on the ECKF) with every kernel
    compiled and with every kernel in Python: the same drive. The kernels agree to rounding
    (LLVM's complex division and abs are not CPython's to the last bit); the sensorless loop
    near zero speed carries those bits into the plant, measured 0.3 % of the signal's range
    after 0.8 s (the encoder loop of the HGO bench: within the telemetry's LSB)."""
    exp = load_experiment(preset).truncated(0.8)
    monkeypatch.setenv("HIL_KERNELS", "python")
    a = run_experiment(exp, tmp_path / "py").signals
    monkeypatch.setenv("HIL_KERNELS", "auto")
    b = run_experiment(exp, tmp_path / "nb").signals
    for name in signals:
        scale = float(np.nanmax(np.abs(a[name])))
        assert np.allclose(a[name], b[name], rtol=0, atol=1e-3 + 0.01 * scale, equal_nan=True), name


@needs_numba
def test_compiled_motor_is_the_python_motor():
    """The plant's RK4 with stick-slip: a start, a brake load that stops the shaft, stiction,
    and a break-away, on both kernels: the same trajectory to rounding."""
    mp = get_motor("alonge2014")
    py = InductionMotor(mp, 1e-4, n_sub=2, kernel="python")
    nb = InductionMotor(mp, 1e-4, n_sub=2, kernel="numba")
    assert (py.kernel, nb.kernel) == ("python", "numba")
    stuck = 0
    for k in range(20000):
        t = k * 1e-4
        amp = 300.0 if t < 0.6 or t > 1.2 else 20.0
        u = amp * cmath.exp(1j * 2 * math.pi * 25.0 * t)
        T_c = 2.0 if t > 0.5 else 0.0
        for m in (py, nb):
            m.step(u, 0.0, T_c)
        stuck += py.w_m == 0.0
        assert (py.i_s, py.psi_R, py.w_m, py.theta_m) == pytest.approx(
            (nb.i_s, nb.psi_R, nb.w_m, nb.theta_m), rel=1e-9, abs=1e-12), k
    assert stuck > 100          # the shaft did stop and stick on the way


@needs_numba
def test_compiled_foc_is_the_python_foc():
    """The controller on random measurements (saturating and not, both orientations, the speed
    loop on and off): outputs and PI states the same on both kernels."""
    from firmware_model.foc import FieldOrientedController, FocConfig
    py = FieldOrientedController(ECKF_MODEL, 1e-4, FocConfig(), kernel="python")
    nb = FieldOrientedController(ECKF_MODEL, 1e-4, FocConfig(), kernel="numba")
    rng = np.random.default_rng(11)
    for k in range(3000):
        i_a, i_b, p_a, p_b = rng.normal(0, [3, 3, 0.6, 0.6])
        w, w_ref = rng.normal(0, 80, 2)
        orient = None if k % 3 else (math.cos(k * 0.01), math.sin(k * 0.01))
        args = (i_a, i_b, p_a, p_b, w, w_ref, 1.0, 560.0 + 50 * rng.normal(), k % 7 != 0, orient)
        assert py.step(*args) == pytest.approx(nb.step(*args), rel=1e-12, abs=1e-12), k
        for a, b in zip((py.pi_d, py.pi_q, py.pi_psi, py.pi_w), (nb.pi_d, nb.pi_q, nb.pi_psi, nb.pi_w),
                        strict=True):
            assert (a.I, a.u_min, a.u_max) == pytest.approx((b.I, b.u_min, b.u_max), rel=1e-12, abs=1e-12)


def test_a_bad_kernel_option_in_an_experiment_names_the_estimator(tmp_path):
    from hil.errors import HilError
    d = load_experiment("eckf_sensored_step").to_dict()
    d["target"]["estimators"] = ["eckf"]
    d["target"]["estimator_options"] = {"eckf": {"kernel": "gpu"}}
    with pytest.raises(HilError, match=r"\[target.estimator_options\] eckf: kernel must be one of auto, python, numba"):
        run_experiment(Experiment.from_dict(d, "x.toml").truncated(0.01), tmp_path)


@needs_numba
@pytest.mark.parametrize("model", ["averaged", "switching"])
def test_power_stage_kernel_compiled_is_the_python_one(model):
    """The bench's power-stage kernel (dead time, drops, clamping, DC link, saturation) compiled
    and in Python: the same trajectory to rounding over 300 samples of a start-up."""
    from host.power_stage import DcLinkSpec, InverterSpec, PowerStage, SaturationSpec
    mp = get_motor("alonge2014")
    out = []
    for kern in ("python", "numba"):
        m = InductionMotor(mp, 1e-4, kernel=kern)
        ps = PowerStage(m, 1e-4, 620.0, 1.0, InverterSpec(model=model, dead_time=2e-6, v_on=1.5,
                                                          v_on_diode=1.2, r_on=0.05, min_pulse=1e-6),
                        DcLinkSpec(1e-3, 0.5), SaturationSpec(enabled=True), kernel=kern)
        assert ps.kernel == kern
        traj = []
        for k in range(300):
            th = 2 * math.pi * 20 * k * 1e-4
            ps.step(*[0.5 + 0.2 * math.cos(th - x * 2 * math.pi / 3) for x in range(3)], 1, 0.5, 0.02)
            traj.append((m.i_s, m.psi_R, m.w_m, ps.v, ps.stk))
        out.append(traj)
    for a, b in zip(*out, strict=True):
        assert a[4] == b[4]
        assert abs(a[0] - b[0]) < 1e-9 and abs(a[1] - b[1]) < 1e-9 and abs(a[2] - b[2]) < 1e-9
        assert abs(a[3] - b[3]) < 1e-9


@needs_numba
def test_compensation_kernel_compiled_is_the_python_one():
    from firmware_model.inverter_model import compensate_phases
    fast = fastpath.compiled(compensate_phases)
    rng = np.random.default_rng(5)
    for _ in range(500):
        d = list(rng.uniform(-0.1, 1.1, 3))
        i = list(rng.normal(0, 0.3, 3))
        args = (*d, *i, float(rng.uniform(50, 700)), 0.02, 1.3, 1.1, 0.04, 0.1)
        assert fast(*args) == pytest.approx(compensate_phases(*args), abs=1e-12)


def _unpacked_names(fn) -> list[str]:
    """The names a kernel unpacks its ``prm`` tuple into (its first ``... = prm``)."""
    import ast
    import inspect
    import textwrap
    tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
    for node in ast.walk(tree):
        if (isinstance(node, ast.Assign) and isinstance(node.value, ast.Name) and node.value.id == "prm"
                and isinstance(node.targets[0], ast.Tuple)):
            return [t.id for t in node.targets[0].elts]
    raise AssertionError(f"{fn.__name__} does not unpack prm")


def test_kernels_unpack_their_records_by_name():
    """The kernels take their parameter records as plain tuples (a NamedTuple argument costs
    numba's dispatch microseconds a call) and unpack them with the records' field names, in
    the records' order; the power stage's parameter array holds the motor's coefficients in
    that order too."""
    from firmware_model.foc_kernel import FocParams, foc_step
    from host import drive_kernel, motor_kernel
    from host.motor_kernel import MotorCoefficients
    for fn, record in ((kernels.eckf_step, kernels.EckfParams), (kernels.hgo_step, kernels.HgoParams),
                       (kernels.adaptive_step, kernels.AdaptiveParams), (foc_step, FocParams),
                       (motor_kernel.rk4, MotorCoefficients), (drive_kernel._rhs, MotorCoefficients)):
        assert _unpacked_names(fn) == list(record._fields), fn.__name__
    slots = [getattr(drive_kernel, "PAR_" + f.upper()) for f in MotorCoefficients._fields]
    assert slots == list(range(len(slots)))
    assert drive_kernel.PAR_CT == len(slots)


def test_records_are_built_from_the_model():
    """Each kernel's record is the estimator's or controller's parameters, by name."""
    from firmware_model.foc import FieldOrientedController, FocConfig
    e = ECKF(ECKF_MODEL, 1e-4, Q=(1.0, 2e-3, 30.0), R=2.0)
    assert e._prm == tuple(e.params) and e.params.a11t == 1.0 - ECKF_MODEL.a11 * 1e-4
    assert (e.params.R, e.params.Q1, e.params.Q2, e.params.Q3, e.params.p) == (2.0, 1.0, 2e-3, 30.0, 2.0)
    h = HighGainObserver(HGO_MODEL, 2.5e-4, theta=10.0, n_sub=2)
    assert h._prm == tuple(h.params) and (h.params.alpha, h.params.beta, h.params.gamma) == (h.alpha, h.beta, h.gamma)
    assert (h.params.g1_3, h.params.g2_2, h.params.h) == (1000.0, 100.0, 1.25e-4)
    a = AdaptiveObserver(HGO_MODEL, 2.5e-4, k=1.5)
    assert a._prm == tuple(a.params) and a.params.k_minus_1 == 0.5 and a.params.c0 == a.c0
    f = FieldOrientedController(ECKF_MODEL, 1e-4, FocConfig(i_max=5.0))
    assert f._prm == tuple(f.params) and (f.params.kp_d, f.params.kt_psi) == (f.pi_d.k_p, f.pi_psi.k_t)
    assert (f.params.i_d_ref_min, f.params.i_d_ref_max, f.params.k_T) == (-5.0, 5.0, 3.0)
    m = InductionMotor(get_motor("alonge2014"), 1e-4)
    assert m._prm == tuple(m.coefficients) and m.coefficients.a11 == get_motor("alonge2014").a11


@needs_numba
def test_kernels_compile_in_memory_where_numba_cannot_cache(monkeypatch, capsys):
    """A read-only install with no writable home: numba refuses cache=True; the kernel is compiled
    without a disk cache, once said on stderr, and gives the same numbers."""
    import numba

    real = numba.njit

    def njit(*a, **k):
        if k.get("cache"):
            def refuse(fn):
                raise RuntimeError(f"cannot cache function {fn.__name__!r}: no locator available for file 'x.py'")
            return refuse
        return real(*a, **k)

    def add(x: float, y: float) -> float:
        return x + 2.0 * y

    monkeypatch.setattr(numba, "njit", njit)
    monkeypatch.setattr(fastpath, "_uncached", [])
    try:
        f = fastpath.compiled(add)
        assert f(1.0, 2.0) == 5.0 and f is fastpath.compiled(add)
    finally:
        fastpath._compiled.pop(add, None)
    err = capsys.readouterr().err
    assert "numba cannot cache its compiled kernels here" in err and "NUMBA_CACHE_DIR" in err
