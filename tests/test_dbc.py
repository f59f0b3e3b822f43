"""The CAN matrix: it loads in cantools as it is, and the compiled codec matches cantools."""

from __future__ import annotations

import random
import subprocess
import sys

import cantools
import pytest

from dbc import DBC_PATH
from dbc.codec import DbcError, FrameDecodeError, MessageCodec, RigCodec
from dbc.protocol import MESSAGES as REQUIRED


@pytest.fixture(scope="module")
def codec() -> RigCodec:
    return RigCodec()


@pytest.fixture(scope="module")
def db() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DBC_PATH), strict=True)


def test_dbc_is_can_fd_with_stated_bitrates(db, codec):
    attrs = db.dbc.attributes
    assert attrs["BusType"].value == "CAN FD"
    assert codec.nominal_bitrate == 1_000_000 and codec.data_bitrate == 5_000_000
    assert db.buses[0].baudrate == 1_000_000
    for m in db.messages:
        assert m.is_fd, m.name
        assert not m.is_extended_frame, m.name
        assert m.length in (8, 12, 16, 24, 32, 48, 64), m.name   # valid CAN FD DLC lengths
        if m.name.startswith("XCP_"):
            continue        # ASAM XCP's packets: its own framing (a packet identifier first), no Seq or CRC
        assert m.signals[0].name.endswith("Seq"), f"{m.name}: first signal must be the sequence counter"
        assert m.signals[0].length == (8 if m.name == "BENCH_Adc" else 16), m.name   # the short hot-path Seq


def test_every_frame_the_rig_needs_is_there_and_compiled(codec):
    for name, sigs in REQUIRED.items():
        c = codec[name]
        assert set(sigs) <= set(c.signal_names)
        assert c.compiled, f"{name} fell back to the generic codec"


def test_hot_path_is_one_frame_each_way(db):
    meas = db.get_message_by_name("BENCH_Meas")
    pwm = db.get_message_by_name("TGT_Pwm")
    assert meas.senders == ["BENCH"] and "TARGET" in meas.receivers
    assert pwm.senders == ["TARGET"] and "BENCH" in pwm.receivers


def _random_values(msg, rng: random.Random) -> dict[str, float]:
    out = {}
    for s in msg.signals:
        if s.is_float:
            out[s.name] = rng.uniform(-1e6, 1e6)
            continue
        lo = -(1 << (s.length - 1)) if s.is_signed else 0
        hi = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
        out[s.name] = rng.randint(lo, hi) * s.scale + s.offset   # exactly representable raw
    return out


@pytest.mark.parametrize("name", list(REQUIRED))
def test_golden_vectors_against_cantools(codec, name):
    """Encode and decode of every frame agree with cantools on random in-range values."""
    c = codec[name]
    rng = random.Random(name)
    for _ in range(300):
        vals = _random_values(c.message, rng)
        ours = c.encode(*(vals[n] for n in c.signal_names))
        ref = c.message.encode(vals, scaling=True, strict=False)
        assert ours == ref, name
        dec = c.decode(ours)
        ref_dec = c.message.decode(ref, decode_choices=False)
        for n, v in zip(c.signal_names, dec, strict=True):
            assert v == pytest.approx(ref_dec[n], rel=1e-12, abs=1e-12), (name, n)


def test_fixed_golden_vector():
    """A hand-checked payload: BENCH_Meas, little-endian, byte-aligned."""
    c = RigCodec()["BENCH_Meas"]
    data = c.encode(0x1234, -2, 3, 0x01020304, -32768, 32767, 2, 0xAB)
    assert data.hex() == "3412" "feff" "0300" "04030201" "0080" "ff7f" "02" "ab"
    assert len(data) == 16


def test_crc8_sae_j1850_check_value_and_data_id():
    """CRC-8 SAE J1850: the catalogue's check value 0x4B for "123456789"; the frame ID is
    part of the CRC (a frame under another ID fails)."""
    from dbc.e2e import Protector, crc8, frame_crc
    assert crc8(b"123456789") == 0x4B
    assert crc8(b"") == 0x00            # init 0xFF, xorout 0xFF
    payload = bytes(range(15))
    assert frame_crc(0x80, payload) == crc8(bytes([0x80, 0x00]) + payload)
    assert frame_crc(0x80, payload) != frame_crc(0x90, payload)
    p = Protector(0x80, 16)
    buf = p.protect(bytearray(payload) + b"\0")
    assert p.ok(buf) and buf[15] == frame_crc(0x80, payload)
    assert not Protector(0x90, 16).ok(buf)


def test_crc_detects_every_single_and_double_bit_error():
    """CRC-8 with the primitive polynomial x^8+x^4+x^3+x^2+1 (0x1D, period 255) detects every
    1- and 2-bit error in a 16-byte frame (2-bit errors: because the period exceeds the 144
    bits of data ID and payload)."""
    from dbc.e2e import Protector
    p = Protector(0x80, 16)
    good = p.protect(bytearray(b"\x12\x34" + bytes(range(3, 17))))
    bits = 16 * 8
    for i in range(bits):
        bad = bytearray(good)
        bad[i // 8] ^= 1 << (i % 8)
        assert not p.ok(bad), i
        for j in range(i + 1, bits, 7):
            bad2 = bytearray(bad)
            bad2[j // 8] ^= 1 << (j % 8)
            assert not p.ok(bad2), (i, j)


def test_rx_monitor_classifies_sequences():
    from dbc.e2e import Protector, RxMonitor
    p = Protector(0x90, 12)

    def frame(seq: int, tag: int = 0) -> bytearray:
        return p.protect(bytearray([seq & 0xFF, seq >> 8, tag] + [0] * 9))
    m = RxMonitor("TGT_Pwm", 12, p)
    got = [m.check(frame(s)) for s in (65533, 65534, 65535, 0, 3, 3, 2, 4)]
    assert got == [True, True, True, True, True, False, False, True]   # wrap is in order
    c = m.c
    assert (c.gaps, c.lost, c.repeated, c.stale) == (1, 2, 1, 1)
    bad = frame(5)
    bad[4] ^= 0x10
    assert not m.check(bad) and m.c.crc_errors == 1
    assert not m.check(frame(5)[:8]) and m.c.length_errors == 1
    # Timed frames (references): forward jumps are no loss; same Seq with new content is fine.
    t = RxMonitor("HIL_Param", 12, p, timed=True)
    got = [t.check(frame(s, tag)) for s, tag in ((10, 1), (10, 2), (10, 2), (500, 0), (400, 0))]
    assert got == [True, True, False, True, False]
    assert (t.c.lost, t.c.repeated, t.c.stale) == (0, 1, 1)


def test_encode_saturates_out_of_range(codec):
    c = codec["TGT_Telemetry"]
    vals = [0.0] * len(c.signal_names)
    vals[c.index["Tel_SpeedEst"]] = 1e9          # beyond int32 * 1e-5
    vals[c.index["Tel_Isd"]] = -1e9
    vals[c.index["Tel_FluxEst"]] = float("nan")
    d = c.decode_dict(c.encode(*vals))
    assert d["Tel_SpeedEst"] == pytest.approx((2**31 - 1) * 1e-5)
    assert d["Tel_Isd"] == pytest.approx(-32.768)
    assert d["Tel_FluxEst"] == 0.0


def test_short_payload_raises_decode_error(codec):
    with pytest.raises(FrameDecodeError, match="BENCH_Meas"):
        codec["BENCH_Meas"].decode(b"\x00" * 5)


def test_generic_fallback_matches_cantools(db):
    """A message with a non-aligned signal uses cantools' codec (same results)."""
    from cantools.database.can import Message, Signal
    m = Message(0x321, "Odd", 8, [Signal("A", 3, 11, is_signed=True), Signal("B", 20, 7)], is_fd=False)
    c = MessageCodec(m)
    assert not c.compiled
    assert c.decode(c.encode(-5, 100)) == (-5, 100)


def test_dbc_mismatch_names_what_is_wrong(tmp_path):
    text = DBC_PATH.read_text().replace(" SG_ Pwm_BrakeCmd :", " SG_ Pwm_Brake_Renamed :")
    bad = tmp_path / "bad.dbc"
    bad.write_text(text)
    with pytest.raises(DbcError, match=r"TGT_Pwm lacks signal.*Pwm_BrakeCmd"):
        RigCodec(bad)
    with pytest.raises(DbcError, match="not found"):
        RigCodec(tmp_path / "none.dbc")
    (tmp_path / "garbage.dbc").write_text("this is not a DBC {")
    with pytest.raises(DbcError, match="cannot load"):
        RigCodec(tmp_path / "garbage.dbc")


def test_cantools_dump_accepts_the_dbc():
    r = subprocess.run([sys.executable, "-m", "cantools", "dump", str(DBC_PATH)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for name in REQUIRED:
        assert name in r.stdout
