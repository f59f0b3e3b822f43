"""Reports, comparisons, trace plots and exports, replay."""

from __future__ import annotations

import subprocess
import sys
import threading
import uuid

import can
import numpy as np
import pytest

from hil import Experiment, load_experiment
from hil.results.report import write_comparison, write_report
from hil.results.signals import read_signals
from hil.running.inprocess import run_experiment
from hil.running.sweep import run_sweep
from hil.traces.readers import read_frames, trace_signals


def hil(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil", *map(str, args)], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("rep")
    hgo = run_experiment(load_experiment("hgo_fig3_4").truncated(1.4), base / "hgo", figures=True)
    eckf = run_experiment(load_experiment("eckf_sensored_step").truncated(0.3), base / "eckf", figures=True)
    return hgo, eckf


@pytest.mark.slow
def test_report_of_a_paper_preset(runs):
    hgo, _ = runs
    page = write_report(hgo.out_dir).read_text()
    assert page.startswith("<!doctype html>") and "http" not in page.split("<body>")[1][:2000]
    assert page.count('src="data:image/png;base64,') >= 5          # speed, flux, currents, torque, duties
    for heading in ("Summary", "Estimation errors", "Transients", "Estimator step time", "The paper's figures",
                    "Configuration"):
        assert f"<h2>{heading}" in page, heading
    assert "hgo_error_below_rad_s" in page and "real-time factor" in page
    m = hgo.metrics["estimation"]["windows"]["before"]["hgo"]["speed_error"]["mean"]
    assert f"{m:.4g}" in page                                       # the metrics table holds the run's numbers


@pytest.mark.slow
def test_cli_run_writes_the_report_and_no_report_skips_it(tmp_path):
    r = hil("run", "hgo_sensored_step", "--duration", "0.1", "--out", tmp_path / "a")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "a" / "report.html").exists()
    r = hil("run", "hgo_sensored_step", "--duration", "0.1", "--out", tmp_path / "b", "--no-report")
    assert r.returncode == 0 and not (tmp_path / "b" / "report.html").exists()
    r = hil("report", tmp_path / "nothing")
    assert r.returncode == 2 and "no such run directory" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_sweep_report_links_its_variants(tmp_path):
    d = load_experiment("hgo_theta").truncated(0.6).to_dict()
    d["sweep"] = {"grid": {"target.estimator_options.hgo.theta": [20.0, 40.0]}}
    d["metrics"]["windows"] = {"w": [0.5, 0.6]}
    run_sweep(Experiment.from_dict(d), tmp_path, figures=True, log=lambda *a: None)
    page = write_report(tmp_path).read_text()
    assert "sweep of 2 runs" in page and "<h2>Runs" in page and "theta=40.0" in page
    assert page.count("/report.html") == 2


def test_compare_two_runs(runs, tmp_path):
    hgo, eckf = runs
    page = write_comparison([hgo.out_dir, eckf.out_dir], tmp_path / "c.html").read_text()
    assert "Metrics (steady samples)" in page and 'src="data:image/png;base64,' in page
    assert "hgo" in page and "eckf" in page and (tmp_path / "c.png").exists()     # named after the page


@pytest.mark.parametrize("fmt", ["blf", "asc", "log"])
def test_trace_decodes_to_the_same_signals(tmp_path, fmt):
    """Any trace the rig can read decodes to the run's own signal table, on the experiment's time."""
    r = run_experiment(load_experiment("hgo_sensored_step").truncated(0.1), tmp_path, trace_format=fmt)
    sig, T_s = trace_signals(r.trace)
    assert T_s == pytest.approx(2.5e-4)
    for k in ("t", "Tru_Speed", "Tel_SpeedMeas", "Pwm_DutyA", "Ref_Speed", "Meas_Ia"):
        assert np.allclose(sig[k], r.signals[k], equal_nan=True, rtol=1e-9, atol=1e-9), k


@pytest.mark.slow
def test_plot_and_export(runs, tmp_path):
    hgo, _ = runs
    r = hil("plot", hgo.trace, "Tru_Speed", "Tel_SpeedEst", "--out", tmp_path / "p.png",
            "--export", tmp_path / "s.csv")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "p.png").stat().st_size > 10_000
    csv = read_signals(tmp_path / "s.csv")
    assert np.allclose(csv["Tru_Speed"], hgo.signals["Tru_Speed"], rtol=1e-8, atol=1e-8)
    r = hil("plot", hgo.trace, "No_Such_Signal")
    assert r.returncode == 2 and "unknown signal" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("fmt, module", [("parquet", "pyarrow"), ("mf4", "asammdf")])
def test_export_optional_formats(runs, tmp_path, fmt, module):
    pytest.importorskip(module)
    hgo, _ = runs
    out = tmp_path / f"s.{fmt}"
    r = hil("plot", hgo.trace, "--export", out)
    assert r.returncode == 0, r.stderr
    if fmt == "parquet":
        assert np.allclose(read_signals(out)["Tru_Speed"], hgo.signals["Tru_Speed"])
    else:
        from asammdf import MDF
        with MDF(out) as mdf:
            assert np.allclose(mdf.get("Tru_Speed").samples, hgo.signals["Tru_Speed"], equal_nan=True)


def test_run_writes_its_signals_as_mf4(tmp_path):
    pytest.importorskip("asammdf")
    out = tmp_path / "r"
    r = hil("run", "eckf_sensored_step", "--duration", "0.02", "--signals-format", "mf4", "--out", out,
            "--no-figures", "--no-report", "--no-progress")
    assert r.returncode == 0, r.stderr
    sig = read_signals(out / "signals.mf4")
    assert len(sig["Tru_Speed"]) == 200 and np.isfinite(sig["Tru_Speed"]).all()


def test_replay_onto_a_bus(runs):
    hgo, _ = runs
    ch = f"r{uuid.uuid4().hex[:8]}"
    want = [(f.arbitration_id, bytes(f.data)) for f in read_frames(hgo.trace) if f.arbitration_id in (0x40, 0x100)]
    got = []
    with can.Bus(interface="hil_uds", channel=ch) as rx:
        def take():     # the first frame waits for the replay process to start (a busy machine: seconds)
            while len(got) < len(want):
                m = rx.recv(60.0 if not got else 5.0)
                if m is None:
                    return
                got.append((m.arbitration_id, bytes(m.data)))
        t = threading.Thread(target=take)
        t.start()
        r = hil("replay", hgo.trace, "--bus", f"hil_uds:{ch}", "--id", "BENCH_Adc", "--id", "HIL_Ref", "--fast")
        t.join(90)
    assert r.returncode == 0, r.stderr
    assert got == want
