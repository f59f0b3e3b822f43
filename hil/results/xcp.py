"""The XCP slave's record of a run, as the CLI prints it (``metrics.json``'s ``xcp``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def summary_lines(m: Mapping[str, Any]) -> list[str]:
    """One line on the session (commands, errors, DTOs, writes), one per accepted write (at most 5),
    and the hold's outcome."""
    x = m.get("xcp")
    if not x:
        return []
    errs = ", ".join(f"{k} {v}" for k, v in sorted(x.get("error_codes", {}).items()))
    out = [f"  XCP: {x.get('commands', 0)} commands ({x.get('errors', 0)} refused{': ' + errs if errs else ''}), "
           f"{x.get('dtos', 0)} DTOs, {x.get('writes', 0)} calibration writes"
           f"{' (' + str(x['writes_refused']) + ' refused)' if x.get('writes_refused') else ''}; A2L "
           f"{x.get('a2l', x.get('a2l_error', '-'))}"]
    log = x.get("writes_log", [])
    for w in log[:5]:
        out.append(f"    sample {w['sample']} (t = {w['t']:.4f} s): {w['name']} {w['old']:.6g} -> {w['new']:.6g}")
    if len(log) > 5:
        out.append(f"    ... {len(log) - 5} more in metrics.json (xcp.writes_log)")
    h = x.get("hold")
    if h:
        where = "in" if h.get("in_wall_time", True) else "not in"
        out.append(f"  XCP hold: {h['result']} after {h['waited_s']:.2f} s of wall time ({where} the wall time above)")
    return out


def warnings(m: Mapping[str, Any]) -> list[str]:
    x = m.get("xcp") or {}
    out = []
    h = x.get("hold") or {}
    if h.get("result") == "timed out":
        out.append(f"XCP hold: no master started DAQ within {h['timeout_s']:g} s; the run went on without it")
    if x.get("client_error"):
        out.append(f"the XCP client raised {x['client_error']}")
    if x.get("session_end") == "timed out":
        out.append("the XCP client was still running when the run ended; its port was closed")
    return out
