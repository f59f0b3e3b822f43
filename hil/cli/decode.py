"""``hil decode``: print the decoded frames of a trace file."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from dbc import DBC_PATH
from hil.cli.options import _nonneg_int


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``hil decode``."""
    d = sub.add_parser("decode", help="print the decoded frames of a trace file")
    d.add_argument("trace", type=Path, help="BLF, ASC, candump .log, or any python-can log file")
    d.add_argument("--dbc", type=Path, default=DBC_PATH)
    d.add_argument("--limit", type=_nonneg_int, default=0, help="stop after N frames (0: all)")
    d.add_argument("--id", dest="names", action="append", default=[],
                   help="only this message (name or hex ID); repeatable")
    d.set_defaults(func=cmd_decode)
    return d


def cmd_decode(a: argparse.Namespace) -> int:
    """One line per frame: time, ID, message name, decoded signals."""
    from hil.traces.readers import iter_decoded
    n = 0
    for t, aid, name, values in iter_decoded(a.trace, a.dbc, a.names):
        vals = " ".join(f"{k}={_fmt(v)}" for k, v in values.items()) if values is not None else "(unknown ID)"
        print(f"{t:12.6f} {aid:03X} {name or '?'} {vals}")
        n += 1
        if a.limit and n >= a.limit:
            break
    if n == 0 and a.names:
        print(f"hil: note: {a.trace}: no frame of --id {', '.join(a.names)} in the trace", file=sys.stderr)
    return 0


def _fmt(v: object) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)
