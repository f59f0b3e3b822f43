"""A run's figures drawn in a child process that loads matplotlib while the run's loop runs.

Importing matplotlib costs about half a second, and drawing the five figures as much again;
both used to come after the loop, in the user's wait. :class:`FigureWorker` starts
``python -m hil.results.figure_worker`` when the run starts: on the machine's other core it
imports matplotlib and waits. When the signals file is written, the run sends it one request
(a JSON line: the file, the run directory, the estimator slots, the title), goes on with its
metrics meanwhile, and collects the figures' paths before the report embeds them.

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

REPLY_TIMEOUT_S = 300.0     # drawing a long run's figures: minutes would mean a hung worker


class FigureWorkerError(Exception):
    """The worker could not draw the figures (the run draws them itself)."""


class FigureWorker:
    """The child process, started at once; :meth:`ask` and :meth:`collect` once, then :meth:`close`."""

    def __init__(self) -> None:
        try:
            self.proc: subprocess.Popen | None = subprocess.Popen(
                [sys.executable, "-m", "hil.results.figure_worker"], stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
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
        """The figures' paths; OSError (writing a PNG); FigureWorkerError (the run draws them itself)."""
        proc, self.proc = self.proc, None
        if proc is None or not self.asked:
            raise FigureWorkerError("no worker, or not asked")
        try:
            reply, err = proc.communicate(timeout=REPLY_TIMEOUT_S)
        except (OSError, ValueError, subprocess.TimeoutExpired) as exc:
            proc.kill()
            proc.wait()
            raise FigureWorkerError(str(exc)) from None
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
        """Stop a worker that was never asked (an aborted run, figures not drawn)."""
        proc, self.proc = self.proc, None
        if proc is not None:
            if self.asked:      # figures nobody will collect
                proc.kill()
            try:
                proc.communicate(None if self.asked else "", timeout=5)   # no request: it exits
            except (OSError, ValueError, subprocess.TimeoutExpired):
                proc.kill()
                proc.wait()


SECOND_HALF = ("currents.png", "torque.png", "duties.png")     # drawn by the fork: about half the time


def _draw_in_two(sig: Any, req: dict) -> list[Path]:
    """The figures in two processes (this one and a fork of it, matplotlib loaded in both), on
    the machine's two cores: the run's own process only waits meanwhile. The fork's error, if
    any, is raised here (the run then draws the figures itself)."""
    from hil.results.figures import RUN_FIGURES, run_figures
    first = [n for n in RUN_FIGURES if n not in SECOND_HALF]
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                        # the fork: its half, then its answer on the pipe
        os.close(r)
        try:
            got = {"paths": [str(p) for p in run_figures(sig, req["out"], req["slots"], req["title"],
                                                         only=SECOND_HALF)]}
        except OSError as exc:
            got = {"oserror": [exc.errno, exc.strerror or str(exc), str(exc.filename) if exc.filename else None]}
        except BaseException as exc:    # reported to the parent, whatever it was
            got = {"error": f"{type(exc).__name__}: {exc}"}
        with os.fdopen(w, "w") as f:
            f.write(json.dumps(got))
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
    if hasattr(os, "nice"):     # loading matplotlib must not take CPU from the run's loop; once the
        os.nice(10)             # loop is over, the run only waits, and this process has the machine
    from hil.results.figures import run_figures, warm_up
    from hil.results.signals import read_signals
    warm_up()
    line = sys.stdin.readline()
    if not line.strip():
        return
    req = json.loads(line)
    t0 = time.perf_counter()
    try:
        sig = read_signals(req["signals"])
        paths = _draw_in_two(sig, req) if hasattr(os, "fork") else run_figures(
            sig, req["out"], req["slots"], req["title"])
        reply = {"paths": [str(p) for p in paths], "draw_s": time.perf_counter() - t0}
    except OSError as exc:
        reply = {"oserror": {"errno": exc.errno, "strerror": exc.strerror or str(exc),
                             "filename": str(exc.filename) if exc.filename else None}}
    except Exception as exc:    # the parent draws them itself, and shows this error if it recurs
        reply = {"error": f"{type(exc).__name__}: {exc}"}
    print(json.dumps(reply), flush=True)


if __name__ == "__main__":
    _serve()
    sys.stdout.flush()
    os._exit(0)     # the answer is out and every PNG closed: no teardown of matplotlib's objects
