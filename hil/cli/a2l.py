"""``hil a2l EXPERIMENT``: the A2L file of the experiment's target, for an XCP master.

Prints (or writes, ``-o FILE``) the ASAP2 description of what the target's XCP slave serves for
this experiment: its measurement variables and calibration parameters with their addresses,
types, limits and units, the events of its control task, and the XCP-on-CAN identifiers and bit
rates. The same file is written into the run directory of a run with ``[xcp]
enabled = true`` (``NAME.a2l``: the name its GET_ID type 1 gives). See docs/xcp.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from hil.errors import HilError


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``hil a2l``."""
    p = sub.add_parser("a2l", help="print the A2L file of an experiment's target (XCP measurement and calibration)")
    p.add_argument("experiment", help="preset name or path to an experiment .toml")
    p.add_argument("-o", "--output", type=Path, help="write it to this file instead of stdout")
    p.set_defaults(func=cmd_a2l)
    return p


def cmd_a2l(a: argparse.Namespace) -> int:
    from hil import load_experiment
    from hil.running.plan import RunPlan
    from hil.running.xcp_a2l import a2l_for
    exp = load_experiment(a.experiment)
    if exp.is_sweep:
        raise HilError(f"{exp.source}: a sweep; give one of its variants (its targets differ)")
    text = a2l_for(RunPlan.of(exp))
    if a.output is None:
        sys.stdout.write(text)
    else:
        try:
            a.output.write_text(text)
        except OSError as exc:
            raise HilError(f"cannot write {a.output}: {exc.strerror or exc}") from None
        print(f"{a.output}: {exp.name}'s target, {text.count('/begin MEASUREMENT')} measurements, "
              f"{text.count('/begin CHARACTERISTIC')} calibration parameters", file=sys.stderr)
    if not exp.config["xcp"]["enabled"]:
        print(f"note: {exp.name} has no [xcp] enabled = true: its target serves no XCP as it stands",
              file=sys.stderr)
    return 0
