"""The target's task timings in bounded memory (firmware_model/task_timing.py): quantiles within
0.5 % of the exact order statistic, count, mean, min and max exact, merge, the hand-over
formats, a state that does not grow with the number of samples, and the target node using it."""

from __future__ import annotations

import json
import math
from collections import deque

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.codec import RigCodec
from dbc.e2e import encode_protected
from firmware_model.task_timing import TimingHistogram

A = 0.005
QS = [0, 0.1, 1, 5, 25, 50, 75, 90, 99, 99.9, 100]


def _fill(values, **kw) -> TimingHistogram:
    """Through the hot path (add, the buffer and its folds)."""
    h = TimingHistogram(**kw)
    deque(map(h.add, np.asarray(values, dtype=float).tolist()), maxlen=0)
    return h


def _assert_quantiles(h: TimingHistogram, x: np.ndarray, qs=QS) -> float:
    """Each quantile within A (relative) of numpy's order statistic; returns the worst error."""
    exact = np.percentile(x, qs, method="inverted_cdf")
    est = np.array(h.quantiles(qs))
    err = np.abs(est - exact)
    bound = np.where(exact >= h.floor, A * np.abs(exact) * (1 + 1e-9), h.floor)
    assert np.all(err <= bound), list(zip(qs, est, exact, strict=True))
    return float(np.max(np.where(exact > 0, err / np.where(exact > 0, exact, 1), 0)))


def _rng():
    return np.random.default_rng(20261214)


DISTRIBUTIONS = {
    "lognormal": lambda r: r.lognormal(np.log(14.0), 0.6, 50_000),
    "bimodal": lambda r: np.abs(np.concatenate([r.normal(13.8, 1.0, 30_000), r.normal(43.0, 4.0, 3_000)])),
    "constant": lambda r: np.full(10_000, 13.7),
    "a few values": lambda r: np.array([3.0, 5.0, 7.0]),
    "one value": lambda r: np.array([2.5]),
    "with zeros": lambda r: np.concatenate([np.zeros(4_000), r.lognormal(7.0, 0.3, 6_000)]),  # ns, clock ticks
    "six decades": lambda r: 10 ** r.uniform(-3, 3, 20_000),
    "integers (ns)": lambda r: r.integers(900, 40_000, 20_000).astype(float),
}


@pytest.mark.parametrize("name", DISTRIBUTIONS)
def test_quantiles_within_the_relative_accuracy(name):
    x = DISTRIBUTIONS[name](_rng())
    h = _fill(x)
    _assert_quantiles(h, x)
    assert h.quantile(0) == x.min() and h.quantile(100) == x.max()       # the extremes are exact
    assert h.quantile(50) == h.quantiles([50])[0]
    p50, p99 = h.quantiles([50, 99])       # what metrics.timing unpacks
    assert isinstance(p50, float) and isinstance(p99, float) and p50 <= p99


@pytest.mark.parametrize("name", DISTRIBUTIONS)
def test_count_mean_min_max_are_exact(name):
    x = DISTRIBUTIONS[name](_rng())
    h = _fill(x, buffer_size=1000)
    assert h.count == x.size
    assert h.max == x.max() and h.min == x.min()
    exact = math.fsum(x.tolist()) / x.size
    assert abs(h.mean - exact) <= 1e-12 * abs(exact)


def test_the_estimate_is_good_over_the_whole_bucket():
    """DDSketch's estimate 2 gamma^(i+1) / (gamma + 1), not the geometric midpoint (off by
    0.501 % at a bucket's ends): values just above a bucket's lower end, min and max elsewhere."""
    h = TimingHistogram()
    x0 = h.gamma ** 700 * (1 + 1e-12)
    x = np.array([1.0, *[x0] * 99, 1e6])
    h.extend(x)
    assert abs(h.quantile(50) / x0 - 1) <= A * (1 + 1e-9)
    assert abs(h.quantile(50) / x0 - 1) > 0.99 * A          # the worst case is reached, not missed


def test_empty_and_bad_percentiles():
    h = TimingHistogram()
    assert h.count == 0 and math.isnan(h.mean) and math.isnan(h.max) and math.isnan(h.min)
    assert all(math.isnan(v) for v in h.quantiles([50, 99]))
    h.add(1.0)
    for bad in (-1, 100.5, math.nan):
        with pytest.raises(ValueError):
            h.quantile(bad)
    with pytest.raises(ValueError):
        TimingHistogram(relative_accuracy=0)


def test_merge_equals_one_histogram_of_the_union():
    r = _rng()
    parts = [r.lognormal(2.5, 0.4, 7_001), np.zeros(10), r.lognormal(4.0, 0.2, 12_345), np.array([])]
    merged = TimingHistogram()
    for p in parts:
        merged.merge(_fill(p, buffer_size=4096))      # partly full buffers folded by merge
    union = np.concatenate(parts)
    one = _fill(union)
    a, b = merged.to_dict(), one.to_dict()
    assert math.isclose(a.pop("sum"), b.pop("sum"), rel_tol=1e-12)
    assert a == b
    assert merged.quantiles(QS) == one.quantiles(QS)
    _assert_quantiles(merged, union)
    with pytest.raises(ValueError):
        merged.merge(TimingHistogram(relative_accuracy=0.01))


def test_round_trips():
    r = _rng()
    h = _fill(np.concatenate([np.zeros(5), r.lognormal(3.0, 1.0, 30_000)]), buffer_size=3000)
    h.add(7.5)                                  # one value still in the buffer
    for back in (TimingHistogram.from_dict(json.loads(json.dumps(h.to_dict()))),
                 TimingHistogram.from_array(h.to_array())):
        assert back.to_dict() == h.to_dict()
        assert (back.count, back.mean, back.min, back.max) == (h.count, h.mean, h.min, h.max)
        assert back.quantiles(QS) == h.quantiles(QS)
        back.add(1.0)                           # and it goes on counting
        assert back.count == h.count + 1
    empty = TimingHistogram.from_array(TimingHistogram().to_array())
    assert empty.count == 0 and math.isnan(empty.max)


def test_what_is_not_a_histogram_is_refused():
    h = _fill([1.0, 2.0, 3.0])
    a = h.to_array()
    d = h.to_dict()
    bad = [np.linspace(1, 2, 20),                                # raw samples
           a[:4],                                                # cut short
           np.concatenate([a, [1.0]]),                           # a count more than the total
           np.concatenate([a[:-1], [-a[-1]]])]                   # a negative count
    for x in bad:
        with pytest.raises(ValueError):
            TimingHistogram.from_array(x)
    for x in ({**d, "count": 4}, {k: v for k, v in d.items() if k != "offset"}, {**d, "counts": [0.5]}):
        with pytest.raises(ValueError):
            TimingHistogram.from_dict(x)


def test_memory_does_not_grow_with_the_samples():
    """1e6 samples of a fixed distribution take the state of 1e4 (a few KB: the spread decides)."""
    x = _rng().uniform(5.0, 50.0, 1_000_000)
    small, big = _fill(x[:10_000]), _fill(x)
    assert big.count == 1_000_000
    assert big.n_buckets <= small.n_buckets + 2
    assert big.n_buckets <= math.log(10) / math.log(big.gamma) + 2      # 231 buckets for a decade
    assert big.nbytes == small.nbytes + 8 * (big.n_buckets - small.n_buckets)
    assert big.nbytes - 8 * 8192 < 4096
    _assert_quantiles(big, x)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(st.just(0.0), st.floats(1e-6, 1e7)), min_size=1, max_size=300),
       st.lists(st.floats(0, 100), min_size=1, max_size=5), st.integers(1, 64))
def test_property_quantiles_and_exact_moments(values, qs, buffer_size):
    x = np.array(values)
    h = _fill(x, buffer_size=buffer_size)
    _assert_quantiles(h, x, qs)
    assert h.count == x.size and h.max == x.max() and h.min == x.min()
    assert math.isclose(h.mean, math.fsum(values) / x.size, rel_tol=1e-12, abs_tol=0)


def test_the_target_node_times_into_histograms():
    """The target node's turnarounds (us) and every estimator's step times (ns) are histograms,
    one value per measurement; turnaround_us is still the last one."""
    from firmware_model.app import TargetApplication
    from firmware_model.boards import get_board
    from firmware_model.target_node import TargetNode
    from hil import Experiment
    from hil.running.build import target_config

    class NullBus:
        def send(self, msg, timeout=None):
            pass

    codec = RigCodec()
    exp = Experiment.from_dict({"name": "timing", "board": "DS1103", "motor": "alonge2014", "duration": 0.1,
                                "target": {"estimators": ["eckf", "adaptive"]}})
    node = TargetNode(NullBus(), codec, TargetApplication(target_config(exp, get_board("DS1103"))))
    meas = codec["BENCH_Meas"]
    for k in range(200):
        data = encode_protected(meas, k & 0xFF, 2048, 2048, 0, 2048, 3000, 0)
        node.handle(can.Message(arbitration_id=meas.frame_id, data=data, is_fd=True, is_extended_id=False,
                                timestamp=k * node.T_s))
    assert isinstance(node.turnarounds, TimingHistogram) and node.turnarounds.count == node.samples == 200
    assert node.turnarounds.max >= node.turnaround_us > 0
    est = node.app.est_times
    assert len(est) == 2 and all(isinstance(t, TimingHistogram) and t.count == 200 for t in est)
    assert all(t.min >= 0 and t.quantile(50) > 0 for t in est)
