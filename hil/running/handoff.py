"""What the node processes of ``hil rig`` hand to the supervisor: one typed definition.

Each node writes, in the run directory, ``node-ROLE.json`` (its statistics and exit code)
and, for the target and the manager, its arrays: ``node-target-turnaround.npy`` (the
turnarounds' :class:`~firmware_model.task_timing.TimingHistogram`, as its ``to_array``),
``node-target-estimators.npz`` (one such histogram per estimator: the step times in ns) and
``node-manager-tables/`` (the recorder's decoded rows: a
:class:`~hil.traces.columns.ColumnStore` with its manifest). :func:`read_results` reads them back into
:class:`NodeResults`; a file that is missing or corrupt is listed in
:attr:`NodeResults.problems` (the supervisor makes the run say so), never silently replaced by
an empty default.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from firmware_model.task_timing import TimingHistogram
from hil.traces.columns import ColumnStore

ROLES = ("manager", "target", "bench")
#: The keys each node's statistics must have (a file without one is corrupt).
REQUIRED_KEYS = {"bench": ("exit", "samples_done", "rx"), "target": ("exit", "overruns", "slots", "rx"),
                 "manager": ("exit", "frame_ids")}
TURNAROUND = "node-target-turnaround.npy"
ESTIMATORS = "node-target-estimators.npz"
TABLES_DIR = "node-manager-tables"      # the recorder's decoded rows (hil.traces.columns.ColumnStore.keep)


def stats_path(run_dir: Path, role: str) -> Path:
    return Path(run_dir) / f"node-{role}.json"


class SentCounts:
    """A node's frames sent per ID: the 11-bit IDs' counts (:attr:`slots`, int64) in
    ``node-ROLE.sent``, a file mapped in memory, so that they outlive a node killed outright; any
    other ID's in :attr:`wide` (in memory only)."""

    SLOTS = 2048

    def __init__(self, run_dir: Path, role: str) -> None:
        import mmap
        from collections import Counter
        with open(sent_path(run_dir, role), "w+b") as f:
            f.truncate(8 * self.SLOTS)
            self._map = mmap.mmap(f.fileno(), 8 * self.SLOTS)
        self.slots = memoryview(self._map).cast("q")
        self.wide: Counter = Counter()

    def as_dict(self) -> dict[str, int]:
        """Frame ID (decimal text) -> frames sent, IDs ascending."""
        out = {i: int(c) for i, c in enumerate(self.slots) if c}
        out.update((i, c) for i, c in self.wide.items() if c)
        return {str(i): out[i] for i in sorted(out)}


def sent_path(run_dir: Path, role: str) -> Path:
    return Path(run_dir) / f"node-{role}.sent"


def read_sent(run_dir: Path, role: str) -> dict[str, int] | None:
    """The 11-bit IDs' counts a node left in ``node-ROLE.sent`` (None: no such file, or not one
    of :class:`SentCounts`), as its statistics give ``frames_sent``."""
    try:
        raw = sent_path(run_dir, role).read_bytes()
    except OSError:
        return None
    if len(raw) != 8 * SentCounts.SLOTS:
        return None
    c = np.frombuffer(raw, dtype=np.int64)
    return {str(i): int(c[i]) for i in np.flatnonzero(c).tolist()}


def write_stats(run_dir: Path, role: str, stats: dict[str, Any]) -> None:
    """A node's statistics (written last, after its arrays: its presence means the node finished)."""
    path = stats_path(run_dir, role)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(stats, indent=2, default=float) + "\n")
    tmp.replace(path)           # whole or absent: a reader never sees half a file


def _histogram(x: TimingHistogram | np.ndarray) -> TimingHistogram:
    if isinstance(x, TimingHistogram):
        return x
    h = TimingHistogram()
    h.extend(x)
    return h


def write_target_arrays(run_dir: Path, turnarounds: TimingHistogram | np.ndarray,
                        estimator_ns: Mapping[str, TimingHistogram | np.ndarray]) -> None:
    """The target's timings, as histograms (a few KB whatever the run's length; raw samples
    are counted into one first)."""
    np.save(Path(run_dir) / TURNAROUND, _histogram(turnarounds).to_array())
    np.savez(Path(run_dir) / ESTIMATORS, **{n: _histogram(h).to_array() for n, h in estimator_ns.items()})


@dataclass
class NodeResults:
    """The three nodes' results as the supervisor reads them."""

    bench: dict[str, Any] = field(default_factory=dict)
    target: dict[str, Any] = field(default_factory=dict)
    manager: dict[str, Any] = field(default_factory=dict)
    turnarounds: TimingHistogram = field(default_factory=TimingHistogram)     # us
    estimator_ns: dict[str, TimingHistogram] = field(default_factory=dict)     # ns
    tables: dict[str, Any] = field(default_factory=dict)     # name -> ColumnTable (on disk)
    problems: list[str] = field(default_factory=list)   # what is missing or corrupt, one line each


# What numpy raises for a missing, cut or foreign .npy / .npz file.
_CORRUPT = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)


def _problem(path: Path, exc: BaseException) -> str:
    if isinstance(exc, FileNotFoundError):
        return f"{path.name} is missing"
    return f"{path.name} is corrupt ({type(exc).__name__}: {exc})"


def read_results(run_dir: Path, roles: tuple[str, ...] = ROLES) -> NodeResults:
    """The result files of the nodes ``roles`` (without "target": a target not the rig's, whose
    task times are not known); each one missing or corrupt is named in ``problems``."""
    run_dir = Path(run_dir)
    r = NodeResults()
    for role in roles:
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
    _read_arrays(run_dir, r, "target" in roles)
    return r


def _read_arrays(run_dir: Path, r: NodeResults, target: bool = True) -> None:
    if not target:
        return _read_tables(run_dir, r)
    p = run_dir / TURNAROUND
    try:
        r.turnarounds = TimingHistogram.from_array(np.load(p))     # ValueError: not a histogram
    except _CORRUPT as exc:
        r.problems.append(_problem(p, exc))
    p = run_dir / ESTIMATORS
    try:
        with np.load(p) as z:
            r.estimator_ns = {n: TimingHistogram.from_array(z[n]) for n in z.files}
    except _CORRUPT as exc:
        r.problems.append(_problem(p, exc))
    _read_tables(run_dir, r)


def _read_tables(run_dir: Path, r: NodeResults) -> None:
    p = run_dir / TABLES_DIR
    try:        # opened where the manager left them, removed with the tables once read
        r.tables = ColumnStore.open(p).tables
    except (OSError, ValueError, KeyError, TypeError) as exc:
        r.problems.append(_problem(p, exc))
