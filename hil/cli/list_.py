"""``hil list``: the shipped experiment presets, realism profiles and the estimators that can run
(built-in and installed plug-ins; ``list_``: not the builtin)."""

from __future__ import annotations

import argparse
from typing import Any


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``hil list``."""
    ls = sub.add_parser("list", help="list the experiment presets, realism profiles and estimators "
                                     "(with installed plug-ins)")
    ls.set_defaults(func=cmd_list)
    return ls


def cmd_list(a: argparse.Namespace) -> int:
    """Print each preset (board, motor, duration, description), each realism profile, then each
    estimator with where it comes from."""
    import tomllib

    from experiments import presets
    for name, path in presets().items():
        with open(path, "rb") as f:
            d = tomllib.load(f)
        desc = " ".join(str(d.get("description", "")).split())
        print(f"{name:28s} {d.get('board', '?'):7s} {d.get('motor', '?'):11s} {d.get('duration', '?')} s")
        if desc:
            print(f"    {desc}")
    from hil.experiment import profiles
    print("\nrealism profiles (profile = \"NAME\" in an experiment; docs/realism.md):")
    for name, path in profiles().items():
        with open(path, "rb") as f:
            desc = " ".join(str(tomllib.load(f).get("description", "")).split())
        print(f"{name}\n    {desc}")
    from firmware_model.estimators import GROUP, available
    print(f"\nestimators ([target] estimators = [...]; plug-ins: entry-point group {GROUP!r}, docs/plugins.md):")
    for src in available():
        print(f"{src.name:28s} {src.kind}: {src.origin}")
    return 0
