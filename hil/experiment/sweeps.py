"""Sweeps: the [sweep] table's checkers (variants, grid) and its expansion into runs (with
the Monte Carlo draws of :mod:`hil.experiment.monte_carlo`).

A run's settings are dotted keys into the experiment (``"target.model.R_s"``,
``"schedule.3.speed"`` for the 4th entry), applied to the resolved experiment with
:func:`set_dotted` before it is revalidated.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from typing import Any

from hil.experiment import monte_carlo
from hil.experiment.schema import kind


class Variants:
    """[[sweep.variants]]: each { label = "...", set = { "dotted.key" = value, ... } }."""

    def check(self, v: Any) -> list[dict]:
        if not isinstance(v, list):
            raise ValueError(f"expected an array of tables, got {kind(v)}")
        out, labels = [], set()
        for n, var in enumerate(v, 1):
            if not isinstance(var, dict) or set(var) - {"label", "set"} or "label" not in var:
                raise ValueError(f"variant #{n}: expected a table with 'label' and 'set', got {var!r}")
            if not isinstance(var["label"], str) or not var["label"] or var["label"] in labels:
                raise ValueError(f"variant #{n}: label must be a distinct non-empty string")
            labels.add(var["label"])
            st = var.get("set", {})
            if not isinstance(st, dict):
                raise ValueError(f"variant {var['label']!r}: set must be a table of dotted keys")
            out.append({"label": var["label"], "set": flatten(st)})
        return out


class Grid:
    """[sweep] grid = { "dotted.key" = [v1, v2, ...] }: one run per value (product over keys)."""

    def check(self, v: Any) -> dict[str, list]:
        if not isinstance(v, dict):
            raise ValueError(f"expected a table of dotted key = [values], got {kind(v)}")
        flat = flatten(v)
        for k, vals in flat.items():
            if not isinstance(vals, list) or not vals:
                raise ValueError(f"grid {k!r}: expected a non-empty array of values, got {vals!r}")
        return flat


def flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1} (TOML dotted keys arrive nested)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def points(sweep: dict[str, Any]) -> Iterator[tuple[str, dict[str, Any]]]:
    """(label, settings) of the variants in order, then of the grid's product (labelled
    ``key=value, ...`` by the last part of each key), one at a time; of a Monte Carlo study
    without either, its one point ``("", {})``."""
    for v in sweep["variants"]:
        yield v["label"], v["set"]
    if sweep["grid"]:
        keys = list(sweep["grid"])
        for values in itertools.product(*(sweep["grid"][k] for k in keys)):
            yield _grid_point(dict(zip(keys, values, strict=True)))
    elif not sweep["variants"] and sweep.get("monte_carlo"):
        yield "", {}


def n_points(sweep: dict[str, Any]) -> int:
    """How many points :func:`points` yields."""
    n = len(sweep["variants"]) + (math.prod(len(v) for v in sweep["grid"].values()) if sweep["grid"] else 0)
    return n if n or not sweep.get("monte_carlo") else 1


def _grid_point(st: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    return ", ".join(f"{k.split('.')[-1]}={v}" for k, v in st.items()), st


VALIDATE_ALL = 2000
"""A sweep of up to this many points (variants and grid points; of a Monte Carlo study, each
point's first draw) has every one validated when it is loaded; a larger one (a grid of
10^4..10^6 points would take 5 s..8 min, at 0.5 ms a point, with nothing to show) has
:func:`checked_points` validated, and the rest as they run (a run that fails its validation is a
failed run of the sweep, its error in its row). A combination of values of several keys that
cannot run together is then found when it runs."""


def validated_points(sweep: dict[str, Any]) -> Iterator[tuple[str, dict[str, Any]]]:
    """The points validated when a sweep is loaded, each with its first Monte Carlo draw and
    labelled as its run (:func:`runs`): every point, or past :data:`VALIDATE_ALL` points the
    :func:`checked_points`."""
    mc = sweep.get("monte_carlo") or {}
    chosen = points(sweep) if n_points(sweep) <= VALIDATE_ALL else checked_points(sweep)
    if not mc:
        yield from chosen
        return
    draw0 = monte_carlo.draw(mc, 0)
    width = len(str(mc["n"] - 1))
    for label, st in chosen:
        yield (f"{label} #{0:0{width}d}" if label else f"#{0:0{width}d}"), {**draw0, **st}


def checked_points(sweep: dict[str, Any]) -> Iterator[tuple[str, dict[str, Any]]]:
    """The points a large sweep validates when it is loaded: every variant, every value of each
    grid key (the other keys at their first value), and the grid's last point; of a Monte Carlo
    study without either, its one point."""
    yield from ((v["label"], v["set"]) for v in sweep["variants"])
    grid = sweep["grid"]
    if grid:
        keys = list(grid)
        first = {k: grid[k][0] for k in keys}
        for k in keys:
            for value in grid[k]:
                yield _grid_point({**first, k: value})
        yield _grid_point({k: grid[k][-1] for k in keys})
    elif not sweep["variants"] and sweep.get("monte_carlo"):
        yield "", {}


def count(sweep: dict[str, Any]) -> int:
    """How many runs :func:`runs` yields."""
    mc = sweep.get("monte_carlo") or {}
    return n_points(sweep) * (mc["n"] if mc else 1)


def runs(sweep: dict[str, Any]) -> Iterator[tuple[str, dict[str, Any], dict[str, Any]]]:
    """(label, settings, where) of each run of a validated [sweep] table, one at a time (a
    study of thousands of runs is never held in memory). ``where`` is ``{"group": the variant's
    label or None, "draw": the Monte Carlo draw or None}``, and for a draw ``"point"``, the index
    of its variant. With ``monte_carlo`` each variant (or
    the experiment itself, without variants) runs its ``n`` draws, labelled ``LABEL #007``."""
    mc = sweep.get("monte_carlo") or {}
    for point, (label, st) in enumerate(points(sweep)):
        if not mc:
            yield label, st, {"group": None, "draw": None}
            continue
        width = len(str(mc["n"] - 1))
        for i in range(mc["n"]):
            drawn = monte_carlo.draw(mc, i)
            drawn.update(st)        # a variant's own settings win over the draw's
            yield (f"{label} #{i:0{width}d}" if label else f"#{i:0{width}d}", drawn,
                   {"group": label or None, "point": point, "draw": i})


def set_dotted(d: dict[str, Any], key: str, value: Any) -> None:
    """d["a"]["b"] = value for key "a.b"; integers index arrays ("schedule.2.speed").
    Unknown keys are created here and rejected by the revalidation that follows."""
    parts = key.split(".")
    node: Any = d
    for p in parts[:-1]:
        node = node[int(p)] if isinstance(node, list) else node.setdefault(p, {})
    if isinstance(node, list):
        node[int(parts[-1])] = value
    else:
        node[parts[-1]] = value
