"""Sweeps on Dask distributed: the same summary and traces in process, on a local cluster and on a
scheduler started with Dask's own command lines; failures and lost workers; the CLI's checks."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil import Experiment
from hil.cli import main
from hil.running.sweep import run_sweep
from hil.running.sweep_tasks import VariantResult, comparable

distributed = pytest.importorskip("distributed")

BIN = Path(sys.executable).parent


def _base(**over):
    d = {"name": "dk", "board": "DS1104", "motor": "wang2016", "duration": 0.25, "seed": 4,
         "target": {"fluxing_time": 0.05, "estimators": ["current_model"], "report_timing": False},
         "metrics": {"windows": {"w": [0.15, 0.25]}},
         "schedule": [{"t": 0.0, "mode": "RUN", "flux": 0.5578, "speed": 0.0}, {"t": 0.05, "speed": 10.0}]}
    d.update(over)
    return d


SWEEP_TOML = """name = "dk"
board = "DS1104"
motor = "wang2016"
duration = 0.25
[target]
fluxing_time = 0.05
estimators = ["current_model"]
report_timing = false
[sweep]
variants = [{ label = "a", set = {} }, { label = "b", set = {} }, { label = "c", set = { seed = 2 } }]
[[schedule]]
t = 0.0
mode = "RUN"
flux = 0.5578
speed = 10.0
"""


def _quiet(*a):
    pass


@pytest.mark.slow
def test_a_local_cluster_gives_the_in_process_summary_and_the_same_traces(tmp_path):
    from hil.running.sweep_exec import OnDask
    exp = Experiment.from_dict(_base(sweep={
        "grid": {"target.model.R_R": [1.0, 1.5]},
        "monte_carlo": {"n": 2, "seed": 5, "vary": {"sensors.current_noise": {"uniform": [0.0, 0.02]}}}}))
    a = run_sweep(exp, tmp_path / "a", log=_quiet)
    ex = OnDask(workers=2)
    try:
        b = run_sweep(exp, tmp_path / "b", executor=ex, log=_quiet)
    finally:
        ex.close()
    assert b.summary["execution"]["mode"] == "local cluster" and b.summary["execution"]["workers"] == 2
    assert comparable(a.summary) == comparable(b.summary)
    assert json.loads((tmp_path / "b" / "metrics.json").read_text())["rows"] == json.loads(
        json.dumps(b.summary["rows"], default=float))
    assert [r["label"] for r in a.summary["rows"]] == ["R_R=1.0 #0", "R_R=1.0 #1", "R_R=1.5 #0", "R_R=1.5 #1"]
    for r in a.summary["rows"]:
        assert (tmp_path / "a" / r["dir"] / "trace.blf").read_bytes() == (
            tmp_path / "b" / r["dir"] / "trace.blf").read_bytes()
    # the detuned model's flux error is there in both (the study measured something)
    assert abs(a.summary["rows"][2]["errors"]["current_model"]["flux_mean"]) > 5 * abs(
        a.summary["rows"][0]["errors"]["current_model"]["flux_mean"])


def test_a_failing_variant_is_reported_and_the_others_complete(tmp_path, monkeypatch, capsys):
    import hil.running.inprocess as inprocess
    real = inprocess.run_experiment

    def flaky(exp, out_dir, **kw):
        if "b" in exp.name:
            raise MemoryError("no room for this one")
        return real(exp, out_dir, **kw)

    monkeypatch.setattr(inprocess, "run_experiment", flaky)
    path = tmp_path / "sw.toml"
    path.write_text(SWEEP_TOML)
    rc = main(["run", str(path), "--out", str(tmp_path / "o"), "--workers", "1", "--no-report", "--no-figures"])
    err = capsys.readouterr().err
    assert rc == 1 and "1 of 3 runs failed: b: MemoryError: no room for this one" in err
    s = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert s["failed"] == ["b"] and [r["ended"] for r in s["rows"]] == ["completed", "failed", "completed"]
    assert "MemoryError" in (tmp_path / "o" / "01_b" / "error.txt").read_text()
    assert (tmp_path / "o" / "02_c" / "trace.blf").exists()


def _dies_once(task, out_dir):
    """A task whose first attempt kills its worker process (a lost machine)."""
    marker = Path(task.run_kw["marker"]) / f"attempt-{task.index}"
    if not marker.exists():
        marker.write_text("died\n")
        os._exit(1)
    return VariantResult(task.index, row={"label": task.label, "errors": {}, "ended": "completed"})


@pytest.mark.slow
def test_a_lost_worker_s_task_is_retried_and_one_whose_workers_all_died_is_reported(tmp_path):
    import cloudpickle

    from hil.running.sweep_exec import OnDask
    from hil.running.sweep_tasks import VariantTask
    cloudpickle.register_pickle_by_value(sys.modules[__name__])    # the workers do not import the tests
    exp = Experiment.from_dict(_base())
    tasks = [VariantTask(i, f"v{i}", {}, {}, exp, f"{i:02d}_v{i}", None, {"marker": str(tmp_path)}) for i in range(3)]
    got: list[VariantResult] = []
    ex = OnDask(workers=2)      # Dask's default: a task may see 3 workers die before it counts as failed
    try:
        ex.map(tasks, tmp_path, got.append, fn=_dies_once)
    finally:
        ex.close()
    assert sorted(r.index for r in got) == [0, 1, 2] and all(r.error is None for r in got)
    assert all((tmp_path / f"attempt-{i}").exists() for i in range(3))    # each died once, then ran

    class Lost:     # what Dask's future gives when every worker that ran the task died
        def result(self):
            raise distributed.scheduler.KilledWorker("hil-variant-0", "tcp://127.0.0.1:1", 3)
    lost = [OnDask._result(Lost(), tasks[0])]
    assert len(lost) == 1 and "its worker died each time" in lost[0].error


def _quick(task, out_dir):
    """A task that returns at once and leaves a mark that it ran."""
    (Path(task.run_kw["marker"]) / f"done-{task.index}").write_text("done\n")
    return VariantResult(task.index, row={"label": task.label, "errors": {}, "ended": "completed"})


@pytest.mark.slow
def test_a_ctrl_c_keeps_every_run_that_finished_before_it(tmp_path):
    """A Ctrl-C while the first result is handled: the runs that had finished by then (all four
    in flight, here) are kept, not only the one being handled."""
    import cloudpickle

    from hil.running.sweep_exec import OnDask
    from hil.running.sweep_tasks import VariantTask
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    exp = Experiment.from_dict(_base())
    tasks = [VariantTask(i, f"v{i}", {}, {}, exp, f"{i:02d}_v{i}", None, {"marker": str(tmp_path)}) for i in range(4)]
    got: list[VariantResult] = []

    def on_result(res):
        got.append(res)
        if len(got) == 1:           # the other three finish, then the Ctrl-C comes
            t0 = time.monotonic()
            while len(list(tmp_path.glob("done-*"))) < 4 and time.monotonic() - t0 < 120:
                time.sleep(0.05)
            time.sleep(1.0)         # their results reach the client
            raise KeyboardInterrupt
    ex = OnDask(workers=2)          # a window of 4 tasks: all in flight at once
    try:
        with pytest.raises(KeyboardInterrupt):
            ex.map(tasks, tmp_path, on_result, fn=_quick)
    finally:
        ex.close()
    assert sorted(r.index for r in got) == [0, 1, 2, 3]


def _wait_for(path: Path, procs: list[subprocess.Popen], timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while not path.exists():
        if any(p.poll() is not None for p in procs) or time.monotonic() - t0 > timeout:
            raise AssertionError(f"the Dask processes did not start: {[p.poll() for p in procs]}")
        time.sleep(0.2)


@pytest.mark.slow
def test_a_preset_sweep_on_a_scheduler_and_workers_started_with_dasks_command_lines(tmp_path):
    """``dask scheduler`` and two ``dask worker`` on localhost; ``hil run --scheduler`` gives the
    summary of the in-process run, with the files transferred back and with ``--shared``."""
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--scheduler-file", str(sched_file), "--port", "0",
                               "--no-dashboard", "--host", "127.0.0.1"], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        _wait_for(sched_file, procs)
        address = json.loads(sched_file.read_text())["address"]
        for _ in range(2):
            procs.append(subprocess.Popen([str(BIN / "dask"), "worker", address, "--nthreads", "1",
                                           "--no-dashboard", "--host", "127.0.0.1"], env=env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client
        with Client(address, timeout="60s") as c:
            c.wait_for_workers(2, timeout=120)
        common = ["hgo_theta", "--duration", "0.8", "--no-report", "--no-figures", "--no-progress"]
        outs, printed = {}, {}
        for name, extra in (("local", ["--workers", "1"]), ("remote", ["--scheduler", address]),
                            ("shared", ["--scheduler", address, "--shared"])):
            r = subprocess.run([str(BIN / "hil"), "run", *common, "--out", str(tmp_path / name), *extra],
                               capture_output=True, text=True, timeout=600)
            assert r.returncode == 0, r.stderr
            outs[name], printed[name] = json.loads((tmp_path / name / "metrics.json").read_text()), r.stdout
        assert "on a Dask scheduler at" in printed["remote"]
        assert "with 2 workers; files transferred" in printed["remote"]
        assert outs["remote"]["execution"]["mode"] == "scheduler" and outs["remote"]["execution"]["workers"] == 2
        assert outs["remote"]["execution"]["storage"] == "transferred"
        assert outs["shared"]["execution"]["storage"] == "shared"
        assert comparable(outs["local"]) == comparable(outs["remote"]) == comparable(outs["shared"])
        rows = outs["local"]["rows"]
        assert len(rows) == 4 and all(r["errors"]["hgo"]["speed_mean"] is not None for r in rows)
        for name in ("remote", "shared"):     # every variant's files are there (transferred, or written there)
            for r in rows:
                assert (tmp_path / name / r["dir"] / "trace.blf").stat().st_size > 10_000
                assert json.loads((tmp_path / name / r["dir"] / "metrics.json").read_text())["ended"] == "completed"
        assert not list((tmp_path / "shared").glob(".hil-probe-*"))
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()


@pytest.mark.parametrize("args, message", [
    (["hgo_sensored_step", "--workers", "2"], "--workers: .* is a single run, not a sweep"),
    (["hgo_theta", "--workers", "0"], "--workers 0: expected at least 1"),
    (["hgo_theta", "--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"], "choose one"),
    (["hgo_theta", "--shared"], "--shared goes with --scheduler"),
    (["hgo_theta", "--scheduler", "http://x"], "expected a Dask address"),
    (["hgo_theta", "--scheduler", "tcp://127.0.0.1:abc"], "expected a Dask address"),
    (["hgo_theta", "--scheduler", "tcp://127.0.0.1:99999"], "expected a Dask address"),
    (["hgo_theta", "--scheduler", "inproc://x"], "expected a Dask address"),
])
def test_bad_sweep_options_are_refused_before_anything_is_written(args, message, tmp_path, capsys):
    assert main(["run", *args, "--out", str(tmp_path / "o")]) == 2
    import re
    assert re.search(message, capsys.readouterr().err)
    assert not (tmp_path / "o").exists()


def test_an_unreachable_scheduler_is_a_clear_error(tmp_path, capsys, monkeypatch):
    import hil.running.sweep_exec as sweep_exec
    monkeypatch.setattr(sweep_exec, "CONNECT_TIMEOUT", "2s")
    assert main(["run", "hgo_theta", "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "o")]) == 2
    assert "cannot connect to the Dask scheduler at tcp://127.0.0.1:9" in capsys.readouterr().err


def test_a_refused_cluster_leaves_the_earlier_sweep_as_it_was(tmp_path):
    """The workers are checked (versions, shared storage) before anything of the earlier sweep
    in the output directory is removed."""
    from hil.errors import HilError
    from hil.running.sweep_exec import OnDask
    exp = Experiment.from_dict(_base(duration=0.1, metrics={}, sweep={"variants": [{"label": "a", "set": {}}]}))
    run_sweep(exp, tmp_path, log=_quiet)
    before = (tmp_path / "metrics.json").read_bytes()

    class Refused(OnDask):
        def __init__(self):
            pass

        def check(self, out_dir):
            raise HilError("Dask worker tcp://x runs sensorless-hil-rig 0.0")

        def describe(self):
            return {"mode": "scheduler", "workers": 1}

    with pytest.raises(HilError, match="runs sensorless-hil-rig"):
        run_sweep(exp, tmp_path, executor=Refused(), log=_quiet)
    assert (tmp_path / "metrics.json").read_bytes() == before and (tmp_path / "00_a" / "trace.blf").exists()


def test_without_dask_a_sweep_runs_in_process_and_says_so(tmp_path, monkeypatch, capsys):
    import hil.running.sweep_exec as sweep_exec
    monkeypatch.setattr(sweep_exec, "dask_available", lambda: False)
    path = tmp_path / "sw.toml"
    path.write_text(SWEEP_TOML.replace(', { label = "c", set = { seed = 2 } }', ""))
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--no-report", "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert "Dask is not installed (pip install '.[cluster]'): the runs go one after another in this process" in out
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["execution"]["mode"] == "in-process"
    assert main(["run", str(path), "--out", str(tmp_path / "p"), "--workers", "2"]) == 2
    assert "--workers 2 needs Dask" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.interpreter
def test_ctrl_c_on_a_local_cluster_keeps_the_finished_variants_and_prints_no_traceback(tmp_path):
    """Ctrl-C in a terminal goes to the whole process group: the client, and the cluster's workers
    (which start with SIGINT ignored). The sweep stops with status 130, no traceback, and every
    variant that finished is in the summary (its row, its run directory)."""
    variants = ", ".join(f'{{ label = "v{i}", set = {{ seed = {i + 1} }} }}' for i in range(16))
    f = tmp_path / "dk.toml"
    f.write_text(SWEEP_TOML.replace(
        'variants = [{ label = "a", set = {} }, { label = "b", set = {} }, { label = "c", set = { seed = 2 } }]',
        f"variants = [{variants}]"))
    out = tmp_path / "out"
    p = subprocess.Popen([sys.executable, "-m", "hil", "run", str(f), "--workers", "2", "--out", str(out),
                          "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    lines = []
    try:
        for line in p.stdout:       # the first finished variants, then Ctrl-C to the process group
            lines.append(line)
            if sum("] v" in x for x in lines) >= 2:
                os.killpg(p.pid, 2)
                break
        rest, err = p.communicate(timeout=180)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, 9)
    text = "".join(lines) + rest
    assert p.returncode == 130, (p.returncode, text, err)
    assert "Traceback" not in text + err, text + err
    done = [x for x in text.splitlines() if x.strip().startswith("[") and "] v" in x]
    summary = json.loads((out / "metrics.json").read_text())
    assert summary["ended"] == "interrupted"
    assert 2 <= summary["done"] == len(summary["rows"]) == len(done) < 16
    for r in summary["rows"]:
        assert (out / r["dir"] / "trace.blf").stat().st_size > 0
