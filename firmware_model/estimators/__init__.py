"""Estimators, chosen by name: the built-in ones and plug-ins (:mod:`~firmware_model.estimators.registry`).

``make_estimator(name, model, T_s, **options)`` builds the estimator a name selects: a
built-in (``ESTIMATORS``: the ECKF, the 5th-order EKF, the high-gain observer, the adaptive
observer, the current model), an installed plug-in of the entry-point group ``hil.estimators``,
or ``"package.module:Factory"``. Plug-ins are wrapped in
:class:`~firmware_model.estimators.plugin.PluginEstimator`; any of them can be the target's
feedback source. docs/plugins.md has the protocol and an example package.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

from firmware_model.estimators.base import Estimator, EstimatorFactory
from firmware_model.estimators.plugin import PluginEstimator
from firmware_model.estimators.registry import BUILT_IN, GROUP, EstimatorLoadError, available, resolve, source_of
from firmware_model.machine_model import MotorModel

ESTIMATORS: dict[str, EstimatorFactory] = BUILT_IN      # the built-in ones (plug-ins: available())


def make_estimator(name: str, model: MotorModel, T_s: float, **options: Any) -> Estimator:
    """The estimator ``name`` selects, built with its options (ValueError naming it if it
    cannot be loaded or built)."""
    factory, src = resolve(name)
    if src.kind != "built-in":
        return PluginEstimator(name, factory, model, T_s, options, str(src))
    try:
        return factory(model, T_s, **options)
    except TypeError as exc:   # unknown or mistyped option
        raise ValueError(f"estimator {name!r}: {exc}") from None
    except ValueError as exc:  # a bad value: say which estimator unless the message does
        msg = str(exc)
        raise ValueError(msg if msg.startswith(f"{name}:") else f"estimator {name!r}: {msg}") from None


#: The motor-model parameters the option ``detune`` may scale.
DETUNABLE = ("R_s", "R_R", "L_M", "L_sigma")


def build_estimator(name: str, model: MotorModel, T_s: float, options: Mapping[str, Any]) -> Estimator:
    """The estimator ``name`` with its options as the target builds it: the option ``detune`` =
    {R_s: f, ...} gives it its own model, ``model``'s parameters times the factors (a detuned
    estimator beside a controller that keeps the nominal model); the others go to its factory.
    ValueError naming the estimator for a bad option."""
    opts = dict(options)
    if "name" in opts:
        raise ValueError(f"estimator {name!r}: 'name' is not an option: an estimator is named by "
                         f"[target] estimators")
    detune = opts.pop("detune", {})
    if not isinstance(detune, dict) or set(detune) - set(DETUNABLE) or not all(
            isinstance(f, (int, float)) and not isinstance(f, bool) and f > 0 for f in detune.values()):
        raise ValueError(f"estimator {name!r}: detune must map some of {', '.join(DETUNABLE)} "
                         f"to positive factors, got {detune!r}")
    own = replace(model, **{k: getattr(model, k) * f for k, f in detune.items()})
    return make_estimator(name, own, T_s, **opts)


__all__ = ["DETUNABLE", "ESTIMATORS", "GROUP", "Estimator", "EstimatorFactory", "EstimatorLoadError", "PluginEstimator",
           "available", "build_estimator", "make_estimator", "resolve", "source_of"]
