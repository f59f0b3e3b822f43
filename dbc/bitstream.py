"""Exact bit lengths of classic CAN and CAN FD data frames on the wire (ISO 11898-1:2015).

What is counted: every bit a transmitter sends for one data frame, from SOF to the end of the
intermission, with the stuff bits of *this* identifier and payload (not the worst case).

* Frame formats (the data-frame clauses of ISO 11898-1 in words). Classic base format: SOF,
  11 ID bits, RTR, IDE, r0, DLC (4), data, CRC-15; extended: SOF, 11 base ID bits, SRR, IDE,
  18 ID-extension bits, RTR, r1, r0, DLC, data, CRC-15. CAN FD base: SOF, 11 ID bits, RRS,
  IDE, FDF, res, BRS, ESI, DLC, data, stuff count (3-bit Gray code + parity), CRC-17 (up to
  16 data bytes) or CRC-21; FD extended: SOF, 11 base bits, SRR, IDE, 18 extension bits, RRS,
  FDF, res, BRS, ESI, DLC, ... Then CRC delimiter, ACK slot, ACK delimiter, EOF (7) and the
  intermission (3): 13 bits. Data frames only (RTR/RRS dominant), error-active ESI.
* Bit-stream coding (the frame-coding clause): after five equal consecutive bits the
  transmitter inserts one complementary stuff bit, which counts toward the next run. Classic
  CAN stuffs SOF..CRC sequence (a run of five ending on the last CRC bit still gets its stuff
  bit), so the CRC value matters and is computed (CRC-15, polynomial 0x4599, over the unstuffed
  SOF..data bits). CAN FD stuffs SOF..data dynamically, then uses fixed stuff bits: one before
  the stuff count and one after every 4 bits of stuff count + CRC (6 for CRC-17, 7 for
  CRC-21), whatever the values. A dynamic stuff bit due right after the last data bit
  coincides with the first fixed stuff bit: one bit is sent, not two (as CTU CAN FD implements
  it and tests it in its ``stuff_in_data`` feature test). So neither the FD CRC nor the stuff
  count's value changes an FD frame's length (the stuff count is always 4 bits); they are not
  computed here.
* Bit-rate phases of FD with BRS: nominal = SOF..BRS with the stuff bits falling there, plus
  CRC delimiter..intermission (13); data = ESI..end of CRC with their dynamic and fixed stuff
  bits. Without BRS every bit is at the nominal rate (``data == 0``), as in ``dbc.busload``.
* FD payloads of a length without a DLC code (9..11, 13..15, 17..19, ...) are padded with
  0x00 bytes to the next valid length (ISO leaves the padding value to the application).

Difference from ``dbc.busload``: that module takes the bound ``floor((n - 1) / 4)`` stuff bits
for ``n`` stuffed bits (a run of five then alternating runs of four); here the real stuff bits
are counted, so ``unstuffed <= exact <= busload worst case``. ``busload.fd_frame_bits`` also
counts 37 SOF..BRS bits for an extended FD frame where ISO has 36 (no r1 in FD: RRS, FDF, res),
so its extended-FD worst case is one bit (plus up to one stuff bit) high.

``FrameTimer`` gives the same numbers fast: the stuffing state after the fixed header bits
(identifier, flags, DLC) is cached per (id, length, format) and the payload is walked a byte at
a time through a table indexed by (stuffing state, byte) whose entries are the next states
themselves (about 1 us per 8..16-byte FD frame in CPython 3.11; classic CAN adds the CRC-15,
table-driven per byte).
"""

from __future__ import annotations

from collections.abc import Sequence
from operator import itemgetter

from dbc.busload import FdBits, fd_dlc_length

__all__ = ["FrameTimer", "classic_frame_bits_exact", "fd_frame_bits_exact"]

TAIL_BITS = 13                      # CRC delimiter, ACK slot, ACK delimiter, EOF 7, intermission 3
CRC15_POLY = 0x4599
_FD_DLC = {0: 0, 1: 1, 2: 2, 3: 3, 4: 4, 5: 5, 6: 6, 7: 7, 8: 8,
           12: 9, 16: 10, 20: 11, 24: 12, 32: 13, 48: 14, 64: 15}


def _msb(value: int, width: int) -> list[int]:
    return [(value >> i) & 1 for i in range(width - 1, -1, -1)]


def _check_id(can_id: int, extended: bool) -> None:
    if not 0 <= can_id < (1 << (29 if extended else 11)):
        raise ValueError(f"CAN ID {can_id:#x} out of range for {'extended' if extended else 'base'} format")


def _header(can_id: int, extended: bool, fd: bool, brs: bool, dlc: int) -> tuple[list[int], int]:
    """Unstuffed SOF..DLC bits and the index of the first data-phase bit (ESI) of FD."""
    _check_id(can_id, extended)
    if extended:
        ident = [0, *_msb(can_id >> 18, 11), 1, 1, *_msb(can_id & 0x3FFFF, 18)]  # SOF, base, SRR, IDE, ext
        flags = [0, 1, 0, int(brs), 0] if fd else [0, 0, 0]  # RRS FDF res BRS ESI | RTR r1 r0
    else:
        ident = [0, *_msb(can_id, 11)]                                        # SOF, ID
        flags = [0, 0, 1, 0, int(brs), 0] if fd else [0, 0, 0]  # RRS IDE FDF res BRS ESI | RTR IDE r0
    bits = ident + flags + _msb(dlc, 4)
    return bits, len(bits) - 5                                                # ESI + DLC follow BRS


def _walk(bits: Sequence[int], split: int = 0, last: int = 1, run: int = 0) -> tuple[int, int, int, int]:
    """Dynamic stuffing of ``bits``: (stuff bits before bit ``split``, all stuff bits, last, run).

    A stuff bit is counted when the bit after the run of five is sent (lazily), so a run of five
    that ends the sequence leaves ``run == 5`` and its stuff bit is *not* in the counts. The
    defaults are the bus-idle (recessive) state before SOF."""
    early = n = 0
    for i, b in enumerate(bits):
        if run == 5:                        # stuff bit before bit i: complement, a run of one
            n += 1
            early += i < split
            last ^= 1
            run = 1
        if b == last:
            run += 1
        else:
            last, run = b, 1
    return early, n, last, run


def _crc15(bits: Sequence[int]) -> int:
    crc = 0
    for b in bits:
        fb = b ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if fb:
            crc ^= CRC15_POLY
    return crc


def _byte_bits(data: bytes) -> list[int]:
    return [(byte >> i) & 1 for byte in data for i in range(7, -1, -1)]


def classic_frame_bits_exact(can_id: int, data: bytes, extended: bool = False) -> int:
    """Bits on the wire of a classic CAN data frame with its actual stuff bits (SOF..IFS)."""
    if not 0 <= len(data) <= 8:
        raise ValueError(f"classic CAN payload of {len(data)} bytes is not 0..8")
    bits, _ = _header(can_id, extended, False, False, len(data))
    bits += _byte_bits(data)
    bits += _msb(_crc15(bits), 15)
    _, stuff, _, run = _walk(bits)
    return len(bits) + stuff + (run == 5) + TAIL_BITS     # a run of five at the CRC's end is stuffed


def _fd_fixed(length: int) -> int:
    """Stuff count + CRC + fixed stuff bits of an FD frame whose payload is ``length`` bytes."""
    return 4 + 17 + 6 if length <= 16 else 4 + 21 + 7


def fd_frame_bits_exact(can_id: int, data: bytes, brs: bool = True, extended: bool = False) -> FdBits:
    """Bits of a CAN FD data frame, split by bit-rate phase, with its actual stuff bits.

    ``data`` is padded with 0x00 to a valid FD length. The FD CRC and the stuff count's value
    are not computed: fixed stuffing makes the length independent of them."""
    length = fd_dlc_length(len(data))
    bits, split = _header(can_id, extended, True, brs, _FD_DLC[length])
    bits += _byte_bits(bytes(data) + bytes(length - len(data)))
    early, stuff, _, _ = _walk(bits, split)   # a pending stuff bit at the data's end is the fixed one
    nominal = split + early + TAIL_BITS
    data_phase = len(bits) - split + stuff - early + _fd_fixed(length)
    if not brs:
        return FdBits(nominal + data_phase, 0)
    return FdBits(nominal, data_phase)


# ---- tables of FrameTimer -------------------------------------------------------------------
# A stuffing state s = 5 * last + run - 1 (last bit 0/1, run 1..5; run 5: a stuff bit pending)
# with c stuff bits counted so far is a list ``S[c][s]``: items 0..255 are the states after each
# byte, item 256 is c, and (c < 40, classic CAN) items 257..384 the states after 7 bits and
# 385..640 after 8 bits that end the stuffed region (a pending stuff bit sent). Walking a byte
# is ``x = x[byte]``: one subscript, no arithmetic and no new object per byte.
_REGIONS = 144      # > floor((36 + 5 + 512 - 1) / 4) = 138, the most stuff bits of SOF..data
_CLASSIC_REGIONS = 40


def _steps(width: int, final: bool = False) -> list[list[tuple[int, int]]]:
    """Per state, per value of ``width`` bits: (stuff bits added, next state)."""
    out = []
    for s in range(10):
        last, run = divmod(s, 5)
        row = []
        for v in range(1 << width):
            _, n, last2, run2 = _walk(_msb(v, width), 0, last, run + 1)
            row.append((n + (final and run2 == 5), 5 * last2 + run2 - 1))
        out.append(row)
    return out


def _build_states() -> list[list[list]]:
    """The linked tables. A node's next states all lie in regions c..c+3 (8 bits add at most two
    stuff bits, and a final one a third): they are picked from the flat list of those regions'
    nodes by one ``itemgetter`` per state, a C loop (0.04 s for the whole build, 0.075 s before)."""
    states: list[list[list]] = [[[] for _ in range(10)] for _ in range(_REGIONS + 3)]

    def pickers(steps: list[list[tuple[int, int]]]) -> list[itemgetter]:
        return [itemgetter(*(10 * k + s2 for k, s2 in row)) for row in steps]

    s8, s7, s8_end = pickers(_steps(8)), pickers(_steps(7)), pickers(_steps(8, final=True))
    none = (None,) * 256
    for c, region in enumerate(states):
        near = [node for r in states[c:c + 4] for node in r]
        for s, node in enumerate(region):
            node.extend(s8[s](near) if c < _REGIONS else none)  # past the last: only ever a final state
            node.append(c)
            if c < _CLASSIC_REGIONS:
                node.extend(s7[s](near))
                node.extend(s8_end[s](near))
    return states


_STATES: list[list[list]] = []


def _crc_tables() -> list[list[int]]:
    """``Q[d][b]``: CRC-15 contribution of byte ``b`` followed by ``d`` more bytes (linearity)."""
    q = [[_crc15(_msb(b, 8)) for b in range(256)]]
    for _ in range(7):
        q.append([((c << 8) & 0x7FFF) ^ q[0][c >> 7] for c in q[-1]])
    return q


_CRC_Q = _crc_tables()
_MAX_IDS = 4096                     # cached identifiers per format; the cache is reset past it


class FrameTimer:
    """Exact frame times at fixed bit rates, fast enough to call for every simulated frame.

    ``bits`` and ``seconds`` give the numbers of ``fd_frame_bits_exact`` (``is_fd``) and
    ``classic_frame_bits_exact`` (as ``FdBits(bits, 0)``; ``brs`` ignored). The first frame of an
    (identifier, length, format) builds its cache entry; the state tables (about 5 MB, 0.04 s)
    are built by the first FrameTimer."""

    def __init__(self, nominal_bitrate: float, data_bitrate: float) -> None:
        if not _STATES:
            _STATES.extend(_build_states())
        self._nom = nominal_bitrate
        self._dr = data_bitrate
        self._fd: list[dict[int, list]] = [{} for _ in range(4)]     # 2 * extended + brs
        self._cl: list[dict[int, list]] = [{}, {}]                   # extended

    def seconds(self, can_id: int, data: bytes, is_fd: bool, brs: bool, extended: bool = False) -> float:
        """Time the frame occupies the bus, SOF to the end of the intermission, in seconds."""
        if not is_fd:
            return self._classic(can_id, data, extended) / self._nom
        n = len(data)
        per = self._fd[2 * extended + brs].get(can_id)
        if per is None or n > 64 or (e := per[n]) is None:
            e = self._fill_fd(can_id, n, brs, extended)
        x, nb, db, pad = e
        for b in data:
            x = x[b]
        if pad:
            for _ in range(pad):
                x = x[0]
        if brs:
            return nb / self._nom + (db + x[256]) / self._dr
        return (nb + x[256]) / self._nom

    def bits(self, can_id: int, data: bytes, is_fd: bool, brs: bool, extended: bool = False) -> FdBits:
        """Bits in the nominal and in the data phase (classic CAN: all nominal)."""
        if not is_fd:
            return FdBits(self._classic(can_id, data, extended), 0)
        n = len(data)
        per = self._fd[2 * extended + brs].get(can_id)
        if per is None or n > 64 or (e := per[n]) is None:
            e = self._fill_fd(can_id, n, brs, extended)
        x, nb, db, pad = e
        for b in bytes(data) + bytes(pad):
            x = x[b]
        return FdBits(nb, db + x[256]) if brs else FdBits(nb + x[256], 0)

    def _classic(self, can_id: int, data: bytes, extended: bool) -> int:
        n = len(data)
        per = self._cl[extended].get(can_id)
        if per is None or n > 8 or (e := per[n]) is None:
            e = self._fill_classic(can_id, n, extended)
        x, crc, nb, qs = e
        for i, b in enumerate(data):
            x = x[b]
            crc ^= qs[i][b]
        return nb + x[257 + (crc >> 8)][385 + (crc & 255)][256]

    def _slot(self, caches: list[dict[int, list]], index: int, can_id: int, size: int) -> list:
        cache = caches[index]
        per = cache.get(can_id)
        if per is None:
            if len(cache) >= _MAX_IDS:
                cache.clear()
            per = cache[can_id] = [None] * size
        return per

    def _fill_fd(self, can_id: int, n: int, brs: bool, extended: bool) -> tuple[list, int, int, int]:
        length = fd_dlc_length(n)
        bits, split = _header(can_id, extended, True, brs, _FD_DLC[length])
        early, stuff, last, run = _walk(bits, split)
        nb = split + early + TAIL_BITS
        db = len(bits) - split + 8 * length + _fd_fixed(length)
        state = 5 * last + run - 1
        if brs:
            entry = _STATES[stuff - early][state], nb, db, length - n
        else:
            entry = _STATES[stuff][state], nb - early + db, 0, length - n
        self._slot(self._fd, 2 * extended + brs, can_id, 65)[n] = entry
        return entry

    def _fill_classic(self, can_id: int, n: int, extended: bool) -> tuple[list, int, int, list]:
        if not 0 <= n <= 8:
            raise ValueError(f"classic CAN payload of {n} bytes is not 0..8")
        bits, _ = _header(can_id, extended, False, False, n)
        _, stuff, last, run = _walk(bits)
        entry = (_STATES[stuff][5 * last + run - 1], _crc15(bits + [0] * (8 * n)),
                 len(bits) + 8 * n + 15 + TAIL_BITS, _CRC_Q[n - 1::-1] if n else [])
        self._slot(self._cl, int(extended), can_id, 9)[n] = entry
        return entry
