"""What the target's XCP slave costs its task (issue 17), measured in one run.

    python benchmarks/xcp_cost.py [--duration 2] [--json FILE]

- **per call**: the slave's work after each task (``XcpOnCan.after_task``: the events due, the
  DTOs packed and handed to the bus, here a bus that drops them) in us, with no DAQ running and
  with the most DAQ the default bus budget lets run (``dto_rate`` 1000/s: one ODT of 15 FLOAT32
  variables on the 1 ms event), for the ECKF bench (10 kHz) and the HGO bench (4 kHz);
- **whole run**: ``hil run`` in one process, the same experiment without ``[xcp]``, with it and
  no master, and with that DAQ running from the first sample (held until a master made of raw
  commands has started it; the hold is not in the run's wall time), each in a process of its own,
  in turn, five times, the fastest of each: the real-time factors, and what XCP adds per sample.

Writes JSON (default benchmarks/results/xcp_cost.json).
"""

from __future__ import annotations

import argparse
import json
import platform
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from firmware_model.xcp.constants import Cmd  # noqa: E402
from firmware_model.xcp.target_map import target_memory  # noqa: E402
from hil import load_experiment  # noqa: E402
from hil.experiment.model import Experiment  # noqa: E402
from hil.running import nodes  # noqa: E402
from hil.running.inprocess import run_experiment  # noqa: E402
from hil.running.plan import RunPlan  # noqa: E402

U32 = struct.Struct("<I")
PRESETS = ("eckf_exp_fig7", "hgo_fig3_4")


def experiment(preset: str, duration: float, xcp: bool) -> Experiment:
    d = load_experiment(preset).to_dict()
    d["xcp"] = {"enabled": xcp, "hold": xcp}
    d["target"]["report_timing"] = False
    return Experiment.from_dict(d, preset).truncated(duration)


def daq_commands(mem) -> list[bytes]:
    """CONNECT and a DAQ list on the 1 ms event, one ODT of 15 FLOAT32 measurements, started."""
    floats = [v for v in mem.variables if v.dtype == "FLOAT32_IEEE" and not v.writable][:15]
    out = [bytes((Cmd.CONNECT, 0)), bytes((Cmd.FREE_DAQ,)), bytes((Cmd.ALLOC_DAQ, 0, 1, 0)),
           bytes((Cmd.ALLOC_ODT, 0, 0, 0, 1))]
    out += [bytes((Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, j, 15)) for j in range(1)]
    for j in range(1):
        out.append(bytes((Cmd.SET_DAQ_PTR, 0, 0, 0, j, 0)))
        out += [bytes((Cmd.WRITE_DAQ, 0xFF, 4, 0)) + U32.pack(v.address) for v in floats[15 * j:15 * j + 15]]
    out += [bytes((Cmd.SET_DAQ_LIST_MODE, 0x00, 0, 0, 1, 0, 1, 0)), bytes((Cmd.START_STOP_DAQ_LIST, 2, 0, 0)),
            bytes((Cmd.START_STOP_SYNCH, 1))]
    return out


class _NullBus(can.BusABC):
    def __init__(self) -> None:
        super().__init__(channel="null")
        self._is_shutdown = True        # nothing to shut down

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def _recv_internal(self, timeout: float | None):
        return None, False


def per_call(preset: str, n: int = 200_000) -> dict:
    """us per after_task call: DAQ off, and the budget's most DAQ."""
    plan = RunPlan.of(experiment(preset, 1.0, True))
    bus = _NullBus()
    node = nodes.target_node(plan, bus, __import__("dbc.codec").codec.RigCodec())
    x = node.xcp
    out = {}
    for label, cmds in (("idle", []), ("daq_1000_per_s", daq_commands(target_memory(node.app, node)))):
        for c in cmds:
            assert (r := x.slave.command(c)) is None or r[0] == 0xFF, (c, r)
        t0 = time.perf_counter_ns()
        for k in range(n):
            x.after_task(k, 0.0)
        out[label] = (time.perf_counter_ns() - t0) / n / 1e3
    out["dtos"] = x.slave.daq.dtos
    return out


def one_run(preset: str, label: str, duration: float) -> dict:
    """One whole run in this process (a fresh one: ``--one``): no_xcp, xcp_idle or xcp_daq."""
    xcp, daq = label != "no_xcp", label == "xcp_daq"
    exp = experiment(preset, duration, xcp)
    if xcp and not daq:
        d = exp.to_dict()
        d["xcp"]["hold"] = False
        exp = Experiment.from_dict(d, preset)
    cmds = daq_commands(target_memory(nodes.application(RunPlan.of(exp)))) if daq else []

    def client(bus):
        for c in cmds:
            bus.send(can.Message(arbitration_id=0x720, is_extended_id=False, is_fd=True,
                                 data=c + bytes(max(0, 8 - len(c)))))
    with tempfile.TemporaryDirectory() as tmp:
        m = run_experiment(exp, Path(tmp) / label, xcp_client=client if daq else None).metrics
    return {"wall_s": m["wall_time_s"], "cpu_s": m["cpu_time_s"], "rtf": m["real_time_factor"],
            "samples": m["samples"], "dtos": (m.get("xcp") or {}).get("dtos", 0)}


def whole_run(preset: str, duration: float, repeats: int = 5) -> dict:
    """Each configuration in a process of its own (a run's heap grows the next one's collections),
    in turn, ``repeats`` times; the fastest of each."""
    rows: dict = {}
    for _ in range(repeats):
        for label in ("no_xcp", "xcp_idle", "xcp_daq"):
            out = subprocess.run([sys.executable, __file__, "--one", preset, label, str(duration)],
                                 capture_output=True, text=True, check=True).stdout
            row = json.loads(out.strip().splitlines()[-1])
            if label not in rows or row["wall_s"] < rows[label]["wall_s"]:
                rows[label] = row
    n = rows["no_xcp"]["samples"]
    for label in ("xcp_idle", "xcp_daq"):
        rows[label]["added_us_per_sample"] = (rows[label]["wall_s"] - rows["no_xcp"]["wall_s"]) / n * 1e6
        rows[label]["rtf_ratio"] = rows[label]["rtf"] / rows["no_xcp"]["rtf"]
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=2.0)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--one", nargs=3, metavar=("PRESET", "LABEL", "DURATION"), help=argparse.SUPPRESS)
    p.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" / "xcp_cost.json")
    a = p.parse_args()
    if a.one:
        print(json.dumps(one_run(a.one[0], a.one[1], float(a.one[2]))))
        return 0
    out = {"machine": platform.platform(), "python": platform.python_version(), "duration_s": a.duration}
    for preset in PRESETS:
        out[preset] = {"per_call_us": per_call(preset), "whole_run": whole_run(preset, a.duration, a.repeats)}
        pc, wr = out[preset]["per_call_us"], out[preset]["whole_run"]
        print(f"{preset}: after_task {pc['idle']:.2f} us idle, {pc['daq_1000_per_s']:.2f} us with DAQ "
              f"(15 floats at 1 kHz); whole run RTF {wr['no_xcp']['rtf']:.2f} without XCP, "
              f"{wr['xcp_idle']['rtf']:.2f} idle ({wr['xcp_idle']['added_us_per_sample']:+.2f} us/sample), "
              f"{wr['xcp_daq']['rtf']:.2f} with DAQ ({wr['xcp_daq']['added_us_per_sample']:+.2f} us/sample, "
              f"{wr['xcp_daq']['dtos']} DTOs)")
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
