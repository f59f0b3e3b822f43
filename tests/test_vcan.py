"""The rig's frames on a real SocketCAN bus (vcan0): skipped where there is none.

Run here with ``../shared/vcanvm/run-in-vcan-vm.sh 'python -m pytest -q -m vcan'``.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time

import can
import pytest

from dbc import DBC_PATH
from dbc.codec import RigCodec

pytestmark = pytest.mark.vcan


def test_rig_frames_over_vcan0_seen_by_candump_and_decoded_by_cantools(tmp_path):
    """The bench's and the target's hot-path frames go over SocketCAN as CAN FD with BRS;
    candump sees them and ``cantools decode`` decodes candump's output with the DBC as it is."""
    if shutil.which("candump") is None:
        pytest.skip("candump (can-utils) not installed")
    codec = RigCodec()
    log = tmp_path / "candump.txt"
    with open(log, "w") as f:
        dump = subprocess.Popen(["candump", "-L", "vcan0"], stdout=f, stderr=subprocess.PIPE)
    try:
        time.sleep(0.3)
        with can.Bus(interface="socketcan", channel="vcan0", fd=True) as tx, \
                can.Bus(interface="socketcan", channel="vcan0", fd=True) as rx:
            meas, pwm = codec["BENCH_Meas"], codec["TGT_Pwm"]
            for k in range(50):
                tx.send(can.Message(arbitration_id=meas.frame_id, is_extended_id=False, is_fd=True,
                                    bitrate_switch=True,
                                    data=meas.encode(k, 100 - k, -k, 4 * k, 12, 18350, 2)))
                tx.send(can.Message(arbitration_id=pwm.frame_id, is_extended_id=False, is_fd=True,
                                    bitrate_switch=True, data=pwm.encode(k, 0.25, 0.5, 0.75, 1, 3.0)))
            got = []
            while len(got) < 100:
                m = rx.recv(2.0)
                assert m is not None, f"only {len(got)} of 100 frames arrived"
                got.append(m)
        assert all(m.is_fd and m.bitrate_switch for m in got)
        assert [meas.decode(m.data)[0] for m in got if m.arbitration_id == meas.frame_id] == list(range(50))
        time.sleep(0.3)
    finally:
        dump.terminate()
        dump.wait(5)
    lines = log.read_text().splitlines()
    assert len(lines) == 100, lines[:3]
    r = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
                       input="\n".join(lines) + "\n", capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("BENCH_Meas(") == 50 and r.stdout.count("TGT_Pwm(") == 50
    assert "Pwm_DutyC: 0.75" in r.stdout


def test_cantools_monitor_shows_the_rig_frames():
    """``cantools monitor`` (curses, on a pseudo-terminal) decodes live rig frames with the DBC."""
    import os
    import pty
    import select

    codec = RigCodec()
    master, slave = pty.openpty()
    env = dict(os.environ, TERM="xterm", LINES="50", COLUMNS="160")
    mon = subprocess.Popen([sys.executable, "-m", "cantools", "monitor", "-i", "socketcan", "-c", "vcan0",
                            "--fd", str(DBC_PATH)], stdin=slave, stdout=slave, stderr=slave, env=env,
                           close_fds=True)
    os.close(slave)
    screen = b""
    try:
        time.sleep(1.5)
        with can.Bus(interface="socketcan", channel="vcan0", fd=True) as tx:
            tel = codec["TGT_Telemetry"]
            end = time.monotonic() + 4.0
            k = 0
            while time.monotonic() < end and b"Tel_SpeedEst" not in screen:
                tx.send(can.Message(arbitration_id=tel.frame_id, is_extended_id=False, is_fd=True,
                                    bitrate_switch=True,
                                    data=tel.encode(k, 2, 0, 12.5, 0, 99.5, 99.25, 0.98, 0, 0, 2.1, 1.0, 2.1, 1.0)))
                k += 1
                r, _, _ = select.select([master], [], [], 0.05)
                if r:
                    try:
                        screen += os.read(master, 65536)
                    except OSError:
                        break
    finally:
        mon.terminate()
        mon.wait(5)
        os.close(master)
    assert b"TGT_Telemetry" in screen and b"Tel_SpeedEst" in screen, screen[-2000:]
