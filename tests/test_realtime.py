"""Real time on the wall clock: the OS requests, the timing record, the frame spool, the receive
filters of hil_uds, and a wall-clock rig whose bench, schedule and logger share one process.

No test asserts a timing figure (a busy machine may make any of them): they assert what the run
records, its accounting and its frames."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid

import can
import pytest

import hil.interfaces  # noqa: F401  (registers hil_uds)
from hil.results.wallclock import report_rows, summary_lines
from hil.running.multiproc import processes
from hil.running.realtime import LATENESS_EDGES, Lateness, apply, collector_off, parse_cpus, placement
from hil.traces.spool import CHUNK, FrameSpool


def test_parse_cpus_and_placement():
    assert parse_cpus("auto") is None and parse_cpus("none") == ()
    first = min(os.sched_getaffinity(0))
    assert parse_cpus(str(first)) == (first,)
    for bad in ("x", "0,0", "-1", "4096"):
        with pytest.raises(ValueError, match="--cpus"):
            parse_cpus(bad)
    assert placement(("a", "b"), (1, 0)) == {"a": 1, "b": 0}
    assert placement(("a", "b"), ()) == {"a": None, "b": None}
    allowed = sorted(os.sched_getaffinity(0), reverse=True)      # the highest core first
    auto = placement(("a", "b"), None)
    assert auto == ({"a": allowed[0], "b": allowed[1]} if len(allowed) >= 2 else {"a": None, "b": None})


def test_waits():
    from hil.running.realtime import waits
    cpus = {"bench+manager": 1, "target": None}
    assert waits(cpus, "auto", False) == {"bench+manager": True, "target": False}
    assert waits(cpus, "auto", True) == {"bench+manager": False, "target": False}     # FIFO: sleep
    assert waits(cpus, "poll", True) == {"bench+manager": True, "target": True}
    assert waits(cpus, "sleep", False) == {"bench+manager": False, "target": False}
    with pytest.raises(ValueError, match="--wait"):
        waits(cpus, "spin", False)


def test_processes_merge_the_logger_on_the_wall_clock_only():
    roles = ("manager", "target", "bench")
    assert processes(roles, "wall") == {"bench+manager": ("bench", "manager"), "target": ("target",)}
    assert processes(roles, "lockstep") == {r: (r,) for r in roles}
    assert processes(("manager", "bench"), "wall") == {"bench+manager": ("bench", "manager")}
    assert processes(roles, "wall", logger_in_bench=False) == {r: (r,) for r in roles}


def test_apply_reports_what_it_got_in_a_child():
    """SCHED_FIFO granted or refused with a message naming what it needs; the CPU pinned."""
    cpu = min(os.sched_getaffinity(0))
    code = (f"import json; from hil.running.realtime import apply; print(json.dumps(apply({cpu}, True)))")
    got = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                    check=True).stdout)
    assert got["cpu"] == cpu
    if got["scheduler"] == "other":
        assert any("SCHED_FIFO" in m for m in got["messages"])
    else:
        assert got["scheduler"].startswith("fifo:") and not got["messages"]
    assert apply(None, False)["messages"] == []


def test_collector_off_records_and_restores():
    import gc
    rec: dict = {}
    with collector_off(rec):
        assert not gc.isenabled()
        [object() for _ in range(10)]
    assert gc.isenabled() and rec["gc_collected"] >= 0 and "gc_pending" in rec


def test_wall_clock_record_counts():
    T = 100e-6
    late = [0.0, 0.5e-6, 3e-6, 8e-6, 150e-6, 1.2e-3]    # s
    lat = Lateness(T)
    for x, busy in zip(late, [None, 50e-6, 60e-6, 55e-6, 40e-6, 45e-6], strict=True):
        lat.add(x, busy)
    w = lat.record(2, "queue", {"pwm_missing": 3, "pwm_deferred": 1})
    assert w["samples"] == 6 and w["missed_periods"] == 2 and w["jitter_us_max"] == pytest.approx(1200.0)
    assert w["jitter_us_p50"] == pytest.approx(3.0, rel=0.01)      # the sketch: a value of the data, 0.5 %
    h = w["lateness_histogram"]
    assert h["edges_of_period"] == list(LATENESS_EDGES) and sum(h["counts"]) == 6
    # 0 and 0.5 us in [0, 1 %), 3 us in [2, 5 %), 8 us in [5, 10 %), 150 us in [100, 200 %), 1.2 ms in [10x, inf)
    assert h["counts"] == [2, 0, 1, 1, 0, 0, 0, 1, 0, 0, 1]
    assert w["late_duties"] == {"pwm_updates": 6, "missing": 3, "deferred": 1, "late": 4, "fraction": 4 / 6}
    assert w["sample_work_us"]["max"] == pytest.approx(60.0)
    m = {"wall_clock": w, "realtime": {"fifo_requested": False, "granted": {
        "bench": {"cpu": 0, "scheduler": "other", "messages": ["SCHED_FIFO refused (needs root)"]}}}}
    text = "\n".join(summary_lines(m))
    assert "2 missed periods of 6" in text and "4 of 6 PWM updates (66.67 %)" in text
    assert "SCHED_FIFO refused" in text and "bench cpu 0, other, sleeping" in text
    rows, hist = report_rows(m)
    assert ["missed_periods", 2] in rows and sum(c for _, c in hist) == 6
    assert summary_lines({}) == []


def test_spool_round_trip(tmp_path):
    """Every frame back, in order, with its flags and payload (trailing zero bytes too), across
    chunk files, which are removed once read."""
    sp = FrameSpool(tmp_path / "spool")
    msgs = []
    for i in range(CHUNK + 10):
        n = (0, 1, 8, 12, 64)[i % 5]
        data = bytes([(i + j) % 256 for j in range(n - 1)]) + (b"\0" if n else b"")
        m = can.Message(timestamp=1000.0 + i * 1e-4, arbitration_id=(i * 7) % 2048, data=data, is_fd=n > 8,
                        bitrate_switch=n > 8 and i % 2 == 0, is_extended_id=i % 11 == 0, is_rx=i % 3 != 0,
                        dlc=can.util.len2dlc(n), check=False)
        msgs.append(m)
        sp.append(m)
    assert len(sp) == CHUNK + 10        # the first chunk in a file (written by the helper thread), 10 frames in memory
    back = [m for batch in sp.replay(1000) for m in batch]
    assert len(back) == len(msgs)
    for a, b in zip(msgs, back, strict=True):
        assert (a.timestamp, a.arbitration_id, bytes(a.data), a.is_fd, a.bitrate_switch, a.is_extended_id,
                a.is_rx, a.dlc) == (b.timestamp, b.arbitration_id, bytes(b.data), b.is_fd, b.bitrate_switch,
                                    b.is_extended_id, b.is_rx, b.dlc)
    assert not (tmp_path / "spool").exists()


def test_uds_filters_drop_before_a_message():
    ch = f"flt{uuid.uuid4().hex[:8]}"
    a = can.Bus(interface="hil_uds", channel=ch)
    b = can.Bus(interface="hil_uds", channel=ch, can_filters=[{"can_id": 0x10, "can_mask": 0x7FF, "extended": False}])
    c = can.Bus(interface="hil_uds", channel=ch, can_filters=[{"can_id": 0x10, "can_mask": 0x7F0, "extended": False}])
    try:
        for aid, ext in ((0x11, False), (0x10, False), (0x10, True), (0x12, False)):
            a.send(can.Message(arbitration_id=aid, data=b"x", is_extended_id=ext))
        got = []
        while (m := b.recv(0.2)) is not None:
            got.append((m.arbitration_id, m.is_extended_id))
        assert got == [(0x10, False)]
        # not even delivered: the filtered bus's socket got only its frame (the senders read its .ids)
        assert b._path + ".ids" in [str(x) for x in b._dir.iterdir()]
        assert a._accepts[b._path] == frozenset({0x10})
        masked = []                 # a mask that is not exact: python-can's software filter
        while (m := c.recv(0.2)) is not None:
            masked.append(m.arbitration_id)
        assert masked == [0x11, 0x10, 0x12]
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def _hgo(duration: float):
    from hil import load_experiment
    return load_experiment("hgo_sensored_step").truncated(duration).with_changes(can={"wire_time": False})


@pytest.mark.slow
@pytest.mark.parametrize("in_bench", [True, False], ids=["logger-in-bench", "three-processes"])
def test_wall_clock_rig_logs_every_frame(tmp_path, in_bench):
    """The wall-clock rig, with the logger in the bench's process (the default) or in its own:
    every frame the nodes sent is in the trace, the timing record is complete, the spool is gone."""
    from collections import Counter

    from hil.running.multiproc import run_rig
    from hil.traces.readers import read_frames
    r = run_rig(_hgo(0.4), tmp_path, f"hil_uds:t{uuid.uuid4().hex[:8]}", clock="wall", log=lambda *a: None,
                logger_in_bench=in_bench)
    m = r.metrics
    procs = m["realtime"]["processes"]
    pids = json.loads((tmp_path / "node-pids.json").read_text())
    if in_bench:
        assert procs == {"bench+manager": ["bench", "manager"], "target": ["target"]}
        assert pids["bench"] == pids["manager"] != pids["target"]
        assert m["nodes"]["bench"]["logger"]["spooled_frames"] > 0
        assert m["nodes"]["recorder"]["logger"]["trace_written_after_s"] >= 0
    else:
        assert len(set(pids.values())) == 3 and len(procs) == 3
    assert not (tmp_path / "node-manager-spool").exists()
    loss = m["frame_loss"]
    assert loss["complete"] is True and loss["lost_total"] == 0, loss
    in_trace = Counter(f.arbitration_id for f in read_frames(r.trace))
    assert sum(in_trace.values()) == loss["frames_sent"] == m["nodes"]["recorder"]["frames"]
    # the target's receive filters: only the messages it reads reached it, not the ground truth
    from dbc.codec import RigCodec
    codec = RigCodec()
    reads = sum(in_trace[codec[n].frame_id] for n in ("BENCH_Adc", "BENCH_Aux", "BENCH_Meas", "BENCH_Status",
                                                      "HIL_Status", "HIL_Ref", "HIL_Param"))
    got = m["nodes"]["target"]["frames_received"]
    assert 0 < got <= reads < in_trace[codec["BENCH_Truth"].frame_id] + got
    w = m["wall_clock"]
    assert sum(w["lateness_histogram"]["counts"]) == w["samples"]
    # the paced starts are the samples done, plus on an early end (SAFE under load: seen once in CI,
    # 1503 against 1502) the start of the sample that ended the run, which is not counted as done
    extra = w["samples"] - m["samples"]
    assert extra == 0 if m["ended"] == "completed" else extra in (0, 1), (extra, m["ended"])
    d = w["late_duties"]
    assert d["late"] == d["missing"] + d["deferred"] == m["nodes"]["bench"]["pwm_missing"] + m["nodes"]["bench"][
        "pwm_deferred"]
    assert set(m["realtime"]["granted"]) == {"bench", "target"}
    pinned = {p: c is not None for p, c in m["realtime"]["cpus"].items()}
    assert m["realtime"]["polling"] == pinned        # auto: a process with a core of its own polls
    assert "Sample start lateness" in (tmp_path / "report.html").read_text() if (tmp_path / "report.html").exists() \
        else True


@pytest.mark.slow
@pytest.mark.interpreter
def test_interrupted_wall_clock_rig_keeps_every_frame(tmp_path):
    """Ctrl-C in a wall-clock run with the logger in the bench's process: the frames spooled so far
    are written, the trace is complete, no traceback."""
    import signal
    import time

    from hil.traces.readers import read_frames
    p = subprocess.Popen([sys.executable, "-m", "hil", "rig", "hgo_sensored_step", "--bus",
                          f"hil_uds:t{uuid.uuid4().hex[:8]}", "--out", str(tmp_path), "--duration", "30",
                          "--no-figures", "--no-report", "--clock", "wall"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 60
    while not (tmp_path / "node-bench.started").exists():
        assert time.monotonic() < end and p.poll() is None, p.communicate()
        time.sleep(0.05)
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=90)
    assert p.returncode == 130 and "Traceback" not in out + err, (p.returncode, out[-1500:], err[-1500:])
    m = json.loads((tmp_path / "metrics.json").read_text())
    loss = m["frame_loss"]
    assert m["ended"] == "interrupted" and loss["complete"] is True, (loss["lost"], loss.get("unknown"),
                                                                      m["nodes"]["exit_codes"])
    assert len(list(read_frames(tmp_path / "trace.blf"))) == m["nodes"]["recorder"]["frames"] > 1000
    assert not (tmp_path / "node-manager-spool").exists()


def test_realtime_options_are_checked(tmp_path):
    from hil.errors import HilError
    from hil.running.multiproc import run_rig
    with pytest.raises(HilError, match="--realtime: only with --clock wall"):
        run_rig(_hgo(0.1), tmp_path, "hil_uds:x", realtime=True, log=lambda *a: None)
    p = subprocess.run([sys.executable, "-m", "hil", "rig", "hgo_sensored_step", "--bus", "hil_uds:x",
                        "--clock", "wall", "--cpus", "0,0", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "--cpus" in p.stderr and "distinct" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.slow
def test_a_full_disk_stops_a_wall_clock_run_and_keeps_what_it_spooled(tmp_path):
    """Every file limited to 2 MB (as a full disk refuses the next block): the spool's first chunk
    (5.2 MB) cannot be written; the run stops at once, names the file, exits 2 without a
    traceback, and the frames the spool still holds in memory go to the trace: none lost."""
    import resource
    import signal

    from hil.traces.readers import read_frames

    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (2 << 20, 2 << 20))
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "hil", "rig", "eckf_sensored_step", "--bus",
                        f"hil_uds:w{uuid.uuid4().hex[:8]}", "--duration", "3", "--out", str(out), "--no-report",
                        "--no-figures", "--clock", "wall"], preexec_fn=limit, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 2 and "Traceback" not in r.stdout + r.stderr, r.stderr
    assert "spooling the frames" in r.stderr and "spool-00000.npy: File too large" in r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["ended"] == "write_error" and m["samples"] < 30000
    assert sum(1 for _ in read_frames(out / "trace.blf")) == m["nodes"]["recorder"]["frames"] > 60000
    assert m["frame_loss"]["lost_total"] == 0


@pytest.mark.slow
def test_logger_in_the_bench_in_lockstep_gives_the_one_process_signals(tmp_path):
    """The bench's process with the schedule and the logger works in lockstep too (an option,
    ``logger_in_bench``): the decoded signals equal the one-process run's, bit for bit."""
    from test_multiproc import same_signals, short

    from hil.running.inprocess import run_experiment
    from hil.running.multiproc import run_rig
    exp = short("hgo_sensored_step", 0.3)
    one = run_experiment(exp, tmp_path / "one")
    r = run_rig(exp, tmp_path / "rig", f"hil_uds:t{uuid.uuid4().hex[:8]}", logger_in_bench=True, log=lambda *a: None)
    assert r.metrics["ended"] == "completed" and r.metrics["trace_complete"] is True
    assert "realtime" not in r.metrics      # lockstep: no OS requests
    assert same_signals(r.signals, one.signals) == []


@pytest.mark.slow
def test_hil_rig_on_the_wall_clock_in_one_command(tmp_path):
    """``hil rig EXPERIMENT --clock wall``: no bus to name (a hil_uds channel of its own); the
    timing summary printed and in the report (whether this machine holds the rate is a
    measurement, benchmarks/realtime_wall.py)."""
    p = subprocess.run([sys.executable, "-m", "hil", "rig", "hgo_sensored_step", "--clock", "wall", "--duration",
                        "0.3", "--out", str(tmp_path), "--no-figures"], capture_output=True, text=True, timeout=300)
    assert p.returncode in (0, 1) and "Traceback" not in p.stdout + p.stderr, p.stderr
    assert "on hil_uds:rig" in p.stdout and "late duties:" in p.stdout and "lateness histogram:" in p.stdout
    assert "processes: bench cpu" in p.stdout
    html = (tmp_path / "report.html").read_text()
    assert "Wall clock" in html and "Sample start lateness" in html and "late duties" in html
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["frame_loss"]["lost_total"] == 0


@pytest.mark.slow
def test_the_supervisor_waits_while_the_trace_is_written(tmp_path):
    """A node that failed makes the supervisor stop the others after a grace time, but not the
    bench's process while it writes the trace after its loop (``node-manager.writing``)."""
    import time

    from hil.running.multiproc import _supervise
    from hil.running.node_bench_logger import WRITING
    (tmp_path / "node-bench.started").touch()           # running: the grace is 2 HEARTBEAT_TIMEOUT + 3 s
    (tmp_path / WRITING).touch()
    procs = {"target": subprocess.Popen([sys.executable, "-c", "raise SystemExit(3)"]),
             "bench+manager": subprocess.Popen([sys.executable, "-c", "import time; time.sleep(9)"])}
    t0 = time.monotonic()
    ended = _supervise(procs, tmp_path, 60.0, time.perf_counter(), lambda *a: None, every=0.05)
    assert ended == "completed" and procs["bench+manager"].returncode == 0      # not terminated at 7 s
    assert time.monotonic() - t0 >= 8.5
