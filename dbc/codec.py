"""Fast frame codecs compiled from the DBC at start-up.

cantools is the reference: the DBC is loaded with cantools, and for every message whose
signals are byte-aligned little-endian integers of 8, 16 or 32 bits (or IEEE floats) a
``struct``-based encoder and decoder is generated once (Python source compiled with
``exec``), so that the per-sample path costs one ``pack``/``unpack`` plus the scaling.
Messages of any other layout fall back to cantools' own ``encode``/``decode``. Golden-vector
tests (``tests/test_dbc.py``) check both against cantools for every frame.

Values are physical values (after factor and offset) in the DBC's signal order. On encode
a value outside the signal's raw range saturates at the range (as a CAN producer does)
instead of raising; a NaN encodes as 0.
"""

from __future__ import annotations

import math
import struct
from collections import namedtuple
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools
import numpy as np
from cantools.database.can import Message

from dbc import DBC_PATH
from dbc.protocol import ENUMS, MESSAGES, RECORDS, load_db
from dbc.protocol import check as check_protocol


class DbcError(ValueError):
    """The DBC file cannot be loaded or does not match what the rig expects."""


class FrameDecodeError(ValueError):
    """A frame's payload does not fit its message definition (too short, wrong layout)."""


_FLOAT32_MAX = 3.4028234663852886e38
_NP_FMT = {"B": "u1", "b": "i1", "H": "u2", "h": "i2", "I": "u4", "i": "i4", "Q": "u8", "q": "i8",
           "f": "f4", "d": "f8"}
_INT_FMT = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
            (32, False): "I", (32, True): "i", (64, False): "Q", (64, True): "q"}


@dataclass(frozen=True)
class SignalLayout:
    """Where a signal sits in the payload and how raw maps to physical: phys = raw*scale+offset."""

    name: str
    start_byte: int
    fmt: str
    scale: float
    offset: float
    is_float: bool
    raw_min: float
    raw_max: float


def _layout(message: Message) -> list[SignalLayout] | None:
    """Byte-aligned struct layout of a message, or None if it needs the generic codec."""
    if message.is_multiplexed() or message.is_container:
        return None
    out = []
    for s in message.signals:
        if s.byte_order != "little_endian" or s.start % 8 != 0:
            return None
        if s.is_float:
            fmt = {32: "f", 64: "d"}.get(s.length)
            raw_min, raw_max = -math.inf, math.inf
        else:
            fmt = _INT_FMT.get((s.length, s.is_signed))
            if s.is_signed:
                raw_min, raw_max = -(1 << (s.length - 1)), (1 << (s.length - 1)) - 1
            else:
                raw_min, raw_max = 0, (1 << s.length) - 1
        if fmt is None:
            return None
        out.append(SignalLayout(s.name, s.start // 8, fmt, float(s.scale), float(s.offset),
                                s.is_float, raw_min, raw_max))
    out.sort(key=lambda sl: sl.start_byte)
    pos = 0
    for sl in out:
        if sl.start_byte < pos:
            return None  # overlapping signals
        pos = sl.start_byte + struct.calcsize("<" + sl.fmt)
    if pos > message.length:
        return None
    return out


class MessageCodec:
    """Encoder and decoder of one DBC message.

    ``encode(*values)`` takes physical values in :attr:`signal_names` order and returns the
    payload (``message.length`` bytes); ``decode(data)`` returns the physical values in the
    same order, as a :attr:`record` (a named tuple: ``f.Pwm_DutyA`` or ``f[1]``). Integer
    signals with factor 1 and offset 0 decode to ``int``.
    """

    def __init__(self, message: Message) -> None:
        self.message = message
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.is_fd: bool = bool(message.is_fd)
        self.is_extended_id: bool = bool(message.is_extended_frame)
        self.signal_names: tuple[str, ...] = tuple(s.name for s in message.signals)
        self.index: dict[str, int] = {n: i for i, n in enumerate(self.signal_names)}
        self._bits: tuple[int, ...] = tuple(int(s.length) for s in message.signals)
        #: The record type decode() returns: :data:`dbc.protocol.RECORDS` for the rig's
        #: messages, a namedtuple of the signal names for any other.
        rec = RECORDS.get(self.name)
        self.record: type = (rec if rec is not None and rec._fields == self.signal_names
                             else namedtuple(self.name, self.signal_names, rename=True))
        layout = _layout(message)
        self.compiled = layout is not None
        if layout is None:
            self.encode: Callable[..., bytes] = self._generic_encode
            self.decode: Callable[[bytes | bytearray], tuple] = self._generic_decode
        else:
            self._build(layout)

    def signal_bits(self, i: int) -> int:
        """The bit length of signal ``i`` (0: the sequence counter of the rig's frames)."""
        return self._bits[i]

    # -- compiled path ---------------------------------------------------------------
    def _build(self, layout: list[SignalLayout]) -> None:
        """Compile the struct-based encoder and decoder (and the numpy dtype) of a layout."""
        fmt, pos = "<", 0
        for sl in layout:
            if sl.start_byte > pos:
                fmt += f"{sl.start_byte - pos}x"
            fmt += sl.fmt
            pos = sl.start_byte + struct.calcsize("<" + sl.fmt)
        if pos < self.length:
            fmt += f"{self.length - pos}x"
        st = struct.Struct(fmt)
        self._layout = layout
        src = self._source(layout)
        ns: dict[str, Any] = {
            "_pack": st.pack, "_unpack": st.unpack_from, "_r": round, "_error": struct.error,
            "_saturating": self._saturating_encode, "_DecodeError": FrameDecodeError,
            "_NAME": self.name, "_new": tuple.__new__, "_Rec": self.record,
        }
        exec(compile(src, f"<codec {self.name}>", "exec"), ns)
        self._struct = st
        self.encode = ns["encode"]
        self.decode = ns["decode"]
        self.source = src
        by_name = {sl.name: sl for sl in layout}
        self.dtype = np.dtype({
            "names": [sl.name for sl in layout],
            "formats": ["<" + _NP_FMT[sl.fmt] for sl in layout],
            "offsets": [sl.start_byte for sl in layout],
            "itemsize": self.length})
        self._scaling = tuple((n, by_name[n].scale, by_name[n].offset) for n in self.signal_names)

    def _enc_expr(self, sl: SignalLayout) -> str:
        """The raw value of a signal from its physical value ``v<i>`` (DBC order)."""
        v = f"v{self.index[sl.name]}"
        if sl.is_float:
            if sl.scale == 1.0 and sl.offset == 0.0:
                return v
            return f"(({v} - {sl.offset!r}) / {sl.scale!r})"
        if sl.offset != 0.0:
            return f"_r(({v} - {sl.offset!r}) / {sl.scale!r})"
        if sl.scale != 1.0:
            return f"_r({v} / {sl.scale!r})"
        # An integer goes as it is; anything else (a float) makes pack raise, and the
        # saturating encoder rounds it: the same payload either way.
        return v

    @staticmethod
    def _dec_expr(sl: SignalLayout, r: str) -> str:
        """The physical value of a signal from its raw value ``r``."""
        if sl.scale == 1.0 and sl.offset == 0.0:
            return r
        if sl.offset == 0.0:
            return f"{r} * {sl.scale!r}"
        return f"{r} * {sl.scale!r} + {sl.offset!r}"

    def _source(self, layout: list[SignalLayout]) -> str:
        """Python source of ``encode(v0, ...)`` and ``decode(data)`` (values in DBC order; the
        payload in layout order ``r0, ...``)."""
        payload_pos = {sl.name: i for i, sl in enumerate(layout)}
        by_name = {sl.name: sl for sl in layout}
        enc_args = ", ".join(f"v{i}" for i in range(len(self.signal_names)))
        raws = ", ".join(f"r{i}" for i in range(len(layout)))
        dec_values = ", ".join(self._dec_expr(by_name[n], f"r{payload_pos[n]}") for n in self.signal_names)
        return (
            f"def encode({enc_args}):\n"
            f"    try:\n"
            f"        return _pack({', '.join(self._enc_expr(sl) for sl in layout)})\n"
            f"    except (_error, ValueError, OverflowError, TypeError):\n"
            f"        return _saturating(({enc_args},))\n"
            f"def decode(data):\n"
            f"    try:\n"
            f"        {raws}, = _unpack(data)\n"
            f"    except _error as exc:\n"
            f"        raise _DecodeError(_NAME + ': ' + str(exc)) from None\n"
            f"    return _new(_Rec, ({dec_values},))\n"
        )

    def decode_columns(self, payloads: bytes, count: int) -> list[np.ndarray]:
        """Decode ``count`` payloads of exactly :attr:`length` bytes each, concatenated in
        ``payloads``, at once: one float64 column per signal in :attr:`signal_names` order, equal
        to what :meth:`decode` gives frame by frame (``tests/test_dbc.py``). Compiled layouts
        only (:attr:`compiled`); the others are decoded frame by frame. A signalling NaN in a
        float signal (a corrupt or random payload) becomes NaN, as in :meth:`decode`, without
        numpy's warning for the cast."""
        out = []
        raw = self.decode_raw_columns(payloads, count)
        with np.errstate(invalid="ignore"):
            wide = [col.astype(np.float64) for col in raw]
        for col, (_, scale, offset) in zip(wide, self._scaling, strict=True):
            if scale != 1.0:
                col *= scale
            if offset != 0.0:
                col += offset
            out.append(col)
        return out

    def decode_raw_columns(self, payloads: bytes, count: int) -> list[np.ndarray]:
        """As :meth:`decode_columns`, the raw values: one column per signal in the dtype of its
        raw value (``int16`` for a 16-bit signed signal); physical = raw * scale + offset with
        :meth:`raw_spec`'s scaling."""
        if not self.compiled:
            raise TypeError(f"{self.name}: not a compiled layout; decode frame by frame")
        if len(payloads) != count * self.length:
            raise FrameDecodeError(f"{self.name}: {len(payloads)} bytes is not {count} frames of "
                                   f"{self.length} bytes")
        rec = np.frombuffer(payloads, dtype=self.dtype, count=count)
        return [rec[name].copy() for name, _, _ in self._scaling]

    def raw_spec(self) -> tuple[tuple[np.dtype, ...], tuple[tuple[float, float], ...]]:
        """The dtype and (scale, offset) of each signal's raw value, in :attr:`signal_names`
        order, as :meth:`decode_raw_columns` gives them; float64 and (1, 0) for every signal of a
        layout that is not compiled (its values are decoded frame by frame to physical ones)."""
        if not self.compiled:
            return (np.dtype("<f8"),) * len(self.signal_names), ((1.0, 0.0),) * len(self.signal_names)
        return (tuple(self.dtype.fields[n][0] for n, _, _ in self._scaling),
                tuple((scale, offset) for _, scale, offset in self._scaling))

    def _saturating_encode(self, values: Sequence[float]) -> bytes:
        if len(values) != len(self.signal_names):
            raise TypeError(f"{self.name}: expected {len(self.signal_names)} values, got {len(values)}")
        raw = []
        for sl in self._layout:
            v = float(values[self.index[sl.name]])
            if math.isnan(v):
                v = 0.0
            x = (v - sl.offset) / sl.scale
            if not sl.is_float:
                x = round(min(max(x, sl.raw_min), sl.raw_max)) if math.isfinite(x) else (
                    sl.raw_max if x > 0 else sl.raw_min)
            elif sl.fmt == "f" and math.isfinite(x) and abs(x) > _FLOAT32_MAX:
                x = math.copysign(_FLOAT32_MAX, x)     # saturates like the integers
            raw.append(x)
        return self._struct.pack(*raw)

    # -- generic path (cantools) ----------------------------------------------------
    def _generic_encode(self, *values: float) -> bytes:
        data = dict(zip(self.signal_names, values, strict=True))
        return bytes(self.message.encode(data, strict=False, padding=False))

    def _generic_decode(self, data: bytes | bytearray) -> tuple:
        try:
            d = self.message.decode(bytes(data), decode_choices=False, scaling=True)
        except Exception as exc:  # cantools raises several types
            raise FrameDecodeError(f"{self.name}: {exc}") from None
        return self.record._make(d[n] for n in self.signal_names)

    # -- convenience ------------------------------------------------------------------
    def encode_dict(self, values: Mapping[str, float]) -> bytes:
        """Encode from a mapping; missing signals encode as 0, unknown names raise."""
        unknown = set(values) - set(self.signal_names)
        if unknown:
            raise KeyError(f"{self.name}: unknown signal(s) {sorted(unknown)}")
        return self.encode(*(values.get(n, 0) for n in self.signal_names))

    def decode_dict(self, data: bytes | bytearray) -> dict[str, float]:
        return dict(zip(self.signal_names, self.decode(data), strict=True))


class RigCodec:
    """All message codecs of a DBC, by name and by frame ID.

    With ``protocol`` (the default) the DBC must state the rig's protocol
    (:func:`dbc.protocol.check`: its messages, their signals in order, the value tables);
    ``protocol=False`` takes any DBC (to decode a trace with a user's file)."""

    def __init__(self, path: str | Path = DBC_PATH, protocol: bool = True):
        self.path = Path(path)
        try:
            # the rig's own DBC: the one dbc.protocol loaded at import (18 ms less at start-up)
            self.db = (load_db() if self.path == DBC_PATH
                       else cantools.database.load_file(str(self.path), strict=True))
        except FileNotFoundError:
            raise DbcError(f"DBC file not found: {self.path}") from None
        except Exception as exc:
            raise DbcError(f"cannot load DBC {self.path}: {exc}") from None
        self.by_name: dict[str, MessageCodec] = {}
        self.by_id: dict[int, MessageCodec] = {}
        for m in self.db.messages:
            c = MessageCodec(m)
            self.by_name[m.name] = c
            self.by_id[m.frame_id] = c
        if protocol:
            self._check()
        attrs = self.db.dbc.attributes if self.db.dbc is not None else {}
        self.nominal_bitrate = int(attrs["Baudrate"].value) if "Baudrate" in attrs else 1_000_000
        self.data_bitrate = int(attrs["BaudrateFD"].value) if "BaudrateFD" in attrs else 5_000_000

    def _check(self) -> None:
        problems = check_protocol(self.db, ENUMS)
        for name in MESSAGES:
            c = self.by_name.get(name)
            if c is not None and not c.is_fd and c.length > 8:
                problems.append(f"message {name} is {c.length} bytes but not CAN FD")
        if problems:
            raise DbcError(f"{self.path}: does not match the rig: " + "; ".join(problems))

    def __getitem__(self, name: str) -> MessageCodec:
        return self.by_name[name]

    def decode_frame(self, frame_id: int, data: bytes | bytearray) -> tuple[str, dict[str, float]] | None:
        """Decode any frame to (message name, signals), or None for an unknown ID."""
        c = self.by_id.get(frame_id)
        if c is None:
            return None
        return c.name, c.decode_dict(data)
