"""Memory that does not grow with the run's length (issue 8): no timing, so it runs by default."""

from __future__ import annotations

import tempfile
import tracemalloc

import pytest

from hil import load_experiment
from hil.running.inprocess import run_experiment


@pytest.mark.slow
def test_memory_flat_in_the_run_length():
    """0.4 s against 1.6 s of the ECKF bench: the peak of Python's heap (tracemalloc: numpy's
    buffers included) does not grow with the samples (the decoded rows are on disk; measured
    x1.0-1.1, x1.9 before issue 8, so the bound 1.35 fails if rows are kept in memory again)."""
    exp = load_experiment("eckf_exp_fig7")
    peaks = []
    for d in (0.4, 1.6):
        with tempfile.TemporaryDirectory() as tmp:
            tracemalloc.start()
            run_experiment(exp.truncated(d), tmp)
            peaks.append(tracemalloc.get_traced_memory()[1])
            tracemalloc.stop()
    assert peaks[1] / peaks[0] < 1.35
