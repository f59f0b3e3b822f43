"""Experiments: a TOML format and a Python API, validated with clear errors.

An experiment names the board, the motor set, the estimators and the feedback source,
the noise and seed, the duration, and a time-tagged schedule of references, load steps
and parameter changes. Every key is checked: unknown keys, wrong types and out-of-range
values raise :class:`~hil.errors.ExperimentError` naming the file, the key and what was
expected. See ``docs/experiments.md`` for the format.

The format's keys are in :mod:`hil.experiment.keys`, checked by the schema library
:mod:`hil.experiment.schema`; profiles, the power stage's defaults, the schedule and
faults, and sweeps each have their own module.
"""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.errors import ExperimentError
from hil.experiment.bus import resolve_can
from hil.experiment.estimator_options import check_estimator_options
from hil.experiment.keys import SCHEMA
from hil.experiment.power_stage import resolve_power_stage, resolve_u_dc
from hil.experiment.profiles import with_profile
from hil.experiment.schedule import ScheduleEntry, validate_faults, validate_schedule
from hil.experiment.schema import validate
from hil.experiment.sweeps import count as sweep_count
from hil.experiment.sweeps import runs as sweep_runs
from hil.experiment.sweeps import set_dotted, validated_points

__all__ = ["Experiment", "ScheduleEntry"]


@dataclass
class Experiment:
    """A validated experiment. Build it with :meth:`load` (TOML) or :meth:`from_dict`."""

    config: dict[str, Any]
    schedule: list[ScheduleEntry]
    source: str = "<dict>"

    # convenient views
    @property
    def name(self) -> str:
        return self.config["name"]

    @property
    def board(self) -> str:
        return self.config["board"]

    @property
    def motor(self) -> str:
        return self.config["motor"]

    @property
    def duration(self) -> float:
        return self.config["duration"]

    @property
    def seed(self) -> int:
        return self.config["seed"]

    @property
    def windows(self) -> list[str]:
        """The names of the ``[metrics] windows``, in order."""
        return list(self.config["metrics"]["windows"])

    @property
    def paper(self) -> dict[str, Any]:
        """The ``[paper]`` figures the run is compared with."""
        return dict(self.config["paper"])

    @classmethod
    def load(cls, path: str | Path) -> Experiment:
        """The experiment of a TOML file."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ExperimentError(f"{path}: no such experiment file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ExperimentError(f"{path}: cannot read: {exc}") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ExperimentError(f"{path}: not valid TOML: {exc}") from None
        sweep = data.get("sweep")
        if isinstance(sweep, dict) and any(sweep.get(k) in ([], {}) for k in ("variants", "grid")):
            # written but empty (the resolved default is empty too, so only the file can tell):
            # a sweep that would quietly be one plain run
            empty = [k for k in ("variants", "grid") if sweep.get(k) in ([], {})]
            raise ExperimentError(f"{path}: [sweep] {', '.join(empty)}: empty; give at least one variant or grid "
                                  f"value, or leave the key out")
        return cls.from_dict(data, source=str(path))

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> Experiment:
        """The experiment of a table (as parsed from TOML): laid on its profile, validated,
        its defaults resolved; a sweep's variants are all validated too."""
        if not isinstance(data, dict):
            raise ExperimentError(f"{source}: an experiment must be a table, got {type(data).__name__}")
        data = with_profile(dict(data), source)
        sched_raw = data.pop("schedule", [])
        faults_raw = data.pop("faults", [])
        cfg = _resolved_config(data, faults_raw, source)
        schedule = validate_schedule(sched_raw, cfg, source)
        exp = cls(cfg, schedule, source)
        exp._check_names()
        if exp.is_sweep:        # validate the variants now, not mid-sweep (of a Monte Carlo study, draw 0)
            for label, st in validated_points(exp.config["sweep"]):
                exp.variant(label, st)
        return exp

    def _check_names(self) -> None:
        """The checks across keys: known motor set and estimators, a running feedback source,
        metric windows within the experiment, options for running estimators only."""
        from firmware_model.estimators import EstimatorLoadError, resolve
        from host.motor_params import MOTOR_SETS

        src, cfg = self.source, self.config
        if cfg["motor"] not in MOTOR_SETS:
            raise ExperimentError(f"{src}: motor: unknown motor set {cfg['motor']!r} "
                                  f"(expected one of: {', '.join(MOTOR_SETS)})")
        t = cfg["target"]
        for name in t["estimators"]:
            try:
                resolve(name)       # a plug-in is imported here: its errors before any run starts
            except EstimatorLoadError as exc:
                raise ExperimentError(f"{src}: [target] estimators: {exc}") from None
        if len(set(t["estimators"])) != len(t["estimators"]):
            raise ExperimentError(f"{src}: [target] estimators: an estimator is listed twice "
                                  f"({', '.join(t['estimators'])})")
        if t["feedback"] != "encoder" and t["feedback"] not in t["estimators"]:
            running = ", ".join(t["estimators"]) or "none"
            raise ExperimentError(f"{src}: [target] feedback: {t['feedback']!r} must be 'encoder' "
                                  f"or one of the running estimators (running: {running})")
        for name, (_t0, t1) in cfg["metrics"]["windows"].items():
            if t1 > cfg["duration"]:
                raise ExperimentError(f"{src}: [metrics] windows: {name!r} ends at {t1} s, after the "
                                      f"end of the experiment ({cfg['duration']} s)")
        for name, opts in t["estimator_options"].items():
            if name not in t["estimators"] or not isinstance(opts, dict):
                running = ", ".join(t["estimators"]) or "none"
                raise ExperimentError(f"{src}: [target.estimator_options] {name}: expected a table "
                                      f"of options for one of the running estimators (running: {running})")
        check_estimator_options(src, cfg)

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration (defaults filled in), as recorded in run.json."""
        d = copy.deepcopy(self.config)
        if not d["faults"]:
            d.pop("faults")
        d["schedule"] = [{k: v for k, v in e.__dict__.items()
                          if v not in (None, {}, "") and not (k == "ramp" and v == 0.0)}
                         for e in self.schedule]
        return d

    @property
    def is_sweep(self) -> bool:
        sw = self.config["sweep"]
        return bool(sw["variants"] or sw["grid"] or sw["monte_carlo"])

    @property
    def n_variants(self) -> int:
        """How many runs the sweep has (0 if not a sweep)."""
        return sweep_count(self.config["sweep"]) if self.is_sweep else 0

    def variants(self) -> list[tuple[str, dict[str, Any], Experiment]]:
        """(label, settings, experiment) of each run of a sweep; [] if not a sweep.

        Settings are dotted keys into the experiment (``"target.model.R_s"``,
        ``"sensors.current_noise"``, ``"schedule.3.speed"`` for the 4th entry); each
        variant is revalidated, and its errors name the variant.
        """
        return [(label, st, v) for label, st, _, v in self.iter_variants()]

    def iter_variants(self) -> Iterator[tuple[str, dict[str, Any], dict[str, Any], Experiment]]:
        """(label, settings, where, experiment) of each run, built one at a time; ``where`` gives
        the run's variant group and Monte Carlo draw (:func:`hil.experiment.sweeps.runs`)."""
        for label, st, where in sweep_runs(self.config["sweep"]):
            yield label, st, where, self.variant(label, st)

    def variant(self, label: str, settings: dict[str, Any]) -> Experiment:
        """This experiment (not a sweep) with a run's settings, revalidated."""
        d = self.to_dict()
        d.pop("sweep")
        d["name"] = f"{self.name}[{label}]"
        for key, value in settings.items():
            try:
                set_dotted(d, key, value)
            except (KeyError, IndexError, TypeError, ValueError):
                raise ExperimentError(f"{self.source}: [sweep] {label!r}: {key!r} is not a key of "
                                      f"the experiment") from None
        try:
            return Experiment.from_dict(d, f"{self.source} [sweep] {label!r}")
        except ExperimentError as exc:
            raise ExperimentError(str(exc)) from None

    def truncated(self, duration: float) -> Experiment:
        """The same experiment cut at ``duration`` s: later schedule entries and metric windows
        are dropped (a shorter run of a preset)."""
        d = self.to_dict()
        d["duration"] = duration
        d["schedule"] = [e for e in d["schedule"] if e["t"] <= duration]
        if "faults" in d:
            d["faults"] = [f for f in d["faults"] if f["t"] <= duration]
        d["metrics"]["windows"] = {k: w for k, w in d["metrics"]["windows"].items() if w[1] <= duration}
        return Experiment.from_dict(d, self.source)

    def with_changes(self, **changes: Any) -> Experiment:
        """A copy with top-level keys replaced (e.g. ``seed=3``, ``duration=1.0``), revalidated."""
        d = self.to_dict()
        d.update(changes)
        return Experiment.from_dict(d, self.source)


def _resolved_config(data: dict[str, Any], faults_raw: Any, source: str) -> dict[str, Any]:
    """The top-level tables validated (the schedule and faults taken out of ``data``), the
    faults validated, and the defaults that depend on the board resolved."""
    cfg = validate(data, {**SCHEMA, "schedule": None, "faults": None}, "", source)
    cfg["faults"] = validate_faults(faults_raw, cfg, source)
    resolve_u_dc(cfg)
    resolve_power_stage(cfg, source)
    resolve_can(cfg)
    return cfg
