"""A run's figures drawn in a child process that loads matplotlib while the run's loop runs.

Importing matplotlib costs about half a second, and drawing the five figures as much again;
both used to come after the loop, in the user's wait. :class:`FigureWorker` starts this module
in a child process when the run starts: at nice 10 (the loop keeps its core), on the machine's
other core, it imports matplotlib, draws a warm-up figure and waits. When the signals file (NPZ)
is written, the run sends it one request (a JSON line: the file, the run directory, the
estimator slots, the title), goes on with its metrics meanwhile, and collects the figures'
paths before the report embeds them. The worker reads only the columns it draws
(:class:`~hil.results.formats.npz.LazyColumns`) and, on Linux, draws in two processes (itself
and a fork). Runs of other signal formats or of more than :data:`MAX_SAMPLES` samples draw in
their own process, a block of samples at a time.

Anything that goes wrong on the worker's side (it could not start, died, answered nonsense,
raised) makes :meth:`FigureWorker.collect` raise :class:`FigureWorkerError`, and the run draws the
figures itself as before. An OSError while writing a PNG (a full disk) comes back as such, and is
reported in run.json like one in the run's own process. The worker ignores Ctrl-C, so an
interrupted run's figures are still drawn.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hil.running.children import child_env

REPLY_TIMEOUT_S = 300.0     # drawing a long run's figures: minutes would mean a hung worker
MAX_SAMPLES = 2_000_000     # longer runs draw in their own process, a block at a time (the worker reads
                            # whole columns: 16 MB each at this length)
_POSIX = os.name == "posix"
# nice 10 before anything is imported (the loop keeps its core); BLAS single-threaded (a process
# that forks has no threads); not the current directory on sys.path (-P): a hil/ there is not the rig
_BOOT = ("import os\nif hasattr(os, 'nice'):\n    os.nice(10)\n"
         "import runpy\nrunpy.run_module('hil.results.figure_worker', run_name='__main__')")
_ONE_THREAD = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def worker_for(figures: bool, n: int, signals_format: str) -> FigureWorker | None:
    """A worker for a run of ``n`` samples that draws figures, if it can use one: NPZ signals
    (read by columns) and at most :data:`MAX_SAMPLES` samples; None otherwise (the run draws)."""
    return FigureWorker() if figures and 1 < n <= MAX_SAMPLES and signals_format == "npz" else None


class FigureWorkerError(Exception):
    """The worker could not draw the figures (the run draws them itself)."""


class FigureWorker:
    """The child process, started at once; :meth:`ask` and :meth:`collect` once, then :meth:`close`.

    It runs in a session of its own: the terminal's Ctrl-C does not reach it (the run decides),
    and :meth:`close` stops it and its fork together."""

    def __init__(self) -> None:
        try:
            self.proc: subprocess.Popen | None = subprocess.Popen(
                [sys.executable, "-P", "-c", _BOOT], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                stderr=subprocess.PIPE, text=True, env=child_env(_ONE_THREAD), start_new_session=_POSIX)
        except OSError:
            self.proc = None
        self.asked = False

    def ask(self, signals: Path, out: Path, slots: Sequence[str], title: str) -> None:
        """Send the request (the worker draws while the run goes on); :meth:`collect` the answer."""
        if self.proc is None:
            return
        req = {"signals": str(signals), "out": str(out), "slots": list(slots), "title": title}
        try:
            self.proc.stdin.write(json.dumps(req) + "\n")
            self.proc.stdin.close()
        except (OSError, ValueError):       # it died: collect() says so
            pass
        self.proc.stdin = None              # sent: communicate() only reads
        self.asked = True

    def collect(self) -> list[Path]:
        """The figures' paths; OSError (writing a PNG); FigureWorkerError (the run draws them itself).
        Interrupted (Ctrl-C), it stops the worker and its fork before the interrupt goes on."""
        proc = self.proc
        if proc is None or not self.asked:
            raise FigureWorkerError("no worker, or not asked")
        try:
            reply, err = proc.communicate(timeout=REPLY_TIMEOUT_S)
        except (OSError, ValueError, subprocess.TimeoutExpired) as exc:
            self.close()
            raise FigureWorkerError(str(exc)) from None
        except BaseException:
            self.close()
            raise
        self.proc = None
        try:
            got = json.loads(reply.strip().splitlines()[-1])
        except (ValueError, IndexError):
            raise FigureWorkerError(f"exit status {proc.returncode}: {err.strip()[-500:]}") from None
        if "oserror" in got:
            e = got["oserror"]
            raise OSError(e["errno"], e["strerror"], e["filename"])
        if "paths" not in got:
            raise FigureWorkerError(got.get("error", "no paths"))
        return [Path(p) for p in got["paths"]]

    def close(self) -> None:
        """Stop the worker and its fork if they are still there (never asked, or not collected:
        nothing of theirs is wanted any more)."""
        proc, self.proc = self.proc, None
        if proc is None:
            return
        try:
            if _POSIX:
                os.killpg(proc.pid, signal.SIGKILL)     # its session: the worker and its fork
            else:
                proc.kill()
        except OSError:             # already gone
            pass
        try:
            proc.communicate(timeout=5)
        except (OSError, ValueError, subprocess.TimeoutExpired):
            pass


SECOND_HALF = ("currents.png", "torque.png", "duties.png")     # drawn by the fork: about half the time


def _draw_in_two(sig: Any, req: dict) -> list[Path]:
    """The figures in two processes (this one and a fork of it, matplotlib loaded in both), on
    the machine's two cores: the run's own process only waits meanwhile. The fork's error, if
    any, is raised here (the run then draws the figures itself)."""
    from hil.results.figures import RUN_FIGURES, run_figures
    first = [n for n in RUN_FIGURES if n not in SECOND_HALF]
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                        # the fork: its half, then its answer on the pipe, then gone
        try:
            os.close(r)
            if hasattr(sig, "reopen"):
                sig.reopen()
            try:
                got = {"paths": [str(p) for p in run_figures(sig, req["out"], req["slots"], req["title"],
                                                             only=SECOND_HALF)]}
            except OSError as exc:
                got = {"oserror": [exc.errno, exc.strerror or str(exc),
                                   str(exc.filename) if exc.filename else None]}
            except BaseException as exc:    # reported to the parent, whatever it was
                got = {"error": f"{type(exc).__name__}: {exc}"}
            with os.fdopen(w, "w") as f:
                f.write(json.dumps(got))
        finally:
            os._exit(0)
    os.close(w)
    try:
        mine = run_figures(sig, req["out"], req["slots"], req["title"], only=first)
    finally:
        with os.fdopen(r) as f:
            text = f.read()
        os.waitpid(pid, 0)
    got = json.loads(text) if text else {"error": "the second drawing process died"}
    if "oserror" in got:
        raise OSError(*got["oserror"])
    if "error" in got:
        raise RuntimeError(got["error"])
    return mine + [Path(p) for p in got["paths"]]


def _serve() -> None:
    """The child: load matplotlib, answer one request on stdin with one JSON line on stdout."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)     # the parent's Ctrl-C: its figures are still wanted
    from hil.results.figures import run_figures, warm_up
    from hil.results.formats.npz import LazyColumns
    warm_up()
    line = sys.stdin.readline()
    if not line.strip():
        return
    req = json.loads(line)
    t0 = time.perf_counter()
    sig = None
    try:
        sig = LazyColumns(Path(req["signals"]))
        paths = _draw_in_two(sig, req) if sys.platform.startswith("linux") else run_figures(
            sig, req["out"], req["slots"], req["title"])
        reply = {"paths": [str(p) for p in paths], "draw_s": time.perf_counter() - t0}
    except OSError as exc:
        reply = {"oserror": {"errno": exc.errno, "strerror": exc.strerror or str(exc),
                             "filename": str(exc.filename) if exc.filename else None}}
    except Exception as exc:    # the parent draws them itself, and shows this error if it recurs
        reply = {"error": f"{type(exc).__name__}: {exc}"}
    finally:
        if sig is not None:
            sig.close()
    print(json.dumps(reply), flush=True)


if __name__ == "__main__":
    _serve()
    sys.stdout.flush()
    os._exit(0)     # the answer is out and every PNG closed: no teardown of matplotlib's objects
