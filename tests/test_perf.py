"""Performance as ratios measured in the same run, never absolute times (issues 8 and 15).

These are benchmarks with thresholds, behind the ``perf`` marker that the default test command
skips (pyproject's ``addopts``): a ratio of two timings still moves when another process shares
the cores or the caches (a fresh CI machine measured the rig at 4.3x its bare algorithms where
this VM measures 2.7-3.3x), and a default run must pass on a busy machine. Run them with
``python -m pytest -m perf`` on a quiet machine. Each figure is the best of a few repetitions of
this process's CPU time (``time.process_time``), interleaved so that a busy spell hits both
sides, and each threshold sits inside the ratio measured on the project's 2-core machine (in
the docstrings). ``benchmarks/suite.py`` reports the figures themselves.
"""

from __future__ import annotations

import math
import random
import tempfile
import time
from pathlib import Path

import can
import pytest

import fastpath
from firmware_model.estimators.eckf import ECKF
from firmware_model.estimators.ekf5 import EKF5
from firmware_model.estimators.hgo import HighGainObserver
from hil import load_experiment
from hil.running.build import firmware_model_of
from hil.running.inprocess import run_experiment
from hil.traces.blf_batch import BatchBLFWriter
from host.motor_params import get_motor

pytestmark = pytest.mark.perf

ALONGE = firmware_model_of(get_motor("alonge2014"), {})
WANG = firmware_model_of(get_motor("wang2016"), {})


def _best(fn, repeat: int = 3) -> float:
    """The least CPU time of this process over ``repeat`` calls of fn (s)."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def _steps(est, n: int = 3000):
    def run():
        step = est.step
        for k in range(n):
            c, s = math.cos(0.02 * k), math.sin(0.02 * k)
            step(2.0 * c, 2.0 * s, 200.0 * c, 200.0 * s, 0.0, 0.0)
    return run


def test_batched_blf_writer_beats_the_stock_writer():
    """BatchBLFWriter against can.BLFWriter on the same 20000 frames, without compression (the
    writers' own work; zlib is the same for both): measured ~4x at issue 8, 1.85-3.1x on the VM of
    2026-12-15 (the same code before and after issue 12; > 2 failed there quiet and loaded). The
    bound 1.5 holds on both and fails if the batched path falls back to the stock one's cost (~1)."""
    r = random.Random(2)
    msgs = [can.Message(timestamp=1e-4 * k, arbitration_id=0x80 + (k % 4) * 16, data=r.randbytes(16),
                        is_fd=True, bitrate_switch=True, check=False) for k in range(20000)]
    with tempfile.TemporaryDirectory() as tmp:
        def stock():
            w = can.BLFWriter(Path(tmp) / "a.blf", compression_level=0)
            for m in msgs:
                w.on_message_received(m)
            w.stop()

        def batched():
            w = BatchBLFWriter(Path(tmp) / "b.blf", compression_level=0)
            for i in range(0, len(msgs), 4096):
                w.write_batch(msgs[i:i + 4096])
            w.stop()
        t_stock = t_batched = math.inf
        for _ in range(7):      # interleaved: a busy spell hits both
            t_stock = min(t_stock, _best(stock, 1))
            t_batched = min(t_batched, _best(batched, 1))
        assert t_stock / t_batched > 1.5


def test_in_process_bus_beats_pythons_can_stock_virtual_bus():
    """The whole rig on hil_virtual against python-can's stock virtual bus, same run (~2x)."""
    exp = load_experiment("eckf_sensored_step").truncated(0.3)
    walls = {}
    for iface in ("hil_virtual", "virtual"):
        best = math.inf
        for _ in range(2):
            with tempfile.TemporaryDirectory() as tmp:
                best = min(best, run_experiment(exp, tmp, interface=iface).metrics["wall_time_s"])
        walls[iface] = best
    assert walls["virtual"] / walls["hil_virtual"] > 1.4


def test_eckf_forms_and_the_ekf5():
    """The Hermitian ECKF against its dense form (~2.4x), the dense ECKF against the EKF5 (the
    paper's 35 % claim, ~2.6x here), on the Python kernels."""
    runs = (_steps(ECKF(ALONGE, 1e-4, kernel="python")), _steps(ECKF(ALONGE, 1e-4, form="dense")),
            _steps(EKF5(ALONGE, 1e-4, kernel="python")))
    herm = dense = ekf5 = math.inf
    for _ in range(7):      # interleaved: a busy spell (or a stolen vCPU) hits all three
        herm, dense, ekf5 = min(herm, _best(runs[0], 1)), min(dense, _best(runs[1], 1)), min(ekf5, _best(runs[2], 1))
    assert dense / herm > 1.4
    assert ekf5 / dense > 1.5


def test_hgo_kernel_beats_the_numpy_form():
    """The scalar HGO kernel against the numpy normal equations, both in Python (~4x)."""
    fast = HighGainObserver(WANG, 2.5e-4, kernel="python")
    ref = HighGainObserver(WANG, 2.5e-4, kernel="python")
    ref.step = lambda i_a, i_b, u_a, u_b, *_: ref.step_reference(ref.z, i_a, i_b, u_a, u_b)
    t_ref = t_fast = math.inf
    for _ in range(7):      # interleaved
        t_ref, t_fast = min(t_ref, _best(_steps(ref, 1500), 1)), min(t_fast, _best(_steps(fast, 1500), 1))
    assert t_ref / t_fast > 2.0


@pytest.mark.skipif(not fastpath.numba_available(), reason="numba not installed (the fast extra)")
def test_compiled_kernels_beat_the_python_kernels():
    """numba against CPython on the same kernel source (HGO ~4x, ECKF ~3x)."""
    for make in (lambda k: HighGainObserver(WANG, 2.5e-4, kernel=k), lambda k: ECKF(ALONGE, 1e-4, kernel=k)):
        assert _best(_steps(make("python"))) / _best(_steps(make("numba"))) > 1.8


def test_the_rig_costs_a_bounded_multiple_of_the_bare_algorithms(monkeypatch):
    """Bus, codec, E2E and logging on top of the same plant and firmware objects (the plain
    loop of benchmarks/realtime.py): measured 2.0-2.5x on the Python kernels (5x before issue 8);
    2.7-3.3x in CPU time on the slower VM of 2026-12-15, quiet or with both cores busy."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from realtime import plain_loop
    monkeypatch.setenv("HIL_KERNELS", "python")
    exp = load_experiment("eckf_sensored_step").truncated(0.4)
    plain = rig = math.inf
    for _ in range(5):      # the loops' CPU time, interleaved: a busy spell hits both
        plain = min(plain, plain_loop(exp, clock=time.process_time))
        with tempfile.TemporaryDirectory() as tmp:
            rig = min(rig, run_experiment(exp, tmp).metrics["cpu_time_s"])
    assert rig / plain < 3.5


def test_cost_is_linear_in_the_run_length():
    """0.4 s against 1.6 s of the ECKF bench: the CPU time of a simulated second is the same in
    both (the cost scales with the samples; the fixed cost taken off by a 0.1 s run)."""
    exp = load_experiment("eckf_exp_fig7")

    def run(d: float) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            run_experiment(exp.truncated(d), tmp)
    # CPU time of whole runs; the 0.1 s run's takes the fixed cost (set-up, results) off the others:
    # the cost of a simulated second from 0.1 to 0.4 s and from 0.1 to 1.6 s
    run(0.1)        # warm-up: kernel caches and first-call imports are not the run's cost
    t01 = _best(lambda: run(0.1), 2)
    c_short, c_long = ((_best(lambda d=d: run(d), 2) - t01) / (d - 0.1) for d in (0.4, 1.6))
    assert 0.7 < c_long / c_short < 1.375       # the band of 2.8-5.5 for 4x the samples
