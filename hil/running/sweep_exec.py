"""Where a sweep's variants run: in this process one after another, or on Dask distributed.

:class:`InProcess` is today's path (``--workers 1``, or no ``cluster`` extra). :class:`OnDask`
starts a local cluster of N worker processes (``--workers N``) or connects to a scheduler that
Dask's own command lines started (``--scheduler tcp://HOST:PORT``). Each variant is one task;
at most a few tasks per worker are in flight, and each result is written out and dropped as it
comes, so the client's memory stays flat however many variants there are. A worker that dies
has its task retried on another by Dask's scheduler (``distributed.scheduler.allowed-failures``,
3 by default); a task whose workers all died, or that failed, is reported with its error.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import secrets
import signal
import threading
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from hil.errors import HilError
from hil.running.sweep_tasks import VariantResult, VariantTask, probe_storage, run_variant, worker_versions
from hil.traces.recorder import signals_held

#: how long a client waits for a scheduler to answer
CONNECT_TIMEOUT = "10s"

OnResult = Callable[[VariantResult], None]
TaskFn = Callable[[VariantTask, "str | None"], VariantResult]


def dask_available() -> bool:
    return importlib.util.find_spec("distributed") is not None


class InProcess:
    """The variants one after another in this process; the files are written in place."""

    def describe(self) -> dict[str, Any]:
        return {"mode": "in-process", "workers": 1}

    def map(self, tasks: Iterable[VariantTask], out_dir: Path, on_result: OnResult,
            fn: TaskFn = run_variant) -> None:
        for t in tasks:
            on_result(fn(t, str(out_dir)))

    def close(self) -> None:
        pass


class OnDask:
    """A Dask client on a local cluster (``workers``) or on a running scheduler (``address``).

    ``shared``: the workers write the variants straight into the output directory, which must
    be the same directory for them and for the client (always so on a local cluster); without
    it each variant's files come back with its result and the client writes them."""

    def __init__(self, *, workers: int | None = None, address: str | None = None, shared: bool | None = None):
        if not dask_available():
            raise HilError("Dask is not installed: pip install '.[cluster]' (dask[distributed])")
        from distributed import Client, LocalCluster
        self.cluster = None
        try:
            if address is None:
                with _children_ignore_sigint():
                    self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                                dashboard_address=":0" if _has_bokeh() else None,
                                                silence_logs=logging.CRITICAL)
                self.client = Client(self.cluster)
            else:
                self.client = Client(address, timeout=CONNECT_TIMEOUT)
        except KeyboardInterrupt:
            self.close()
            raise
        except Exception as exc:     # refused, timed out, a protocol without its configuration
            self.close()
            where = f"the Dask scheduler at {address}" if address else "a local Dask cluster"
            raise HilError(f"cannot connect to {where}: {exc}") from None
        self.address = address
        self.shared = address is None if shared is None else shared
        self.workers = len(self.client.nthreads())
        if self.workers == 0:
            self.close()
            raise HilError(f"the Dask scheduler at {address} has no workers: start some with "
                           f"'dask worker {address}'")

    @property
    def dashboard(self) -> str | None:
        """The dashboard's address when one answers there (it needs bokeh; a scheduler lists the
        service without it, and with --no-dashboard)."""
        import urllib.request
        if "dashboard" not in self.client.scheduler_info().get("services", {}):
            return None
        link = self.client.dashboard_link
        try:
            with urllib.request.urlopen(link, timeout=2) as r:
                return link if r.status == 200 else None
        except (OSError, ValueError):
            return None

    def describe(self) -> dict[str, Any]:
        return {"mode": "local cluster" if self.address is None else "scheduler", "workers": self.workers,
                "address": self.client.scheduler.address, "storage": "shared" if self.shared else "transferred"}

    def check(self, out_dir: Path) -> list[str]:
        """Refuse workers of another version of the project, and a 'shared' directory that a
        worker cannot write or that is not the client's; return the warnings (other package
        versions)."""
        mine, warnings = worker_versions(), []
        many = {w: n for w, n in self.client.nthreads().items() if n > 1}
        if many:
            which = ", ".join(f"{w}: {n}" for w, n in many.items())
            warnings.append(f"{len(many)} Dask worker(s) have several threads ({which}): a run holds the GIL, "
                            f"so each worker runs one at a time; start workers with 'dask worker ADDR "
                            f"--nworkers N --nthreads 1'")
        for w, theirs in self.client.run(worker_versions).items():
            if theirs.get("sensorless-hil-rig") != mine.get("sensorless-hil-rig"):
                raise HilError(f"Dask worker {w} runs sensorless-hil-rig {theirs.get('sensorless-hil-rig')}, "
                               f"this client {mine.get('sensorless-hil-rig')}: install the same on every worker")
            diff = [f"{k} {theirs.get(k)} (here {v})" for k, v in mine.items() if theirs.get(k) != v]
            if diff:
                warnings.append(f"Dask worker {w} has " + ", ".join(diff))
        if self.shared:
            self._check_shared(out_dir)
        return warnings

    def _check_shared(self, out_dir: Path) -> None:
        token = secrets.token_hex(4)
        path = str(out_dir.absolute())
        names: dict[str, str] = {}
        try:
            names = self.client.run(probe_storage, path, token)
        except HilError as exc:
            raise HilError(f"--shared: a Dask worker {exc} (the workers must be able to write the "
                           f"output directory, under the same path)") from None
        try:
            for w, name in names.items():
                if not (out_dir / name).exists():
                    raise HilError(f"--shared: Dask worker {w} wrote {path}/{name} but this machine does not see "
                                   f"it: {path} is not storage the workers share (drop --shared to transfer the "
                                   f"files back)")
        finally:
            for name in names.values():
                (out_dir / name).unlink(missing_ok=True)
            self.client.run(_unlink_probe, path, token)

    def map(self, tasks: Iterable[VariantTask], out_dir: Path, on_result: OnResult,
            fn: TaskFn = run_variant) -> None:
        """Submit the tasks, at most 2 per worker (at least 4) in flight, and pass each result
        to ``on_result`` as it comes (in completion order)."""
        from distributed import as_completed
        target = str(out_dir.absolute()) if self.shared else None
        it: Iterator[VariantTask] = iter(tasks)
        window = max(4, 2 * self.workers)
        pending: dict[Any, VariantTask] = {}

        def submit() -> Any | None:
            t = next(it, None)
            if t is None:
                return None
            f = self.client.submit(fn, t, target, pure=False, key=f"hil-variant-{t.index}-{secrets.token_hex(3)}")
            pending[f] = t
            return f

        first = [f for f in (submit() for _ in range(window)) if f is not None]
        ac = as_completed(first)
        try:
            for f in ac:
                self._hand_on(f, pending, on_result)
                f.release()
                nxt = submit()
                if nxt is not None:
                    ac.add(nxt)
        except KeyboardInterrupt:       # Ctrl-C (or SIGTERM): the runs the client has are kept
            try:
                self._keep_finished(pending, on_result)
            finally:
                self.client.cancel(list(pending))
            raise
        except BaseException:
            self.client.cancel(list(pending))
            raise

    def _keep_finished(self, pending: dict[Any, VariantTask], on_result: OnResult) -> None:
        """After a Ctrl-C: pass on the results of the runs that have finished by now (fetched
        outside the signal hold, so that a second Ctrl-C stops a slow fetch); the others stay in
        ``pending`` to be cancelled."""
        for f in list(pending):
            if f.status in ("finished", "error"):
                self._hand_on(f, pending, on_result)

    def _hand_on(self, f: Any, pending: dict[Any, VariantTask], on_result: OnResult) -> None:
        """Fetch the result of ``f`` (signals free: a Ctrl-C may stop a slow fetch), then take it
        out of ``pending`` and pass it on with signals held: a run's files and row are written
        whole, or not at all."""
        res = self._result(f, pending[f])
        with signals_held():
            del pending[f]
            on_result(res)

    @staticmethod
    def _result(f: Any, t: VariantTask) -> VariantResult:
        try:
            return f.result()
        except Exception as exc:    # the task never returned: its workers died, or it could not be sent
            name = type(exc).__name__
            why = ("its worker died each time Dask ran it (distributed.scheduler.allowed-failures)"
                   if name == "KilledWorker" else f"{name}: {exc}")
            return VariantResult(t.index, error=f"the task did not complete: {why}")

    def close(self) -> None:
        for x in (getattr(self, "client", None), self.cluster):
            if x is not None:
                try:
                    x.close()
                except BaseException:   # closing after a failure or a Ctrl-C: nothing more to report
                    pass


@contextlib.contextmanager
def _children_ignore_sigint() -> Iterator[None]:
    """SIGINT ignored while the local cluster starts, so that its worker processes start with it
    ignored (an exec'd process keeps an ignored signal ignored): a Ctrl-C in the terminal goes to
    the whole process group, and the workers would each die of it with a traceback while the
    client stops them itself. The price: a Ctrl-C in those seconds of start-up is ignored (the
    signal mask is no substitute: the cluster spawns its workers from a thread it already had).

    (The cluster's logs are silenced below CRITICAL, the scheduler's in this process too, until
    the cluster is closed: a worker's failure reaches the summary as a failed run, and at the
    shutdown after a Ctrl-C a worker logs its lost scheduler as an error with a traceback.)"""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is None:
        yield       # (None: a handler not set from Python, which could not be put back: left alone)
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _unlink_probe(out_dir: str, token: str) -> None:
    for p in Path(out_dir).glob(f".hil-probe-{token}-*"):
        p.unlink(missing_ok=True)


def _has_bokeh() -> bool:
    return importlib.util.find_spec("bokeh") is not None
