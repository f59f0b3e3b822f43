"""``hil report`` (the report of a run or a sweep) and ``hil compare`` (several runs side by side)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hil.cli.options import check_out_file, check_run_dir


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``hil report``."""
    rp = sub.add_parser("report", help="write RUN_DIR/report.html (a run or a sweep)")
    rp.add_argument("run_dir", type=Path)
    rp.set_defaults(func=cmd_report)
    return rp


def add_compare_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``hil compare``."""
    cp = sub.add_parser("compare", help="overlay several runs with their metrics side by side")
    cp.add_argument("run_dirs", type=Path, nargs="+")
    cp.add_argument("--out", type=Path, default=Path("compare") / "compare.html")
    cp.set_defaults(func=cmd_compare)
    return cp


def cmd_report(a: argparse.Namespace) -> int:
    """Write RUN_DIR/report.html."""
    from hil.results.report import write_report
    check_run_dir(a.run_dir)
    print(f"wrote {write_report(a.run_dir)}")
    return 0


def cmd_compare(a: argparse.Namespace) -> int:
    """Write the comparison page of the run directories."""
    from hil.results.report import write_comparison
    for d in a.run_dirs:
        check_run_dir(d)
    check_out_file(a.out, "--out", {"html": "an HTML page", "htm": "an HTML page"})
    print(f"wrote {write_comparison(a.run_dirs, a.out)}")
    return 0
