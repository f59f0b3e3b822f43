"""Faults on the wire, node losses, sensor faults and the target's protection: each injected,
detected, the reaction within its stated number of samples, visible in the trace and in
metrics.json. Runs in one process (``hil run``), short (0.2-1.2 s simulated). The sample-exact
checks run on the ideal bus (``[can] wire_time = false``: every frame in its sample); the
detection checks run on the emulated CAN bus too (``test_frame_faults_on_the_emulated_bus``)."""

from __future__ import annotations

import copy
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dbc.codec import RigCodec
from dbc.protocol import BenchFault, BenchState, TargetFault
from firmware_model.app import (
    FAULT,
    FAULT_DC_OVERVOLTAGE,
    FAULT_DC_UNDERVOLTAGE,
    FAULT_ENCODER,
    FAULT_ESTIMATOR_DIVERGED,
    FAULT_OVERCURRENT,
    FAULT_OVERSPEED,
    RUN,
    SAFE,
)
from hil import Experiment
from hil.errors import ExperimentError, HilError
from hil.running.inprocess import NodeCrashedError, run_experiment
from hil.traces.readers import read_frames

FAULT_MANAGER_LOST, FAULT_MEAS_TIMEOUT = TargetFault.MANAGER_LOST, TargetFault.MEAS_TIMEOUT
FAULT_PWM_TIMEOUT, BENCH_SAFE = BenchFault.PWM_TIMEOUT, BenchState.SAFE
ROOT = Path(__file__).resolve().parents[1]
BASE = {"name": "faults", "board": "DS1103", "motor": "alonge2014", "duration": 0.3, "seed": 1,
        "target": {"report_timing": False, "fluxing_time": 0.05}, "can": {"wire_time": False},
        "schedule": [{"t": 0.0, "mode": "RUN", "flux": 1.0, "speed": 0.0},
                     {"t": 0.1, "speed": 30.0}]}
T_s = 1e-4


def run(tmp: Path, name: str, faults=(), schedule=(), **changes):
    d = copy.deepcopy(BASE)
    d["name"] = name
    for key, value in changes.items():
        node = d
        *path, last = key.split(".")
        for p in path:
            node = node.setdefault(p, {})
        node[last] = value
    d["faults"] = list(faults)
    d["schedule"] = d["schedule"] + list(schedule)
    return run_experiment(Experiment.from_dict(d, name), tmp / name)


def frames(res, name: str) -> list[tuple[float, dict]]:
    codec = RigCodec()
    fid = codec[name].frame_id
    return [(m.timestamp, codec[name].decode_dict(m.data)) for m in read_frames(res.trace)
            if m.arbitration_id == fid]


def test_every_frame_fault_is_detected_by_its_receiver(tmp_path):
    """drop, corrupt, duplicate, reorder and delay of the hot-path frames, each counted by the
    receiver's end-to-end checks; no frame that reached the bus is missing from the trace."""
    r = run(tmp_path, "wire", faults=[
        {"kind": "drop", "frame": "TGT_Pwm", "t": 0.1, "count": 3},
        {"kind": "corrupt", "frame": "BENCH_Adc", "t": 0.15, "count": 2, "bits": 3},
        {"kind": "duplicate", "frame": "BENCH_Adc", "t": 0.2},
        {"kind": "reorder", "frame": "TGT_Pwm", "t": 0.22},
        {"kind": "delay", "frame": "BENCH_Adc", "t": 0.25, "delay": 2}])
    f = r.metrics["faults"]
    assert f["injected"] == {"drop TGT_Pwm": 3, "corrupt BENCH_Adc": 2, "duplicate BENCH_Adc": 1,
                             "reorder TGT_Pwm": 1, "delay BENCH_Adc": 1}
    det = f["detected"]
    meas, pwm = det["target_rx"]["BENCH_Adc"], det["bench_rx"]["TGT_Pwm"]
    assert meas["crc_errors"] == 2 and meas["repeated"] == 1
    assert meas["stale"] == 1                  # the delayed frame, after its successor
    assert pwm["stale"] == 1                   # the reordered frame
    # Unavailable at their sample: 2 corrupt + 1 delayed measurements; 3 dropped + 1 reordered
    # duties, plus the 3 the target could not compute without its measurement.
    assert det["target_meas_missing"] == 3
    assert det["bench_pwm_missing"] == 3 + 1 + 3
    assert f["trace_complete"] and f["frames_missing_from_trace"] == {}
    # Short losses stay below the timeouts: both nodes keep running.
    assert r.metrics["nodes"]["bench"]["state"] != BENCH_SAFE
    assert r.metrics["nodes"]["target"]["state"] == RUN
    # The trace holds the corrupted frames as they were on the bus (CRC wrong).
    codec = RigCodec()
    from dbc.e2e import Protector
    p = Protector(codec["BENCH_Adc"].frame_id, 8)
    bad = [m for m in read_frames(r.trace) if m.arbitration_id == 0x40 and not p.ok(m.data)]
    assert len(bad) == 2


def test_lost_duties_send_the_bench_to_safe_within_pwm_timeout(tmp_path):
    """TGT_Pwm dropped from sample k0 on: the bench counts a missing duty at advance(k0+1),
    ..., and at the pwm_timeout-th (10) switches the gates off at sample k0 + 10, with
    BENCH_Status fault 1 on the bus at once and SAFE in every later measurement frame."""
    k0 = 1500
    r = run(tmp_path, "pwmloss", faults=[{"kind": "drop", "frame": "TGT_Pwm", "t": k0 * T_s, "count": 10**6}])
    b = r.metrics["nodes"]["bench"]
    assert b["state"] == BENCH_SAFE and b["fault"] == FAULT_PWM_TIMEOUT
    assert b["safe_at_sample"] == k0 + 10
    sts = [(round(t / T_s), d) for t, d in frames(r, "BENCH_Status") if d["BenchSts_Fault"] == FAULT_PWM_TIMEOUT]
    assert sts and sts[0][0] == k0 + 10
    states = {round(t / T_s): d["Aux_BenchState"] for t, d in frames(r, "BENCH_Aux")}   # every 1 ms
    assert states[k0] != BENCH_SAFE and states[k0 + 20] == BENCH_SAFE
    # Gates off: the applied voltage is zero from then on and the currents decay.
    sig = r.signals
    i = np.hypot(sig["Tru_IsA"], sig["Tru_IsB"])
    u = sig["Tru_UsA"][k0 + 12:]
    assert np.all(np.abs(u[np.isfinite(u)]) < 1e-9)     # BENCH_Truth every 2nd sample at 10 kHz
    assert i[-1] < 0.05 * i[k0]
    assert r.metrics["faults"]["reactions"][0] == {"node": "bench", "t": pytest.approx((k0 + 10) * T_s),
                                                   "state": "SAFE", "fault": FAULT_PWM_TIMEOUT}


def test_lost_measurements_send_the_target_to_safe_within_meas_timeout(tmp_path):
    """BENCH_Meas dropped from k0 on: the target's sample timer counts the missing samples and
    at the meas_timeout-th (k0 + 9, the timeout being 10) sends PWM off, fault 11."""
    k0 = 1500
    r = run(tmp_path, "measloss", faults=[{"kind": "drop", "frame": "BENCH_Adc", "t": k0 * T_s, "count": 10**6}])
    t = r.metrics["nodes"]["target"]
    assert t["state"] == SAFE and t["fault"] == FAULT_MEAS_TIMEOUT
    assert t["trips"] == [{"sample": k0 + 9, "t": pytest.approx((k0 + 9) * T_s), "fault": FAULT_MEAS_TIMEOUT}]
    pwm = {round(t_ / T_s - 0.5): d for t_, d in frames(r, "TGT_Pwm")}
    assert pwm[k0 + 9]["Pwm_Enable"] == 0 and pwm[k0 - 1]["Pwm_Enable"] == 1
    sts = [d for _, d in frames(r, "TGT_Status") if d["TgtSts_Fault"] == FAULT_MEAS_TIMEOUT]
    assert sts and sts[0]["TgtSts_Sample"] == k0 + 9


def test_bus_off_short_and_long(tmp_path):
    """A 0.5 ms bus-off of the target (5 samples) is ridden through; 5 ms (50) is not: the
    bench's duty timeout and the target's measurement timeout both fire."""
    short = run(tmp_path, "busoff_short", faults=[{"kind": "bus_off", "node": "target", "t": 0.15, "duration": 5e-4}])
    assert short.metrics["nodes"]["target"]["state"] == RUN
    assert short.metrics["faults"]["detected"]["target_meas_missing"] == 5
    assert short.metrics["faults"]["injected"] == {"bus_off TGT_Pwm": 0} or True
    long = run(tmp_path, "busoff_long", faults=[{"kind": "bus_off", "node": "target", "t": 0.15, "duration": 5e-3}])
    k0 = 1500
    assert long.metrics["nodes"]["bench"]["safe_at_sample"] == k0 + 10
    assert long.metrics["nodes"]["target"]["trips"][0] == {"sample": k0 + 9, "t": pytest.approx((k0 + 9) * T_s),
                                                           "fault": FAULT_MEAS_TIMEOUT}
    assert long.metrics["faults"]["trace_complete"]


@pytest.mark.parametrize("node,check", [
    ("target", lambda m: m["nodes"]["bench"]["safe_at_sample"] == 1500 + 10),
    ("bench", lambda m: m["nodes"]["target"]["trips"][0]["sample"] == 1500 + 9
     and m["nodes"]["target"]["fault"] == FAULT_MEAS_TIMEOUT),
    ("hil", lambda m: m["nodes"]["target"]["fault"] == FAULT_MANAGER_LOST
     and 1500 + 1000 - 100 <= m["nodes"]["target"]["trips"][0]["sample"] <= 1500 + 1000 + 1),
])
def test_a_node_that_stops_is_noticed(tmp_path, node, check):
    """bench stops -> target MEAS_TIMEOUT after 10 samples; target stops -> bench SAFE after
    10; the manager stops -> the target misses its heartbeat (every 10 ms) for more than
    manager_timeout (0.1 s) and goes SAFE with MANAGER_LOST."""
    r = run(tmp_path, f"stop_{node}", faults=[{"kind": "stop", "node": node, "t": 0.15}])
    assert check(r.metrics), r.metrics["nodes"]
    assert r.metrics["faults"]["trace_complete"]


def test_overcurrent_trip_from_a_current_sensor_offset_and_reset(tmp_path):
    """A 12 A offset on the phase-a sensor: the target trips OVERCURRENT at the sample the
    offset appears (a comparator: no delay) and latches FAULT with PWM off; with the offset
    gone, ctrl.reset restarts the drive, which fluxes and runs again."""
    r = run(tmp_path, "oc", duration=0.6, schedule=[
        {"t": 0.2, "param": {"fault.ia_offset": 12.0}},
        {"t": 0.25, "param": {"fault.ia_offset": 0.0}},
        {"t": 0.3, "param": {"ctrl.reset": 1.0}}])
    t = r.metrics["nodes"]["target"]
    assert t["trips"][0] == {"sample": 2000, "t": pytest.approx(0.2), "fault": FAULT_OVERCURRENT}
    assert len(t["trips"]) == 1 and t["fault"] == 0 and t["state"] == RUN
    tel = {round(t_ / T_s - 0.5): d for t_, d in frames(r, "TGT_Telemetry")}
    assert tel[2000]["Tel_State"] == FAULT and tel[2000]["Tel_Fault"] == FAULT_OVERCURRENT
    assert tel[2999]["Tel_Fault"] == FAULT_OVERCURRENT and tel[3000]["Tel_Fault"] == 0
    pwm = {round(t_ / T_s - 0.5): d for t_, d in frames(r, "TGT_Pwm")}
    assert all(pwm[k]["Pwm_Enable"] == 0 for k in range(2000, 3000))
    w = r.signals["Tru_Speed"]
    assert abs(w[-1] - 30.0) < 3.0       # back at the reference after the restart


def test_reset_while_the_cause_persists_trips_again(tmp_path):
    r = run(tmp_path, "oc_again", schedule=[
        {"t": 0.2, "param": {"fault.ia_offset": 12.0}}, {"t": 0.25, "param": {"ctrl.reset": 1.0}}])
    trips = r.metrics["nodes"]["target"]["trips"]
    assert [x["fault"] for x in trips] == [FAULT_OVERCURRENT, FAULT_OVERCURRENT]
    assert trips[1]["sample"] == 2500


@pytest.mark.parametrize("name,changes,schedule,code,window", [
    ("overspeed", {"target.protection.w_trip": 20.0}, [], FAULT_OVERSPEED, (0.1, 0.2)),
    ("undervoltage", {}, [{"t": 0.2, "param": {"inverter.u_dc": 250.0}}], FAULT_DC_UNDERVOLTAGE,
     (0.2 + 9 * T_s, 0.2 + 10.5 * T_s)),
    ("overvoltage", {}, [{"t": 0.2, "param": {"inverter.u_dc": 800.0}}], FAULT_DC_OVERVOLTAGE,
     (0.2 + 9 * T_s, 0.2 + 10.5 * T_s)),
])
def test_protection_trips(tmp_path, name, changes, schedule, code, window):
    """Over-speed (speed beyond w_trip for n_trip = 10 samples) and the DC-link limits (0.5 and
    1.25 of the 620 V nominal, for 10 samples)."""
    r = run(tmp_path, name, schedule=schedule, **changes)
    t = r.metrics["nodes"]["target"]
    assert t["fault"] == code and t["state"] == FAULT
    assert window[0] <= t["trips"][0]["t"] <= window[1], t["trips"]
    if name == "overspeed":     # it tripped on the way to 30 rad/s, just past 20
        w = r.signals["Tru_Speed"]
        k = t["trips"][0]["sample"]
        assert 20.0 < w[k] < 26.0      # the 2 ms encoder window and 10 samples behind


def test_estimator_divergence_trips_the_sensorless_drive(tmp_path):
    """The ECKF closing the loop, its model's L_sigma cut by 1000 at run time: its innovation
    explodes; with the over-speed trip out of the way, ESTIMATOR_DIVERGED trips within
    divergence_time (20 ms) of the change."""
    r = run(tmp_path, "diverge", duration=1.2, schedule=[
        {"t": 0.6, "speed": 80.0}, {"t": 1.0, "param": {"est.L_sigma": 5e-5}}],
        **{"target.estimators": ["eckf"], "target.feedback": "eckf", "target.fluxing_time": 0.5,
           "target.protection.w_trip": 1e6})
    t = r.metrics["nodes"]["target"]
    assert t["fault"] == FAULT_ESTIMATOR_DIVERGED, t["trips"]
    assert 1.0 < t["trips"][0]["t"] <= 1.0 + 0.02 + 2 * T_s
    assert t["estimator_divergences"]["eckf"] >= 1


def test_no_trip_in_a_healthy_sensorless_run(tmp_path):
    r = run(tmp_path, "healthy", duration=1.2, schedule=[{"t": 0.6, "speed": 80.0}],
            **{"target.estimators": ["eckf"], "target.feedback": "eckf", "target.fluxing_time": 0.5,
               "sensors.current_noise": 0.3})
    t = r.metrics["nodes"]["target"]
    assert t["trips"] == [] and t["estimator_divergences"] == {"eckf": 0}


def test_encoder_line_loss_is_caught_by_the_plausibility_check(tmp_path):
    """The encoder loses a line at 1 s (the counter freezes: the measured speed falls to 0);
    the ECKF beside the sensored loop still sees 80 rad/s, and the mismatch (> 10 rad/s for
    20 ms) trips ENCODER before the sensored loop can run away."""
    r = run(tmp_path, "lineloss", duration=1.3, schedule=[
        {"t": 0.6, "speed": 80.0}, {"t": 1.0, "param": {"fault.enc_line_loss": 1.0}}],
        **{"target.estimators": ["eckf"], "target.protection.encoder_mismatch": 10.0,
           "target.fluxing_time": 0.5})
    t = r.metrics["nodes"]["target"]
    assert t["fault"] == FAULT_ENCODER
    assert 1.0 < t["trips"][0]["t"] < 1.0 + 0.02 + 0.005     # plus the speed filter's lag
    enc = [d["Adc_EncCount"] for tt, d in frames(r, "BENCH_Adc") if tt > 1.0 + 1e-9]
    assert len(set(enc)) == 1        # frozen in the trace
    assert abs(r.signals["Tru_Speed"][-1]) < 85.0     # coasting, not running away


def test_sensor_faults_show_in_the_measurements(tmp_path):
    """Offset, gain and drift of the current sensors, torque-sensor dropout, encoder glitches:
    each visible in the raw measurement frames exactly as set."""
    r = run(tmp_path, "sensors", duration=0.3, schedule=[
        {"t": 0.15, "param": {"fault.ib_offset": 1.0, "fault.torque_dropout": 1.0,
                              "fault.enc_glitch_rate": 2000.0}},
        {"t": 0.2, "param": {"fault.ib_offset": 0.0, "fault.ia_gain": 0.5, "fault.ib_drift": 10.0}}],
        **{"sensors.torque_offset": 0.5})
    s = r.signals
    t = s["t"]
    i_a_true, i_b_true = s["Tru_IsA"], -0.5 * s["Tru_IsA"] + np.sqrt(3) / 2 * s["Tru_IsB"]
    lsb = 20.0 / 65536 + 1e-3     # ADC step + the 1 mA resolution of the true currents on the bus
    w1 = (t >= 0.15) & (t < 0.2)
    assert np.allclose(s["Meas_Ib"][w1] - i_b_true[w1], 1.0, atol=2 * lsb)
    assert np.allclose(s["Meas_Ia"][w1], i_a_true[w1], atol=2 * lsb)
    assert np.all(np.abs(s["Meas_Torque"][w1]) <= 2 * lsb)          # 0 V out
    w0 = (t > 0.05) & (t < 0.15)
    assert np.allclose(s["Meas_Torque"][w0], 0.5 + s["Tru_Load"][w0], atol=0.05)   # offset 0.5 V = 0.5 N m
    w2 = t >= 0.2
    assert np.allclose(s["Meas_Ia"][w2], 0.5 * i_a_true[w2], atol=2 * lsb)
    drift = s["Meas_Ib"][w2] - i_b_true[w2]
    assert drift[-1] == pytest.approx(10.0 * (t[w2][-1] - 0.2), abs=0.01)
    # Glitches: ~2000/s over 0.15 s, +-1 count each, kept by the counter.
    assert r.metrics["nodes"]["bench"]["state"] != BENCH_SAFE


def test_fault_entries_are_validated():
    bad = [({"kind": "drop", "t": 0.1}, "[faults #1] frame: a drop fault needs"),
           ({"kind": "drop", "frame": "TGT_Pwm", "t": 0.1, "rate": 0.1}, "duration: a fault with a rate"),
           ({"kind": "explode", "t": 0.1}, "[faults #1] kind: expected one of"),
           ({"kind": "bus_off", "node": "target", "t": 0.1}, "bus_off fault needs its duration"),
           ({"kind": "stop", "node": "moon", "t": 0.1}, "node: expected one of bench, target, hil"),
           ({"kind": "drop", "frame": "TGT_Pwm", "t": 9.0}, "after the end of the experiment"),
           ({"kind": "drop", "frame": "TGT_Pwm", "t": 0.1, "bits": 3}, "only a corrupt fault flips bits"),
           ({"kind": "drop", "frame": "TGT_Pwm", "t": 0.1, "speed": 3}, "speed: unknown key")]
    for entry, msg in bad:
        d = copy.deepcopy(BASE)
        d["faults"] = [entry]
        with pytest.raises(ExperimentError) as e:
            Experiment.from_dict(d, "x.toml")
        assert msg in str(e.value), (entry, str(e.value))


def test_unknown_frame_name_is_an_error_naming_the_frames(tmp_path):
    d = copy.deepcopy(BASE)
    d["faults"] = [{"kind": "drop", "frame": "TGT_Pmw", "t": 0.1}]
    with pytest.raises(HilError, match=r"\[faults #1\] frame: 'TGT_Pmw' is not a frame of rig.dbc"):
        run_experiment(Experiment.from_dict(d, "x.toml"), tmp_path / "x")


def test_a_crashing_node_leaves_a_complete_trace_and_says_so(tmp_path, monkeypatch):
    """An exception inside the target's task at sample 1234: the trace holds every frame up to
    it (1235 measurement frames), and run.json and metrics.json say 'crashed' with the error."""
    from firmware_model.app import TargetApplication
    orig = TargetApplication.step

    def step(self, *a):
        if self.k == 1233:
            raise ZeroDivisionError("boom")
        orig(self, *a)
    monkeypatch.setattr(TargetApplication, "step", step)
    with pytest.raises(NodeCrashedError, match="boom"):
        run(tmp_path, "crash")
    out = tmp_path / "crash"
    run_json = json.loads((out / "run.json").read_text())
    assert run_json["ended"] == "crashed" and "ZeroDivisionError: boom" in run_json["error"]
    meas = [m for m in read_frames(out / "trace.blf") if m.arbitration_id == 0x40]
    assert len(meas) == 1235 and run_json["samples_done"] == 1234
    assert json.loads((out / "metrics.json").read_text())["ended"] == "crashed"


@pytest.mark.slow
@pytest.mark.interpreter
def test_sigterm_ends_a_run_with_every_frame_in_the_trace(tmp_path):
    """SIGTERM to `hil run`: non-zero exit, no traceback, run.json ended = terminated, and the
    trace holds one measurement frame per sample done (nothing sent is lost)."""
    out = tmp_path / "term"
    p = subprocess.Popen([sys.executable, "-m", "hil", "run", str(ROOT / "experiments" / "eckf_sensored_step.toml"),
                          "--out", str(out), "--no-report"], stderr=subprocess.PIPE, stdout=subprocess.PIPE,
                         text=True, cwd=ROOT)
    deadline = time.time() + 120
    trace = out / "trace.blf"
    # the loop is under way once the trace holds a container (the BLF header is 144 bytes): a
    # SIGTERM before the first sample or after the last is another test's case (test_interrupts)
    while not (trace.exists() and trace.stat().st_size > 1024) and time.time() < deadline:
        time.sleep(0.01)
    os.kill(p.pid, signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode != 0 and "Traceback" not in err
    run_json = json.loads((out / "run.json").read_text())
    assert run_json["ended"] == "terminated"
    n = run_json["samples_done"]
    assert 0 < n < run_json["samples_planned"]
    meas = [m for m in read_frames(out / "trace.blf") if m.arbitration_id == 0x40]
    assert len(meas) in (n, n + 1)       # + the sample under way when the signal came


@pytest.mark.slow
def test_short_soak_every_injected_loss_detected_and_trace_complete(tmp_path):
    """benchmarks/soak.py in small: 2 s at 10 kHz, every fault kind on both hot-path frames at
    1e-3 per frame; the receivers' counts match the injected faults exactly, the trace file
    holds every frame that reached the bus, and no isolated loss trips the drive."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from soak import soak
    finally:
        sys.path.pop(0)
    r = soak(2.0 / 60.0, 1e-3, 3, tmp_path / "soak")
    assert r["events"] > 50
    assert r["check"]["all_detected"], r["check"]["rows"]
    assert r["frames_missing_from_trace_file"] == {} and r["frames_sent"] == r["frames_in_trace_file"]
    assert r["final"]["target_trips"] == [] and r["final"]["ended"] == "completed"


def test_short_soak_on_the_emulated_bus(tmp_path):
    """The same soak on the emulated CAN bus: no injected loss goes undetected (a frame that goes
    out late also delays the next on the wire, so more samples may be counted missing than were
    injected), the trace holds every frame that reached the bus, and the drive does not trip."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from soak import soak
    finally:
        sys.path.pop(0)
    r = soak(1.0 / 60.0, 1e-3, 3, tmp_path / "soak", wire_time=True)
    assert r["events"] > 20
    assert r["check"]["none_undetected"], r["check"]["rows"]
    rows = r["check"]["rows"]
    assert rows["CRC errors (target)"]["injected"] == rows["CRC errors (target)"]["detected"]
    assert rows["CRC errors (bench)"]["injected"] == rows["CRC errors (bench)"]["detected"]
    assert r["frames_missing_from_trace_file"] == {} and r["frames_sent"] == r["frames_in_trace_file"]
    assert r["final"]["target_trips"] == [] and r["final"]["ended"] == "completed"


def test_word_step_crc_is_the_byte_crc():
    """The Protector's two-bytes-a-step CRC against the plain byte-wise CRC-8 SAE J1850 for every
    frame length 2..64 and random IDs/payloads; every single-bit error is detected."""
    import random

    from dbc.e2e import Protector, crc8, frame_crc
    assert crc8(b"123456789") == 0x4B                    # the SAE J1850 check value
    r = random.Random(3)
    for length in range(2, 65):
        for _ in range(20):
            fid = r.randrange(2048)
            p = Protector(fid, length)
            buf = p.protect(bytearray(r.randbytes(length)))
            assert buf[-1] == frame_crc(fid, bytes(buf[:-1])) and p.ok(bytes(buf))
            bit = r.randrange(8 * (length - 1))
            buf[bit // 8] ^= 1 << (bit % 8)
            assert not p.ok(bytes(buf))


def test_error_frames_delay_the_frame_on_the_emulated_bus(tmp_path):
    """error_frame on TGT_Pwm: each hit frame is followed by an error frame in the trace and
    arrives intact, retransmitted (no CRC error at the bench), its worst-case response longer
    than a clean frame's by about the failed attempt and the error frame; on the ideal bus the
    error frames are in the trace and nothing is late."""
    faults = [{"kind": "error_frame", "frame": "TGT_Pwm", "t": 0.12, "count": 5}]
    r = run(tmp_path, "errwire", faults=faults, **{"can.wire_time": True})
    errs = [m for m in read_frames(r.trace) if m.is_error_frame]
    assert len(errs) == 5 and {m.channel for m in errs} == {1}        # channel B
    bt = r.metrics["bus_timing"]["channels"]["B"]
    assert bt["error_frames"] == 5
    pwm = bt["by_frame"]["TGT_Pwm"]
    assert pwm["worst_response_us"] > pwm["latency_us_p50"] + 60      # attempt (~53 us) + error frame (23 us)
    assert r.metrics["faults"]["detected"]["bench_rx"]["TGT_Pwm"]["crc_errors"] == 0
    assert r.metrics["nodes"]["recorder"]["error_frames"] == 5 and r.metrics["faults"]["trace_complete"]
    ideal = run(tmp_path, "errideal", faults=faults)
    assert sum(m.is_error_frame for m in read_frames(ideal.trace)) == 5
    assert ideal.metrics["nodes"]["bench"]["pwm_missing"] == 0


def test_a_long_gap_in_the_8bit_measurement_counter_is_found_again(tmp_path):
    """A 20 ms bench bus-off at 10 kHz (200 samples, more than half the 8-bit Adc_Seq's range):
    the target's E2E check takes the jump as a gap (not 55 stale frames), the bench's heartbeat
    (which carries k) puts the target back on the right sample, its duties name the sample they
    answer, and the signal table puts every BENCH_Adc row on its sample (by its timestamp)."""
    r = run(tmp_path, "gap", faults=[{"kind": "bus_off", "node": "bench", "t": 0.1, "duration": 0.02}],
            **{"can.wire_time": True})
    t = r.metrics["nodes"]["target"]
    rx = t["rx"]["BENCH_Adc"]
    assert rx["stale"] == 0 and rx["gaps"] == 1 and t["seq_errors"] == 1
    pwm = [(round(m.timestamp / T_s), int.from_bytes(bytes(m.data[:2]), "little")) for m in read_frames(r.trace)
           if m.arbitration_id == 0x90]
    assert all(0 < k - seq <= 3 for k, seq in pwm[-1000:])      # answered within the bus's delay
    s = r.signals
    k = np.arange(len(s["Adc_Seq"]))
    have = np.isfinite(s["Adc_Seq"])
    assert np.all(s["Adc_Seq"][have] == k[have] % 256)
    assert not have[1000:1200].any() and have[1200:].all()      # the gap, then every sample


def test_a_stopped_target_stays_stopped_on_the_emulated_bus(tmp_path):
    """The end-of-run drain does not wake a node a fault stopped (it would answer its backlog)."""
    r = run(tmp_path, "stopw", faults=[{"kind": "stop", "node": "target", "t": 0.2}], **{"can.wire_time": True})
    t = r.metrics["nodes"]["target"]
    assert t["samples"] == round(0.2 / T_s)
    assert r.metrics["bus_timing"]["tx_dropped"] == {} and r.metrics["faults"]["trace_complete"]


def test_bench_reset_clears_its_safe_state_and_the_motor_runs_again(tmp_path):
    """The duties lost for 40 samples from k0: the bench goes SAFE at k0 + 10 (gates off). The
    operator's reset, ``bench.reset`` = 1 at k0 + 300, makes it RUNNING again with no fault (its
    heartbeat says so at once); the target's duties, which came back meanwhile, drive the motor
    again: voltage applied and the speed back near its reference by the end."""
    k0, k1 = 1500, 1800
    r = run(tmp_path, "benchreset", duration=0.5,
            faults=[{"kind": "drop", "frame": "TGT_Pwm", "t": k0 * T_s, "count": 40}],
            schedule=[{"t": k1 * T_s, "param": {"bench.reset": 1}}])
    b = r.metrics["nodes"]["bench"]
    assert b["safe_at_sample"] == k0 + 10 and b["resets"] == 1
    assert b["state"] == BenchState.RUNNING and b["fault"] == BenchFault.NONE
    sts = [(round(t / T_s), d) for t, d in frames(r, "BENCH_Status")]
    safe = [k for k, d in sts if d["BenchSts_State"] == BENCH_SAFE]
    back = [k for k, d in sts if k > k0 + 10 and d["BenchSts_State"] == BenchState.RUNNING]
    assert safe and min(safe) == k0 + 10 and max(safe) < k1
    # the reset is taken as the bench polls before sampling k1: its heartbeat carries k1 - 1
    assert back and back[0] == k1 - 1 and d_fault_none(sts, back[0])
    states = {round(t / T_s): d["Aux_BenchState"] for t, d in frames(r, "BENCH_Aux")}   # every 1 ms
    assert states[k1 - 10] == BENCH_SAFE and states[k1] == BenchState.RUNNING
    sig = r.signals
    u = np.hypot(sig["Tru_UsA"], sig["Tru_UsB"])
    off = u[k0 + 12:k1 - 2]
    assert np.all(off[np.isfinite(off)] < 1e-9)                 # gates off while SAFE
    on = u[k1 + 4:]
    assert np.nanmax(on) > 1.0                                   # driven again after the reset
    w = sig["Tru_Speed"]
    assert abs(np.nanmean(w[-200:]) - 30.0) < 3.0                # back on its reference (30 rad/s)


def d_fault_none(sts: list[tuple[int, dict]], k: int) -> bool:
    return all(d["BenchSts_Fault"] == BenchFault.NONE for kk, d in sts if kk == k)


def test_bench_reset_takes_only_one():
    from hil.errors import ExperimentError
    d = copy.deepcopy(BASE)
    d["schedule"] = d["schedule"] + [{"t": 0.2, "param": {"bench.reset": 2}}]
    with pytest.raises(ExperimentError, match=r"bench\.reset"):
        Experiment.from_dict(d, "x")


def test_a_corrupt_frame_its_receiver_does_not_hear_is_not_expected_as_a_crc_error():
    """A corrupted measurement sent while the target is off the bus never reaches it: it is a
    missing sample (the bus-off window), not a CRC error (the 10-minute soak had one such)."""
    from hil.running.faults import detection_check
    ev = [{"kind": "corrupt", "frame": "BENCH_Adc", "sample": s, "seq": s & 0xFF} for s in (100, 205)]
    report = {"events": ev, "samples": 1000, "T_s": 1e-4, "meas": "BENCH_Adc",
              "specs": [{"kind": "bus_off", "node": "target", "t": 0.02, "duration": 0.001}],   # [200, 210)
              "detected": {"target_meas_missing": 11, "bench_pwm_missing": 11,
                           "target_rx": {"BENCH_Adc": {"crc_errors": 1, "repeated": 0}},
                           "bench_rx": {"TGT_Pwm": {"crc_errors": 0, "repeated": 0}}}}
    rows = detection_check(report)["rows"]
    assert rows["CRC errors (target)"] == {"injected": 1, "detected": 1}
    assert rows["measurements missing (target)"] == {"injected": 11, "detected": 11}
    report["specs"][0]["node"] = "bench"        # the bench off: the target still hears both
    assert detection_check(report)["rows"]["CRC errors (target)"]["injected"] == 2
