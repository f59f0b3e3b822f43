"""User-facing errors: the CLI prints their message and exits non-zero, without a traceback."""

from __future__ import annotations


class HilError(Exception):
    """An error caused by the user's input (experiment file, CLI argument, bus, trace)."""


class ExperimentError(HilError):
    """An experiment file or dict is invalid; the message names the file, the key and what was expected."""


class OutputError(HilError):
    """A file of the run could not be written (disk full, file too large, read-only, gone); the
    message names the file and the system's reason."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C is (``hil`` sets the handler for its command): a run stops, writes
    its results and says ``terminated``."""


def on_sigterm(signum: int, frame: object) -> None:
    """The SIGTERM handler: raise :class:`Terminated` in the main thread."""
    raise Terminated()


def interruption(exc: KeyboardInterrupt) -> str:
    """How a run stopped by ``exc`` ended: ``terminated`` (SIGTERM) or ``interrupted`` (Ctrl-C)."""
    return "terminated" if isinstance(exc, Terminated) else "interrupted"
