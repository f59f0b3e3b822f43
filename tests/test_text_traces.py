"""Text traces cut short, and the replay of fragments: an ASC without its End TriggerBlock and a
last line without its end of line are reported as truncated (the cut line is left out); a frame
whose length is not its message's is not replayed onto a bus."""

from __future__ import annotations

import can
import pytest

from hil.traces.readers import read_frames
from hil.traces.replay import replay

PWM = 0x90      # TGT_Pwm: 12 bytes in rig.dbc


def _frames(n: int = 20) -> list[can.Message]:
    return [can.Message(timestamp=1e-4 * i, arbitration_id=PWM, is_extended_id=False, is_fd=True,
                        bitrate_switch=True, data=bytes(range(i % 8, i % 8 + 12))) for i in range(n)]


def _write(path, frames) -> None:
    w = can.ASCWriter(str(path)) if path.suffix == ".asc" else can.CanutilsLogWriter(str(path), channel="can0")
    for m in frames:
        w.on_message_received(m)
    w.stop()


@pytest.mark.parametrize("suffix", [".asc", ".log"])
def test_a_whole_text_trace_reads_without_a_warning(tmp_path, suffix):
    p = tmp_path / f"t{suffix}"
    _write(p, _frames())
    warned: list[str] = []
    assert len(list(read_frames(p, warned.append))) == 20 and warned == []


@pytest.mark.parametrize("suffix", [".asc", ".log"])
def test_a_line_cut_short_is_left_out_and_said(tmp_path, suffix):
    p = tmp_path / f"t{suffix}"
    _write(p, _frames())
    text = p.read_text()
    last = text.rstrip("\n").rsplit("\n", 2)[-3 if suffix == ".asc" else -2]    # a frame line near the end
    cut = text[: text.index(last) + len(last) // 2]
    p.write_text(cut)
    warned: list[str] = []
    frames = list(read_frames(p, warned.append))
    assert all(len(m.data) == 12 for m in frames) and 0 < len(frames) < 20
    assert len(warned) == 1 and "the file is truncated" in warned[0] and "has no end of line" in warned[0]


def test_an_asc_without_its_end_is_said_to_be_truncated(tmp_path):
    p = tmp_path / "t.asc"
    _write(p, _frames())
    lines = p.read_text().splitlines(keepends=True)
    p.write_text("".join(lines[:-3]))      # cut at a line boundary: no End TriggerBlock
    warned: list[str] = []
    assert len(list(read_frames(p, warned.append))) < 20
    assert len(warned) == 1 and "End TriggerBlock" in warned[0]


def test_replay_does_not_send_a_fragment(tmp_path, capsys):
    frames = _frames(6)
    frames[3] = can.Message(timestamp=3e-4, arbitration_id=PWM, is_fd=True, data=bytes(4))   # 4 of 12 bytes
    p = tmp_path / "t.asc"
    _write(p, frames)
    with can.Bus(interface="virtual", channel="replay-frag", receive_own_messages=False) as rx:
        n = replay(p, "virtual:replay-frag", fast=True)
        got = []
        while (m := rx.recv(0.5)) is not None:
            got.append(m)
    assert n == 5 and len(got) == 5 and all(len(m.data) == 12 for m in got)
    assert "did not send 1 frames whose length does not fit their message in rig.dbc (TGT_Pwm 1)" in \
        capsys.readouterr().err
