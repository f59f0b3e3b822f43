"""The signal table's computed columns, as recipes: what each is computed from, and how.

The time and sample index, the true flux magnitude and the measured currents, torque and DC
link in SI units are not decoded from a frame: they are computed from other columns (or from
k alone). A signals file stores each as its recipe (a small JSON object) rather than as
float64 values that the file could not compress; :func:`compute` gives the values from the
recipe, by the same numpy operations for the run's own table and for a reader, so a column
read back equals the column written, bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

#: Calibration keys: the gain of each SI column measured through the firmware's calibration.
ADC_GAINS = {"Meas_Ia": "current_gain", "Meas_Ib": "current_gain", "Meas_Torque": "torque_gain",
             "Meas_Vdc": "vdc_gain"}


def recipes(T_s: float, derived: Mapping[str, tuple[str, ...]],
            calibration: Mapping[str, float] | None) -> dict[str, dict[str, Any]]:
    """The recipe of ``t``, ``k`` and each derived column (name -> its source columns)."""
    out: dict[str, dict[str, Any]] = {"t": {"fn": "time", "of": [], "T_s": T_s}, "k": {"fn": "index", "of": []}}
    for name, srcs in derived.items():
        if name == "Tru_FluxMag":
            out[name] = {"fn": "hypot", "of": list(srcs)}
        else:
            cal = calibration or {}
            out[name] = {"fn": "adc", "of": list(srcs), "adc_lsb": cal["adc_lsb"], "adc_mid": cal["adc_mid"],
                         "gain": cal[ADC_GAINS[name]]}
    return out


def compute(recipe: Mapping[str, Any], k0: int, k1: int, get: Callable[[str], np.ndarray]) -> np.ndarray:
    """Samples [k0, k1) of a computed column; ``get(name)`` gives the same samples of a source."""
    fn = recipe["fn"]
    if fn == "time":
        return np.arange(k0, k1, dtype=np.int64) * float(recipe["T_s"])
    if fn == "index":
        return np.arange(k0, k1, dtype=np.float64)
    if fn == "hypot":
        a, b = recipe["of"]
        return np.hypot(get(a), get(b))
    if fn == "adc":
        return (get(recipe["of"][0]) * float(recipe["adc_lsb"]) + float(recipe["adc_mid"])) / float(recipe["gain"])
    raise ValueError(f"unknown computed column {fn!r}")
