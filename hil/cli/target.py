"""``hil target``: only the virtual target (the DS1103/DS1104-style board) on a named bus, for a
bench that is not the rig's, or for ``hil bench`` started apart (docs/protocol.md)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from typing import Any

from hil.cli.options import add_run_options, check_out_dir, cpu_arg, default_out, dir_arg, load_single_run
from hil.errors import HilError


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register ``hil target``."""
    g = sub.add_parser("target", help="run only the virtual target of an experiment on a named bus")
    g.add_argument("experiment", help="experiment TOML file or preset name")
    g.add_argument("--bus", required=True, help="INTERFACE:CHANNEL, e.g. socketcan:vcan0, hil_uds:rig")
    g.add_argument("--out", type=dir_arg, default=None,
                   help="directory for the target's results (default runs/NAME-target)")
    g.add_argument("--clock", choices=["lockstep", "wall"], default="lockstep",
                   help="the bench's clock: lockstep (it waits for the duties) or wall; sets the target's "
                        "timeouts (docs/protocol.md)")
    g.add_argument("--cpu", type=cpu_arg, default=None, help="wall clock: pin the target to this CPU")
    g.add_argument("--realtime", action="store_true", help="wall clock: SCHED_FIFO (the run says if refused)")
    g.add_argument("--poll", action="store_true",
                   help="wall clock: poll the socket instead of sleeping in it (give it a core of its own)")
    add_run_options(g, "--seed", "--duration")
    g.set_defaults(func=cmd_target)
    return g


def cmd_target(a: argparse.Namespace) -> int:
    """Run the target until the bench says DONE (0), goes away (3) or Ctrl-C / SIGTERM (4)."""
    from hil.running import node
    from hil.running.multiproc import check_bus_opens, parse_bus
    from hil.running.node_target import TargetProcess
    from hil.running.plan import RunPlan
    interface, channel = parse_bus(a.bus)
    exp = load_single_run(a)
    if a.clock == "wall":
        from hil.running.multiproc import check_no_hold
        check_no_hold(exp)
    RunPlan.of(exp, emulated=False)         # a configuration the target refuses: an error now
    check_bus_opens(a.bus, interface, channel)
    out = check_out_dir(a.out or default_out(exp.name, "-target"), "--out" if a.out else "output directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "experiment.json").write_text(json.dumps(exp.to_dict(), indent=2) + "\n")
    except OSError as exc:
        raise HilError(f"cannot prepare the output directory {out}: {exc}") from None
    if (a.cpu is not None or a.realtime or a.poll) and a.clock != "wall":
        raise HilError("--cpu, --realtime and --poll are for --clock wall (a lockstep target keeps virtual time)")
    ns = argparse.Namespace(dir=str(out), interface=interface, channel=channel, clock=a.clock, wait_logger=False,
                            poll=a.poll)
    signal.signal(signal.SIGTERM, node._Stop.on_signal)
    signal.signal(signal.SIGINT, node._Stop.on_signal)
    target = TargetProcess(ns)
    if a.clock == "wall":
        from hil.running.realtime import apply
        try:
            target.realtime = apply(a.cpu, a.realtime)
        except OverflowError:
            raise HilError(f"--cpu {a.cpu}: not a CPU number") from None
        for msg in target.realtime["messages"]:
            print(f"hil target: {msg}", file=sys.stderr)
    if exp.config["xcp"]["enabled"] and exp.config["xcp"]["hold"]:
        print(f"hil target: [xcp] hold: the first task waits for an XCP master to start DAQ (at most "
              f"{exp.config['xcp']['hold_timeout']:g} s)", file=sys.stderr)
    print(f"hil target: {exp.name} ({exp.board}) on {a.bus} ({a.clock}): waiting for the bench", file=sys.stderr,
          flush=True)
    code = target.run()
    stats = json.loads((out / "node-target.json").read_text()) if (out / "node-target.json").exists() else {}
    said = {node.EXIT_DONE: "the bench said DONE", node.EXIT_PEER_LOST: "the bench went away",
            node.EXIT_STOPPED: "stopped"}.get(code, f"exit {code}")
    from dbc.protocol import TargetFault, TargetState
    state, fault = stats.get("state"), stats.get("fault")
    state = TargetState(state).name if state in TargetState._value2member_map_ else state
    fault = TargetFault(fault).name if fault in TargetFault._value2member_map_ else fault
    print(f"hil target: {said}: {stats.get('samples', 0)} samples, state {state}, fault {fault}; results in {out}")
    return code
