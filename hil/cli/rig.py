"""``hil rig``: an experiment with the nodes as separate processes on a named bus; ``hil bench``:
the same without the virtual target (your own target answers on the bus, docs/protocol.md)."""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from hil.cli.options import (
    _nonneg_int,
    _socket_bytes,
    add_run_options,
    check_run_args,
    cpus_arg,
    load_single_run,
    write_report_unless,
)
from hil.errors import HilError, OutputError


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``hil rig``."""
    return _add(sub, "rig", "run an experiment with the nodes as separate processes on a named bus",
                ("manager", "target", "bench"))


def add_bench_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``hil bench``."""
    return _add(sub, "bench", "run the bench, the experiment's schedule and the logger on a named bus, "
                "for a target that is not the rig's (docs/protocol.md)", ("manager", "bench"))


def _add(sub: Any, name: str, help_: str, roles: tuple[str, ...]) -> argparse.ArgumentParser:
    g = sub.add_parser(name, help=help_)
    g.set_defaults(roles=roles)
    g.add_argument("experiment", help="experiment TOML file or preset name")
    g.add_argument("--bus", required="target" not in roles, default=None,
                   help="INTERFACE:CHANNEL, e.g. socketcan:vcan0, hil_uds:rig"
                        + ("" if "target" not in roles else " (default: a hil_uds channel of its own)"))
    add_run_options(g, "--out")
    g.add_argument("--clock", choices=["lockstep", "wall"], default="lockstep",
                   help="lockstep virtual time (default) or paced by the real clock at the board's rate")
    g.add_argument("--overrun", choices=["queue", "count", "stop"], default="queue",
                   help="wall clock: late samples run back to back (queue), realign and count (count), "
                        "or stop after --max-overruns (stop)")
    g.add_argument("--max-overruns", type=_nonneg_int, default=100)
    g.add_argument("--cpus", type=cpus_arg, default=None, metavar="auto|none|LIST",
                   help="wall clock: the cores of the node processes, in order bench (with the schedule and "
                        "the logger), then target (default auto: one allowed core each where there are enough)")
    g.add_argument("--wait", choices=["auto", "poll", "sleep"], default="auto",
                   help="wall clock: how a node waits for its socket: poll it (a core each at 100 %%, no wake-up "
                        "latency) or sleep in it; auto: poll where a node has a core of its own and no --realtime")
    g.add_argument("--realtime", action="store_true",
                   help="wall clock: run the nodes under SCHED_FIFO (needs root, CAP_SYS_NICE or an rtprio "
                        "limit; where refused the run says so and goes on as ordinary processes)")
    g.add_argument("--rx-buffer", type=_socket_bytes, default=None, metavar="BYTES",
                   help="the logger's socket receive buffer on SocketCAN (default 4 MiB; the kernel may cap "
                        "it, and the run says so)")
    g.add_argument("--allow-loss", action="store_true",
                   help="exit 0 even if the trace lost frames (the loss is still counted and reported)")
    add_run_options(g, "--trace-format", "--signals-format", "--seed", "--duration", "--no-figures",
                    "--no-report")
    g.set_defaults(func=cmd_rig)
    return g


def cmd_rig(a: argparse.Namespace) -> int:
    """Run the rig, write the report, print a summary; 1 if the run did not complete or its trace
    lost frames (unless ``--allow-loss``)."""
    from hil.running.loss import loss_line
    from hil.running.multiproc import parse_bus, run_rig
    if a.clock == "lockstep":     # the wall clock's options would be ignored: say so, as --realtime does
        given = [f for f, v, default in (("--overrun", a.overrun, "queue"), ("--max-overruns", a.max_overruns, 100),
                                         ("--cpus", a.cpus, None), ("--wait", a.wait, "auto")) if v != default]
        if given:
            raise HilError(f"{', '.join(given)}: only with --clock wall (a lockstep run has no overruns, "
                           "pins no core and waits for each frame)")
    if a.bus is None:           # hil rig: a private hil_uds channel (no SocketCAN needed)
        a.bus = f"hil_uds:rig{os.getpid()}"
    parse_bus(a.bus)
    exp = load_single_run(a)
    out = check_run_args(a, exp)       # run_rig checks that the bus opens before it writes anything
    x = exp.config["xcp"]
    if x["enabled"] and x["hold"] and "target" in a.roles and a.clock == "lockstep":
        print(f"hil rig: {exp.name}: [xcp] hold: the first task waits for an XCP master to start DAQ (XCP_Cmd "
              f"0x720 on {a.bus}; at most {x['hold_timeout']:g} s)", file=sys.stderr, flush=True)
    if "target" not in a.roles:
        print(f"hil bench: {exp.name} on {a.bus} ({a.clock}): waiting for a target's TGT_Status heartbeat "
              f"(docs/protocol.md)", file=sys.stderr, flush=True)
    res = run_rig(exp, out, a.bus, clock=a.clock, trace_format=a.trace_format, roles=a.roles,
                  signals_format=a.signals_format, figures=not a.no_figures, overrun=a.overrun,
                  max_overruns=a.max_overruns, log=lambda s: print(s, file=sys.stderr),
                  cpus=a.cpus, realtime=a.realtime, wait=a.wait,
                  **({"rx_buffer": a.rx_buffer} if a.rx_buffer else {}))
    write_report_unless(a, out)
    m = res.metrics
    print(f"{exp.name} on {a.bus} ({a.clock}): {m['samples']} samples, {m['sim_time_s']:.3f} s simulated in "
          f"{m['wall_time_s']:.2f} s (real-time factor {m['real_time_factor'] or 0:.2f}), ended: {m['ended']}")
    from hil.results import xcp
    from hil.results.wallclock import summary_lines
    for line in summary_lines(m) + xcp.summary_lines(m):
        print(line)
    print(f"  exit codes {m['nodes']['exit_codes']}; wrote {res.trace}, {out / 'metrics.json'}")
    sys.stdout.flush()
    from hil.results.report import plugin_warnings
    for w in m.get("bus", {}).get("warnings", []) + plugin_warnings(m) + xcp.warnings(m):
        print(f"  warning: {w}", file=sys.stderr)
    lost = loss_line(m.get("frame_loss", {}))
    if lost:
        print(f"  warning: {lost}; trace_complete: {str(m.get('trace_complete')).lower()} in metrics.json"
              + (" (allowed by --allow-loss)" if a.allow_loss else ""), file=sys.stderr)
    if m["ended"] == "write_error":         # as hil run: exit 2, the file named
        raise OutputError(f"{m.get('error')}; the trace so far and run.json are in {out}")
    if m["ended"] != "completed":
        return 1
    return 0 if m.get("trace_complete") is not False or a.allow_loss else 1
