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
def test_a_line_cut_short_is_said(tmp_path, suffix):
    p = tmp_path / f"t{suffix}"
    _write(p, _frames())
    text = p.read_text()
    last = text.rstrip("\n").rsplit("\n", 2)[-2]       # the last frame line (ASC: before End TriggerBlock)
    cut = text[: text.index(last) + len(last) // 2]
    p.write_text(cut)
    warned: list[str] = []
    frames = list(read_frames(p, warned.append))
    assert len(frames) >= 18 and all(len(m.data) == 12 for m in frames[:-1])    # the cut line's frame may be a stub
    assert len(warned) == 1 and "may be truncated" in warned[0] and "has no end of line" in warned[0]


@pytest.mark.parametrize("end", ["End TriggerBlock", "End Triggerblock", "  end triggerblock"])
def test_an_asc_end_without_a_newline_or_in_another_case_is_whole(tmp_path, end):
    p = tmp_path / "t.asc"
    _write(p, _frames())
    lines = p.read_text().splitlines()
    assert lines[-1] == "End TriggerBlock"
    p.write_text("\n".join(lines[:-1]) + "\n" + end)         # no end of line after it
    warned: list[str] = []
    assert len(list(read_frames(p, warned.append))) == 20 and warned == []


def test_a_complete_last_candump_frame_without_a_newline_is_kept(tmp_path):
    p = tmp_path / "t.log"
    _write(p, _frames())
    p.write_text(p.read_text().rstrip("\n"))
    warned: list[str] = []
    frames = list(read_frames(p, warned.append))
    assert len(frames) == 20 and len(frames[-1].data) == 12
    assert len(warned) == 1 and "may be truncated" in warned[0]


def test_an_asc_without_its_end_is_said_to_be_truncated(tmp_path):
    p = tmp_path / "t.asc"
    _write(p, _frames())
    lines = p.read_text().splitlines(keepends=True)
    p.write_text("".join(lines[:-3]))      # cut at a line boundary: no End TriggerBlock
    warned: list[str] = []
    assert len(list(read_frames(p, warned.append))) < 20
    assert len(warned) == 1 and "End TriggerBlock" in warned[0]


def test_replay_does_not_send_a_fragment(tmp_path, capsys):
    """A 4-byte TGT_Pwm is a fragment, and so is a 16-byte one (12 is a CAN FD size: no padding);
    a 2-byte XCP command fits (XCP packets are 1 to 64 bytes), as the decoder judges."""
    frames = _frames(6)
    frames[3] = can.Message(timestamp=3e-4, arbitration_id=PWM, is_fd=True, data=bytes(4))   # 4 of 12 bytes
    frames.append(can.Message(timestamp=6e-4, arbitration_id=0x720, is_fd=False, data=b"\xff\x00"))  # CONNECT
    frames.append(can.Message(timestamp=7e-4, arbitration_id=PWM, is_fd=True, data=bytes(range(12)) + bytes(4)))
    p = tmp_path / "t.asc"
    _write(p, frames)
    with can.Bus(interface="virtual", channel="replay-frag", receive_own_messages=False) as rx:
        n = replay(p, "virtual:replay-frag", fast=True)
        got = []
        while (m := rx.recv(0.5)) is not None:
            got.append(m)
    assert n == 6 and [len(m.data) for m in got] == [12] * 5 + [2]
    assert "did not send 2 frames whose length does not fit their message in rig.dbc (TGT_Pwm 2)" in \
        capsys.readouterr().err
