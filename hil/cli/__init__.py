"""``hil``: run experiments, list presets, decode traces.

    hil run EXPERIMENT [--out DIR] [--trace-format blf|asc|log] [--seed N] [--duration S]
    hil rig EXPERIMENT --bus SPEC [--clock lockstep|wall]     (the three nodes as processes)
    hil bench EXPERIMENT --bus SPEC                           (no virtual target: bring your own)
    hil target EXPERIMENT --bus SPEC                          (only the virtual target)
    hil list
    hil budget EXPERIMENT [--layout NAME] [--logging channel|decimated]
    hil a2l EXPERIMENT [-o FILE]
    hil decode TRACE [--dbc FILE] [--limit N] [--id NAME]

Errors in the user's input print one message and exit with status 2 (1 for a failed run),
without a traceback; Ctrl-C exits 130 after the trace and run.json are written. Every
argument, output path and optional package is checked before anything is written, so a bad
command leaves an earlier run directory or export file as it was.
"""

from __future__ import annotations

import argparse
import atexit
import os
import signal
import sys
import threading

from dbc.codec import DbcError
from hil.cli import a2l, budget, decode, list_, plot, replay, report, rig, run, target, vcan
from hil.errors import HilError, Terminated, interruption, on_sigterm


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own: usage + message, exit 2
        self.print_usage(sys.stderr)
        sys.stderr.write(f"hil: error: {message}\n")
        sys.exit(2)


def _parser() -> argparse.ArgumentParser:
    """The parser of every command; each sets ``func``, the function that runs it."""
    p = _Parser(prog="hil", description="HIL rig emulator for speed-sensorless induction-motor drives over CAN")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    for add in (run.add_parser, rig.add_parser, rig.add_bench_parser, target.add_parser, report.add_parser,
                report.add_compare_parser, plot.add_parser,
                replay.add_parser, vcan.add_parser, list_.add_parser, decode.add_parser, budget.add_parser,
                a2l.add_parser):
        add(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` (default sys.argv[1:]), run the command, return the exit status."""
    parser = _parser()
    a, extra = parser.parse_known_args(argv)
    if extra:   # hil plot TRACE --rate 100 Tru_Speed: signal names after an option
        if a.cmd == "plot" and not any(x.startswith("-") for x in extra):
            a.signals = [*a.signals, *extra]
        else:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
    main_thread = threading.current_thread() is threading.main_thread()
    old_term = signal.signal(signal.SIGTERM, on_sigterm) if main_thread else None
    try:
        return a.func(a)
    except (HilError, DbcError) as exc:
        print(f"hil: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:        # Ctrl-C (130), or SIGTERM (Terminated: 143)
        what = interruption(exc)
        if a.cmd in ("run", "rig", "bench"):
            print(f"hil: {what}; the trace and run.json hold every frame sent so far", file=sys.stderr)
        else:
            print(f"hil: {what}", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    except BrokenPipeError:
        return 0
    except OSError as exc:   # a path the checks could not foresee (permissions, a full disk, ...)
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"hil: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, old_term)


def entry() -> None:
    """The ``hil`` console script (and ``python -m hil``): :func:`main`, then a quick exit.

    Once the command has returned, every file of the run is closed: the atexit handlers run
    (logging, temporary files, libraries' own), the streams are flushed, and the process ends
    without tearing down its objects one by one, which after the compiled kernels were loaded
    costs about 0.3 s of numba's and LLVM's finalisers (measured; docs/performance.md)."""
    status = main()
    atexit._run_exitfuncs()             # first: what they print is flushed below
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):   # a closed pipe (hil decode | head): nothing more to say
            pass
    os._exit(status)


if __name__ == "__main__":
    entry()
