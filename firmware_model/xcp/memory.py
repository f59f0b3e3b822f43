"""The target's XCP memory: measurement variables and calibration parameters at addresses.

The virtual board has no RAM image of its own: each variable is declared once, with its
address, its A2L data type, its unit and limits, and a getter (and, for a calibration
parameter, a setter) on the running application. UPLOAD and DAQ read the value when they
need it and pack it little-endian (the board is declared Intel byte order); DOWNLOAD decodes
the bytes, checks the limits and calls the setter. The same declaration generates the A2L
file (:mod:`firmware_model.xcp.a2l`).

Rules (what a master sees):

- a read of an address no variable covers is refused (``ERR_ACCESS_DENIED``); a read may span
  several variables and cover part of one;
- a write must cover whole calibration parameters (a torn 4-byte value would be in force for
  a sample); a measurement variable is ``ERR_WRITE_PROTECTED``; a value outside the
  parameter's limits, or that its setter refuses, is ``ERR_OUT_OF_RANGE`` and nothing is
  written.
"""

from __future__ import annotations

import bisect
import math
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass

#: A2L data type -> (struct format, bytes, pyxcp's type name).
DTYPES: dict[str, tuple[str, int, str]] = {
    "UBYTE": ("<B", 1, "U8"), "SBYTE": ("<b", 1, "I8"), "UWORD": ("<H", 2, "U16"), "SWORD": ("<h", 2, "I16"),
    "ULONG": ("<I", 4, "U32"), "SLONG": ("<i", 4, "I32"), "FLOAT32_IEEE": ("<f", 4, "F32"),
    "FLOAT64_IEEE": ("<d", 8, "F64"),
}
F32_MAX = 3.4028234663852886e38


def _f32(x: float) -> float:
    """``x`` as FLOAT32 holds it (beyond its range: infinite)."""
    if math.isinf(x) or abs(x) > F32_MAX:
        return math.copysign(math.inf, x)
    return struct.unpack("<f", struct.pack("<f", x))[0]


_INT_RANGE = {"UBYTE": (0, 255), "SBYTE": (-128, 127), "UWORD": (0, 65535), "SWORD": (-32768, 32767),
              "ULONG": (0, 4294967295), "SLONG": (-2147483648, 2147483647)}


@dataclass
class Variable:
    """One variable of the map. ``set`` None: a measurement (read-only); else a calibration
    parameter whose setter applies a value already checked against [``lo``, ``hi``] and
    returns False to refuse it."""

    name: str
    address: int
    dtype: str
    unit: str
    comment: str
    get: Callable[[], float]
    set: Callable[[float], bool] | None = None
    lo: float = -math.inf
    hi: float = math.inf
    symbol: str = ""        # the papers' symbol, for the notation table and the A2L comment

    def __post_init__(self) -> None:
        fmt, self.size, _ = DTYPES[self.dtype]
        self.struct = struct.Struct(fmt)
        if self.dtype in _INT_RANGE:
            a, b = _INT_RANGE[self.dtype]
            self.lo, self.hi = max(self.lo, a), min(self.hi, b)
        elif self.dtype == "FLOAT32_IEEE":      # the limits as FLOAT32 holds them (the A2L prints these)
            self.lo, self.hi = _f32(self.lo), _f32(self.hi)
        self.integer = self.dtype in _INT_RANGE
        self.f32 = self.dtype == "FLOAT32_IEEE"

    @property
    def end(self) -> int:
        return self.address + self.size

    @property
    def writable(self) -> bool:
        return self.set is not None

    def pack(self) -> bytes:
        v = self.get()
        if self.integer:
            v = int(v) if math.isfinite(v) else 0
            v = min(max(v, int(self.lo)), int(self.hi))
        elif self.f32 and not -F32_MAX <= v <= F32_MAX and v == v:     # beyond FLOAT32 (a diverged estimate)
            v = math.inf if v > 0 else -math.inf
        return self.struct.pack(v)

    def value(self) -> float:
        """The value as a master reads it (rounded to the data type)."""
        return self.struct.unpack(self.pack())[0]


class MemoryMap:
    """The variables by address, with the reads and writes the slave needs."""

    def __init__(self, variables: Iterable[Variable]) -> None:
        self.variables = sorted(variables, key=lambda v: v.address)
        for a, b in zip(self.variables, self.variables[1:], strict=False):
            if b.address < a.end:
                raise ValueError(f"XCP memory: {b.name} at 0x{b.address:X} overlaps {a.name}")
        self.by_name = {v.name: v for v in self.variables}
        if len(self.by_name) != len(self.variables):
            raise ValueError("XCP memory: two variables share a name")
        self.by_address = {v.address: v for v in self.variables}
        self._starts = [v.address for v in self.variables]

    def __getitem__(self, name: str) -> Variable:
        return self.by_name[name]

    def _at(self, address: int) -> Variable | None:
        i = bisect.bisect_right(self._starts, address) - 1
        if i >= 0 and address < self.variables[i].end:
            return self.variables[i]
        return None

    def read(self, address: int, n: int) -> bytes | None:
        """``n`` bytes from ``address``; None if a byte of it is not mapped."""
        v = self.by_address.get(address)
        if v is not None and v.size == n:
            return v.pack()
        out = bytearray()
        a, end = address, address + n
        while a < end:
            v = self._at(a)
            if v is None:
                return None
            raw = v.pack()
            take = min(end, v.end) - a
            out += raw[a - v.address:a - v.address + take]
            a += take
        return bytes(out)

    def reader(self, address: int, n: int) -> Callable[[], bytes] | None:
        """A function that reads ``n`` bytes from ``address`` (for a DAQ entry, resolved once);
        None if not mapped."""
        v = self.by_address.get(address)
        if v is not None and v.size == n:
            return v.pack
        if self.read(address, n) is None:
            return None
        return lambda: self.read(address, n) or b""

    def plan_write(self, address: int, data: bytes) -> tuple[str | None, list[tuple[Variable, float]]]:
        """The parameters and values a write of ``data`` at ``address`` would set, or the reason
        it is refused: "unmapped", "partial", "read-only" or "range" (with the variable's name)."""
        out: list[tuple[Variable, float]] = []
        a, end = address, address + len(data)
        while a < end:
            v = self._at(a)
            if v is None:
                return "unmapped", out
            if v.address != a or v.end > end:
                return "partial", out
            if not v.writable:
                return "read-only", out
            x = v.struct.unpack_from(data, a - address)[0]
            if not (math.isfinite(x) and v.lo <= x <= v.hi):
                return "range", [(v, x)]
            out.append((v, x))
            a = v.end
        return None, out
