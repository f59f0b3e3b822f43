"""Options shared by several commands, argument types, and checks of paths before anything is written."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from hil.errors import HilError


def _nonneg_int(s: str) -> int:
    try:
        v = int(s, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {s!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {s!r}")
    return v


def _positive_int(s: str) -> int:
    v = _nonneg_int(s)
    if v == 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}")
    return v


def _socket_bytes(s: str) -> int:
    v = _positive_int(s)
    if v > 2**31 - 1:
        raise argparse.ArgumentTypeError(f"expected at most 2147483647 bytes (a socket option), got {s!r}")
    return v


def _seed(s: str) -> int:
    v = _nonneg_int(s)
    if v > 2**63 - 1:
        raise argparse.ArgumentTypeError(f"expected an integer from 0 to 2**63-1, got {s!r}")
    return v


def _pos_float(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {s!r}") from None
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {s!r}")
    return v


def cpus_arg(spec: str) -> tuple[int, ...] | None:
    """``--cpus``: auto, none or a list of CPUs this process may run on
    (:func:`hil.running.realtime.parse_cpus`)."""
    from hil.running.realtime import parse_cpus
    try:
        return parse_cpus(spec)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix(f"--cpus {spec!r}: ")) from None


def cpu_arg(spec: str) -> int:
    """``--cpu``: one CPU this process may run on, checked as ``--cpus`` checks its list."""
    cpus = cpus_arg(spec)
    if cpus is None or len(cpus) != 1:
        raise argparse.ArgumentTypeError(f"expected one CPU number, got {spec!r}")
    return cpus[0]


def dir_arg(s: str) -> Path:
    """A directory argument: not empty (``--out ''`` would be the working directory)."""
    if not s.strip():
        raise argparse.ArgumentTypeError("expected a directory, got an empty path")
    return Path(s)


# -- the options of hil run and hil rig, each declared once ----------------------------------------------
TRACE_FORMATS = ["blf", "asc", "log"]
SIGNALS_FORMATS = ["npz", "csv", "mat", "parquet", "mf4"]

RUN_OPTIONS: dict[str, dict[str, Any]] = {
    "--out": dict(type=dir_arg, default=None, help="run directory (default runs/<name>)"),
    "--trace-format": dict(choices=TRACE_FORMATS, default="blf"),
    "--signals-format": dict(choices=SIGNALS_FORMATS, default="npz"),
    "--seed": dict(type=_seed, default=None, help="override the experiment's seed"),
    "--duration": dict(type=_pos_float, default=None, help="override the duration (s)"),
    "--no-figures": dict(action="store_true", help="do not draw the PNG figures"),
    "--no-report": dict(action="store_true", help="do not write report.html"),
}


def add_run_options(parser: argparse.ArgumentParser, *flags: str) -> None:
    """Add the shared run options ``flags`` (keys of RUN_OPTIONS) in that order: one
    declaration, the same choices, defaults and help texts for ``hil run`` and ``hil rig``."""
    for flag in flags:
        parser.add_argument(flag, **RUN_OPTIONS[flag])


# -- checks of output paths, before anything is written ------------------------------------------------
def _first_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def default_out(name: str, suffix: str = "") -> Path:
    """``runs/<name><suffix>``, the run directory without --out: the experiment's name must be one
    path component (a shared experiment file must not write its run anywhere else)."""
    d = f"{name}{suffix}"
    if not name.strip() or d in (".", "..") or any(c in d for c in "/\\\0"):
        raise HilError(f"experiment name {name!r} cannot be a directory under runs/ (it must not be empty, "
                       f"'.' or '..', nor hold '/', '\\' or NUL): give the run directory with --out DIR")
    return Path("runs") / d


def check_out_dir(out: Path, flag: str = "--out") -> Path:
    """A directory that can be created or written to (not created here)."""
    if "\0" in str(out):
        raise HilError(f"{flag} {str(out)!r}: not a directory name (it holds NUL)")
    if out.exists() and not out.is_dir():
        raise HilError(f"{flag} {out}: exists and is not a directory")
    p = _first_existing(out.absolute())
    if not p.is_dir():
        raise HilError(f"{flag} {out}: {p} is not a directory")
    if not os.access(p, os.W_OK | os.X_OK):
        raise HilError(f"{flag} {out}: {p} is not writable")
    return out


def check_out_file(path: Path, flag: str, suffixes: dict[str, str] | None = None) -> Path:
    """A file that can be written (its directory is created when it is written); with
    ``suffixes`` (extension -> what it is) its extension must be one of them."""
    if suffixes is not None and path.suffix.lower().lstrip(".") not in suffixes:
        got = f"unknown extension {path.suffix!r}" if path.suffix else "no extension"
        raise HilError(f"{flag} {path}: {got} (expected one of {', '.join('.' + k for k in suffixes)})")
    if path.is_dir():
        raise HilError(f"{flag} {path}: is a directory")
    if path.exists() and not os.access(path, os.W_OK):
        raise HilError(f"{flag} {path}: not writable")
    p = _first_existing(path.absolute().parent)
    if not p.is_dir():
        raise HilError(f"{flag} {path}: {p} is not a directory")
    if not os.access(p, os.W_OK | os.X_OK):
        raise HilError(f"{flag} {path}: {p} is not writable")
    return path


def _image_formats() -> dict[str, str]:
    """The figure file extensions matplotlib can write (extension -> what it is)."""
    from matplotlib.backend_bases import FigureCanvasBase
    return dict(FigureCanvasBase.get_supported_filetypes())


def check_run_dir(d: Path) -> Path:
    """An existing run directory of hil run or hil rig."""
    if not d.exists():
        raise HilError(f"{d}: no such run directory")
    if not d.is_dir():
        raise HilError(f"{d}: not a directory (expected a run directory of hil run or hil rig)")
    return d


def check_run_args(a: argparse.Namespace, exp: Any) -> Path:
    """Checks of hil run / hil rig before the run: the output directory, the signals format
    and its package, a duration of at least one sample. Returns the run directory."""
    from hil.results.signals import check_format
    from hil.running.plan import samples
    out = a.out or default_out(exp.name)
    check_out_dir(out, "--out" if a.out else "run directory")
    check_format(a.signals_format, "--signals-format")
    duration = a.duration if a.duration is not None else exp.duration
    board, n = samples(exp, duration)
    T_s = board.T_s
    if n < 1:
        flag = "--duration" if a.duration is not None else f"{exp.source}: duration"
        raise HilError(f"{flag} {duration:g}: shorter than one sample of the {exp.board} ({T_s:g} s)")
    return out


def write_report_unless(a: argparse.Namespace, out: Path) -> None:
    """report.html of the run directory ``out``, unless --no-report."""
    if not a.no_report:
        from hil.results.report import write_report
        write_report(out, draw_missing=not a.no_figures)


def load_single_run(a: argparse.Namespace) -> Any:
    """The experiment of ``a.experiment`` with ``--duration`` and ``--seed`` applied; a sweep is
    refused (it runs with hil run, not ``hil {a.cmd}``)."""
    from hil import load_experiment
    exp = load_experiment(a.experiment)
    if a.duration is not None:
        exp = exp.truncated(a.duration)
    if a.seed is not None:
        exp = exp.with_changes(seed=a.seed)
    if exp.is_sweep:
        raise HilError(f"{exp.source}: a sweep runs with hil run, not hil {a.cmd}")
    return exp
