"""Posted frames (hil.interfaces.posted): the telemetry and truth straight to the recorder give the
trace, the signals and the bus timing that the same frames sent as messages give."""

from __future__ import annotations

import json

import can
import numpy as np
import pytest

from dbc.codec import RigCodec
from dbc.node import template
from hil import Experiment, load_experiment
from hil.interfaces.posted import PostedFrame, as_message, posted_type
from hil.running import inprocess
from hil.running.inprocess import run_experiment


def _quiet(name: str, duration: float, **changes) -> Experiment:
    d = load_experiment(name).truncated(duration).to_dict()
    d["target"]["report_timing"] = False        # the only non-deterministic content
    exp = Experiment.from_dict(d)
    return exp.with_changes(**changes) if changes else exp


def _pair(tmp_path, monkeypatch, exp: Experiment, fmt: str = "blf"):
    posted = run_experiment(exp, tmp_path / "posted", trace_format=fmt)
    with monkeypatch.context() as m:
        m.setattr(inprocess._InProcessRun, "_post_evaluation", lambda self, alone: None)
        sent = run_experiment(exp, tmp_path / "sent", trace_format=fmt)
    return posted, sent


def _same_signals(a, b) -> None:
    with np.load(a.out_dir / "signals.npz") as x, np.load(b.out_dir / "signals.npz") as y:
        assert sorted(x.files) == sorted(y.files)
        for k in x.files:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)


@pytest.mark.parametrize(("name", "changes"), [
    ("eckf_exp_fig7", {}),                          # DS1103: truth alone on channel T, telemetry on L
    ("hgo_sensorless", {}),                         # DS1104: both on L with the manager's frames
    ("eckf_sensored_step", {"can": {"wire_time": False}}),     # no wire time: straight to the queue
])
def test_posted_frames_give_the_trace_that_messages_give(tmp_path, monkeypatch, name, changes):
    exp = _quiet(name, 0.25, **changes)
    posted, sent = _pair(tmp_path, monkeypatch, exp)
    assert posted.trace.read_bytes() == sent.trace.read_bytes()
    _same_signals(posted, sent)
    mp, ms = (json.loads((r.out_dir / "metrics.json").read_text()) for r in (posted, sent))
    assert mp.get("bus_timing") == ms.get("bus_timing")
    assert mp["nodes"]["recorder"] == ms["nodes"]["recorder"]


def test_posted_frames_reach_the_text_traces_as_messages(tmp_path, monkeypatch):
    posted, sent = _pair(tmp_path, monkeypatch, _quiet("hgo_sensored_step", 0.1), fmt="asc")
    a, b = (r.trace.read_text().splitlines() for r in (posted, sent))
    assert a[0].startswith("date ") and a[1:] == b[1:]      # the header's date is the writer's wall clock
    assert len(a) > 400


def test_a_run_with_faults_sends_its_telemetry_as_messages(tmp_path, monkeypatch):
    """A faulty bus must see every frame it may drop or delay: no posted frames under faults."""
    seen = []
    orig = inprocess._InProcessRun._post_evaluation

    def spy(self, alone):
        orig(self, alone)
        seen.append(dict(self.bench_bus._posters) or dict(self.target_bus._posters))
    monkeypatch.setattr(inprocess._InProcessRun, "_post_evaluation", spy)
    d = _quiet("hgo_sensored_step", 0.05).to_dict()
    d["faults"] = [{"kind": "drop", "frame": "BENCH_Adc", "t": 0.02, "count": 1}]
    run_experiment(Experiment.from_dict(d), tmp_path / "f")
    run_experiment(_quiet("hgo_sensored_step", 0.05), tmp_path / "p")
    assert seen == [{}, seen[1]] and seen[1]


def test_a_posted_frame_is_the_received_message():
    codec = RigCodec()
    c = codec["TGT_Telemetry"]
    data = c.encode(7, 2, 0, 0.0, 0, *(0.5,) * 9)
    tx = template(c)
    tx.timestamp, tx.data = 1.25, bytearray(data)
    bus_a = can.Bus(interface="hil_virtual", channel="posted-test", preserve_timestamps=True)
    bus_b = can.Bus(interface="hil_virtual", channel="posted-test", preserve_timestamps=True)
    try:
        bus_a.send(tx)
        rx = bus_b.recv(0)
    finally:
        bus_a.shutdown()
        bus_b.shutdown()
    p = posted_type(c)(1.25, data)
    assert isinstance(p, PostedFrame) and type(p).__slots__ == ()
    for attr in ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel",
                 "dlc", "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator"):
        assert getattr(p, attr) == getattr(rx, attr), attr
    m = as_message(p)
    assert isinstance(m, can.Message) and m.equals(rx, timestamp_delta=0)
    assert as_message(rx) is rx


def test_the_heap_is_frozen_for_the_loop_only(tmp_path, monkeypatch):
    """hil.running.realtime.heap_frozen: the objects built before the loop are out of the
    collector's way while it runs (a full collection would walk them all), and back after."""
    import gc

    from hil.running import lockstep

    seen = []
    orig = lockstep.Lockstep.run_wired

    def run_wired(self, *a, **k):
        seen.append((gc.get_freeze_count(), gc.isenabled()))
        return orig(self, *a, **k)
    monkeypatch.setattr(lockstep.Lockstep, "run_wired", run_wired)
    before = gc.get_freeze_count()
    run_experiment(_quiet("hgo_sensored_step", 0.02), tmp_path / "r")
    assert seen[0][0] > 10_000 and seen[0][1]       # frozen, the collector still on
    assert gc.get_freeze_count() == before == 0
