"""``hil run SWEEP``'s options of where the runs go: ``--workers N``, ``--scheduler ADDR``, ``--shared``."""

from __future__ import annotations

import argparse
import os
import re
from typing import Any

from hil.errors import HilError

_ADDRESS = re.compile(r"^(tcp|tls|ws|wss)://(\[[0-9A-Fa-f:]+\]|[^\s/:\[\]]+):(\d{1,5})/?$")


def add_sweep_options(r: argparse.ArgumentParser) -> None:
    g = r.add_argument_group("sweeps on Dask (the 'cluster' extra)")
    g.add_argument("--workers", type=int, metavar="N",
                   help="run a sweep's variants on a local Dask cluster of N worker processes (default: "
                        "the machine's cores when Dask is installed; 1: one after another in this process)")
    g.add_argument("--scheduler", metavar="ADDR",
                   help="send a sweep's variants to a running Dask scheduler (tcp://HOST:PORT, started "
                        "with 'dask scheduler', its workers with 'dask worker ADDR')")
    g.add_argument("--shared", action="store_true",
                   help="with --scheduler: the workers write the variants straight into --out, a "
                        "directory they share with this machine under the same path (default: each "
                        "variant's files come back to this machine)")


def check_sweep_args(a: argparse.Namespace, exp: Any) -> None:
    """Before anything is written: the options fit the experiment and each other."""
    given = [f for f, v in (("--workers", a.workers is not None), ("--scheduler", a.scheduler),
                            ("--shared", a.shared)) if v]
    if not exp.is_sweep and given:
        raise HilError(f"{' and '.join(given)}: {exp.source} is a single run, not a sweep")
    if a.workers is not None and a.scheduler:
        raise HilError("--workers and --scheduler: choose one (a scheduler has its own workers)")
    if a.shared and not a.scheduler:
        raise HilError("--shared goes with --scheduler (a local cluster always writes in place)")
    if a.workers is not None and a.workers < 1:
        raise HilError(f"--workers {a.workers}: expected at least 1")
    m = _ADDRESS.match(a.scheduler) if a.scheduler else None
    if a.scheduler and (m is None or not 0 < int(m.group(3)) < 65536):
        raise HilError(f"--scheduler {a.scheduler!r}: expected a Dask address such as tcp://HOST:8786")


def make_executor(a: argparse.Namespace, n_variants: int, log: Any = print) -> Any:
    """The executor the options ask for (hil.running.sweep_exec); says so when Dask is missing."""
    from hil.running.sweep_exec import InProcess, OnDask, dask_available
    if a.scheduler:
        if not dask_available():
            raise HilError("--scheduler needs Dask: pip install '.[cluster]' (dask[distributed])")
        return OnDask(address=a.scheduler, shared=a.shared)
    workers = a.workers
    if workers is None:
        if not dask_available():
            log("  Dask is not installed (pip install '.[cluster]'): the runs go one after another in this process")
            return InProcess()
        workers = os.cpu_count() or 1
    workers = min(workers, n_variants)
    if workers <= 1:
        return InProcess()
    if not dask_available():
        raise HilError(f"--workers {a.workers} needs Dask: pip install '.[cluster]' (dask[distributed]), "
                       f"or --workers 1")
    return OnDask(workers=workers)
