"""Fault injection on the wire: a transport wrapper around one node's bus.

An experiment's ``[[faults]]`` entries (docs/experiments.md) become :class:`FaultSpec`; the
rig wraps each node's bus in a :class:`FaultyBus` that applies the faults of the frames the
node sends, as a faulty transceiver or driver would, so the trace holds what was really
on the bus (a dropped frame is not in it, a corrupted frame is, corrupted):

- ``drop``: the frame never reaches the bus;
- ``delay``: it goes out ``delay`` samples later (with the timestamp of when it goes out);
- ``duplicate``: it goes out twice;
- ``reorder``: it goes out after the next frame of the same ID;
- ``corrupt``: ``bits`` random payload bits are flipped (the E2E CRC must catch it: corruption
  the link layer did not see, as in a gateway or a driver);
- ``error_frame``: a bit error on the wire that the CAN controllers do see: they signal an error
  frame and the sender retransmits the frame, which arrives intact, late by the failed attempt
  and the error frame on a bus with wire time (:meth:`hil.interfaces.wire.Wires.hit_next`); on a
  bus without, the error frame is in the trace and the frame on time;
- ``bus_off``: the node is off the bus for ``duration`` s: it neither sends nor receives;
- ``stop``: the node stops for good at ``t`` (the rig stops calling it: a hung node).

A frame fault hits ``count`` consecutive frames of its ID from ``t`` on, or, with ``rate``,
each frame of the ID in [t, t + duration] with that probability (seeded from the
experiment's seed). Sensor faults are bench parameters (``fault.*``) in the schedule.

Time is the frames' own timestamps (virtual time t_k in lockstep): the wrapper needs no clock.
Every injected event is logged (:attr:`FaultyBus.events`) and every frame that reached the
wire is counted (:attr:`FaultyBus.wire`), so a run can check each fault against what the
receivers detected and the trace against what was sent.
"""

from __future__ import annotations

import random
from collections import Counter
from dataclasses import dataclass
from typing import Any

import can

from dbc.seq import MOD, SEQ_MOD

FRAME_KINDS = ("drop", "delay", "duplicate", "reorder", "corrupt", "error_frame")
NODE_KINDS = ("bus_off", "stop")
KINDS = FRAME_KINDS + NODE_KINDS
NODES = ("bench", "target", "hil")
# Which node sends which frame (the DBC's transmitters, as the rig's node names).
DBC_NODE = {"BENCH": "bench", "TARGET": "target", "HIL": "hil"}


@dataclass(frozen=True)
class FaultSpec:
    kind: str
    t: float
    node: str
    frame: str | None = None
    count: int = 1
    duration: float = 0.0
    rate: float = 0.0
    delay: int = 1
    bits: int = 1

    def describe(self) -> str:
        what = self.frame or self.node
        return f"{self.kind} {what} at {self.t:g} s"


class FaultyBus:
    """A node's bus with the faults of the frames it sends (see the module docstring)."""

    def __init__(self, bus: can.BusABC, faults: list[FaultSpec], frame_ids: dict[str, int],
                 T_s: float, seed: int = 0) -> None:
        self.bus = bus
        self.T_s = T_s
        self.rng = random.Random(seed)
        self.frame_faults: dict[int, list[list[Any]]] = {}
        self.off: list[tuple[int, int]] = []        # bus-off windows [k0, k1)
        for f in faults:
            k0 = round(f.t / T_s)
            if f.kind == "bus_off":
                self.off.append((k0, k0 + max(1, round(f.duration / T_s))))
            elif f.kind in FRAME_KINDS:
                k1 = k0 + max(1, round(f.duration / T_s)) if f.rate > 0 else None
                # [spec, first sample, last sample (rate) or None, frames left (count)]
                self.frame_faults.setdefault(frame_ids[f.frame], []).append([f, k0, k1, f.count])
        self.held: list[tuple[int, can.Message]] = []    # delayed: (release sample, frame)
        self.reorder: dict[int, can.Message] = {}         # frame id -> frame to send after the next
        self.events: list[dict[str, Any]] = []
        self.wire: Counter[int] = Counter()
        self.is_off = False

    # -- the bus interface the nodes use ------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        k = int(msg.timestamp / self.T_s + 1e-6)
        if self.held:
            self._release(k)
        off = self._off_at(k)
        if off:
            self._log("bus_off", msg, k)
            return
        faults = self.frame_faults.get(msg.arbitration_id)
        if faults:
            for entry in faults:
                spec, k0, k1, left = entry
                if k < k0:
                    continue
                if k1 is None:
                    if left <= 0:
                        continue
                    entry[3] = left - 1
                elif k >= k1 or self.rng.random() >= spec.rate:
                    continue
                self._apply(spec, msg, k)
                return
        self._wire(msg)
        pending = self.reorder.pop(msg.arbitration_id, None)
        if pending is not None:
            pending.timestamp = msg.timestamp
            self._wire(pending)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.bus.recv(timeout)
        if self.is_off:           # off the bus: what arrives is not received
            while msg is not None:
                msg = self.bus.recv(0.0)
            return None
        return msg

    def shutdown(self) -> None:
        self.bus.shutdown()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.bus, name)

    # -- internals -------------------------------------------------------------------------------
    def _off_at(self, k: int) -> bool:
        self.is_off = any(k0 <= k < k1 for k0, k1 in self.off)
        return self.is_off

    def set_sample(self, k: int) -> None:
        """The rig tells a wrapper the sample (for bus-off on the receive side and releases)."""
        if self.off:
            self._off_at(k)
        if self.held:
            self._release(k)

    def _wire(self, msg: can.Message) -> None:
        self.wire[msg.arbitration_id] += 1
        self.bus.send(msg)

    def _log(self, kind: str, msg: can.Message, k: int, **extra: Any) -> None:
        d = msg.data
        seq = d[0] | (d[1] << 8) if len(d) >= 2 else None
        self.events.append({"kind": kind, "id": msg.arbitration_id, "sample": k, "seq": seq, **extra})

    def _apply(self, spec: FaultSpec, msg: can.Message, k: int) -> None:
        kind = spec.kind
        self._log(kind, msg, k)
        if kind == "drop":
            return
        if kind == "duplicate":
            self._wire(msg)
            self._wire(msg)
        elif kind == "corrupt":
            bad = _copy(msg)
            data = bytearray(bad.data)
            nbits = len(data) * 8
            for bit in self.rng.sample(range(nbits), min(spec.bits, nbits)):
                data[bit // 8] ^= 1 << (bit % 8)
            bad.data = data
            self._wire(bad)
        elif kind == "error_frame":
            wire = getattr(self.bus, "wire", None)
            if wire is not None:
                wire.hit_next(self.bus, msg.arbitration_id)
            else:
                self.bus.send(can.Message(timestamp=msg.timestamp, is_error_frame=True, arbitration_id=0,
                                          dlc=0, check=False))
            self._wire(msg)
        elif kind == "delay":
            self.held.append((k + spec.delay, _copy(msg)))
        elif kind == "reorder":
            self.reorder[msg.arbitration_id] = _copy(msg)

    def _release(self, k: int) -> None:
        keep = []
        for due, m in self.held:
            if due <= k:
                m.timestamp = m.timestamp + (due - int(m.timestamp / self.T_s + 1e-6)) * self.T_s
                self._wire(m)
            else:
                keep.append((due, m))
        self.held = keep


def _copy(msg: can.Message) -> can.Message:
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, is_fd=msg.is_fd,
                       bitrate_switch=msg.bitrate_switch, data=bytearray(msg.data))


def specs(raw: list[dict[str, Any]], senders: dict[str, str]) -> list[FaultSpec]:
    """FaultSpecs of a validated experiment's ``faults``; ``senders`` maps frame names to the
    rig node that sends them (from the DBC)."""
    out = []
    for f in raw:
        frame = f.get("frame")
        node = f.get("node") or (senders.get(frame) if frame else None)
        out.append(FaultSpec(kind=f["kind"], t=f["t"], node=node, frame=frame,
                             count=f.get("count", 1), duration=f.get("duration", 0.0),
                             rate=f.get("rate", 0.0), delay=f.get("delay", 1), bits=f.get("bits", 1)))
    return out


LOSSY = ("drop", "corrupt", "delay", "reorder", "bus_off")


def detection_check(report: dict[str, Any]) -> dict[str, Any]:
    """Every injected fault against what the receivers detected, from a run's ``faults``
    section (metrics.json): the hot-path frames made unavailable at their sample (dropped,
    corrupted, delayed, reordered, sent during a bus-off) against the missing samples the
    receivers counted; corrupt frames against CRC errors; duplicates against repeats (those
    that come while their receiver is off the bus excepted: it does not hear them).

    A measurement that does not come also means no duties for that sample, so the bench's
    expected misses are the union of both. A late frame that is still the newest when the next
    PWM update comes is applied then (later than the design's delay, :mod:`host.bench_node`): the
    bench's count is its missing duties plus those. The duties of the last sample are never used, so
    they are left out. Exact when the faults hit only BENCH_Meas and TGT_Pwm (the soak)."""
    ev = report["events"]
    n = report["samples"]

    meas = report.get("meas", "BENCH_Meas")

    def seqs(frame: str, kinds: tuple[str, ...]) -> set[int]:
        """Samples (unwrapped from the Seq, 16 or 8 bits, by the sample the frame was sent in)."""
        mask = SEQ_MOD.get(frame, MOD) - 1
        return {e["sample"] - ((e["sample"] - e["seq"]) & mask)
                for e in ev if e["frame"] == frame and e["kind"] in kinds}
    meas_lost = seqs(meas, LOSSY)
    T_s = report["T_s"]
    off: dict[str, list[tuple[int, int]]] = {"bench": [], "target": []}
    for f in report["specs"]:     # a node off the bus hears no measurement either
        if f["kind"] == "bus_off":
            k0 = round(f["t"] / T_s)
            k1 = k0 + max(1, round(f["duration"] / T_s))
            meas_lost.update(range(k0, min(n, k1)))
            off.setdefault(f.get("node", ""), []).append((k0, k1))
    pwm_lost = seqs("TGT_Pwm", LOSSY) | meas_lost
    pwm_lost.discard(n - 1)
    det = report["detected"]
    # A corrupt or repeated frame that comes while its receiver is off the bus is not heard: not counted.
    receiver = {meas: "target", "TGT_Pwm": "bench"}

    def heard(e: dict[str, Any]) -> bool:
        return not any(k0 <= e["sample"] < k1 for k0, k1 in off.get(receiver[e["frame"]], ()))
    count = {(k, f): sum(1 for e in ev if e["kind"] == k and e["frame"] == f and heard(e))
             for k, f in (("corrupt", meas), ("corrupt", "TGT_Pwm"),
                          ("duplicate", meas), ("duplicate", "TGT_Pwm"))}
    rows = {
        "measurements missing (target)": (len(meas_lost), det["target_meas_missing"]),
        "duties missing (bench)": (len(pwm_lost), det["bench_pwm_missing"] + det.get("bench_pwm_off_design", 0)),
        "CRC errors (target)": (count["corrupt", meas], det["target_rx"][meas]["crc_errors"]),
        "CRC errors (bench)": (count["corrupt", "TGT_Pwm"], det["bench_rx"]["TGT_Pwm"]["crc_errors"]),
        "repeats (target)": (count["duplicate", meas], det["target_rx"][meas]["repeated"]),
        "repeats (bench)": (count["duplicate", "TGT_Pwm"], det["bench_rx"]["TGT_Pwm"]["repeated"]),
    }
    return {"rows": {k: {"injected": a, "detected": b} for k, (a, b) in rows.items()},
            "all_detected": all(a == b for a, b in rows.values()),
            # on a bus with wire time a late frame also delays the next: more may be counted
            "none_undetected": all(b >= a for a, b in rows.values())}


def random_faults(duration: float, rate: float, seed: int, t0: float = 0.5,
                  frames: tuple[str, ...] = ("BENCH_Adc", "TGT_Pwm")) -> list[dict[str, Any]]:
    """[[faults]] entries for a soak: each kind on each hot-path frame at ``rate`` per frame over
    [t0, duration - 0.1], plus short bus-offs of either node (0.3 ms, one every ~5 s)."""
    rng = random.Random(seed)
    out: list[dict[str, Any]] = []
    window = duration - 0.1 - t0
    for frame in frames:
        for kind in FRAME_KINDS:
            f = {"kind": kind, "frame": frame, "t": t0, "duration": window, "rate": rate}
            if kind == "delay":
                f["delay"] = rng.randint(1, 3)
            if kind == "corrupt":
                f["bits"] = rng.randint(1, 2)
            out.append(f)
    n_off = int(window / 5.0)
    for _ in range(n_off):
        out.append({"kind": "bus_off", "node": rng.choice(["bench", "target"]),
                    "t": round(t0 + rng.random() * window, 4), "duration": 3e-4})
    return out
