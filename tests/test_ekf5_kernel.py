"""The EKF5's kernel (issue 19): the scalar kernel, run by CPython on lists, against the paper's
form of the filter, and the compiled kernel against both (skipped where numba is missing)."""

from __future__ import annotations

import numpy as np
import pytest

import fastpath
from firmware_model.estimators.ekf5 import EKF5
from firmware_model.estimators.kernels import ekf5_step
from hil.running.build import firmware_model_of
from host.motor_params import get_motor

MODEL = firmware_model_of(get_motor("alonge2014"), {})
T_S = 1e-4
needs_numba = pytest.mark.skipif(not fastpath.numba_available(), reason="numba not installed (the fast extra)")


def _inputs(n: int, seed: int = 5) -> np.ndarray:
    """(i_alpha, i_beta, u_alpha, u_beta) of a 50 Hz drive with noise: the filter's real work."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * T_S
    i = 3.0 * np.exp(2j * np.pi * 50 * t) + 0.05 * (rng.standard_normal(n) + 1j * rng.standard_normal(n))
    u = 250.0 * np.exp(2j * np.pi * 50 * t + 0.3j)
    return np.column_stack([i.real, i.imag, u.real, u.imag])


def _outputs(f: EKF5, inputs: np.ndarray) -> np.ndarray:
    out = []
    for ia, ib, ua, ub in inputs:
        f.step(float(ia), float(ib), float(ua), float(ub), 0.0, 0.0)
        out.append((f.w_m_hat, f.psi_alpha, f.psi_beta, f.innovation))
    return np.array(out)


def test_the_scalar_kernel_is_the_papers_form_exactly():
    """Same operations in the same order: the kernel on flat lists gives the reference's bits."""
    ref = EKF5(MODEL, T_S, kernel="python")
    x, P = [0.0] * 5, [v for row in ref.P for v in row]
    for ia, ib, ua, ub in _inputs(3000):
        got = ekf5_step(x, P, float(ia), float(ib), float(ua), float(ub), ref._prm)
        ref.step(float(ia), float(ib), float(ua), float(ub), 0.0, 0.0)
        assert got == (ref.w_m_hat, ref.psi_alpha, ref.psi_beta, ref.innovation)
    assert x == ref.x and P == [v for row in ref.P for v in row]


@needs_numba
def test_the_compiled_ekf5_is_the_python_one():
    """Compiled (IEEE, no fastmath) against the paper's form over 3000 samples: equal to rounding
    (LLVM may contract a*b+c into one fused operation), and the same state at the end."""
    py, nb = EKF5(MODEL, T_S, kernel="python"), EKF5(MODEL, T_S, kernel="numba")
    assert nb.kernel == "numba" and py.kernel == "python"
    inputs = _inputs(3000)
    a, b = _outputs(py, inputs), _outputs(nb, inputs)
    scale = np.abs(a).max(axis=0)
    assert np.all(np.abs(a - b) <= 1e-9 * scale + 1e-12)
    (xp, Pp), (xn, Pn) = py.state(), nb.state()
    assert np.allclose(xn, xp, rtol=1e-9, atol=1e-12) and np.allclose(Pn, Pp, rtol=1e-9, atol=1e-15)
    # the filter converged to something: the speed estimate is finite and the flux near 50 Hz's
    assert np.isfinite(b).all() and abs(b[-1, 1] + 1j * b[-1, 2]) > 0.1


@needs_numba
def test_reset_and_new_parameters_reach_the_compiled_kernel():
    nb = EKF5(MODEL, T_S, kernel="numba")
    inputs = _inputs(500)
    first = _outputs(nb, inputs)
    nb.reset()
    assert np.array_equal(_outputs(nb, inputs), first)     # reset: the same run again
    nb.reset()
    nb.R = 10.0
    nb.set_model(nb.model)                                  # as an XCP write does
    assert not np.array_equal(_outputs(nb, inputs), first)
    py = EKF5(MODEL, T_S, R=10.0, kernel="python")
    assert np.allclose(_outputs(py, inputs), _outputs(EKF5(MODEL, T_S, R=10.0, kernel="numba"), inputs),
                       rtol=1e-9, atol=1e-12)
