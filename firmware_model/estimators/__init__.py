"""Estimator plug-ins, chosen by name.

``ESTIMATORS`` maps a name to a factory ``(model, T_s, **options) -> Estimator``. Later
estimators (the ECKF, the 5th-order EKF, the high-gain observer, the adaptive observer)
register here; any of them can be the target's feedback source.
"""

from __future__ import annotations

from typing import Any

from firmware_model.estimators.adaptive import AdaptiveObserver
from firmware_model.estimators.base import Estimator, EstimatorFactory
from firmware_model.estimators.current_model import CurrentModelObserver
from firmware_model.estimators.eckf import ECKF
from firmware_model.estimators.ekf5 import EKF5
from firmware_model.estimators.hgo import HighGainObserver
from firmware_model.machine_model import MotorModel

ESTIMATORS: dict[str, EstimatorFactory] = {
    "current_model": CurrentModelObserver,
    "eckf": ECKF,
    "ekf5": EKF5,
    "hgo": HighGainObserver,
    "adaptive": AdaptiveObserver,
}


def make_estimator(name: str, model: MotorModel, T_s: float, **options: Any) -> Estimator:
    try:
        factory = ESTIMATORS[name]
    except KeyError:
        raise KeyError(f"unknown estimator {name!r}; known: {', '.join(sorted(ESTIMATORS))}") from None
    try:
        return factory(model, T_s, **options)
    except TypeError as exc:   # unknown or mistyped option
        raise ValueError(f"estimator {name!r}: {exc}") from None
    except ValueError as exc:  # a bad value: say which estimator unless the message does
        msg = str(exc)
        raise ValueError(msg if msg.startswith(f"{name}:") else f"estimator {name!r}: {msg}") from None


__all__ = ["ESTIMATORS", "Estimator", "EstimatorFactory", "make_estimator"]
