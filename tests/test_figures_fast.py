"""Figures drawn fast and faithfully (issue 19): the min/max envelope keeps what a figure must
show, and the figure worker draws them beside the run, or the run draws them itself."""

from __future__ import annotations

import numpy as np
import pytest

from hil import load_experiment
from hil.results import figure_worker
from hil.results.envelope import Envelope
from hil.running.inprocess import run_experiment

FIGS = ("speed.png", "flux.png", "currents.png", "torque.png", "duties.png")


def _table(n: int = 50_003, T_s: float = 1e-4) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(3)
    t = np.arange(n) * T_s
    a = np.sin(2 * np.pi * 50 * t) + 0.01 * rng.standard_normal(n)   # a 50 Hz current with noise
    a[12_345] = 7.5                                                   # a one-sample spike
    b = 0.9 * a + 0.2 * np.cos(2 * np.pi * 3 * t)
    b[40_000] = -6.0
    return {"t": t, "a": a, "b": b}


class _Blocked:
    """A SignalTable's reading interface (blocks of an odd size, bins split across them)."""

    def __init__(self, cols: dict[str, np.ndarray], block: int, T_s: float) -> None:
        self.cols, self.block, self.T_s = cols, block, T_s
        self.n = len(cols["t"])

    def __contains__(self, key: object) -> bool:
        return key in self.cols

    def blocks(self, keys):
        for k0 in range(0, self.n, self.block):
            yield k0, {k: self.cols[k][k0:k0 + self.block] for k in keys}


def test_the_envelope_keeps_every_extreme_and_the_time_order():
    d = _table()
    env = Envelope(d, bins=500)
    for key in ("a", "b"):
        x, y = env.xy(key)
        assert len(x) <= 1000 and np.all(np.diff(x) >= 0)
        assert y.max() == d[key].max() and y.min() == d[key].min()
        # each point is a sample of the column, at its own time
        idx = np.rint(x / 1e-4).astype(int)
        assert np.array_equal(d[key][idx], y)
    x, y = env.xy("a")
    assert x[np.argmax(y)] == pytest.approx(12_345e-4)
    # striding every 100th sample, as before, loses the spike
    assert d["a"][::100].max() < 1.1


def test_an_error_is_enveloped_after_the_difference_not_before():
    d = _table()
    _x, y = Envelope(d, bins=400).xy("a", minus="b")
    e = d["a"] - d["b"]
    assert y.max() == e.max() and y.min() == e.min()


def test_a_table_read_by_blocks_gives_the_same_envelope_as_whole_columns():
    d = _table()
    whole = Envelope(d, bins=300)
    for block in (777, 4096, 50_003, 10**6):
        blocked = Envelope(_Blocked(d, block, 1e-4), bins=300)
        for key, minus in (("a", None), ("b", None), ("a", "b")):
            xw, yw = whole.xy(key, minus)
            xb, yb = blocked.xy(key, minus)
            assert np.allclose(xw, xb, rtol=0, atol=1e-12) and np.array_equal(yw, yb)


def test_a_short_table_is_drawn_whole():
    d = {k: v[:1500] for k, v in _table().items()}
    x, y = Envelope(d, bins=1000).xy("a")
    assert np.array_equal(x, d["t"]) and np.array_equal(y, d["a"])


@pytest.mark.slow
@pytest.mark.interpreter
def test_the_figure_worker_draws_a_runs_figures(tmp_path):
    run_experiment(load_experiment("hgo_sensored_step").truncated(0.3), tmp_path / "a", figures=False)
    w = figure_worker.FigureWorker()
    w.ask(tmp_path / "a" / "signals.npz", tmp_path / "a", ["HGO", "adaptive"], "t")
    paths = w.collect()
    assert sorted(p.name for p in paths) == sorted(FIGS)
    assert all((tmp_path / "a" / f).stat().st_size > 10_000 for f in FIGS)
    w.close()


def test_a_worker_that_cannot_read_the_signals_says_so(tmp_path):
    w = figure_worker.FigureWorker()
    w.ask(tmp_path / "nowhere.npz", tmp_path, [], "t")
    with pytest.raises((figure_worker.FigureWorkerError, OSError)):
        w.collect()


def test_an_unasked_worker_stops_at_once():
    w = figure_worker.FigureWorker()
    proc = w.proc
    w.close()
    assert proc.returncode is not None and w.proc is None


def test_an_interrupted_wait_stops_the_worker_and_its_fork(tmp_path, monkeypatch):
    """Ctrl-C while the run waits for its figures: the worker's session (the worker and the fork
    that draws half the figures) is stopped before the interrupt goes on; nothing is left running."""
    import os
    import signal
    run_experiment(load_experiment("hgo_sensored_step").truncated(0.2), tmp_path / "a", figures=False)
    w = figure_worker.FigureWorker()
    proc = w.proc
    w.ask(tmp_path / "a" / "signals.npz", tmp_path / "a", ["HGO"], "t")

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(proc, "communicate", interrupted)
    with pytest.raises(KeyboardInterrupt):
        w.collect()
    monkeypatch.undo()
    proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL and w.proc is None
    with pytest.raises(ProcessLookupError):     # the whole session is gone, the fork with it
        os.killpg(proc.pid, 0)


def test_missing_samples_do_not_blank_their_bin():
    """A column some samples lack (telemetry every 4th sample, a lost frame) is drawn from the
    samples it has; only a bin with none is a gap."""
    d = _table()
    a = d["a"].copy()
    a[1::4] = a[2::4] = a[3::4] = np.nan          # every 4th sample present
    a[20_000:20_300] = np.nan                     # and a gap of 300 samples
    _x, y = Envelope({"t": d["t"], "a": a}, bins=500).xy("a")
    present = a[~np.isnan(a)]
    assert np.nanmax(y) == present.max() and np.nanmin(y) == present.min()
    assert 0 < np.isnan(y).sum() <= 2 * 4          # the gap's bins only (300 samples: 3-4 bins of 101)


@pytest.mark.parametrize("broken", ["no process", "dies"])
def test_the_run_draws_its_figures_itself_when_the_worker_fails(tmp_path, monkeypatch, broken):
    real = figure_worker.FigureWorker.__init__

    def init(self):
        real(self)
        if broken == "no process":
            self.proc.kill()
            self.proc.wait()
            self.proc = None
        else:
            self.proc.kill()

    monkeypatch.setattr(figure_worker.FigureWorker, "__init__", init)
    res = run_experiment(load_experiment("eckf_sensored_step").truncated(0.2), tmp_path / "r", figures=True)
    assert all((tmp_path / "r" / f).stat().st_size > 10_000 for f in FIGS)
    assert "figures_error" not in res.run
    assert res.metrics["process"]["figures_by"].startswith("run")


def test_a_png_the_worker_cannot_write_is_an_oserror_of_the_run(tmp_path):
    """Both drawing processes' write errors come back as OSError (run.json's figures_error)."""
    run_experiment(load_experiment("hgo_sensored_step").truncated(0.2), tmp_path / "a", figures=False)
    (tmp_path / "file").write_text("not a directory")
    w = figure_worker.FigureWorker()
    w.ask(tmp_path / "a" / "signals.npz", tmp_path / "file", ["HGO"], "t")
    with pytest.raises(OSError):
        w.collect()


@pytest.mark.slow
def test_the_process_record_says_where_a_runs_time_went(tmp_path):
    """metrics.json's ``process``: building, the loop (the run's wall time), the results and the
    figures within them; and ``hil run`` prints the split with its start-up and report, exits 0
    through the quick exit with every file complete."""
    import json
    import subprocess
    import sys
    out = tmp_path / "r"
    r = subprocess.run([sys.executable, "-m", "hil", "run", "hgo_sensored_step", "--duration", "0.2", "--out",
                        str(out), "--no-progress"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    p = m["process"]
    assert p["loop_s"] == m["wall_time_s"]
    assert all(p[k] >= 0 for k in ("build_s", "loop_s", "record_s", "figures_s", "results_s"))
    assert p["figures_s"] <= p["results_s"]
    assert p["figures_by"] == "worker"            # not a silent fallback to drawing in the run
    line = next(x for x in r.stdout.splitlines() if x.strip().startswith("process "))
    for word in ("start-up", "build", "loop", "results", "figures", "report"):
        assert word in line, line
    assert all((out / f).stat().st_size > 10_000 for f in FIGS)
    assert (out / "report.html").read_text().rstrip().endswith("</html>")
    json.loads((out / "run.json").read_text())


@pytest.mark.slow
def test_hil_rig_in_lockstep_draws_its_figures_in_the_worker(tmp_path):
    """The three node processes in lockstep: matplotlib loads beside them, the figures are the
    worker's, and metrics.json says so (on the wall clock the supervisor draws them itself)."""
    import json
    import uuid

    from hil.running.multiproc import run_rig
    exp = load_experiment("hgo_sensored_step").truncated(0.3)
    res = run_rig(exp, tmp_path / "r", f"hil_uds:fw{uuid.uuid4().hex[:6]}", figures=True, log=lambda *a: None)
    assert res.metrics["ended"] == "completed"
    assert json.loads((tmp_path / "r" / "metrics.json").read_text())["process"]["figures_by"] == "worker"
    assert all((tmp_path / "r" / f).stat().st_size > 10_000 for f in FIGS)
