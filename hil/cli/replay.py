"""``hil replay``: play a trace back onto a bus."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hil.cli.options import _pos_float


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``hil replay``."""
    rl = sub.add_parser("replay", help="play a trace back onto a bus")
    rl.add_argument("trace", type=Path)
    rl.add_argument("--bus", required=True, help="INTERFACE:CHANNEL")
    rl.add_argument("--id", dest="names", action="append", default=[], help="only this message; repeatable")
    rl.add_argument("--speed", type=_pos_float, default=1.0, help="time scale (2: twice as fast)")
    rl.add_argument("--fast", action="store_true", help="no timing: as fast as the bus takes them")
    rl.set_defaults(func=cmd_replay)
    return rl


def cmd_replay(a: argparse.Namespace) -> int:
    """Replay the trace and print how many frames were sent."""
    from hil.errors import HilError
    from hil.traces.replay import replay
    if a.fast and a.speed != 1.0:
        raise HilError(f"--speed {a.speed:g} with --fast: --fast sends as fast as the bus takes them, with no "
                       "time scale; give one of the two")
    n = replay(a.trace, a.bus, a.names, a.speed, a.fast)
    print(f"replayed {n} frames onto {a.bus}")
    return 0
