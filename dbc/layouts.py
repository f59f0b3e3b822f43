"""CAN layouts: which frames go on which physical channel, at which bit rates and how often.

A layout is data, named after what it is for. The rig's frames are those of ``rig.dbc``; a
layout picks the measurement frame of the hot path, routes every message to a channel and
sets the slow frames' periods. The bit rates are those of real transceiver classes:

- ISO 11898-2:2016 high-speed transceivers with CAN FD are specified for data phases up to
  5 Mbit/s (the loop delay of 255 ns they allow is what limits the arbitration phase to
  1 Mbit/s on a bus of a few metres: the sample point must come after twice the loop and
  line delay);
- transceivers with signal improvement capability (SIC, CiA 601-4, ISO 11898-2:2024) are
  specified up to 8 Mbit/s in the data phase; the arbitration phase stays at 1 Mbit/s.

At 10 kHz no single channel carries a measurement frame and a duty frame under 70 % of the
period: the nominal-rate part of a CAN FD frame (SOF to BRS, CRC delimiter to intermission,
with their stuff bits) is about 34 bits, so two frames take 68 us at 1 Mbit/s before any data
(:mod:`dbc.busload`). The DS1103 layout therefore puts the two directions on two channels, as
a board with two CAN controllers would; the DS1104 layout at 4 kHz needs one. Telemetry and
ground truth go on separate measurement channels (``logging = "channel"``, as real rigs log
on their own bus; at 10 kHz the truth, which a real bench does not have, on a channel of its
own) or decimated on the control channels (``logging = "decimated"``). XCP (``XCP_Cmd``,
``XCP_Res``) goes where the manager's frames go, the measurement channel a calibration tool
would be plugged into; at 10 kHz that channel is full, and the DS1103 layout gives XCP a
calibration channel of its own.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

#: Transceiver classes (the text the budget prints) by the data rate they must carry.
ISO_5M = "ISO 11898-2:2016 high-speed CAN FD transceiver (specified to 5 Mbit/s)"
SIC_8M = "CAN SIC transceiver (CiA 601-4 / ISO 11898-2:2024, specified to 8 Mbit/s)"

LOGGING_MODES = ("channel", "decimated")


@dataclass(frozen=True)
class CanChannel:
    """One physical CAN FD channel (bit-rate switching on)."""

    name: str
    nominal_bitrate: float
    data_bitrate: float
    transceiver: str

    def rates(self) -> str:
        return f"{self.nominal_bitrate / 1e6:g}/{self.data_bitrate / 1e6:g} Mbit/s"


@dataclass(frozen=True)
class CanLayout:
    """A layout: the hot measurement frame, the channels, the routing of messages to channels.

    ``route``: message -> channel name (a message not named goes to the first channel);
    ``logging_route``: where telemetry and truth go with ``logging = "channel"`` (message ->
    channel; empty: the layout has no measurement channel, they stay on their sender's channel);
    ``aux_period``: the period of the
    slow measurement frame ``BENCH_Aux`` (s; 0 where the measurement frame carries it all).
    """

    name: str
    meas: str
    channels: tuple[CanChannel, ...]
    source: str
    route: Mapping[str, str] = field(default_factory=dict)
    logging_route: Mapping[str, str] = field(default_factory=dict)
    aux_period: float = 0.0

    @property
    def logging_channel(self) -> str | None:
        """The measurement channel(s) of telemetry and truth, as text (None: none)."""
        names = sorted(set(self.logging_route.values()))
        return ", ".join(names) if names else None

    def channel(self, name: str) -> CanChannel:
        for c in self.channels:
            if c.name == name:
                return c
        raise KeyError(name)

    def channel_of(self, message: str, logging: str = "channel") -> str:
        """The channel a message goes on, with the given logging choice."""
        if logging == "channel" and message in self.logging_route:
            return self.logging_route[message]
        return self.route.get(message, self.channels[0].name)

    def index_of(self, message: str, logging: str = "channel") -> int:
        """The channel's number in traces (1, 2, ... in the order of :attr:`channels`)."""
        name = self.channel_of(message, logging)
        return 1 + [c.name for c in self.channels].index(name)

    def uses(self, message: str) -> bool:
        """Whether the layout sends the message at all (one of the two measurement frames is
        left out; BENCH_Aux only where the layout has a slow frame)."""
        if message in ("BENCH_Meas", "BENCH_Adc"):
            return message == self.meas
        if message == "BENCH_Aux":
            return self.aux_period > 0
        return True


_A5 = CanChannel("A", 1e6, 5e6, ISO_5M)
_L8 = CanChannel("L", 1e6, 8e6, SIC_8M)
_T8 = CanChannel("T", 1e6, 8e6, SIC_8M)
_X8 = CanChannel("X", 1e6, 8e6, SIC_8M)

LAYOUTS: dict[str, CanLayout] = {
    "rig-2025": CanLayout(
        "rig-2025", "BENCH_Meas", (_A5,),
        "the rig's layout up to issue 14, kept for comparison: one channel at 1/5 Mbit/s, the 16-byte "
        "BENCH_Meas (currents, encoder, torque, DC link, state) every sample, telemetry and truth on the "
        "same channel"),
    "ds1104-fd5": CanLayout(
        "ds1104-fd5", "BENCH_Adc", (_A5, _L8),
        "the HGO bench at 4 kHz: the 8-byte BENCH_Adc and the 12-byte TGT_Pwm on one control channel at "
        "1/5 Mbit/s, BENCH_Aux (torque, DC link, state) at 1 kHz, telemetry and truth, and the manager's frames, on a "
        "measurement channel at 1/8 Mbit/s",
        route={"HIL_Ref": "L", "HIL_Param": "L", "HIL_Status": "L", "XCP_Cmd": "L", "XCP_Res": "L"},
        logging_route={"TGT_Telemetry": "L", "BENCH_Truth": "L"}, aux_period=1e-3),
    "ds1103-fd5-2ch": CanLayout(
        "ds1103-fd5-2ch", "BENCH_Adc", (_A5, CanChannel("B", 1e6, 5e6, ISO_5M), _L8, _T8, _X8),
        "the ECKF bench at 10 kHz: bench -> target on channel A (BENCH_Adc every sample, BENCH_Aux at 1 kHz), "
        "target -> bench on channel B (TGT_Pwm), both at 1/5 Mbit/s; telemetry "
        "and the manager's frames on a measurement channel L, the ground truth on its own channel T (the "
        "simulator's), both at 1/8 Mbit/s: every sample at 10 kHz; XCP on a calibration channel X of its own at "
        "1/8 Mbit/s (channel L has no room left for it at 10 kHz)",
        route={"TGT_Pwm": "B", "TGT_Status": "B", "TGT_Telemetry": "B", "HIL_Ref": "L", "HIL_Param": "L",
               "HIL_Status": "L", "XCP_Cmd": "X", "XCP_Res": "X"},
        logging_route={"TGT_Telemetry": "L", "BENCH_Truth": "T"},
        aux_period=1e-3),
}


def get_layout(name: str) -> CanLayout:
    try:
        return LAYOUTS[name]
    except KeyError:
        raise KeyError(f"unknown CAN layout {name!r}; known: {', '.join(LAYOUTS)}") from None
