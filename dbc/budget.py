"""The bus budget of a configuration: load per channel and the hot path's time, before a run.

Each frame's time on the wire is its worst case (:func:`dbc.busload.frame_time`: worst-case
stuffing, ISO 11898-1), its rate what the configuration sends (every sample, decimated, the
heartbeats every 10 ms, the references every 1 ms in a ramp). Per channel:

- the *hot load*: the time of the frames sent every sample over the period;
- the *total load*: every frame's time times its rate.

The loop's latency is the measurement frame's time, plus the task, plus the duty frame's: the
duties of sample k reach the bench that long after t_k when no other frame is in the way.
When it exceeds the period, they come after the PWM update at t_k+1 and take effect a period
later (:attr:`Budget.delay_periods`). The worst case adds to each hot frame the longest
lower-priority frame of its channel, which may be in flight when it is queued (CAN does not
pre-empt): the worst-case response time of Tindell & Burns' analysis in the form of Davis et
al. (2007), without the interference term, since the hot frames have the lowest identifiers of
their channels and are queued once per period. It bounds how far a sample may slip; the
emulated bus (:mod:`hil.interfaces.wire`) measures how often it does.

Rules (:meth:`Budget.problems`, :meth:`Budget.warnings`): a hot path over 100 % of the period
on a channel is refused (the bus cannot carry one sample's frames in one sample; the figures
and the highest rate the layout allows are in the message); a hot load over 70 % or a total
over 90 % warns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from dbc.busload import frame_time
from dbc.layouts import CanLayout

HOT_LIMIT = 0.70
TOTAL_LIMIT = 0.90
STATUS_PERIOD = 0.01
HOT = ("TGT_Pwm",)


@dataclass(frozen=True)
class FrameLoad:
    message: str
    frame_id: int
    channel: str
    length: int
    time_s: float       # on the wire, worst-case stuffing
    rate_hz: float
    hot: bool

    @property
    def load(self) -> float:
        return self.time_s * self.rate_hz


@dataclass
class ChannelBudget:
    name: str
    rates: str
    transceiver: str
    frames: list[FrameLoad] = field(default_factory=list)
    T_s: float = 0.0

    @property
    def hot_time(self) -> float:
        return sum(f.time_s for f in self.frames if f.hot)

    @property
    def hot_load(self) -> float:
        return self.hot_time / self.T_s

    @property
    def total_load(self) -> float:
        return sum(f.load for f in self.frames)

    def frame(self, message: str) -> FrameLoad:
        return next(f for f in self.frames if f.message == message)

    def response(self, message: str) -> float:
        """Worst-case response time of ``message`` (s): blocking by the longest lower-priority
        frame plus its own time."""
        me = next(f for f in self.frames if f.message == message)
        lower = [f.time_s for f in self.frames if f.frame_id > me.frame_id]
        return (max(lower) if lower else 0.0) + me.time_s


@dataclass
class Budget:
    layout: CanLayout
    f_s: float
    task_time: float
    logging: str
    channels: list[ChannelBudget]

    @property
    def T_s(self) -> float:
        return 1.0 / self.f_s

    def _ch(self, message: str) -> ChannelBudget:
        name = self.layout.channel_of(message, self.logging)
        return next(c for c in self.channels if c.name == name)

    @property
    def meas_response(self) -> float:
        return self._ch(self.layout.meas).response(self.layout.meas)

    @property
    def pwm_response(self) -> float:
        return self._ch("TGT_Pwm").response("TGT_Pwm")

    @property
    def latency(self) -> float:
        """From the sample instant to the duties at the bench with no other frame in the way (s)."""
        meas = self._ch(self.layout.meas).frame(self.layout.meas)
        return meas.time_s + self.task_time + self._ch("TGT_Pwm").frame("TGT_Pwm").time_s

    @property
    def latency_worst(self) -> float:
        """The same with the worst-case blocking of both hot frames (s)."""
        return self.meas_response + self.task_time + self.pwm_response

    @property
    def delay_periods(self) -> int:
        """Periods from the sample to the PWM update the duties make (1: the papers' delay)."""
        return max(1, math.ceil(self.latency / self.T_s - 1e-9))

    @property
    def delay_periods_worst(self) -> int:
        return max(1, math.ceil(self.latency_worst / self.T_s - 1e-9))

    @property
    def f_max(self) -> float:
        """The highest sample rate at which the busiest channel carries its hot frames (100 %)."""
        return 1.0 / max(c.hot_time for c in self.channels if c.hot_time > 0)

    def problems(self) -> list[str]:
        out = []
        for c in self.channels:
            if c.hot_load >= 1.0:
                parts = " + ".join(f"{f.message} {f.time_s * 1e6:.1f} us" for f in c.frames if f.hot)
                out.append(f"the hot path cannot fit its period on channel {c.name} ({c.rates}): {parts} = "
                           f"{c.hot_time * 1e6:.1f} us per {self.T_s * 1e6:.0f} us period ({c.hot_load:.0%}, "
                           f"worst-case stuffing); layout {self.layout.name} allows at most {self.f_max:.0f} Hz")
        return out

    def warnings(self) -> list[str]:
        out = []
        for c in self.channels:
            if 1.0 > c.hot_load > HOT_LIMIT:
                out.append(f"channel {c.name}: the hot path takes {c.hot_load:.0%} of the period "
                           f"(over {HOT_LIMIT:.0%})")
            if c.total_load > TOTAL_LIMIT:
                what = " (overloaded: frames will queue and the transmit buffers overflow)" if c.total_load >= 1 else ""
                out.append(f"channel {c.name}: bus load {c.total_load:.0%} in all (over {TOTAL_LIMIT:.0%}){what}; "
                           f"decimate telemetry/truth or log on a measurement channel")
        return out

    def lines(self) -> list[str]:
        """The budget as the CLI prints it."""
        out = [f"CAN layout {self.layout.name} at {self.f_s:g} Hz (period {self.T_s * 1e6:.0f} us), "
               f"telemetry and truth: {self.logging_text()}"]
        for c in self.channels:
            out.append(f"  channel {c.name} {c.rates} ({c.transceiver}): hot path {c.hot_load:.1%}, "
                       f"all {c.total_load:.1%}")
            for f in sorted(c.frames, key=lambda f: f.frame_id):
                out.append(f"    0x{f.frame_id:03X} {f.message:<14} {f.length:>2} B {f.time_s * 1e6:6.1f} us "
                           f"x {f.rate_hz:7.1f} Hz = {f.load:6.1%}{'  (hot)' if f.hot else ''}")
        meas, pwm = self._ch(self.layout.meas).frame(self.layout.meas), self._ch("TGT_Pwm").frame("TGT_Pwm")
        out.append(f"  loop latency: {self.layout.meas} {meas.time_s * 1e6:.1f} us + task {self.task_time * 1e6:.1f} us"
                   f" + TGT_Pwm {pwm.time_s * 1e6:.1f} us = {self.latency * 1e6:.1f} us: duties take effect "
                   f"{self.delay_periods} period(s) after their sample"
                   f"{' (the papers: 1)' if self.delay_periods > 1 else ''}; worst case with blocking "
                   f"{self.latency_worst * 1e6:.1f} us ({self.delay_periods_worst} period(s))")
        out.append(f"  highest sample rate of this layout's hot path: {self.f_max:.0f} Hz (with the duties in force "
                   f"one period after their sample: {1 / self.latency:.0f} Hz)")
        return out

    def logging_text(self) -> str:
        lc = self.layout.logging_channel
        if self.logging == "channel" and lc is not None:
            return f"on measurement channel(s) {lc}"
        return "on the control channel(s)"

    def as_dict(self) -> dict[str, Any]:
        return {
            "layout": self.layout.name, "meas": self.layout.meas, "f_s": self.f_s, "logging": self.logging_text(),
            "task_time_us": self.task_time * 1e6, "latency_us": self.latency * 1e6,
            "latency_worst_us": self.latency_worst * 1e6, "delay_periods_worst": self.delay_periods_worst,
            "meas_response_us": self.meas_response * 1e6, "pwm_response_us": self.pwm_response * 1e6,
            "delay_periods": self.delay_periods, "f_max_hz": self.f_max,
            "channels": {c.name: {"bitrates": c.rates, "transceiver": c.transceiver, "hot_load": c.hot_load,
                                  "total_load": c.total_load,
                                  "frames": {f.message: {"id": f.frame_id, "bytes": f.length,
                                                         "time_us": f.time_s * 1e6, "rate_hz": f.rate_hz,
                                                         "load": f.load, "hot": f.hot} for f in c.frames}}
                         for c in self.channels},
            "warnings": self.warnings()}


def budget(layout: CanLayout, lengths: dict[str, tuple[int, int]], f_s: float, *, task_time: float,
           telemetry_every: int, truth_every: int, logging: str = "channel", ref_rate: float = 10.0,
           param_rate: float = 0.0, wall: bool = False, xcp_dto_rate: float = 0.0,
           xcp_cmd_rate: float = 0.0, xcp_fd: bool = True) -> Budget:
    """The budget of ``layout`` at ``f_s``; ``lengths``: message -> (frame ID, payload bytes)
    (from the DBC); ``ref_rate``: HIL_Ref frames per second at the busiest (1 kHz in a ramp);
    ``xcp_dto_rate``, ``xcp_cmd_rate``: what XCP may send (the DTOs the slave lets DAQ send, the
    commands a master sends, each answered), 0 without XCP; ``xcp_fd``: XCP in CAN FD frames
    (64 bytes at worst, with BRS), else classic 8-byte frames (at the nominal rate)."""
    rates = {layout.meas: f_s, "TGT_Pwm": f_s, "TGT_Telemetry": f_s / telemetry_every,
             "BENCH_Truth": f_s / truth_every, "HIL_Ref": ref_rate, "HIL_Param": param_rate,
             "BENCH_Status": 1 / STATUS_PERIOD, "TGT_Status": 1 / STATUS_PERIOD,
             "HIL_Status": 1 / STATUS_PERIOD}
    if layout.aux_period > 0:
        rates["BENCH_Aux"] = f_s / max(1, round(layout.aux_period * f_s))
    if wall:
        rates["BENCH_Timing"] = 1 / STATUS_PERIOD
    if xcp_dto_rate or xcp_cmd_rate:
        rates["XCP_Cmd"] = xcp_cmd_rate
        rates["XCP_Res"] = xcp_dto_rate + xcp_cmd_rate
    chans = {c.name: ChannelBudget(c.name, c.rates(), c.transceiver, T_s=1.0 / f_s) for c in layout.channels}
    for msg, rate in rates.items():
        if rate <= 0 or not layout.uses(msg):
            continue
        ch = layout.channel(layout.channel_of(msg, logging))
        fid, n = lengths[msg]
        fd = True
        if msg.startswith("XCP_"):      # the longest frame the XCP slave or master sends
            fd, n = xcp_fd, 64 if xcp_fd else 8
        t = frame_time(n, fd, ch.nominal_bitrate, ch.data_bitrate, stuffing=True, brs=fd)
        chans[ch.name].frames.append(FrameLoad(msg, fid, ch.name, n, t, rate, msg in (layout.meas, *HOT)))
    return Budget(layout, f_s, task_time, logging, list(chans.values()))


def fitting_every(layout: CanLayout, lengths: dict[str, tuple[int, int]], f_s: float, *, task_time: float,
                  logging: str = "channel", ref_rate: float = 10.0, **xcp: Any) -> int:
    """The smallest decimation of telemetry and truth (the same for both, so that their samples
    meet) that keeps every channel's total load under :data:`TOTAL_LIMIT` (1000 if none does),
    with XCP's reservation (``xcp``: :func:`budget`'s ``xcp_*`` arguments) if any."""
    def fits(every: int) -> bool:
        b = budget(layout, lengths, f_s, task_time=task_time, telemetry_every=every, truth_every=every,
                   logging=logging, ref_rate=ref_rate, **xcp)
        return all(c.total_load <= TOTAL_LIMIT for c in b.channels)
    if not fits(1000):      # the other frames alone overload a channel: no decimation helps
        return 1000
    return next(every for every in range(1, 1001) if fits(every))
