"""Frame bit lengths (ISO 11898-1) and bus load."""

from __future__ import annotations

import pytest

from dbc.busload import bus_load, classic_frame_bits, fd_dlc_length, fd_frame_bits, frame_time


def test_classic_frame_bits():
    # 8-byte standard frame: 111 bits unstuffed, 135 worst case (DESIGN.md sec. 4).
    assert classic_frame_bits(8, stuffing=False) == 111
    assert classic_frame_bits(8) == 135
    assert classic_frame_bits(0, stuffing=False) == 47


def test_classic_rate_limit_matches_the_design_figures():
    # At 1 Mbit/s an 8-byte frame takes 111-135 us: 7.4-9.0 k frames/s.
    assert 1 / frame_time(8, False, 1e6, 1e6) == pytest.approx(7407, rel=1e-3)
    assert 1 / frame_time(8, False, 1e6, 1e6, stuffing=False) == pytest.approx(9009, rel=1e-3)


def test_fd_frame_bits_by_hand():
    # 16 bytes, BRS: nominal 17 + 4 stuff + 13 = 34; data 5 + 128 + 33 stuff + 4 + 17 + 6 = 193.
    b = fd_frame_bits(16)
    assert (b.nominal, b.data) == (34, 193)
    # 64 bytes: CRC-21 and 7 fixed stuff bits; dynamic stuffing floor((17+5+512-1)/4) = 133.
    b = fd_frame_bits(64)
    assert (b.nominal, b.data) == (34, 5 + 512 + (133 - 4) + 4 + 21 + 7)
    assert fd_frame_bits(16, stuffing=False).data == 5 + 128 + 4 + 17 + 6
    assert fd_frame_bits(8, brs=False).data == 0


def test_fd_dlc_lengths():
    assert [fd_dlc_length(n) for n in (0, 8, 9, 13, 17, 33, 64)] == [0, 8, 12, 16, 20, 48, 64]
    with pytest.raises(ValueError):
        fd_dlc_length(65)


def test_hot_path_at_10_khz_exceeds_1_5_mbit():
    """One 16-byte and one 12-byte frame per sample at 10 kHz do not fit 1/5 Mbit/s, fit 2/8."""
    frames = {(16, True): 10_000, (12, True): 10_000}
    assert bus_load(frames, 1.0, 1e6, 5e6) > 1.0
    assert bus_load(frames, 1.0, 2e6, 8e6) < 1.0
    assert bus_load(frames, 0.0, 1e6, 5e6) == 0.0
