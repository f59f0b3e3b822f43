"""Soak run: minutes of the ECKF bench at 10 kHz with random faults on the wire.

    python benchmarks/soak.py [--minutes 1] [--rate 2e-4] [--seed 7] [--json PATH]

The drive (sensored FOC with the ECKF beside it, DS1103 at 10 kHz) runs speed steps between
50 and 120 rad/s with powder-brake load steps, while every kind of frame fault (drop,
delay, duplicate, reorder, corrupt, error_frame) hits BENCH_Adc and TGT_Pwm at ``rate`` per frame and
either node goes off the bus for 0.3 ms about every 5 s. It reports the frames sent, received
and lost, what the receivers detected against what was injected
(:func:`hil.running.faults.detection_check`), the final states, and reads the trace file back to
check that it holds every frame that reached the bus; and samples its own resident set every
0.5 s, so that memory that grows with the run shows (flat: at most 10 % from a quarter of the
sample loop to its end). The loop is what must not grow; the results phase after it holds a few
whole columns at a time (docs/performance.md) and is reported apart, with the overall peak.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil import Experiment  # noqa: E402
from hil.running.faults import random_faults  # noqa: E402
from hil.running.inprocess import run_experiment  # noqa: E402
from hil.traces.readers import read_frames  # noqa: E402


def soak_experiment(minutes: float, rate: float, seed: int, wire_time: bool = False) -> Experiment:
    """The soak; on the ideal bus by default (each injected loss is then exactly one missing
    sample), with ``wire_time`` on the emulated CAN bus (where a frame that goes out late also
    delays the next, so the receivers may count more than was injected)."""
    duration = 60.0 * minutes
    schedule = [{"t": 0.0, "mode": "RUN", "flux": 1.0, "speed": 0.0}]
    t, j = 1.0, 0
    while t < duration - 0.5:
        schedule.append({"t": round(t, 3), "speed": (50.0, 120.0)[j % 2], "load": (1.0, 3.0, 0.0)[j % 3]})
        t += 2.0
        j += 1
    return Experiment.from_dict({
        "name": f"soak_{minutes:g}min", "board": "DS1103", "motor": "alonge2014", "duration": duration,
        "seed": seed, "target": {"estimators": ["eckf"], "report_timing": False},
        "can": {"wire_time": wire_time},
        "sensors": {"current_noise": 0.03},
        "schedule": schedule, "faults": random_faults(duration, rate, seed)}, "benchmarks/soak.py")


class RssSampler(threading.Thread):
    """This process's resident set (MB) every ``every`` seconds while the soak runs."""

    def __init__(self, every: float = 0.5) -> None:
        super().__init__(daemon=True)
        self.every, self.curve, self.stop = every, [], threading.Event()
        self.t0 = time.perf_counter()

    def run(self) -> None:
        while not self.stop.wait(self.every):
            for line in Path("/proc/self/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    self.curve.append((round(time.perf_counter() - self.t0, 1), int(line.split()[1]) / 1024))

    def summary(self, loop_end: float) -> dict:
        """The loop's curve (the samples taken by ``loop_end``, s from the start) at a quarter, half
        and 95 % of it, its growth, the largest sample after it (the results phase) and the peak."""
        c = [x for x in self.curve if x[0] <= loop_end]
        after = [m for t, m in self.curve if t > loop_end]
        if len(c) < 4:
            return {"samples": len(c)}
        q = {f: c[min(len(c) - 1, int(f * len(c)))][1] for f in (0.25, 0.5, 0.95)}
        return {"samples": len(c), "rss_mb_25": q[0.25], "rss_mb_50": q[0.5], "rss_mb_95": q[0.95],
                "growth_25_to_95": q[0.95] / q[0.25] - 1.0, "results_max_mb": max(after, default=None),
                "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


FLAT = 0.10     # memory is flat: it grows by at most 10 % from a quarter of the loop to its end


def soak(minutes: float, rate: float, seed: int, out: Path, wire_time: bool = False) -> dict:
    exp = soak_experiment(minutes, rate, seed, wire_time)
    rss = RssSampler()
    rss.start()
    t0 = time.perf_counter()
    res = run_experiment(exp, out)
    wall = time.perf_counter() - t0
    rss.stop.set()
    m = res.metrics
    proc = m.get("process", {})
    loop_end = (t0 - rss.t0) + proc.get("build_s", 0.0) + proc.get("loop_s", wall)
    f = m["faults"]
    traced = Counter(msg.arbitration_id for msg in read_frames(res.trace) if not msg.is_error_frame)
    names = {int(k, 16) if isinstance(k, str) and k.startswith("0x") else k: k for k in f["frames_on_wire"]}
    from dbc.codec import RigCodec
    codec = RigCodec()
    on_wire = {codec[n].frame_id: c for n, c in f["frames_on_wire"].items()}
    file_missing = {codec.by_id[i].name: c - traced.get(i, 0) for i, c in on_wire.items() if traced.get(i, 0) != c}
    del names
    rx_b, rx_t = f["detected"]["bench_rx"], f["detected"]["target_rx"]
    received = sum(c["received"] for c in list(rx_b.values()) + list(rx_t.values()))
    return {
        "simulated_s": m["sim_time_s"], "wall_s": wall, "real_time_factor": m["sim_time_s"] / wall,
        "rate_per_frame": rate, "seed": seed, "wire_time": wire_time,
        "frames_sent": sum(on_wire.values()), "frames_in_trace_file": sum(traced.values()),
        "frames_received_by_nodes": received,
        "injected": f["injected"], "events": f["events_total"],
        "check": f["check"],
        "frames_missing_from_trace_file": file_missing,
        "final": {"bench_state": m["nodes"]["bench"]["state"], "target_state": m["nodes"]["target"]["state"],
                  "target_trips": m["nodes"]["target"]["trips"], "ended": m["ended"]},
        "speed_tracking_rms": m["speed_tracking"].get("steady", {}).get("rms"),
        "memory": rss.summary(loop_end),
        "rig_frame_loss": {k: m[k] for k in ("frame_loss", "trace_complete") if k in m},
        "recorder": m["nodes"].get("recorder", {}),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=1.0)
    ap.add_argument("--rate", type=float, default=2e-4, help="probability per frame of each fault kind")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" / "soak.json")
    ap.add_argument("--wire-time", action="store_true", help="on the emulated CAN bus (default: the ideal bus)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        r = soak(a.minutes, a.rate, a.seed, Path(tmp) / "soak", a.wire_time)
    print(f"soak: {r['simulated_s']:.0f} s simulated at 10 kHz in {r['wall_s']:.0f} s "
          f"(real-time factor {r['real_time_factor']:.2f}), seed {r['seed']}, rate {r['rate_per_frame']:g}/frame")
    print(f"frames sent {r['frames_sent']}, in the trace file {r['frames_in_trace_file']}, "
          f"received by the nodes {r['frames_received_by_nodes']}; fault events {r['events']}")
    for k, v in sorted(r["injected"].items()):
        print(f"  injected {k:28s} {v}")
    print(f"  {'':28s}   injected  detected")
    for k, v in r["check"]["rows"].items():
        print(f"  {k:30s} {v['injected']:8d} {v['detected']:9d}")
    print(f"every injected loss detected: {r['check']['all_detected']}; frames missing from the trace "
          f"file: {r['frames_missing_from_trace_file'] or 'none'}")
    print(f"final: bench state {r['final']['bench_state']}, target state {r['final']['target_state']}, "
          f"trips {r['final']['target_trips']}, ended {r['final']['ended']}")
    mem = r["memory"]
    flat = mem.get("growth_25_to_95", 0.0) <= FLAT
    if "rss_mb_25" in mem:
        res_mb = f"{mem['results_max_mb']:.0f} MB" if mem.get("results_max_mb") else "-"
        print(f"memory in the loop: {mem['rss_mb_25']:.0f} MB at a quarter, {mem['rss_mb_50']:.0f} MB at half, "
              f"{mem['rss_mb_95']:.0f} MB at its end ({100 * mem['growth_25_to_95']:+.1f} %; flat: {flat}); "
              f"results phase up to {res_mb}; peak {mem['peak_mb']:.0f} MB")
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(r, indent=2) + "\n")
    print(f"wrote {a.json}")
    return 0 if r["check"]["all_detected"] and not r["frames_missing_from_trace_file"] and flat else 1


if __name__ == "__main__":
    sys.exit(main())
