"""The XCP slave with real clients: pyxcp as the master, pya2ldb reading the generated A2L.

In one process through the Python API (``run_experiment(..., xcp_client=...)``), and across
processes with ``hil rig`` on ``hil_uds`` with the shipped example session and pyxcp config file
(``examples/xcp``), in lockstep and on the wall clock; the SocketCAN case is in tests/test_vcan.py.
Both clients are optional extras (``xcp``): these tests skip without them.
"""

from __future__ import annotations

import json
import logging
import os
import random
import signal
import struct
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from test_xcp import xcp_experiment

from hil.results.signals import read_signals
from hil.running.inprocess import run_experiment
from hil.running.plan import RunPlan
from hil.running.xcp_a2l import a2l_for
from hil.traces.readers import read_frames

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "xcp"
RES_ID, CMD_ID = 0x721, 0x720


def a2l_session(text: str, tmp_path: Path):
    pya2l = pytest.importorskip("pya2l")
    p = tmp_path / "target.a2l"
    p.write_text(text)
    return pya2l.import_a2l(str(p), in_memory=True, progress_bar=False, loglevel="ERROR")


@pytest.mark.slow
def test_the_a2l_reads_without_errors_and_matches_the_map(tmp_path):
    pytest.importorskip("pya2l")
    from pya2l import model
    from pya2l.api.validate import Validator

    from firmware_model.xcp.target_map import target_memory
    from hil.running import nodes
    for preset in ("hgo_fig3_4", "eckf_exp_fig7"):
        plan = RunPlan.of(xcp_experiment(preset))
        s = a2l_session(a2l_for(plan), tmp_path)
        assert Validator(s)() == ()          # no diagnostic at all
        mem = target_memory(nodes.application(plan))
        meas = {m.name: (m.ecu_address.address, m.datatype) for m in s.query(model.Measurement).all()}
        cal = {c.name: (c.address, c.lowerLimit, c.upperLimit) for c in s.query(model.Characteristic).all()}
        assert meas == {v.name: (v.address, v.dtype) for v in mem.variables if not v.writable}
        assert set(cal) == {v.name for v in mem.variables if v.writable}
        for v in mem.variables:
            if v.writable:
                assert cal[v.name][0] == v.address and cal[v.name][1] == pytest.approx(max(v.lo, -3.4e38))
        expected = {"hgo_fig3_4": {"hgo.theta", "hgo.rho", "adaptive.K_p"},
                    "eckf_exp_fig7": {"eckf.Q_current", "eckf.Q_flux", "eckf.Q_speed", "eckf.R"}}[preset]
        assert expected <= set(cal) and {"ctrl.speed_kp", "prot.i_trip"} <= set(cal)
        s.close()


def pyxcp_master(bus, policy=None):
    """A pyxcp master on the rig's bus, configured as examples/xcp/pyxcp_conf.py says."""
    pytest.importorskip("pyxcp")
    from pyxcp.config import create_application_from_config
    from pyxcp.master import Master
    app = create_application_from_config({"Transport": {"CAN": {
        "can_id_master": CMD_ID, "can_id_slave": RES_ID, "fd": True, "max_dlc_required": True}}},
        log_level=logging.WARNING)
    app.transport.layer = "CAN"
    return Master("can", app, policy=policy, transport_layer_interface=bus)


def daq_policy(names_types, event: int, rows: list):
    from pyxcp.daq_stim import DaqList, DaqOnlinePolicy

    class Collect(DaqOnlinePolicy):
        def on_daq_list(self, daq_list, ts0, ts1, payload):
            rows.append((ts1, list(payload)))
    dl = DaqList(name="rig", event_num=event, stim=False, enable_timestamps=True, priority=0, prescaler=1,
                 measurements=names_types)
    policy = Collect([dl], logger=logging.getLogger("test.daq"))   # (not pyxcp's application: no sys.argv parsing)
    policy.pid_off = False      # pyxcp 0.29 sets it only when it builds its application itself
    return policy


def xcp_frames(trace: Path) -> list[tuple[float, bytes]]:
    return [(m.timestamp, bytes(m.data)) for m in read_frames(trace) if m.arbitration_id == RES_ID]


def test_pyxcp_reads_runs_daq_at_1khz_and_retunes_the_hgo_during_a_run(tmp_path):
    """One process: connect, read a variable at its A2L address, a DAQ list on the 1 ms event for
    1 s of the target's time with no lost ODT, then theta = 5000 downloaded: the HGO (open loop
    beside the encoder) leaves the speed it tracked, in the trace's telemetry."""
    pytest.importorskip("pyxcp")
    pytest.importorskip("pya2l")
    from pya2l import model
    exp = xcp_experiment("hgo_fig3_4", duration=1.6, hold=True)
    plan = RunPlan.of(exp)
    s = a2l_session(a2l_for(plan), tmp_path)
    addr = {m.name: m.ecu_address.address for m in s.query(model.Measurement).all()}
    addr.update({c.name: c.address for c in s.query(model.Characteristic).all()})
    rows: list = []
    seen: dict = {}
    names = [("task.k", addr["task.k"], 0, "U32"), ("hgo.w_m_hat", addr["hgo.w_m_hat"], 0, "F32"),
             ("meas.w_m", addr["meas.w_m"], 0, "F32")]
    policy = daq_policy(names, 1, rows)

    def client(bus):
        with pyxcp_master(bus, policy) as x:
            x.connect()
            seen["theta"] = struct.unpack("<f", x.shortUpload(4, addr["hgo.theta"])[:4])[0]
            seen["events"] = [e["name"] for e in x.getDaqInfo()["channels"]]
            policy.setup()
            policy.start()
            while not rows or rows[-1][0] - rows[0][0] < 999e6:      # the slave's timestamps (ns)
                time.sleep(0.002)
            policy.stop()
            x.setMta(addr["hgo.theta"])
            x.download(struct.pack("<f", 5000.0))
            seen["theta_after"] = struct.unpack("<f", x.shortUpload(4, addr["hgo.theta"])[:4])[0]   # (the MTA moved on)
            x.disconnect()

    res = run_experiment(exp, tmp_path / "run", xcp_client=client)
    assert seen["theta"] == 20.0 and seen["theta_after"] == 5000.0 and seen["events"] == ["task", "1ms", "10ms"]
    ks = [r[1][0] for r in rows]
    assert len(rows) >= 1000 and ks[0] == 0                      # the hold: DAQ from the first sample
    assert set(np.diff(ks)) == {4} and set(np.diff([r[0] for r in rows])) == {1_000_000}   # no ODT lost
    x = res.metrics["xcp"]
    assert x["hold"]["result"] == "daq started" and x["errors"] == 0 and x["session_end"] == "client ended"
    (w,) = x["writes_log"]
    assert (w["name"], w["old"], w["new"]) == ("hgo.theta", 20.0, 5000.0) and w["sample"] > ks[-1]
    sig = read_signals(res.signals_path)
    t, err = sig["t"], np.abs(sig["Tel_SpeedEst"] - sig["Tru_Speed"])
    before = (t > 0.8) & (t < w["t"])
    after = t > w["t"] + 0.01
    # theta T_s = 1.25: the Euler step's gain 3 theta T_s = 3.75 is outside the discrete observer's
    # stability region (< 2): it diverges, to the telemetry's full scale, and swings about
    assert err[before].max() < 1.0 and np.median(err[after]) > 100.0
    dtos = [d for _, d in xcp_frames(res.trace) if d[0] == 0]
    assert len(dtos) == x["dtos"] == len(rows)
    assert [U32(d, 5) for d in dtos] == ks        # the trace holds the DTOs pyxcp decoded
    assert x["a2l"] == "hgo_fig3_4.a2l" and (tmp_path / "run" / x["a2l"]).read_text() == a2l_for(plan)


def U32(d: bytes, at: int) -> int:
    return struct.unpack_from("<I", d, at)[0]


def test_daq_in_lockstep_is_deterministic(tmp_path):
    """Held until the master starts DAQ, two runs give the same DTOs, byte for byte and in time
    (without the measured task time in the telemetry, the run's one nondeterministic content:
    its stuff bits move the frames behind it on the wire)."""
    pytest.importorskip("pyxcp")
    exp = xcp_experiment("hgo_fig3_4", duration=0.5, target={"report_timing": False}, hold=True)
    names = ("task.k", "hgo.w_m_hat", "hgo.psi_alpha", "meas.i_alpha", "foc.i_q", "pwm.d_a")
    from firmware_model.xcp.target_map import target_memory
    from hil.running import nodes
    mem = target_memory(nodes.application(RunPlan.of(exp)))
    spec = [(n, mem[n].address, 0, "U32" if n == "task.k" else "F32") for n in names]
    got = []
    for j in range(2):
        rows: list = []
        policy = daq_policy(spec, 1, rows)

        def client(bus, rows=rows, policy=policy):
            with pyxcp_master(bus, policy) as x:
                x.connect()
                policy.setup()
                policy.start()
                while not rows or rows[-1][0] < 499e6:
                    time.sleep(0.002)
        res = run_experiment(exp, tmp_path / f"run{j}", xcp_client=client)
        got.append([(t, d) for t, d in xcp_frames(res.trace) if d[0] <= 0xFB])
        assert len(got[-1]) == 500
    assert got[0] == got[1]


def test_xcp_frames_on_the_bus_never_disturb_the_control_task(tmp_path):
    """Hundreds of random XCP frames (any command but the writes) on the running rig: the duties
    it sends are those of the same run without them, frame for frame."""
    exp = xcp_experiment("hgo_fig3_4", duration=0.4)
    rnd = random.Random(7)
    writes = {0xF0, 0xEF, 0xEE, 0xED, 0xEC}
    frames = []
    while len(frames) < 400:
        d = bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 9)))
        if d[0] not in writes:
            frames.append(d)
    frames.insert(0, b"\xff\x00")       # CONNECT: the rest reach a connected slave

    def client(bus):
        import can
        for d in frames:
            bus.send(can.Message(arbitration_id=CMD_ID, data=d, is_fd=True, is_extended_id=False))
            time.sleep(0.0005)
    res = run_experiment(exp, tmp_path / "fuzzed", xcp_client=client)
    ref = run_experiment(exp, tmp_path / "ref")
    pwm = [[(m.timestamp, bytes(m.data)) for m in read_frames(r.trace) if m.arbitration_id == 0x90] for r in (res, ref)]
    assert pwm[0] == pwm[1] and len(pwm[0]) == res.metrics["samples"]
    x = res.metrics["xcp"]
    assert x["commands"] + x["ignored"] >= 300 and x["errors"] > 0 and x["writes"] == 0


def _rig(exp_path: Path, out: Path, bus: str, clock: str, duration: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hil", "rig", str(exp_path), "--bus", bus, "--clock", clock,
                             "--out", str(out), "--duration", str(duration), "--no-figures", "--no-report"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def run_example_session(exp_text: str, tmp_path: Path, bus: str, clock: str, env: dict,
                        duration: float, split: bool = False, seconds: float = 1.0,
                        stop: bool = False) -> tuple[dict, dict]:
    """``hil rig`` on ``bus`` (``split``: ``hil target`` and ``hil bench``) and the example session
    against it, as a user runs them; (the session's summary, the run's metrics.json). The master
    waits 20 s for an answer (``HIL_XCP_TIMEOUT``; pyxcp's 2 s were overrun once on 3.13 in CI, with
    the other suite beside it: GET_DAQ_PROCESSOR_INFO unanswered in time, "DAQ info from slave is
    incomplete"; on CAN, a late answer puts the master one answer behind). ``stop``: the
    rig is stopped with Ctrl-C once the session is done (on the wall clock: a run long enough for
    a session on a loaded machine, not waited for to its end)."""
    pytest.importorskip("pyxcp")
    pytest.importorskip("pya2l")
    exp_path = tmp_path / "hgo_xcp.toml"
    exp_path.write_text(exp_text)
    # The session waits up to 240 s for its first CONNECT (the example's default is 60 s): a fresh
    # clone's first rig compiles numba's kernels in each node process, with CI's other suite
    # beside it, and on 3.13 in CI no slave answered within 60 s (the rig had not started).
    a2l = tmp_path / "target.a2l"
    subprocess.run([sys.executable, "-m", "hil", "a2l", str(exp_path), "-o", str(a2l)], check=True)
    if split:       # hil target and hil bench, two commands
        hil = [sys.executable, "-m", "hil"]
        common = ["--bus", bus, "--clock", clock, "--duration", str(duration)]
        tgt = subprocess.Popen([*hil, "target", str(exp_path), *common, "--out", str(tmp_path / "tgt")],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        rig = subprocess.Popen([*hil, "bench", str(exp_path), *common, "--out", str(tmp_path / "run"),
                                "--no-figures", "--no-report"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True)
    else:
        tgt = None
        rig = _rig(exp_path, tmp_path / "run", bus, clock, duration)
    try:
        ses = subprocess.run([sys.executable, str(EXAMPLE / "hgo_theta_session.py"), "--a2l", str(a2l),
                              "--theta", "5000", "--seconds", str(seconds), "-c", str(EXAMPLE / "pyxcp_conf.py"),
                              "-l", "ERROR", "--connect-timeout", "240"],
                             capture_output=True, text=True, timeout=300,
                             env={**os.environ, "HIL_XCP_TIMEOUT": "20", **env})
        if stop:
            rig.send_signal(signal.SIGINT)
        out, _ = rig.communicate(timeout=300)
        if tgt is not None:
            t_out, _ = tgt.communicate(timeout=300)
            assert tgt.returncode == 0, t_out
    finally:
        rig.kill()
        if tgt is not None:
            tgt.kill()
    assert ses.returncode == 0, ses.stdout + ses.stderr
    assert rig.returncode == (130 if stop else 0), out
    # the summary is the session's one line of JSON; pyxcp's and pya2ldb's logs (rich, on stdout)
    # may come after it (seen once in CI: a log line ending "(-1)" after the summary)
    lines = [ln for ln in ses.stdout.splitlines() if ln.startswith("{")]
    assert lines, ses.stdout[-3000:]
    summary = json.loads(lines[-1])
    return summary, json.loads((tmp_path / "run" / "metrics.json").read_text())


def _preset_with_xcp(**xcp) -> str:
    text = (ROOT / "experiments" / "hgo_fig3_4.toml").read_text()
    return text + "\n[xcp]\nenabled = true\n" + "".join(f"{k} = {str(v).lower()}\n" for k, v in xcp.items())


@pytest.mark.slow
def test_hil_rig_lockstep_on_hil_uds_with_the_example_session_and_config(tmp_path):
    channel = f"xcp{uuid.uuid4().hex[:8]}"
    s, m = run_example_session(_preset_with_xcp(hold=True), tmp_path, f"hil_uds:{channel}", "lockstep",
                               {"HIL_XCP_INTERFACE": "hil_uds", "HIL_XCP_CHANNEL": channel}, 1.3)
    assert s["epk"]["a2l"] == s["epk"]["target"] and s["theta"] == 20.0 and s["theta_written"] == 5000.0
    d = s["daq"]
    assert d["samples"] >= 1000 and d["k_first"] == 0 and d["k_steps"] == [4] and d["ts_steps_ns"] == [1_000_000]
    x = m["xcp"]
    assert x["hold"]["result"] == "daq started" and x["writes_log"][0]["name"] == "hgo.theta"
    assert m["ended"] == "completed" and x["a2l"] == "hgo_fig3_4.a2l"


@pytest.mark.slow
def test_hil_target_serves_xcp_beside_hil_bench(tmp_path):
    """The virtual target started on its own (``hil target``, the plug-in issue's command) serves
    XCP as in ``hil rig``: its record is in its own results (node-target.json)."""
    channel = f"xcp{uuid.uuid4().hex[:8]}"
    s, _ = run_example_session(_preset_with_xcp(hold=True), tmp_path, f"hil_uds:{channel}", "lockstep",
                               {"HIL_XCP_INTERFACE": "hil_uds", "HIL_XCP_CHANNEL": channel}, 1.3, split=True)
    d = s["daq"]
    assert d["samples"] >= 1000 and d["k_first"] == 0 and d["k_steps"] == [4] and s["theta_written"] == 5000.0
    x = json.loads((tmp_path / "tgt" / "node-target.json").read_text())["xcp"]
    assert x["hold"]["result"] == "daq started" and x["writes_log"][0]["new"] == 5000.0 and x["dtos"] == d["samples"]


@pytest.mark.slow
def test_hil_rig_wall_clock_on_hil_uds_with_the_example_session(tmp_path):
    channel = f"xcp{uuid.uuid4().hex[:8]}"
    text = _preset_with_xcp().replace("duration = 4.0", "duration = 60.0")
    s, m = run_example_session(text, tmp_path, f"hil_uds:{channel}", "wall",
                               {"HIL_XCP_INTERFACE": "hil_uds", "HIL_XCP_CHANNEL": channel}, 60.0, stop=True)
    assert m["ended"] == "interrupted"
    d = s["daq"]
    # on the wall clock the target's samples are the bench's: DAQ still loses none of them
    assert d["samples"] >= 1000 and d["k_steps"] == [4] and d["ts_steps_ns"] == [1_000_000]
    assert m["xcp"]["writes_log"][0]["new"] == 5000.0
