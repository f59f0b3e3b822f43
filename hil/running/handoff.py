"""What the node processes of ``hil rig`` hand to the supervisor: one typed definition.

Each node writes, in the run directory, ``node-ROLE.json`` (its statistics and exit code)
and, for the target and the manager, its arrays: ``node-target-turnaround.npy``,
``node-target-estimators.npz`` (per-estimator step times) and ``node-manager-tables.npz``
(the recorder's decoded frames). :func:`read_results` reads them back into
:class:`NodeResults`; a file that is missing or corrupt is listed in
:attr:`NodeResults.problems` (the supervisor makes the run say so), never silently replaced by
an empty default.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROLES = ("manager", "target", "bench")
#: The keys each node's statistics must have (a file without one is corrupt).
REQUIRED_KEYS = {"bench": ("exit", "samples_done", "rx"), "target": ("exit", "overruns", "slots", "rx"),
                 "manager": ("exit", "frame_ids")}
TURNAROUND = "node-target-turnaround.npy"
ESTIMATORS = "node-target-estimators.npz"
TABLES = "node-manager-tables.npz"


def stats_path(run_dir: Path, role: str) -> Path:
    return Path(run_dir) / f"node-{role}.json"


def write_stats(run_dir: Path, role: str, stats: dict[str, Any]) -> None:
    """A node's statistics (written last, after its arrays: its presence means the node finished)."""
    path = stats_path(run_dir, role)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(stats, indent=2, default=float) + "\n")
    tmp.replace(path)           # whole or absent: a reader never sees half a file


def write_target_arrays(run_dir: Path, turnarounds: np.ndarray, estimator_ns: dict[str, np.ndarray]) -> None:
    np.save(Path(run_dir) / TURNAROUND, turnarounds)
    np.savez(Path(run_dir) / ESTIMATORS, **estimator_ns)


def write_manager_tables(run_dir: Path, tables: dict[str, np.ndarray]) -> None:
    np.savez(Path(run_dir) / TABLES, **tables)


@dataclass
class NodeResults:
    """The three nodes' results as the supervisor reads them."""

    bench: dict[str, Any] = field(default_factory=dict)
    target: dict[str, Any] = field(default_factory=dict)
    manager: dict[str, Any] = field(default_factory=dict)
    turnarounds: np.ndarray = field(default_factory=lambda: np.empty(0))
    estimator_ns: dict[str, np.ndarray] = field(default_factory=dict)
    tables: dict[str, np.ndarray] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)   # what is missing or corrupt, one line each


# What numpy raises for a missing, cut or foreign .npy / .npz file.
_CORRUPT = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)


def _problem(path: Path, exc: BaseException) -> str:
    if isinstance(exc, FileNotFoundError):
        return f"{path.name} is missing"
    return f"{path.name} is corrupt ({type(exc).__name__}: {exc})"


def read_results(run_dir: Path) -> NodeResults:
    """Every node's result files; each one missing or corrupt is named in ``problems``."""
    run_dir = Path(run_dir)
    r = NodeResults()
    for role in ROLES:
        p = stats_path(run_dir, role)
        try:
            d = json.loads(p.read_text())
            if not isinstance(d, dict):
                raise ValueError("not a JSON object")
            lacks = [k for k in REQUIRED_KEYS[role] if k not in d]
            if lacks:
                raise ValueError(f"lacks {', '.join(lacks)}")
            setattr(r, role, d)
        except (OSError, ValueError) as exc:
            r.problems.append(_problem(p, exc))
    _read_arrays(run_dir, r)
    return r


def _read_arrays(run_dir: Path, r: NodeResults) -> None:
    p = run_dir / TURNAROUND
    try:
        r.turnarounds = np.load(p)
    except _CORRUPT as exc:
        r.problems.append(_problem(p, exc))
    for name, attr in ((ESTIMATORS, "estimator_ns"), (TABLES, "tables")):
        p = run_dir / name
        try:
            with np.load(p) as z:
                setattr(r, attr, {n: z[n] for n in z.files})
        except _CORRUPT as exc:
            r.problems.append(_problem(p, exc))
