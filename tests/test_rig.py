"""The rig end to end: closed loops on both benches, the trace, determinism, interruption."""

from __future__ import annotations

import itertools
import json

import can
import numpy as np
import pytest

from dbc.bitstream import FrameTimer
from dbc.busload import frame_time
from dbc.codec import RigCodec
from firmware_model.modulation import duties_to_voltage
from hil import Experiment, load_experiment
from hil.running.inprocess import run_experiment
from hil.traces.readers import read_frames


@pytest.fixture(scope="module")
def eckf_run(tmp_path_factory):
    return run_experiment(load_experiment("eckf_sensored_step"), tmp_path_factory.mktemp("eckf"))


@pytest.fixture(scope="module")
def hgo_run(tmp_path_factory):
    return run_experiment(load_experiment("hgo_sensored_step"), tmp_path_factory.mktemp("hgo"))


def _window(sig, t0, t1):
    return (sig["t"] >= t0) & (sig["t"] < t1)


@pytest.mark.slow
def test_eckf_bench_sensored_step_settles(eckf_run):
    """100 rad/s step at 1 s, 3 N m brake load at 2 s (DS1103, 10 kHz).

    Tolerances: with a speed loop of w_n = 30 rad/s the step settles in ~0.2 s; the last
    0.4 s before the load step must be within 0.3 rad/s (the encoder speed's quantization
    after the 2 ms window is 0.38 rad/s, filtered), and after the brake torque has built up
    (~0.4 s for 90 %, the brake's lag) the loop must reject the load to within 0.5 rad/s.
    """
    s = eckf_run.signals
    err = s["Ref_Speed"] - s["Tru_Speed"]
    assert np.all(s["Ref_Speed"][_window(s, 1.0, 2.0)] == pytest.approx(100.0))
    assert np.max(np.abs(err[_window(s, 1.6, 2.0)])) < 0.3
    assert np.max(np.abs(err[_window(s, 2.7, 3.0)])) < 0.5
    # The load is really there: the brake transmits ~3 N m and the motor produces it.
    assert np.mean(s["Tru_Load"][_window(s, 2.8, 3.0)]) == pytest.approx(3.0 + 0.04, abs=0.05)
    assert np.mean(s["Tru_Te"][_window(s, 2.8, 3.0)]) == pytest.approx(
        3.04 + 2.3e-3 * 100.0, abs=0.05)                     # brake + drag + viscous F w_m
    # Flux regulated to 1 Wb within 1 % in steady state.
    assert np.max(np.abs(s["Tru_FluxMag"][_window(s, 0.5, 3.0)] - 1.0)) < 0.01
    assert eckf_run.metrics["ended"] == "completed"
    assert eckf_run.metrics["nodes"]["bench"]["pwm_missing"] == 0
    assert eckf_run.metrics["nodes"]["target"]["seq_errors"] == 0


def test_hgo_bench_sensored_steps_settle(hgo_run):
    """30 -> 40 -> 30 rad/s with a 0.5 N m brake load (DS1104, 4 kHz)."""
    s = hgo_run.signals
    err = s["Ref_Speed"] - s["Tru_Speed"]
    for t0, t1, ref in ((1.0, 1.27, 30.0), (1.7, 2.0, 40.0), (2.6, 2.9, 40.0), (3.3, 3.5, 30.0)):
        w = _window(s, t0, t1)
        assert np.all(s["Ref_Speed"][w] == pytest.approx(ref))
        assert np.max(np.abs(err[w])) < 0.5, (t0, t1)


def test_trace_holds_every_frame_and_decodes(eckf_run):
    codec = RigCodec()
    frames = list(read_frames(eckf_run.trace))
    m = eckf_run.metrics
    assert len(frames) == m["nodes"]["recorder"]["frames"] == sum(m["bus"]["frames"].values())
    meas = [f for f in frames if f.arbitration_id == codec["BENCH_Adc"].frame_id]
    pwm = [f for f in frames if f.arbitration_id == codec["TGT_Pwm"].frame_id]
    n = m["samples"]
    assert len(meas) == len(pwm) == n
    assert all(f.is_fd and f.bitrate_switch for f in meas + pwm)
    seq_meas = np.array([codec["BENCH_Adc"].decode(f.data)[0] for f in meas])
    seq_pwm = np.array([codec["TGT_Pwm"].decode(f.data)[0] for f in pwm])
    k = np.arange(n)
    assert np.array_equal(seq_meas, k & 0xFF)
    assert np.array_equal(seq_pwm, k & 0xFFFF)
    # Timestamps are the emulated bus's: BENCH_Adc of sample k ends its own bit time after t_k
    # (channel A, 1/5 Mbit/s), later only after a BENCH_Aux (every 10th sample) or the BENCH_Aux and
    # the heartbeat (every 100th: the next two wait) held the bus.
    timer = FrameTimer(1e6, 5e6)
    own = np.array([timer.seconds(0x40, bytes(f.data), True, True) for f in meas])
    ts = np.array([f.timestamp for f in meas])
    free = (k % 10 != 1) & (k % 100 != 2)
    assert np.allclose(ts[free], k[free] * 1e-4 + own[free], rtol=0, atol=1.5e-9)     # BLF: 1 ns
    assert np.all(ts >= k * 1e-4 + own - 1.5e-9) and np.all(ts < (k + 1) * 1e-4)
    assert all(a.timestamp <= b.timestamp for a, b in itertools.pairwise(frames))
    assert {f.channel for f in meas} == {0} and {f.channel for f in pwm} == {1}     # channels A and B


def _applied_after(run, u_dc: float, d: int) -> tuple[float, float]:
    """How far the true voltage over [t_k-1, t_k] (reported at k) is from the duties computed at
    k-1-d, and from those at k-d (max |difference|, V)."""
    s = run.signals
    u = np.array([duties_to_voltage(a, b, c, u_dc) for a, b, c in
                  zip(s["Pwm_DutyA"], s["Pwm_DutyB"], s["Pwm_DutyC"], strict=True)])
    out = []
    for lag in (d + 1, d):
        on = s["Pwm_Enable"][:-lag] == 1
        got = s["Tru_UsA"][lag:] + 1j * s["Tru_UsB"][lag:]
        out.append(float(np.max(np.abs(got[on] - u[:-lag][on]))))
    return out[0], out[1]


def test_duties_in_force_one_period_after_their_sample_on_the_hgo_bench(hgo_run):
    """DS1104 at 4 kHz: the duties of k reach the bench within the period (161 us of 250) and are
    applied over [t_k+1, t_k+2], the papers' delay. Tolerance: Tru_Us resolution 0.02 V, duty
    resolution 2e-5 * 325 V; the duties of one period later are told apart (> 1 V)."""
    right, wrong = _applied_after(hgo_run, 325.0, 1)
    assert right < 0.03 and wrong > 1.0
    assert hgo_run.metrics["nodes"]["bench"]["pwm_deferred"] == 0


def test_duties_in_force_two_periods_after_their_sample_on_the_eckf_bench(eckf_run):
    """DS1103 at 10 kHz: measurement, task and duties take 141 us, so the duties of k come after
    the PWM update at t_k+1 and are applied over [t_k+2, t_k+3], every sample counted deferred."""
    right, wrong = _applied_after(eckf_run, 620.0, 2)
    assert right < 0.03 and wrong > 1.0
    b = eckf_run.metrics["nodes"]["bench"]
    assert b["pwm_deferred"] >= eckf_run.metrics["samples"] - 3 and b["pwm_missing"] == 0


def test_bus_load_from_the_frames(eckf_run):
    """Per channel of the DS1103 layout, the frames sent at its bit rates (worst-case stuffing);
    the emulated wires' measured load is below it (actual stuffing) and near it."""
    b = eckf_run.metrics["bus"]
    T = eckf_run.metrics["sim_time_s"]
    sizes = {"BENCH_Adc": 8, "BENCH_Aux": 8, "TGT_Pwm": 12, "TGT_Telemetry": 32, "BENCH_Truth": 24,
             "HIL_Ref": 12, "BENCH_Status": 8, "TGT_Status": 8, "HIL_Status": 8}
    chan = {"BENCH_Adc": ("A", 5e6), "BENCH_Aux": ("A", 5e6), "BENCH_Status": ("A", 5e6),
            "TGT_Pwm": ("B", 5e6), "TGT_Status": ("B", 5e6), "TGT_Telemetry": ("L", 8e6),
            "HIL_Ref": ("L", 8e6), "HIL_Status": ("L", 8e6), "BENCH_Truth": ("T", 8e6)}
    assert set(b["frames"]) <= set(sizes)
    for name in ("A", "B", "L", "T"):
        busy = sum(c * frame_time(sizes[n], True, 1e6, chan[n][1]) for n, c in b["frames"].items()
                   if chan[n][0] == name)
        assert b["channels"][name]["load_worst_case"] == pytest.approx(busy / T), name
        measured = eckf_run.metrics["bus_timing"]["channels"][name]["load"]
        assert 0.8 * busy / T < measured <= busy / T, name
    assert b["channels"]["A"]["hot_path_load_worst_case"] == pytest.approx(10_000 * frame_time(8, True, 1e6, 5e6))
    assert b["channels"]["B"]["hot_path_load_worst_case"] == pytest.approx(10_000 * frame_time(12, True, 1e6, 5e6))
    assert b["load_worst_case"] < 0.9 and not b["warnings"]


def _quiet(exp_name: str, duration: float):
    d = load_experiment(exp_name).truncated(duration).to_dict()
    d["target"]["report_timing"] = False
    return Experiment.from_dict(d)


def test_same_experiment_and_seed_give_the_same_trace(tmp_path):
    exp = _quiet("eckf_sensored_step", 0.2).with_changes(sensors={"current_noise": 0.05})
    a = run_experiment(exp, tmp_path / "a")
    b = run_experiment(exp, tmp_path / "b")
    assert a.trace.read_bytes() == b.trace.read_bytes()
    c = run_experiment(exp, tmp_path / "c", seed=exp.seed + 1)
    assert c.trace.read_bytes() != a.trace.read_bytes()     # the seed reaches the noise


def test_stock_virtual_bus_gives_the_same_frames(tmp_path):
    """On the ideal bus (python-can's stock virtual bus has no wire time)."""
    exp = _quiet("hgo_sensored_step", 0.2).with_changes(can={"wire_time": False})
    a = run_experiment(exp, tmp_path / "a", trace_format="log")
    b = run_experiment(exp, tmp_path / "b", trace_format="log", interface="virtual")
    assert a.trace.read_text() == b.trace.read_text()


@pytest.mark.parametrize("fmt", ["asc", "log"])
def test_other_trace_formats_read_back(tmp_path, fmt):
    exp = _quiet("hgo_sensored_step", 0.05)
    r = run_experiment(exp, tmp_path, trace_format=fmt)
    frames = list(can.LogReader(str(r.trace)))
    assert len(frames) == r.metrics["nodes"]["recorder"]["frames"]
    codec = RigCodec()
    meas = [f for f in frames if f.arbitration_id == codec["BENCH_Adc"].frame_id]
    assert [codec["BENCH_Adc"].decode(f.data)[0] for f in meas] == list(range(len(meas)))
    # at their end of frame, 10 periods apart (ASC stamps relative to the first frame, candump absolute)
    assert meas[10].timestamp - meas[0].timestamp == pytest.approx(10 * 2.5e-4, abs=3e-6)


def test_interrupted_run_keeps_every_frame(tmp_path, monkeypatch):
    """Ctrl-C mid-run: the trace is closed properly and holds every frame sent."""
    from host import bench_node

    orig = bench_node.BenchNode.advance

    def advance(self, k):
        if k == 700:
            raise KeyboardInterrupt
        orig(self, k)

    monkeypatch.setattr(bench_node.BenchNode, "advance", advance)
    with pytest.raises(KeyboardInterrupt):
        run_experiment(_quiet("eckf_sensored_step", 0.5), tmp_path)
    run = json.loads((tmp_path / "run.json").read_text())
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert run["ended"] == "interrupted" and m["ended"] == "interrupted"
    frames = list(read_frames(tmp_path / "trace.blf"))
    assert len(frames) == m["nodes"]["recorder"]["frames"]
    codec = RigCodec()
    meas = [f for f in frames if f.arbitration_id == codec["BENCH_Adc"].frame_id]
    assert len(meas) == 701                  # samples 0..700 were sampled and sent
    hil_sts = [codec["HIL_Status"].decode_dict(f.data) for f in frames
               if f.arbitration_id == codec["HIL_Status"].frame_id]
    assert hil_sts[-1]["HilSts_State"] == 3  # ABORTED
