"""A plug-in estimator inside the board's task: the members it may lack, and a fence around it.

:class:`PluginEstimator` wraps the object a plug-in's factory returned. It gives the task the
whole :class:`~firmware_model.estimators.base.Estimator` interface whatever the plug-in
implements, and keeps a plug-in's failure inside the board:

- ``name`` is the name the experiment used (the key of its results); ``uses_speed_sensor``
  is the plug-in's, or False;
- ``reset()`` calls the plug-in's, or builds a fresh one from the factory;
- ``set_model(model)`` calls the plug-in's; without one, :attr:`takes_models` is False and the
  target refuses a run-time model change (``est.*`` parameters) rather than ignore it;
- ``step`` calls the plug-in's and copies its estimates as floats. An exception, or an
  estimate that is not a finite number, is counted (:attr:`errors`, the first one kept in
  :attr:`first_error` with its sample) and the estimates become NaN: the board's protection
  (:class:`~firmware_model.protection.Protection`) then trips the drive with
  ``ESTIMATOR_DIVERGED`` if it is the feedback source, and counts it otherwise. The run's
  results name the estimator and what it did; nothing escapes the task as a traceback.
"""

from __future__ import annotations

import math
from typing import Any

from firmware_model.machine_model import MotorModel

NAN = math.nan
REQUIRED = ("step", "w_m_hat", "psi_alpha", "psi_beta")


class PluginEstimator:
    """A plug-in estimator with the interface the task needs (see the module docstring)."""

    def __init__(self, name: str, factory: Any, model: MotorModel, T_s: float, options: dict[str, Any],
                 source: str) -> None:
        self.name, self.source = name, source
        self._factory, self._options, self.T_s = factory, options, T_s
        self.model = model
        self.inner = self._build(model)
        self.uses_speed_sensor = bool(getattr(self.inner, "uses_speed_sensor", False))
        self.takes_models = callable(getattr(self.inner, "set_model", None))
        self.errors = 0
        self.first_error: dict[str, Any] | None = None
        self.k = -1
        self.w_m_hat = self.psi_alpha = self.psi_beta = 0.0
        self.innovation = 0.0
        self._copy()

    def _build(self, model: MotorModel) -> Any:
        try:
            est = self._factory(model, self.T_s, **self._options)
        except TypeError as exc:     # unknown or mistyped option, or a wrong signature
            raise ValueError(f"estimator {self.name!r} ({self.source}): {exc}") from None
        except Exception as exc:     # whatever the plug-in raised while building
            raise ValueError(f"estimator {self.name!r} ({self.source}): its factory raised "
                             f"{type(exc).__name__}: {exc}") from None
        missing = [m for m in REQUIRED if not hasattr(est, m)]
        if missing or not callable(getattr(est, "step", None)):
            what = ", ".join(missing) if missing else "step (not callable)"
            raise ValueError(f"estimator {self.name!r} ({self.source}): the object its factory returned "
                             f"({type(est).__name__}) lacks {what}; see docs/plugins.md")
        return est

    def _copy(self) -> None:
        e = self.inner
        try:
            w, a, b = float(e.w_m_hat), float(e.psi_alpha), float(e.psi_beta)
            innov = float(getattr(e, "innovation", 0.0))
        except (TypeError, ValueError) as exc:
            self._failed(f"an estimate is not a number: {exc}")
            return
        if not (math.isfinite(w) and math.isfinite(a) and math.isfinite(b)):
            self._failed(f"non-finite estimate (w_m_hat={w}, psi_alpha={a}, psi_beta={b})")
            return
        self.w_m_hat, self.psi_alpha, self.psi_beta, self.innovation = w, a, b, innov

    def _failed(self, what: str) -> None:
        self.errors += 1
        if self.first_error is None:
            self.first_error = {"sample": self.k, "error": what}
        self.w_m_hat = self.psi_alpha = self.psi_beta = NAN
        self.innovation = 0.0

    def step(self, i_alpha: float, i_beta: float, u_alpha: float, u_beta: float,
             w_m_meas: float, theta_m_meas: float) -> None:
        self.k += 1
        try:
            self.inner.step(i_alpha, i_beta, u_alpha, u_beta, w_m_meas, theta_m_meas)
        except Exception as exc:     # the plug-in's bug stays in the board: counted, then NaN
            self._failed(f"step raised {type(exc).__name__}: {exc}")
            return
        self._copy()

    def reset(self) -> None:
        r = getattr(self.inner, "reset", None)
        if callable(r):
            r()
        else:
            self.inner = self._build(self.model)
        self._copy()

    def set_model(self, model: MotorModel) -> None:
        if not self.takes_models:
            raise ValueError(f"estimator {self.name!r} has no set_model")
        self.inner.set_model(model)
        self.model = model

    def report(self) -> dict[str, Any]:
        """Where it came from and how it behaved (for the run's results)."""
        return {"source": self.source, "errors": self.errors, "first_error": self.first_error}
