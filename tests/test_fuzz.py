"""Property-based tests: random and malformed frames into both nodes' receive paths, random
experiment files into the loader. Nothing may crash: a bad frame is discarded and counted, a
bad experiment raises ExperimentError (which the CLI turns into one line and exit 2)."""

from __future__ import annotations

import math
import tomllib

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dbc.codec import RigCodec
from dbc.e2e import encode_protected
from firmware_model.app import TargetApplication
from firmware_model.target_node import TargetNode
from hil import Experiment
from hil.errors import ExperimentError
from hil.running.build import bench_config, target_config
from host.bench import Bench
from host.bench_node import BenchNode

CODEC = RigCodec()
IDS = sorted(c.frame_id for c in CODEC.by_name.values())
EXP = Experiment.from_dict({"name": "fuzz", "board": "DS1103", "motor": "alonge2014", "duration": 0.1,
                            "target": {"estimators": ["eckf", "hgo", "adaptive", "ekf5"]}})


class NullBus:
    """Takes the nodes' frames and drops them (the receive path is what is fuzzed)."""

    def __init__(self) -> None:
        self.sent = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent += 1

    def recv(self, timeout: float | None = None) -> None:
        return None


def _nodes() -> tuple[BenchNode, TargetNode]:
    from firmware_model.boards import get_board
    board = get_board("DS1103")
    bench = BenchNode(NullBus(), CODEC, Bench(bench_config(EXP, board)))
    target = TargetNode(NullBus(), CODEC, TargetApplication(target_config(EXP, board)))
    return bench, target


frame_ids = st.one_of(st.sampled_from(IDS), st.integers(0, 0x7FF))
payloads = st.binary(min_size=0, max_size=64)
floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


@st.composite
def valid_crc_frames(draw):
    """Frames of a protected message with a correct CRC but random values (they pass the E2E
    checks and reach the decoding and the application)."""
    name = draw(st.sampled_from(["BENCH_Meas", "TGT_Pwm", "HIL_Ref", "HIL_Param"]))
    c = CODEC[name]
    n = len(c.signal_names) - 1
    values = [draw(st.integers(0, 65535))] + [draw(st.one_of(floats, st.integers(-2**40, 2**40)))
                                             for _ in range(n - 1)]
    if name == "HIL_Param":
        values[1] = draw(st.sampled_from([1, 2, 0, 255]))
        values[2] = draw(st.one_of(st.sampled_from([1, 2, 3, 4, 5, 6, 7, 16, 17, 18, 19, 32, 33, 48,
                                                    *range(64, 73)]), st.integers(0, 65535)))
    return c.frame_id, encode_protected(c, *values)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(st.tuples(frame_ids, payloads), valid_crc_frames()), min_size=1, max_size=40))
def test_random_frames_never_crash_either_node(frames):
    bench, target = _nodes()
    k = 0
    for fid, data in frames:
        msg = can.Message(arbitration_id=fid, data=data, is_fd=True, is_extended_id=False)
        bench.handle(msg)
        target.handle(msg)
        # Let the nodes run a sample in between, so that what the frames changed is exercised.
        bench.sample(k)
        target.tick(k)
        bench.advance(k)
        k += 1
    assert bench.k == k - 1
    b, t = bench.stats(), target.stats()
    assert b["samples"] == k
    assert all(v >= 0 for m in (b["rx"], t["rx"]) for c in m.values() for k, v in c.items() if k != "last_seq")
    # The plant stays finite whatever parameters the frames carried (bad ones are refused).
    w, theta = bench.bench.motor.w_m, bench.bench.motor.theta_m
    assert math.isfinite(w) and math.isfinite(theta)


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=0, max_size=64), st.sampled_from(["BENCH_Meas", "TGT_Pwm", "HIL_Ref", "HIL_Param"]))
def test_random_payloads_fail_the_crc_or_are_well_formed(data, name):
    """A random payload under a protected ID is either discarded by the E2E checks or carries a
    correct CRC (1 in 256); neither path raises."""
    bench, target = _nodes()
    c = CODEC[name]
    msg = can.Message(arbitration_id=c.frame_id, data=data, is_fd=True, is_extended_id=False)
    bench.handle(msg)
    target.handle(msg)
    rx = (target.rx if name in target.rx else bench.rx)[name].c
    assert rx.received == 1
    assert rx.accepted + rx.crc_errors + rx.length_errors == 1


# -- random experiment files ----------------------------------------------------------------
keys = st.sampled_from(["name", "board", "motor", "duration", "seed", "target", "bench", "sensors",
                        "metrics", "schedule", "faults", "sweep", "paper", "bogus"])
leaf = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), floats, st.text(max_size=12))
values = st.recursive(leaf, lambda ch: st.one_of(st.lists(ch, max_size=4),
                                                  st.dictionaries(st.text(max_size=10), ch, max_size=4)),
                      max_leaves=12)
VALID = {"name": "x", "board": "DS1104", "motor": "wang2016", "duration": 0.5}


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(keys, values, max_size=8))
def test_random_experiment_dicts_raise_only_experiment_error(d):
    try:
        Experiment.from_dict({**VALID, **d} if d.get("bogus") is None else d, "fuzz.toml")
    except ExperimentError as exc:
        assert str(exc).startswith("fuzz.toml")


SECTION_KEYS = {
    "target": ["estimators", "feedback", "fluxing_time", "protection", "meas_timeout", "controller"],
    "bench": ["u_dc", "load", "pwm_timeout", "brake", "n_sub"],
    "sensors": ["current_noise", "encoder_lines", "current_gain"],
}


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(SECTION_KEYS)), st.data())
def test_random_values_in_known_keys_raise_only_experiment_error(section, data):
    key = data.draw(st.sampled_from(SECTION_KEYS[section]))
    v = data.draw(values)
    d = {**VALID, section: {key: v}}
    d["schedule"] = data.draw(st.lists(st.dictionaries(
        st.sampled_from(["t", "mode", "speed", "param", "ramp", "load"]), values, max_size=4), max_size=3))
    d["faults"] = data.draw(st.lists(st.dictionaries(
        st.sampled_from(["kind", "t", "frame", "node", "rate", "count", "duration", "delay", "bits"]),
        values, max_size=5), max_size=2))
    try:
        Experiment.from_dict(d, "fuzz.toml")
    except ExperimentError:
        pass


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=200))
def test_random_toml_text_raises_only_experiment_error(tmp_path_factory, text):
    p = tmp_path_factory.mktemp("toml") / "e.toml"
    p.write_text(text, encoding="utf-8")
    try:
        Experiment.load(p)
    except ExperimentError:
        pass
    except tomllib.TOMLDecodeError:   # pragma: no cover - must have been wrapped
        pytest.fail("TOML error escaped")
