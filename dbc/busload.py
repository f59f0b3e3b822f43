"""Frame bit lengths and bus load of classic CAN and CAN FD (ISO 11898-1:2015).

Worst-case bit stuffing: one stuff bit per four bits after the first five of the stuffed
region (a run of five equal bits followed by alternating runs of four), which is the
bound ``floor((n - 1) / 4)`` for ``n`` stuffed bits.

Classic CAN, 11-bit ID: 34 stuffed header+CRC bits plus ``8 n`` data bits, then 13 fixed
bits (CRC delimiter, ACK, EOF, IFS): an 8-byte frame is 111 bits unstuffed, 135 worst case.

CAN FD, 11-bit ID, with bit-rate switching (BRS): the arbitration phase SOF..BRS (17 bits)
and CRC delimiter, ACK, EOF and IFS (1+2+7+3 = 13 bits) at the nominal rate; ESI, DLC, data,
stuff count (4 bits), CRC (17 bits up to 16 data bytes, 21 above) and the fixed stuff bits
of the CRC field (one every 4 bits: 6 for CRC-17, 7 for CRC-21) at the data rate. Dynamic
stuffing runs from SOF to the end of the data field.
"""

from __future__ import annotations

from dataclasses import dataclass

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def fd_dlc_length(n: int) -> int:
    """Smallest CAN FD payload length (a valid DLC) that holds ``n`` bytes."""
    for L in FD_LENGTHS:
        if L >= n:
            return L
    raise ValueError(f"CAN FD payload of {n} bytes exceeds 64")


def _stuff(n_bits: int) -> int:
    return (n_bits - 1) // 4 if n_bits > 0 else 0


def classic_frame_bits(n_bytes: int, stuffing: bool = True, extended: bool = False) -> int:
    """Bits on the wire of a classic CAN data frame (worst-case stuffing if ``stuffing``)."""
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"classic CAN payload of {n_bytes} bytes is not 0..8")
    stuffed = (54 if extended else 34) + 8 * n_bytes
    return stuffed + 13 + (_stuff(stuffed) if stuffing else 0)


@dataclass(frozen=True)
class FdBits:
    """Bits of a CAN FD frame in the nominal phase and in the data phase."""

    nominal: int
    data: int

    def seconds(self, nominal_bitrate: float, data_bitrate: float) -> float:
        return self.nominal / nominal_bitrate + self.data / data_bitrate


def fd_frame_bits(n_bytes: int, stuffing: bool = True, brs: bool = True,
                  extended: bool = False) -> FdBits:
    """Bits of a CAN FD data frame, split by bit-rate phase (worst-case stuffing if ``stuffing``)."""
    n = fd_dlc_length(n_bytes)
    arb = 17 + (20 if extended else 0)            # SOF, ID, RRS, IDE, FDF, res, BRS (+ SRR, ID-B)
    data_field = 5 + 8 * n                        # ESI, DLC, data
    crc = 17 if n <= 16 else 21
    fixed_stuff = 6 if n <= 16 else 7
    tail = 13                                     # CRC delimiter, ACK slot+delim, EOF, IFS
    dyn = _stuff(arb + data_field) if stuffing else 0
    dyn_arb = _stuff(arb) if stuffing else 0
    data_bits = data_field + (dyn - dyn_arb) + 4 + crc + fixed_stuff
    nominal_bits = arb + dyn_arb + tail
    if not brs:
        return FdBits(nominal_bits + data_bits, 0)
    return FdBits(nominal_bits, data_bits)


def frame_time(n_bytes: int, is_fd: bool, nominal_bitrate: float, data_bitrate: float,
               stuffing: bool = True, brs: bool = True) -> float:
    """Time one frame occupies the bus, in seconds."""
    if is_fd:
        return fd_frame_bits(n_bytes, stuffing, brs).seconds(nominal_bitrate, data_bitrate)
    return classic_frame_bits(n_bytes, stuffing) / nominal_bitrate


def bus_load(frames: dict[tuple[int, bool], int], duration: float, nominal_bitrate: float,
             data_bitrate: float, stuffing: bool = True) -> float:
    """Bus load (1.0 = 100 %) of ``frames`` {(payload length, is_fd): count} over ``duration``."""
    if duration <= 0:
        return 0.0
    busy = sum(c * frame_time(n, fd, nominal_bitrate, data_bitrate, stuffing)
               for (n, fd), c in frames.items())
    return busy / duration
