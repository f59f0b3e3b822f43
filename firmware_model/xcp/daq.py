"""Synchronous data acquisition: the dynamic DAQ lists, their ODTs and the event channels.

A DAQ list is a set of ODTs (object descriptor tables), each a list of (address, size)
entries that fill one DTO; a list runs on an event channel, every ``prescaler``-th event. The
board's events are tied to its control task: ``task`` (every sample), ``1ms`` and ``10ms``
(every 1 ms and 10 ms of samples). At an event the lists on it are sampled after the task,
so a DTO holds the values the task of that sample left (the duties sent, the estimates).

DTO layout (identification field ``IDF_ABS_ODT_NUMBER``): the ODT's absolute PID, then, in
the first ODT of a list with timestamps, the 4-byte timestamp (1 us ticks of the sample
clock k T_s, the bench's time: in lockstep the experiment's time, so two runs give the same
DAQ), then the entries' bytes.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from firmware_model.xcp.constants import MODE_TIMESTAMP, UNIT_1MS, UNIT_1US, UNIT_10US, UNIT_100US

_TS = struct.Struct("<I")


@dataclass(frozen=True)
class EventChannel:
    """An event channel: its name, every how many samples it fires, its cycle as XCP states it."""

    name: str
    every: int
    cycle: int          # EVENT_CHANNEL_TIME_CYCLE (a byte)
    unit: int           # EVENT_CHANNEL_TIME_UNIT
    priority: int = 0

    @property
    def period(self) -> float:
        """Its period in seconds (from cycle and unit)."""
        return self.cycle * UNITS[self.unit]


#: EVENT_CHANNEL_TIME_UNIT -> seconds (1 us to 1 s).
UNITS = {UNIT_1US: 1e-6, UNIT_10US: 1e-5, UNIT_100US: 1e-4, UNIT_1MS: 1e-3, 7: 1e-2, 8: 1e-1, 9: 1.0}


def cycle_of(period: float) -> tuple[int, int]:
    """(cycle, unit) for a period: the finest unit whose cycle fits its byte, exact where one is."""
    fits = [(round(period / s), u) for u, s in UNITS.items() if 1 <= round(period / s) <= 255]
    exact = [(c, u) for c, u in fits if abs(c * UNITS[u] - period) < 1e-12]
    if not fits:
        raise ValueError(f"an event period of {period} s has no XCP cycle (1 us to 255 s)")
    return (exact or fits)[0]


def board_events(T_s: float) -> tuple[EventChannel, ...]:
    """The task's events: every sample, 1 ms and 10 ms (where the sample period divides them)."""
    task = EventChannel("task", 1, *cycle_of(T_s), 255)
    out = [task]
    for ms in (1, 10):
        every = round(ms * 1e-3 / T_s)
        if every >= 1 and abs(every * T_s - ms * 1e-3) < 1e-9:
            out.append(EventChannel(f"{ms}ms", every, ms, UNIT_1MS, 128 // ms))
    return tuple(out)


@dataclass
class Odt:
    entries: list[tuple[int, int, int]] = field(default_factory=list)    # (address, ext, size)
    readers: list[Callable[[], bytes]] = field(default_factory=list)

    @property
    def size(self) -> int:
        return sum(s for _, _, s in self.entries)


@dataclass
class DaqList:
    odts: list[Odt]
    mode: int = 0
    event: int = 0
    prescaler: int = 1
    priority: int = 0
    selected: bool = False
    running: bool = False
    first_pid: int = 0
    count: int = 0          # events seen since the last DTO (the prescaler's counter)

    @property
    def timestamps(self) -> bool:
        return bool(self.mode & MODE_TIMESTAMP)


class DaqEngine:
    """The DAQ lists of a session and what they send at each event."""

    def __init__(self, events: tuple[EventChannel, ...], max_dto: int) -> None:
        self.events = events
        self.max_dto = max_dto
        self.lists: list[DaqList] = []
        self.running: list[DaqList] = []    # in list order
        self.dtos = 0       # DTOs made
        self.odts_per_s = 0.0

    def pids(self) -> None:
        """The absolute PIDs: each list's first ODT number."""
        pid = 0
        for d in self.lists:
            d.first_pid = pid
            pid += len(d.odts)

    def check(self, d: DaqList) -> str | None:
        """Why ``d`` cannot run (None: it can): every ODT must fit a DTO."""
        room = self.max_dto - 1
        for j, o in enumerate(d.odts):
            if any(r is None for r in o.readers) or len(o.readers) != len(o.entries):
                return f"ODT {j} has an entry not written"
            if o.size + (4 if j == 0 and d.timestamps else 0) > room:
                return f"ODT {j} holds {o.size} bytes, more than a DTO carries"
        return None

    def rate(self, lists: list[DaqList], T_s: float) -> float:
        """DTOs per second of ``lists``."""
        return sum(len(d.odts) / (self.events[d.event].every * T_s * max(1, d.prescaler)) for d in lists)

    def update(self) -> None:
        self.running = [d for d in self.lists if d.running]

    def sample(self, k: int, T_s: float, out: list[bytes]) -> None:
        """The DTOs of sample ``k`` (the events that fire at it) appended to ``out``."""
        ts = None
        events = self.events
        for d in self.running:
            if k % events[d.event].every:
                continue
            d.count += 1
            if d.count < d.prescaler:
                continue
            d.count = 0
            pid = d.first_pid
            for j, o in enumerate(d.odts):
                head = bytes((pid + j,))
                if j == 0 and d.timestamps:
                    if ts is None:
                        ts = _TS.pack(round(k * T_s * 1e6) & 0xFFFFFFFF)
                    head += ts
                out.append(head + b"".join([r() for r in o.readers]))
            self.dtos += len(d.odts)
