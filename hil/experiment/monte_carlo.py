"""Monte Carlo studies: ``[sweep] monte_carlo``, its checker and its reproducible draws.

``monte_carlo = { n = 200, seed = 1, vary = { "bench.as_built.R_s" = { normal = [1.0, 0.05] },
"sensors.current_noise" = { uniform = [0.0, 0.05] } } }`` runs ``n`` draws. Draw ``i`` takes its
values from its own generator, ``numpy.random.default_rng([seed, i])``, in the order the keys are
written, so a draw does not depend on ``n`` (raising ``n`` from 200 to 400 keeps the first 200)
nor on the order the draws run in. Each draw also gets its own noise seed (the experiment's
``seed`` key) from the same generator, unless ``vary_seed = false``.

Combined with ``variants`` or ``grid``, every variant runs the same ``n`` draws: common random
numbers, so two detunings are compared on the same plants and the same noise.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hil.experiment.schema import kind

#: distribution name -> (its parameters, a check of them)
DISTRIBUTIONS = {
    "normal": ("[mean, std]", lambda a, b: b >= 0),
    "uniform": ("[low, high]", lambda a, b: b >= a),
    "lognormal": ("[mean, sigma] of the logarithm", lambda a, b: b >= 0),
}
MAX_DRAWS = 1_000_000
DEFAULT_LOST_SPEED_ERROR = 10.0    # rad/s: an estimator whose speed error exceeds this has lost the loop


class MonteCarlo:
    """The checker of ``[sweep] monte_carlo``; the checked table has the keys n, seed, vary,
    vary_seed and lost_speed_error (rad/s of speed error past which a draw counts as lost)."""

    KEYS = frozenset({"n", "seed", "vary", "vary_seed", "lost_speed_error"})

    def check(self, v: Any) -> dict[str, Any]:
        if not isinstance(v, dict):
            raise ValueError(f"expected a table {{ n = ..., seed = ..., vary = {{ ... }} }}, got {kind(v)}")
        if not v:
            return {}
        unknown = set(v) - self.KEYS
        if unknown:
            raise ValueError(f"unknown key(s) {sorted(unknown)}; expected {sorted(self.KEYS)}")
        n = v.get("n")
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_DRAWS:
            raise ValueError(f"n: expected an integer of draws in [1, {MAX_DRAWS}], got {n!r}")
        seed = v.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
        vary_seed = v.get("vary_seed", True)
        if not isinstance(vary_seed, bool):
            raise ValueError(f"vary_seed: expected true or false, got {vary_seed!r}")
        lost = v.get("lost_speed_error", DEFAULT_LOST_SPEED_ERROR)
        if isinstance(lost, bool) or not isinstance(lost, (int, float)) or not lost > 0:
            raise ValueError(f"lost_speed_error: expected a positive speed error in rad/s, got {lost!r}")
        vary = v.get("vary", {})
        if not isinstance(vary, dict) or (not vary and not vary_seed):
            raise ValueError("vary: expected a table of dotted key = { normal = [mean, std] } (or uniform, "
                             "lognormal); it may be empty only when the draws vary the seed")
        return {"n": n, "seed": seed, "vary": {k: _dist(k, d) for k, d in _flatten_keys(vary).items()},
                "vary_seed": vary_seed, "lost_speed_error": float(lost)}


def _flatten_keys(vary: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """TOML's dotted keys arrive nested; a distribution is the table with one known name."""
    out: dict[str, Any] = {}
    for k, d in vary.items():
        if isinstance(d, dict) and len(d) == 1 and next(iter(d)) in DISTRIBUTIONS:
            out[prefix + k] = d
        elif isinstance(d, dict) and d and all(isinstance(x, dict) for x in d.values()):
            out.update(_flatten_keys(d, f"{prefix}{k}."))
        else:
            out[prefix + k] = d
    return out


def _dist(key: str, d: Any) -> dict[str, list[float]]:
    if not isinstance(d, dict) or len(d) != 1 or next(iter(d)) not in DISTRIBUTIONS:
        names = ", ".join(f"{n} = {p}" for n, (p, _) in DISTRIBUTIONS.items())
        raise ValueError(f"vary {key!r}: expected one of {{ {names} }}, got {d!r}")
    name, params = next(iter(d.items()))
    if (not isinstance(params, list) or len(params) != 2
            or not all(isinstance(p, (int, float)) and not isinstance(p, bool) and math.isfinite(p)
                       for p in params)):
        raise ValueError(f"vary {key!r}: {name} expects two finite numbers {DISTRIBUTIONS[name][0]}, got {params!r}")
    a, b = float(params[0]), float(params[1])
    if not DISTRIBUTIONS[name][1](a, b):
        raise ValueError(f"vary {key!r}: {name} {DISTRIBUTIONS[name][0]} = [{a}, {b}] is not a distribution")
    return {name: [a, b]}


def draw(mc: dict[str, Any], i: int) -> dict[str, Any]:
    """The settings of draw ``i`` (dotted key -> value), the noise seed under ``"seed"``."""
    rng = np.random.default_rng([mc["seed"], i])
    out: dict[str, Any] = {}
    if mc["vary_seed"]:
        out["seed"] = int(rng.integers(0, 2**31 - 1))
    for key, d in mc["vary"].items():
        name, (a, b) = next(iter(d.items()))
        if name == "normal":
            x = rng.normal(a, b)
        elif name == "uniform":
            x = rng.uniform(a, b)
        else:
            x = rng.lognormal(a, b)
        out[key] = float(x)
    return out
