"""The rig: bus bring-up, nodes in lockstep, experiments, trace logging, metrics and CLI."""

from __future__ import annotations

import time

T_START = time.perf_counter()   # the rig's first import: where the start-up of a `hil` command begins

from hil.errors import ExperimentError, HilError  # noqa: E402
from hil.experiment import Experiment, ScheduleEntry  # noqa: E402

__all__ = ["Experiment", "ExperimentError", "HilError", "ScheduleEntry", "load_experiment",
           "run_experiment"]


def load_experiment(name_or_path: str) -> Experiment:
    """An experiment from a TOML file, or a shipped preset by name."""
    from hil.experiment.presets import resolve
    return Experiment.load(resolve(name_or_path))


def run_experiment(exp: Experiment | str, out_dir: str, **kw):
    """Run an experiment in one process (see :func:`hil.running.inprocess.run_experiment`)."""
    from hil.running.inprocess import run_experiment as _run
    if isinstance(exp, str):
        exp = load_experiment(exp)
    return _run(exp, out_dir, **kw)
