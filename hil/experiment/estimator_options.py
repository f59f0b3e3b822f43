"""``[target.estimator_options]`` checked when the experiment is loaded, not when it runs.

An estimator's options are its factory's keyword arguments: only the factory knows them. So
each running estimator is built with its options, as the target builds it
(:func:`firmware_model.estimators.build_estimator`, on the firmware's model and the board's
sample time), and what it refuses (whatever it raises) is the experiment's error, naming the
estimator's option table. The sweep points validated at load
(:func:`hil.experiment.sweeps.validated_points`: every variant and grid point up to 2000, draw 0
of a Monte Carlo study) are checked too, so a grid value an estimator refuses stops the sweep
before its first run, not at its turn; a Monte Carlo draw it refuses fails its own row.

Built-in estimators are built with ``kernel = "python"`` unless the options name a kernel: the
options are the same either way, and the check then loads no compiled kernel (the first
ECKF's numba kernels take about 0.25 s). The builds are cached by their inputs in each process,
so a sweep whose variants share their options pays once.
"""

from __future__ import annotations

import functools
import inspect
import json
from typing import Any

from hil.errors import ExperimentError


def check_estimator_options(src: str, cfg: dict[str, Any]) -> None:
    """ExperimentError naming ``[target.estimator_options] NAME`` if a running estimator refuses
    its options (an unknown option, a value of the wrong type or range, a bad ``detune``)."""
    t = cfg["target"]
    model = json.dumps(t["model"], sort_keys=True)
    for name in t["estimators"]:
        opts = t["estimator_options"].get(name, {})
        try:
            key = json.dumps(opts, sort_keys=True)
        except (TypeError, ValueError):     # not JSON-able: not from TOML; build without the cache
            error = _refusal(name, opts, cfg["motor"], model, cfg["board"])
        else:
            error = _cached_refusal(name, key, cfg["motor"], model, cfg["board"])
        if error is not None:
            raise ExperimentError(f"{src}: [target.estimator_options] {name}: {error}")


@functools.lru_cache(maxsize=512)
def _cached_refusal(name: str, options: str, motor: str, model: str, board: str) -> str | None:
    return _refusal(name, json.loads(options), motor, model, board)


def _refusal(name: str, options: dict[str, Any], motor: str, model: str, board: str) -> str | None:
    """What building the estimator with ``options`` raised, or None if it built."""
    from firmware_model.boards import get_board
    from firmware_model.estimators import build_estimator, resolve
    from hil.running.build import firmware_model_of
    from host.motor_params import get_motor

    firmware = firmware_model_of(get_motor(motor), json.loads(model))
    factory, src = resolve(name)
    opts = dict(options)
    if src.kind == "built-in" and "kernel" not in opts and _takes(factory, "kernel"):
        opts["kernel"] = "python"
    try:
        build_estimator(name, firmware, get_board(board).T_s, opts)
    except ValueError as exc:
        return str(exc).removeprefix(f"estimator {name!r}: ").removeprefix(f"{name}: ")
    except Exception as exc:    # what else a factory raises for a value (OverflowError for inf, ...)
        return f"{type(exc).__name__}: {exc}"
    return None


def _takes(factory: Any, option: str) -> bool:
    try:
        return option in inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return False
