"""The declaration of the target's XCP memory: what ControlDesk or CANape can read and tune.

One list, :func:`target_memory`, builds the :class:`~firmware_model.xcp.memory.MemoryMap` of a
running :class:`~firmware_model.app.TargetApplication` (and its node's task timing); the A2L
file is generated from the same map. Measurements from ``MEAS_BASE`` on, calibration
parameters from ``CAL_BASE`` on, each aligned to its size, in the order declared (so an
experiment's estimators give the same addresses run after run). Reals are FLOAT32_IEEE, as on
a board that logs over CAN: a 4-byte parameter fits one DOWNLOAD of a classic CAN CTO (6 data
bytes), so a write is never torn across two commands.

Names are the papers' symbols where they have one (``w_m_hat``, ``psi_alpha``, ``theta``,
``rho``, ``Q``, ``R``; docs/notation.md), prefixed with the block that holds them: ``meas.``
the scaled measurements, ``pwm.`` the duties, ``ref.`` the references, ``foc.`` the
controller, ``prot.`` the protection, ``task.`` the task's timing and state, and the
estimator's name (``eckf.``, ``hgo.``, ``adaptive.``, ...).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from firmware_model.estimators.adaptive import AdaptiveObserver
from firmware_model.estimators.eckf import ECKF
from firmware_model.estimators.ekf5 import EKF5
from firmware_model.estimators.hgo import HighGainObserver
from firmware_model.estimators.kernels import hgo_gains
from firmware_model.pi import back_calculation_gain
from firmware_model.xcp.memory import DTYPES, MemoryMap, Variable

MEAS_BASE = 0x0001_0000
CAL_BASE = 0x0002_0000
F32 = "FLOAT32_IEEE"


class _Alloc:
    """Addresses in declaration order, each aligned to its size."""

    def __init__(self, base: int) -> None:
        self.a = base
        self.out: list[Variable] = []

    def add(self, name: str, get: Callable[[], float], unit: str = "", comment: str = "", dtype: str = F32,
            set: Callable[[float], bool] | None = None, lo: float = -math.inf, hi: float = math.inf,
            symbol: str = "") -> None:
        size = DTYPES[dtype][1]
        self.a = -(-self.a // size) * size
        self.out.append(Variable(name, self.a, dtype, unit, comment, get, set, lo, hi, symbol))
        self.a += size


def block(name: str) -> str:
    """An estimator's name as the block of its A2L names (a plug-in's may hold any character)."""
    return re.sub(r"[^A-Za-z0-9_]", "_", name) or "_"


def _attr(obj: Any, name: str) -> Callable[[], float]:
    return lambda: getattr(obj, name)


def target_memory(app: Any, node: Any = None) -> MemoryMap:
    """The map of ``app`` (a TargetApplication) and ``node`` (its TargetNode, for the task's
    timing; None: those read 0)."""
    m = _Alloc(MEAS_BASE)
    _measurements(m, app, node)
    c = _Alloc(CAL_BASE)
    _calibration(c, app)
    return MemoryMap(m.out + c.out)


def _measurements(m: _Alloc, app: Any, node: Any) -> None:
    foc = app.foc
    nd = node if node is not None else type("_None", (), {"turnaround_us": 0.0, "overruns": 0})()
    m.add("task.k", lambda: max(app.k, 0), "", "the sample the task last ran", "ULONG", symbol="k")
    m.add("task.turnaround", _attr(nd, "turnaround_us"), "us", "the task's turnaround, measurement in to duties out")
    m.add("task.overruns", _attr(nd, "overruns"), "", "turnarounds longer than the sample period", "ULONG")
    m.add("meas.i_alpha", _attr(app, "i_alpha"), "A", "stator current, alpha axis", symbol="i_alpha")
    m.add("meas.i_beta", _attr(app, "i_beta"), "A", "stator current, beta axis", symbol="i_beta")
    m.add("meas.u_dc", _attr(app, "u_dc"), "V", "DC-link voltage", symbol="u_dc")
    m.add("meas.T", _attr(app, "T_meas"), "N m", "shaft torque sensor", symbol="T_L")
    m.add("meas.w_m", _attr(app, "w_m_meas"), "rad/s", "speed from the encoder", symbol="omega_m")
    m.add("cmd.u_alpha", lambda: app.u_next.real, "V", "voltage command, alpha axis", symbol="u_alpha")
    m.add("cmd.u_beta", lambda: app.u_next.imag, "V", "voltage command, beta axis", symbol="u_beta")
    for ph in "abc":
        m.add(f"pwm.d_{ph}", _attr(app, f"d_{ph}"), "", f"duty of phase {ph}", symbol=f"d_{ph}")
    m.add("pwm.brake_cmd", _attr(app, "brake_cmd"), "", "powder brake command")
    m.add("ref.w_m", _attr(app, "w_m_ref"), "rad/s", "speed reference", symbol="omega_m*")
    m.add("ref.psi", _attr(app, "psi_ref"), "Wb", "rotor flux reference", symbol="psi_R*")
    for name, unit, what in (("i_d", "A", "d current"), ("i_q", "A", "q current"),
                             ("i_d_ref", "A", "d current reference"), ("i_q_ref", "A", "q current reference"),
                             ("T_e_ref", "N m", "torque reference"), ("theta", "rad", "field angle"),
                             ("omega_s", "rad/s", "field frequency")):
        m.add(f"foc.{name}", _attr(foc, name), unit, what, symbol=name)
    for pi, what in (("pi_d", "d current"), ("pi_q", "q current"), ("pi_psi", "flux"), ("pi_w", "speed")):
        m.add(f"foc.{pi}.I", _attr(getattr(foc, pi), "I"), "", f"{what} PI integrator")
    obs = app.flux_observer
    m.add("cm.psi_alpha", _attr(obs, "psi_alpha"), "Wb", "current-model flux, alpha axis")
    m.add("cm.psi_beta", _attr(obs, "psi_beta"), "Wb", "current-model flux, beta axis")
    for e in app.estimators:
        n = block(e.name)
        m.add(f"{n}.w_m_hat", _attr(e, "w_m_hat"), "rad/s", f"{e.name}: estimated speed", symbol="omega_m^")
        m.add(f"{n}.psi_alpha", _attr(e, "psi_alpha"), "Wb", f"{e.name}: rotor flux, alpha axis",
              symbol="psi_alpha^")
        m.add(f"{n}.psi_beta", _attr(e, "psi_beta"), "Wb", f"{e.name}: rotor flux, beta axis",
              symbol="psi_beta^")
        if hasattr(e, "innovation"):
            m.add(f"{n}.innovation", _attr(e, "innovation"), "A", f"{e.name}: output error")
    m.add("task.state", _attr(app, "state"), "", "target state (TGT_Status value table)", "UBYTE")
    m.add("task.fault", _attr(app, "fault"), "", "latched fault code (TGT_Status value table)", "UBYTE")
    m.add("pwm.enable", _attr(app, "enable"), "", "PWM enabled", "UBYTE")


def _calibration(c: _Alloc, app: Any) -> None:
    foc = app.foc
    pw = foc.pi_w

    def speed(kp: float | None = None, ki: float | None = None) -> bool:
        pw.set_gains(pw.k_p if kp is None else kp, pw.k_i if ki is None else ki)
        return True
    c.add("ctrl.speed_kp", _attr(pw, "k_p"), "N m s/rad", "speed PI: proportional gain",
          set=lambda v: speed(kp=v), lo=0.0, hi=1e6)
    c.add("ctrl.speed_ki", _attr(pw, "k_i"), "N m/rad", "speed PI: integral gain",
          set=lambda v: speed(ki=v), lo=0.0, hi=1e9)
    for loop, pi in (("d", foc.pi_d), ("q", foc.pi_q), ("psi", foc.pi_psi)):
        c.add(f"ctrl.kp_{loop}", lambda lp=loop: getattr(foc.params, f"kp_{lp}"), "",
              f"{loop} PI: proportional gain", set=lambda v, lp=loop, p=pi: _foc_gain(foc, p, lp, kp=v), lo=0.0, hi=1e6)
        c.add(f"ctrl.ki_{loop}", lambda lp=loop: getattr(foc.params, f"ki_{lp}"), "",
              f"{loop} PI: integral gain", set=lambda v, lp=loop, p=pi: _foc_gain(foc, p, lp, ki=v), lo=0.0, hi=1e9)
    guard = app.guard
    for name, unit, lo, hi, what in (("i_trip", "A", 1e-3, 1e4, "overcurrent trip (phase peak)"),
                                     ("w_trip", "rad/s", 1e-3, 1e5, "overspeed trip"),
                                     ("u_dc_min", "V", 0.0, 1e5, "DC-link undervoltage trip"),
                                     ("u_dc_max", "V", 0.0, math.inf, "DC-link overvoltage trip"),
                                     ("innovation_max", "A", 0.0, 1e4, "estimator divergence: output error")):
        c.add(f"prot.{name}", lambda n=name: getattr(guard.cfg, n), unit, what,
              set=lambda v, n=name: _protect(app, n, v), lo=lo, hi=hi)
    for e in app.estimators:
        _estimator_parameters(c, e)


def _foc_gain(foc: Any, pi: Any, loop: str, kp: float | None = None, ki: float | None = None) -> bool:
    """A current or flux PI gain: the compiled controller's parameter record and the PI object."""
    p = foc.params
    kp = getattr(p, f"kp_{loop}") if kp is None else kp
    ki = getattr(p, f"ki_{loop}") if ki is None else ki
    foc.params = p._replace(**{f"kp_{loop}": kp, f"ki_{loop}": ki, f"kt_{loop}": back_calculation_gain(kp, ki)})
    foc._prm = tuple(foc.params)
    pi.set_gains(kp, ki)
    return True


def _protect(app: Any, name: str, v: float) -> bool:
    app.guard.cfg = replace(app.guard.cfg, **{name: v})
    return True


def _estimator_parameters(c: _Alloc, e: Any) -> None:
    """The tuning of the built-in estimators (a plug-in has none the map knows)."""
    n = block(e.name)
    if isinstance(e, HighGainObserver):
        def theta(v: float) -> bool:
            e.theta, e.G = v, hgo_gains(v)
            e.set_model(e.model)
            return True

        def rho(v: float) -> bool:
            e.rho = v
            e.set_model(e.model)
            return True
        c.add(f"{n}.theta", _attr(e, "theta"), "1/s",
              "HGO: the high gain theta of the gains (15), G1 = (3 theta, 3 theta^2, theta^3), G2 = (2 theta, theta^2)",
              set=theta, lo=1e-3, hi=1e4, symbol="theta")
        c.add(f"{n}.rho", _attr(e, "rho"), "", "HGO: Tikhonov regularisation rho of the inverse Jacobian", set=rho,
              lo=0.0, hi=1.0, symbol="rho")
    elif isinstance(e, (ECKF, EKF5)):
        five = isinstance(e, EKF5)

        def q(j: int) -> Callable[[float], bool]:
            def set_q(v: float) -> bool:
                q3 = [e.Q[0], e.Q[2], e.Q[4]] if five else list(e.Q)
                q3[j] = v
                e.Q = (q3[0], q3[0], q3[1], q3[1], q3[2]) if five else tuple(q3)
                e.set_model(e.model)
                return True
            return set_q

        for j, (what, unit) in enumerate((("current", "A^2"), ("flux", "Wb^2"), ("speed", "(rad/s)^2"))):
            k = (0, 2, 4)[j] if five else j
            c.add(f"{n}.Q_{what}", lambda k=k: e.Q[k], unit, f"{n}: process noise covariance Q, {what} state",
                  set=q(j), lo=0.0, hi=1e9, symbol="Q")

        def r(v: float) -> bool:
            e.R = v
            e.set_model(e.model)
            return True
        c.add(f"{n}.R", _attr(e, "R"), "A^2", f"{n}: measurement noise covariance R", set=r, lo=1e-12, hi=1e9,
              symbol="R")
    elif isinstance(e, AdaptiveObserver):
        for attr, lo, hi, what in (("k", 1.0, 100.0, "observer gain factor k"),
                                   ("K_p", 0.0, 1e6, "speed adaptation: proportional gain"),
                                   ("K_i", 0.0, 1e9, "speed adaptation: integral gain")):
            def setter(v: float, a: str = attr) -> bool:
                setattr(e, a, v)
                e.set_model(e.model)
                return True
            c.add(f"{n}.{attr}", _attr(e, attr), "", f"adaptive observer: {what}", set=setter, lo=lo, hi=hi,
                  symbol=attr)
