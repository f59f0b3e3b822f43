"""The rig's frames on a real SocketCAN bus (vcan0): skipped where there is none.

Run here with ``../shared/vcanvm/run-in-vcan-vm.sh 'python -m pytest -q -m vcan'``.
"""

from __future__ import annotations

import json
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
                                    data=meas.encode(k, 100 - k, -k, 4 * k, 12, 18350, 2, 0)))
                tx.send(can.Message(arbitration_id=pwm.frame_id, is_extended_id=False, is_fd=True,
                                    bitrate_switch=True, data=pwm.encode(k, 0.25, 0.5, 0.75, 1, 3.0, 0)))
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
    nonlocal_screen: list[bytes] = []     # what the monitor drew

    def read(timeout: float) -> bool:
        r, _, _ = select.select([master], [], [], timeout)
        if not r:
            return True
        try:
            nonlocal_screen.append(os.read(master, 65536))
        except OSError:
            return False
        return True
    try:
        # Wait for the monitor's first screen (its start-up takes seconds in a cold guest), not a
        # fixed time: the test waits on what it needs, so a slow machine makes it slower, not red.
        end = time.monotonic() + 300.0
        while time.monotonic() < end and b"Received:" not in b"".join(nonlocal_screen):
            if not read(0.1) or mon.poll() is not None:
                break
        with can.Bus(interface="socketcan", channel="vcan0", fd=True) as tx:
            tel = codec["TGT_Telemetry"]
            end = time.monotonic() + 20.0
            k = 0
            while time.monotonic() < end and b"Tel_SpeedEst" not in b"".join(nonlocal_screen):
                tx.send(can.Message(arbitration_id=tel.frame_id, is_extended_id=False, is_fd=True,
                                    bitrate_switch=True,
                                    data=tel.encode(k, 2, 0, 12.5, 0, 99.5, 99.25, 0.98, 0, 0, 2.1, 1.0, 2.1, 1.0)))
                k += 1
                if not read(0.05):
                    break
    finally:
        mon.terminate()
        mon.wait(5)
        os.close(master)
    screen = b"".join(nonlocal_screen)
    assert b"TGT_Telemetry" in screen and b"Tel_SpeedEst" in screen, screen[-2000:]


def test_hil_vcan_up_is_idempotent_and_checks_names():
    from hil.errors import HilError
    from hil.interfaces import vcan
    st = vcan.up("vcantest0")
    assert st["exists"] and st["up"] and st["mtu"] == 72
    assert vcan.up("vcantest0") == st                     # idempotent
    assert vcan.down("vcantest0")["exists"] is False
    assert vcan.down("vcantest0")["exists"] is False      # idempotent
    for bad in ("vcan0; rm -rf /", "-x", "a" * 16, "", "vcan 0"):
        with pytest.raises(HilError, match="interface name"):
            vcan.up(bad)
    r = subprocess.run([sys.executable, "-m", "hil", "vcan", "status", "vcan0"], capture_output=True, text=True)
    assert r.returncode == 0 and "vcan0: up" in r.stdout


def test_rig_on_vcan0_matches_one_process_and_candump_sees_it(tmp_path):
    """The three nodes as processes on SocketCAN vcan0: identical decoded signals to the
    one-process run; candump records the same frames as the rig's own logger, and
    cantools decodes candump's log with the DBC."""
    from test_multiproc import same_signals, short

    from hil.running.inprocess import run_experiment
    from hil.running.multiproc import run_rig
    if shutil.which("candump") is None:
        pytest.skip("candump (can-utils) not installed")
    exp = short("hgo_sensored_step", 0.3)
    one = run_experiment(exp, tmp_path / "one")
    log = tmp_path / "candump.log"
    with open(log, "w") as f:
        dump = subprocess.Popen(["candump", "-L", "vcan0"], stdout=f)
    try:
        time.sleep(0.3)
        multi = run_rig(exp, tmp_path / "multi", "socketcan:vcan0", trace_format="log", log=lambda *a: None)
        time.sleep(0.5)
    finally:
        dump.terminate()
        dump.wait(5)
    nodes = multi.metrics["nodes"]
    assert multi.metrics["ended"] == "completed", (     # say why, if not
        nodes["exit_codes"], multi.metrics.get("error"), multi.metrics["samples"],
        {r: {k: nodes[r].get(k) for k in ("state", "fault", "exit", "samples_done")} for r in ("bench", "target")})
    assert same_signals(multi.signals, one.signals) == []
    loss = multi.metrics["frame_loss"]          # every frame the nodes sent, in the trace
    assert multi.metrics["trace_complete"] is True and loss["lost_total"] == 0 and loss["kernel_drops"] == 0
    def frames(path):   # ID and payload of each line (candump writes FD flags ##5, python-can ##1)
        out = []
        for ln in path.read_text().splitlines():
            ident, _, rest = ln.split()[2].partition("##")
            out.append((ident, rest[1:]))
        return out
    dumped, ours = frames(log), frames(tmp_path / "multi" / "trace.log")
    # candump listened before the rig's logger opened its socket: the logger's frames are one
    # contiguous run of candump's, nothing missing or reordered inside it. The first frame can
    # be a heartbeat that candump saw, identical, before the logger was there: try each.
    starts = [j for j, fr in enumerate(dumped) if fr == ours[0]]
    assert len(ours) > 4000 and any(dumped[j:j + len(ours)] == ours for j in starts)
    r = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
                       input=log.read_text(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.count("BENCH_Adc(") == 1200


def test_killed_target_on_vcan0(tmp_path):
    from test_multiproc import check_killed_target
    check_killed_target(tmp_path, "socketcan:vcan0")


def test_a_tiny_logger_buffer_gives_a_loud_exact_loss_report(tmp_path):
    """The logger's socket with a 2 KiB receive buffer (a couple of frames): the kernel drops
    frames, the run says how many per ID (what the nodes sent against the trace), the kernel's
    own counter (SO_RXQ_OVFL) agrees, and hil rig exits 1 with a warning, no traceback. The run
    goes to its end: a lost measurement frame no longer leaves the bench waiting for a horizon
    until the 120 s silence timeout (it stopped at sample 81 of 200, "ended": "timeout")."""
    from hil.traces.readers import read_frames
    out = tmp_path / "tiny"
    r = subprocess.run([sys.executable, "-m", "hil", "rig", "hgo_sensored_step", "--bus", "socketcan:vcan0",
                        "--duration", "0.05", "--out", str(out), "--no-figures", "--no-report",
                        "--rx-buffer", "2048"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 1 and "Traceback" not in r.stdout + r.stderr, (r.stdout, r.stderr)
    assert "warning: the trace lost" in r.stderr and "trace_complete: false" in r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert json.loads((out / "run.json").read_text())["ended"] == "completed", r.stdout
    assert m["samples"] == 200
    loss = m["frame_loss"]
    assert m["trace_complete"] is False and loss["lost_total"] > 0
    in_trace = sum(1 for _ in read_frames(out / "trace.blf"))
    assert in_trace == loss["frames_in_trace"] == loss["frames_sent"] - loss["lost_total"]
    assert sum(loss["lost"].values()) == loss["lost_total"]
    # the kernel's counter is read from the frames that arrive after a drop: all but the last
    assert 0 < loss["kernel_drops"] <= loss["lost_total"]
    assert m["nodes"]["recorder"]["logger_socket"]["rcvbuf"] <= 4096


def test_wall_clock_rig_on_vcan0_with_kernel_filters(tmp_path):
    """The wall-clock rig on SocketCAN: the bench, the schedule and the logger in one process, the
    target's socket with kernel receive filters (CAN_RAW_FILTER): every frame the nodes sent is
    in the trace and candump saw them; the target was sent no ground truth it could read."""
    from hil import load_experiment
    from hil.running.multiproc import run_rig
    exp = load_experiment("hgo_sensored_step").truncated(0.5).with_changes(can={"wire_time": False})
    r = run_rig(exp, tmp_path, "socketcan:vcan0", clock="wall", log=lambda *a: None)
    m = r.metrics
    assert m["realtime"]["processes"] == {"bench+manager": ["bench", "manager"], "target": ["target"]}
    assert m["frame_loss"]["complete"] is True and m["frame_loss"]["lost_total"] == 0, m["frame_loss"]
    assert m["frame_loss"]["kernel_drops"] == 0
    assert sum(m["wall_clock"]["lateness_histogram"]["counts"]) == m["samples"] > 0
    # only the messages the target reads reached its socket (no BENCH_Truth, one every sample)
    from hil.traces.readers import read_frames
    codec = RigCodec()
    reads = {codec[n].frame_id for n in ("BENCH_Adc", "BENCH_Aux", "BENCH_Meas", "BENCH_Status", "HIL_Status",
                                          "HIL_Ref", "HIL_Param")}
    ids = [f.arbitration_id for f in read_frames(r.trace)]
    got = m["nodes"]["target"]["frames_received"]
    assert 0 < got <= sum(i in reads for i in ids) < ids.count(codec["BENCH_Truth"].frame_id) + got


def test_pyxcp_session_over_socketcan_against_hil_rig(tmp_path):
    """The example session with the shipped pyxcp config (SocketCAN vcan0, its defaults) against
    ``hil rig --bus socketcan:vcan0`` in lockstep, held until the master starts DAQ (0.25 s of DAQ:
    the guest's one CPU runs the rig at a few percent of real time; the 1 s session is on hil_uds)."""
    from test_xcp_clients import _preset_with_xcp, run_example_session
    s, m = run_example_session(_preset_with_xcp(hold=True), tmp_path, "socketcan:vcan0", "lockstep", {}, 0.6,
                               seconds=0.25)
    d = s["daq"]
    assert s["epk"]["a2l"] == s["epk"]["target"] and s["theta_written"] == 5000.0
    assert d["samples"] >= 250 and d["k_first"] == 0 and d["k_steps"] == [4] and d["ts_steps_ns"] == [1_000_000]
    assert m["xcp"]["writes_log"][0]["name"] == "hgo.theta" and m["ended"] == "completed"
