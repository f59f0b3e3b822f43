"""What the CAN bus does to the loops, and what emulating it costs (issue 14).

    python benchmarks/bus_delay.py [--json OUT] [--repeat 3] [--cost-duration 1.0] [--full]

1. Cost: the same preset on the same layout with ``[can] wire_time`` on and off, run in turn
   ``--repeat`` times (a busy spell hits both); the loop's CPU time per sample, best of the
   repeats, and the ratio (the real-time factor lost to the emulated wires).
2. Delay: each loop run three ways, on an ideal bus (``wire_time = false``: the duties always
   in force one period after their sample), on the emulated bus with the firmware designed for
   the bus's delay (``output_delay`` from the budget), and on the emulated bus with a firmware
   designed for one period (``output_delay = 1``): the speed-tracking and estimation errors in
   the steady state, and how many duties came late. ``--full`` runs the presets' whole duration
   (eckf_exp_fig7 is 17 s); else the first ``--delay-duration`` seconds.
3. Wires (``--only wires``): the wires alone. The calls a preset's run makes on its
   :class:`~hil.interfaces.wire.Wires` (each frame queued, each channel run) are recorded, then
   replayed on fresh wires whose receivers do nothing: the emulation's own cost per sample,
   without the rig around it, beside the loop's ideal-bus cost per sample of the same run.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from can import Message

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import hil.interfaces.wire as wire_mod
from hil import load_experiment
from hil.running.inprocess import run_experiment

COST = ("eckf_exp_fig7", "hgo_fig3_4")
DELAY = ("eckf_sensored_step", "eckf_exp_fig7", "hgo_sensorless", "hgo_fig3_4")


def _variant(name: str, duration: float | None, **can: Any) -> Any:
    exp = load_experiment(name)
    d = exp.to_dict()
    for k, v in can.items():
        if k == "output_delay":
            d["target"]["output_delay"] = v
        else:
            d["can"][k] = v
    d["target"]["report_timing"] = False
    e = type(exp).from_dict(d, exp.source)
    return e.truncated(duration) if duration else e


def _run(exp: Any) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        return run_experiment(exp, tmp).metrics


def cost(repeat: int, duration: float) -> dict[str, Any]:
    out = {}
    for name in COST:
        best = {True: math.inf, False: math.inf}
        for _ in range(repeat):
            for wire in (True, False):
                m = _run(_variant(name, duration, wire_time=wire))
                best[wire] = min(best[wire], m["cpu_time_s"] / m["samples"])
        out[name] = {"us_per_sample_wire": best[True] * 1e6, "us_per_sample_ideal": best[False] * 1e6,
                     "ratio": best[True] / best[False]}
        print(f"{name}: {best[True] * 1e6:.1f} us/sample with wire time, {best[False] * 1e6:.1f} ideal: "
              f"x{best[True] / best[False]:.3f}", flush=True)
    return out


def _record_calls(name: str, duration: float) -> tuple[list[tuple], Any, dict[int, int], int]:
    """The Wires calls of one run: ("s", sender, id, data, ready), ("u", t), ("r", channel, t, stop)."""
    calls: list[tuple] = []
    senders: dict[int, int] = {}
    made: list[Any] = []
    submit, until, run = wire_mod.Wires.submit, wire_mod.Wires.run_until, wire_mod.WireChannel.run
    init = wire_mod.Wires.__init__

    def rec_init(self: Any, channels: Any, route: Any) -> None:
        init(self, channels, route)
        made.append((channels, dict(route)))

    def rec_submit(self: Any, sender: Any, deliver: Any, msg: Any, data: bytes, ready: float) -> bool:
        calls.append(("s", senders.setdefault(id(sender), len(senders)), msg.arbitration_id, bytes(data),
                      msg.is_fd, msg.bitrate_switch, ready))
        return submit(self, sender, deliver, msg, data, ready)

    def rec_until(self: Any, t: float) -> None:
        calls.append(("u", t))
        until(self, t)

    def rec_run(self: Any, t: float, stop_id: int = -1) -> bool:
        if stop_id >= 0:
            calls.append(("r", self.index, t, stop_id))
        return run(self, t, stop_id)

    wire_mod.Wires.__init__, wire_mod.Wires.submit = rec_init, rec_submit
    wire_mod.Wires.run_until, wire_mod.WireChannel.run = rec_until, rec_run
    try:
        m = _run(_variant(name, duration))
    finally:
        wire_mod.Wires.__init__, wire_mod.Wires.submit = init, submit
        wire_mod.Wires.run_until, wire_mod.WireChannel.run = until, run
    channels, route = made[-1]
    return calls, channels, route, m["samples"]


def _replay(calls: list[tuple], channels: Any, route: dict[int, int]) -> float:
    """CPU seconds to replay ``calls`` on fresh wires (receivers that do nothing)."""
    w = wire_mod.Wires(channels, route)
    senders = [object() for _ in range(16)]
    msgs = iter([Message(arbitration_id=c[2], data=c[3], is_fd=c[4], bitrate_switch=c[5], check=False)
                 for c in calls if c[0] == "s"])

    def deliver(msg: Any) -> None:
        pass

    sub, until, chans = w.submit, w.run_until, w.channels
    t0 = time.process_time()
    for c in calls:
        if c[0] == "s":
            sub(senders[c[1]], deliver, next(msgs), c[3], c[6])
        elif c[0] == "u":
            until(c[1])
        else:
            chans[c[1]].run(c[2], c[3])
    until(math.inf)
    return time.process_time() - t0


def wires_alone(repeat: int, duration: float) -> dict[str, Any]:
    out = {}
    for name in COST:
        calls, channels, route, n = _record_calls(name, duration)
        frames = sum(1 for c in calls if c[0] == "s")
        ideal = min(_run(_variant(name, duration, wire_time=False))["cpu_time_s"] for _ in range(repeat))
        alone = min(_replay(calls, channels, route) for _ in range(max(repeat, 3)))
        out[name] = {"samples": n, "frames": frames, "wires_us_per_sample": alone / n * 1e6,
                     "wires_us_per_frame": alone / frames * 1e6, "loop_ideal_us_per_sample": ideal / n * 1e6,
                     "wires_over_loop": alone / ideal}
        print(f"{name}: the wires alone {alone / n * 1e6:.1f} us/sample ({alone / frames * 1e6:.2f} us/frame, "
              f"{frames / n:.1f} frames/sample), the loop on an ideal bus {ideal / n * 1e6:.1f} us/sample: "
              f"{alone / ideal:.3f} of it", flush=True)
    return out


def _errors(m: dict[str, Any]) -> dict[str, Any]:
    st = m["estimation"].get("steady", {})
    est = {k: v["speed_error"]["rms"] for k, v in st.items() if isinstance(v, dict) and "speed_error" in v}
    win = {w: {k: {"mean": v["speed_error"]["mean"], "rms": v["speed_error"]["rms"]}
               for k, v in d.items() if isinstance(v, dict) and "speed_error" in v}
           for w, d in m["estimation"].get("windows", {}).items()}
    return {"speed_tracking_rms": m["speed_tracking"].get("steady", {}).get("rms"), "windows": win,
            "speed_tracking_max": m["speed_tracking"].get("steady", {}).get("max_abs"),
            "estimator_speed_rms": est, "ended": m["ended"],
            "pwm_deferred": m["nodes"]["bench"].get("pwm_deferred"), "samples": m["samples"]}


def delay(duration: float | None) -> dict[str, Any]:
    out = {}
    for name in DELAY:
        rows = {}
        for label, can in (("ideal bus", {"wire_time": False}), ("CAN, firmware for its delay", {}),
                           ("CAN, firmware for 1 period", {"output_delay": 1})):
            try:
                rows[label] = _errors(_run(_variant(name, duration, **can)))
            except Exception as exc:      # a loop lost (a trip) is a result too
                rows[label] = {"error": f"{type(exc).__name__}: {exc}"}
            print(f"{name:20s} {label:30s} {rows[label]}", flush=True)
        out[name] = rows
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cost-duration", type=float, default=1.0)
    ap.add_argument("--delay-duration", type=float, default=3.0)
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--only", choices=("cost", "delay", "wires"))
    a = ap.parse_args()
    res: dict[str, Any] = {}
    if a.only in (None, "cost"):
        res["cost"] = cost(a.repeat, a.cost_duration)
    if a.only in (None, "wires"):
        res["wires"] = wires_alone(a.repeat, a.cost_duration)
    if a.only in (None, "delay"):
        res["delay"] = delay(None if a.full else a.delay_duration)
    if a.json:
        a.json.write_text(json.dumps(res, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
