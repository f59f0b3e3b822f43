"""Where an estimator comes from: the built-in ones, installed plug-ins, or ``module:Factory``.

An estimator name in an experiment (``[target] estimators``, ``feedback``) is one of:

- a built-in name (``eckf``, ``ekf5``, ``hgo``, ``adaptive``, ``current_model``);
- the name of an entry point in the group :data:`GROUP` (``hil.estimators``) of an installed
  distribution, e.g. ``mras = "hil_mras_example:MRAS"`` in its ``pyproject.toml``;
- ``"package.module:Factory"`` (``Factory`` may be dotted: ``module:Class.create``), imported
  from ``sys.path``.

A factory is called ``factory(model, T_s, **options)`` (:class:`EstimatorFactory`) and returns an
object with the members of :class:`~firmware_model.estimators.base.Estimator`; plug-ins need only
``step``, ``w_m_hat``, ``psi_alpha`` and ``psi_beta`` (:class:`~firmware_model.estimators.plugin.PluginEstimator`
supplies the rest). Any failure to find, import or build one raises :class:`EstimatorLoadError`,
a ``ValueError`` whose message names the estimator and what is wrong. Built-in names win over
entry points of the same name (a plug-in cannot shadow the papers' filters); such a clash is listed
by :func:`available`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from firmware_model.estimators.adaptive import AdaptiveObserver
from firmware_model.estimators.base import EstimatorFactory
from firmware_model.estimators.current_model import CurrentModelObserver
from firmware_model.estimators.eckf import ECKF
from firmware_model.estimators.ekf5 import EKF5
from firmware_model.estimators.hgo import HighGainObserver

GROUP = "hil.estimators"

BUILT_IN: dict[str, EstimatorFactory] = {
    "current_model": CurrentModelObserver,
    "eckf": ECKF,
    "ekf5": EKF5,
    "hgo": HighGainObserver,
    "adaptive": AdaptiveObserver,
}


class EstimatorLoadError(ValueError):
    """An estimator that cannot be found, imported or built (the message names it)."""


@dataclass(frozen=True)
class Source:
    """Where the estimator ``name`` comes from: ``kind`` built-in / entry point / module, and
    ``origin`` (the distribution and its version, or the ``module:attr`` it is loaded from)."""

    name: str
    kind: str
    origin: str

    def __str__(self) -> str:
        return self.kind if self.kind == "built-in" else f"{self.kind} {self.origin}"


def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name: ep for ep in metadata.entry_points(group=GROUP)}


def _dist(ep: metadata.EntryPoint) -> str:
    d = getattr(ep, "dist", None)
    return f"{d.name} {d.version}" if d is not None else "?"


def available() -> list[Source]:
    """Every estimator that a name can select, without importing the plug-ins: the built-in
    ones, then the installed entry points (a clash with a built-in name is listed as shadowed)."""
    out = [Source(n, "built-in", f"{f.__module__}:{f.__qualname__}") for n, f in sorted(BUILT_IN.items())]
    for name, ep in sorted(_entry_points().items()):
        kind = "entry point (shadowed by the built-in)" if name in BUILT_IN else "entry point"
        out.append(Source(name, kind, f"{ep.value} from {_dist(ep)}"))
    return out


def _import_spec(spec: str) -> Any:
    """``package.module:attr[.attr]`` imported; EstimatorLoadError naming what failed."""
    mod_name, _, attr = spec.partition(":")
    if not mod_name or not attr:
        raise EstimatorLoadError(f"estimator {spec!r}: expected 'package.module:Factory'")
    try:
        obj = importlib.import_module(mod_name)
    except Exception as exc:     # an import runs arbitrary code: any error is the plug-in's
        raise EstimatorLoadError(f"estimator {spec!r}: cannot import {mod_name!r}: "
                                 f"{type(exc).__name__}: {exc}") from None
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise EstimatorLoadError(f"estimator {spec!r}: module {mod_name!r} has no {attr!r}") from None
    return obj


def source_of(name: str) -> Source:
    """Where ``name`` would be loaded from (EstimatorLoadError if nowhere)."""
    if name in BUILT_IN:
        f = BUILT_IN[name]
        return Source(name, "built-in", f"{f.__module__}:{f.__qualname__}")
    ep = _entry_points().get(name)
    if ep is not None:
        return Source(name, "entry point", f"{ep.value} from {_dist(ep)}")
    if ":" in name:
        return Source(name, "module", name)
    known = ", ".join(s.name for s in available())
    raise EstimatorLoadError(f"unknown estimator {name!r}; known: {known} (or 'package.module:Factory', "
                             f"or an installed plug-in of the entry-point group {GROUP!r}: docs/plugins.md)")


def resolve(name: str) -> tuple[EstimatorFactory, Source]:
    """The factory that ``name`` selects and where it comes from (EstimatorLoadError naming
    it if it cannot be loaded or is not callable)."""
    src = source_of(name)
    if src.kind == "built-in":
        return BUILT_IN[name], src
    if src.kind == "entry point":
        ep = _entry_points()[name]
        try:
            factory = ep.load()
        except Exception as exc:    # a plug-in's import error, whatever its type
            raise EstimatorLoadError(f"estimator {name!r} (entry point {ep.value!r} of {_dist(ep)}): "
                                     f"cannot load: {type(exc).__name__}: {exc}") from None
    else:
        factory = _import_spec(name)
    if not callable(factory):
        raise EstimatorLoadError(f"estimator {name!r} ({src}): {type(factory).__name__} is not callable; "
                                 f"expected a factory (model, T_s, **options) -> estimator")
    return factory, src
