"""The rig as separate processes on a real bus: the hil_uds plugin bus here, SocketCAN vcan0
in the vcan tests (test_vcan.py). The cross-process lockstep must give the same decoded
signals as one process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from collections import Counter

import can
import numpy as np
import pytest

from dbc.codec import RigCodec
from hil import load_experiment
from hil.errors import HilError
from hil.running.inprocess import run_experiment
from hil.running.multiproc import parse_bus, run_rig
from hil.running.node import process_alive
from hil.traces.readers import read_frames

TIMING = ("Tel_Turnaround", "Tel_Overruns")    # measured CPU time: the only non-deterministic content


def short(name: str, duration: float):
    """The preset, shortened, on the ideal bus: across processes there is no emulated wire time,
    so the one-process run to compare with has none either."""
    return load_experiment(name).truncated(duration).with_changes(can={"wire_time": False})


def same_signals(a: dict, b: dict) -> list[str]:
    return [k for k in b if k not in TIMING and not np.array_equal(a[k], b[k], equal_nan=True)]


def test_uds_bus_semantics():
    ch = f"t{uuid.uuid4().hex[:8]}"
    with can.Bus(interface="hil_uds", channel=ch) as a, can.Bus(interface="hil_uds", channel=ch) as b, \
            can.Bus(interface="hil_uds", channel=ch, receive_own_messages=True) as c:
        m = can.Message(arbitration_id=0x123, data=bytes(range(24)), is_fd=True, bitrate_switch=True,
                        is_extended_id=False)
        a.send(m)
        for bus in (b, c):
            r = bus.recv(1.0)
            assert r.arbitration_id == 0x123 and r.data == bytes(range(24)) and r.is_fd and r.bitrate_switch
            assert r.is_rx and r.channel == ch and r.timestamp > 0
        assert a.recv(0.05) is None                         # no own message by default
        c.send(can.Message(arbitration_id=0x7, data=b"\x01", is_extended_id=True))
        own = c.recv(0.5)
        assert own.arbitration_id == 0x7 and own.is_extended_id and not own.is_rx
        assert a.recv(0.5).arbitration_id == 0x7 and b.recv(0.5).arbitration_id == 0x7
    with can.Bus(interface="hil_uds", channel=ch) as a, can.Bus(interface="hil_uds", channel=ch) as b:
        # Reliable and ordered under a burst far beyond the receiver's queue (the sender waits).
        import threading
        got: list[int] = []
        t = threading.Thread(target=lambda: got.extend(
            int.from_bytes(b.recv(2.0).data, "little") for _ in range(5000)))
        t.start()
        for i in range(5000):
            a.send(can.Message(arbitration_id=0x100, data=i.to_bytes(2, "little"), is_extended_id=False))
        a.flush_tx_buffer()
        t.join(30)
        assert got == list(range(5000)) and a.dropped == 0


def test_uds_bus_does_not_freeze_on_a_receiver_that_never_reads():
    """A receiver that never reads: the sender never blocks; past the backlog limit the
    oldest frames for that receiver are dropped (and counted); another receiver gets all."""
    ch = f"t{uuid.uuid4().hex[:8]}"
    with can.Bus(interface="hil_uds", channel=ch, backlog_limit=500) as a, \
            can.Bus(interface="hil_uds", channel=ch):
        for _ in range(2000):
            a.send(can.Message(arbitration_id=0x100, data=b"x", is_extended_id=False))
        assert 0 < a.dropped <= 2000 - 500               # kernel queue full, backlog full, the rest dropped


def test_uds_bus_works_with_python_cans_logger(tmp_path):
    """can_logger -i hil_uds -c NAME: the plugin is found by entry point and its frames logged."""
    ch = f"t{uuid.uuid4().hex[:8]}"
    log = tmp_path / "x.asc"
    p = subprocess.Popen([sys.executable, "-u", "-m", "can.logger", "-i", "hil_uds", "-c", ch, "-f", str(log)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready = p.stdout.readline()         # "Connected to UdsBus: ...", once its bus is open
        assert ready.startswith("Connected to"), (ready, p.stderr.read() if p.poll() is not None else "")
        with can.Bus(interface="hil_uds", channel=ch) as bus:
            for i in range(10):
                bus.send(can.Message(arbitration_id=0x80, data=[i] * 8, is_extended_id=False))
        time.sleep(0.5)
    finally:
        p.send_signal(signal.SIGINT)
        try:
            out, err = p.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            out, err = p.communicate()
            pytest.fail(f"can.logger did not stop on SIGINT: {out[-500:]} {err[-1500:]}")
    frames = list(can.LogReader(str(log)))
    assert [f.data[0] for f in frames] == list(range(10)), err[-1500:]


def test_bus_spec_errors():
    for bad, msg in (("vcan0", "INTERFACE:CHANNEL"), ("virtual:x", "does not cross processes"),
                     ("nosuch:x", "unknown python-can interface"), ("socketcan: ", "blank")):
        with pytest.raises(HilError, match=msg):
            parse_bus(bad)


@pytest.fixture(scope="module")
def rig_and_one(tmp_path_factory):
    exp = short("hgo_sensored_step", 0.8)
    base = tmp_path_factory.mktemp("mp")
    one = run_experiment(exp, base / "one")
    multi = run_rig(exp, base / "multi", f"hil_uds:t{uuid.uuid4().hex[:8]}", log=lambda *a: None)
    return one, multi


@pytest.mark.slow
def test_processes_give_the_same_signals_as_one_process(rig_and_one):
    one, multi = rig_and_one
    assert multi.metrics["ended"] == "completed" and multi.metrics["nodes"]["exit_codes"] == {
        "manager": 0, "target": 0, "bench": 0}
    assert multi.metrics["samples"] == one.metrics["samples"] == 3200
    assert same_signals(multi.signals, one.signals) == []       # identical, not just close
    assert multi.metrics["nodes"]["bench"]["pwm_missing"] == 0


def test_the_rig_trace_holds_every_frame(rig_and_one):
    _, multi = rig_and_one
    codec = RigCodec()
    frames = list(read_frames(multi.trace))
    assert len(frames) == multi.metrics["nodes"]["recorder"]["frames"]
    meas = [codec["BENCH_Adc"].decode(f.data)[0] for f in frames if f.arbitration_id == 0x40]
    pwm = [codec["TGT_Pwm"].decode(f.data)[0] for f in frames if f.arbitration_id == 0x90]
    assert meas == [k & 0xFF for k in range(3200)] and pwm == list(range(3200))


def _start_rig(tmp_path, bus: str, duration: float = 30.0) -> tuple[subprocess.Popen, dict]:
    p = subprocess.Popen([sys.executable, "-m", "hil", "rig", "hgo_sensored_step", "--bus", bus,
                          "--out", str(tmp_path), "--duration", str(duration), "--no-figures"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # start-up is not under test: 4 processes on the vcan guest's one CPU take 30 s to import and
    # build there (measured: a 0.05 s hil rig, 32 s), a CI guest 2-3 times that
    end = time.monotonic() + 600
    while not (tmp_path / "node-bench.started").exists():   # the lockstep has begun
        assert p.poll() is None, p.communicate()
        if time.monotonic() > end:
            p.kill()
            raise AssertionError(("the rig did not start in 600 s", *p.communicate()))
        time.sleep(0.05)
    time.sleep(1.0)                                    # well into the run
    return p, json.loads((tmp_path / "node-pids.json").read_text())


_alive = process_alive          # a zombie is not alive


def check_killed_target(tmp_path, bus: str) -> None:
    """Kill the target mid-run: the bench goes to SAFE (gates off) at the first sample whose
    duties do not come (1 sample after the last duties, in lockstep), the manager closes the
    trace, every process exits, and the trace stays readable."""
    p, pids = _start_rig(tmp_path, bus)
    os.kill(pids["target"], signal.SIGKILL)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 1, (out, err)
    assert "Traceback" not in out + err
    for pid in pids.values():
        assert not _alive(pid)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["ended"] == "fault"
    bench = m["nodes"]["bench"]
    assert bench["state"] == 3 and bench["fault"] == 1           # SAFE, PWM timeout
    codec = RigCodec()
    frames = list(read_frames(tmp_path / "trace.blf"))
    last_pwm = max(codec["TGT_Pwm"].decode(f.data)[0] for f in frames if f.arbitration_id == 0x90)
    sts = [codec["BENCH_Status"].decode_dict(f.data) for f in frames if f.arbitration_id == 0x701]
    assert sts[-1]["BenchSts_State"] == 3 and sts[-1]["BenchSts_Fault"] == 1
    # SAFE at the first sample whose duties did not come: 1 sample after the last duties the
    # bench accepted. On hil_uds a frame a killed sender still held for a slow receiver (its
    # per-receiver backlog, the kernel queue being 10 datagrams) dies with it, so the bench may
    # lack duties the logger has, or the logger duties the bench has: the trace is only bounded.
    assert (sts[-1]["BenchSts_Sample"] & 0xFFFF) - bench["rx"]["TGT_Pwm"]["last_seq"] == 1
    assert last_pwm <= bench["rx"]["TGT_Pwm"]["last_seq"] + 1
    # The killed target's frames are still counted (its counts file, node-target.sent): the loss
    # accounting is exact, not unknown; only the target's frames can be missing from the trace.
    loss = m["frame_loss"]
    assert loss["counted_from_files"] == ["target"] and m["trace_complete"] is not None
    in_trace = Counter(f.arbitration_id for f in frames)
    assert loss["frames_sent"] == sum(in_trace.values()) + loss["lost_total"] - sum(loss["not_from_the_rig"].values())
    assert set(loss["lost"]) <= {"TGT_Pwm", "TGT_Telemetry", "TGT_Status"} and not loss["not_from_the_rig"]


@pytest.mark.slow
@pytest.mark.interpreter
def test_killed_target_sends_the_bench_to_its_safe_state(tmp_path):
    check_killed_target(tmp_path, f"hil_uds:t{uuid.uuid4().hex[:8]}")


@pytest.mark.slow
@pytest.mark.interpreter
@pytest.mark.parametrize("sig, rc, ended", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")])
def test_interrupted_rig_closes_the_trace(tmp_path, sig, rc, ended):
    """Ctrl-C, or SIGTERM (a CI job cancelled, systemd, timeout): the nodes go safe, the trace is
    closed with every frame, and run.json and metrics.json say how the run ended."""
    p, pids = _start_rig(tmp_path, f"hil_uds:t{uuid.uuid4().hex[:8]}")
    p.send_signal(sig)
    out, err = p.communicate(timeout=60)
    assert p.returncode == rc and "Traceback" not in out + err, (p.returncode, out[-1500:], err[-1500:])
    assert f"hil: {ended}" in err
    for pid in pids.values():
        assert not _alive(pid)
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["ended"] == ended
    frames = list(read_frames(tmp_path / "trace.blf"))
    assert len(frames) == json.loads((tmp_path / "metrics.json").read_text())["nodes"]["recorder"]["frames"]


@pytest.mark.slow
def test_wall_clock_mode_reports_jitter(tmp_path):
    """Paced by the real clock: the statistics are there (whether this machine holds 4 kHz with
    three Python processes is a measurement, in the README, not a test)."""
    r = run_rig(short("hgo_sensored_step", 0.5), tmp_path, f"hil_uds:t{uuid.uuid4().hex[:8]}",
                clock="wall", log=lambda *a: None)
    w = r.metrics["wall_clock"]
    assert w["period_us"] == pytest.approx(250.0) and w["overrun_strategy"] == "queue"
    assert 0 <= w["jitter_us_p50"] <= w["jitter_us_p99"] <= w["jitter_us_max"]
    assert r.metrics["ended"] in ("completed", "fault")
    assert r.metrics["nodes"]["bench"]["clock"] == "wall"
    codec = RigCodec()
    tim = [codec["BENCH_Timing"].decode_dict(f.data) for f in read_frames(r.trace) if f.arbitration_id == 0x710]
    assert tim and tim[-1]["BenchTim_Overruns"] <= w["overruns"]             # on the bus too


@pytest.mark.slow
def test_channel_names_ending_in_digits_are_logged(tmp_path, monkeypatch):
    """A bus channel like 't123' must not leak into the trace's channel field (BLF has 16 bits).
    The rig is started from a directory with folders named like the rig's packages (a user's
    own ``dbc/``): the node processes must not import them."""
    cwd = tmp_path / "cwd"
    for d in ("dbc", "experiments", "host", "hil"):     # packages of their own, which would shadow the rig's
        (cwd / d).mkdir(parents=True)
        (cwd / d / "__init__.py").write_text(f"raise ImportError('the working directory\\'s {d}/ was imported')\n")
    monkeypatch.chdir(cwd)
    r = run_rig(short("hgo_sensored_step", 0.05), tmp_path, f"hil_uds:t{os.getpid()}123", log=lambda *a: None)
    assert r.metrics["ended"] == "completed"
    assert {f.channel for f in read_frames(r.trace)} == {0}     # BLF channel 1, read back as 0


@pytest.mark.slow
def test_active_load_and_parameter_changes_at_the_same_sample_across_processes(tmp_path):
    """References and parameter changes take effect at the sample their Seq names on both
    sides of the bus: an active load step and a motor parameter change give the same signals
    in one process and across processes."""
    d = {"name": "seq", "board": "DS1104", "motor": "wang2016", "duration": 0.3,
         "target": {"fluxing_time": 0.05}, "bench": {"load": "active"}, "can": {"wire_time": False},
         "schedule": [{"t": 0.0, "mode": "RUN", "flux": 0.5578, "speed": 20.0},
                      {"t": 0.15, "load": 0.4}, {"t": 0.2, "param": {"motor.R_s": 13.0, "est.R_s": 12.0}}]}
    from hil import Experiment
    exp = Experiment.from_dict(d)
    one = run_experiment(exp, tmp_path / "one")
    multi = run_rig(exp, tmp_path / "multi", f"hil_uds:q{uuid.uuid4().hex[:6]}x", log=lambda *a: None)
    assert multi.metrics["ended"] == "completed"
    assert same_signals(multi.signals, one.signals) == []
