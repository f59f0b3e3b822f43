"""No silent loss, no fault from a slow machine (issue 15): the cross-process run's loss accounting
(frames each node sent against the trace), the lockstep's liveness judged by process state, the
logger's look-ahead bounded by its socket. The SocketCAN drop counter and a deliberately tiny
receive buffer are in test_vcan.py."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid

import pytest

from hil.interfaces.rxqovfl import DropWatch
from hil.running import node as node_mod
from hil.running.loss import frame_accounting, loss_line
from hil.running.node import NodeProcess, process_alive, process_state
from hil.running.node_manager import FRAMES_PER_SAMPLE, MIN_LOOKAHEAD, _lookahead

NAMES = {0x40: "BENCH_Adc", 0x90: "TGT_Pwm", 0x701: "BENCH_Status"}


def test_accounting_counts_what_the_trace_lacks_per_id_and_apart_what_no_node_sent():
    sent = {"bench": {"64": 100, "1793": 3}, "target": {"144": 100}, "manager": {}}
    acc = frame_accounting(sent, {0x40: 97, 0x90: 100, 0x701: 3, 0x123: 2}, NAMES, kernel_drops=3)
    assert acc["complete"] is False and acc["lost_total"] == 3 and acc["lost"] == {"BENCH_Adc": 3}
    assert acc["frames_sent"] == 203 and acc["frames_in_trace"] == 202
    assert acc["not_from_the_rig"] == {"0x123": 2}          # a cansend beside the rig: not a loss
    line = loss_line(acc)
    assert "lost 3 of 203" in line and "3 BENCH_Adc" in line and "kernel dropped 3" in line
    ok = frame_accounting(sent, {0x40: 100, 0x90: 100, 0x701: 3}, NAMES, kernel_drops=0)
    assert ok["complete"] is True and ok["lost"] == {} and loss_line(ok) is None


def test_accounting_with_a_node_whose_results_are_missing_is_unknown_not_complete():
    acc = frame_accounting({"bench": {"64": 5}, "target": None}, {0x40: 5}, NAMES)
    assert acc["complete"] is None and "target" in acc["unknown"]
    assert loss_line(acc) == acc["unknown"]


def test_a_kernel_drop_alone_makes_the_trace_incomplete():
    acc = frame_accounting({"bench": {"64": 5}}, {0x40: 5}, NAMES, kernel_drops=1)
    assert acc["complete"] is False


def test_process_state_tells_a_zombie_from_a_live_process():
    assert process_alive(os.getpid()) and process_state(os.getpid()) == "R"
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    end = time.monotonic() + 30
    while process_state(p.pid) != "Z":          # exited, not yet reaped: a zombie, not alive
        assert time.monotonic() < end
        time.sleep(0.01)
    assert not process_alive(p.pid)
    p.wait()
    assert process_state(p.pid) is None and not process_alive(p.pid)


def test_peer_gone_waits_for_a_live_peer_up_to_the_silence_limit(tmp_path, monkeypatch):
    node = NodeProcess.__new__(NodeProcess)
    node.dir = tmp_path
    assert not node.peer_gone("target", 10.0)              # no PID known: only the silence limit
    assert node.peer_gone("target", node_mod.LOCKSTEP_SILENCE)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / "node-pids.json").write_text(json.dumps({"target": os.getpid(), "bench": dead.pid}))
    assert not node.peer_gone("target", 100.0)            # alive (starved, maybe): waited for
    assert node.peer_gone("bench", 0.1)                   # exited: gone at once
    monkeypatch.setattr(node_mod, "LOCKSTEP_SILENCE", 5.0)
    assert node.peer_gone("target", 5.0)


def test_the_look_ahead_fits_half_the_loggers_socket():
    assert _lookahead(None) == node_mod.LOOKAHEAD
    assert _lookahead(DropWatch(4 << 20, 4 << 20)) == node_mod.LOOKAHEAD
    small = DropWatch(200_000, 200_000)
    n = _lookahead(small)
    assert MIN_LOOKAHEAD <= n < node_mod.LOOKAHEAD
    assert n * FRAMES_PER_SAMPLE * 1024 <= small.rcvbuf // 2 or n == MIN_LOOKAHEAD
    assert _lookahead(DropWatch(2048, 2048)) == MIN_LOOKAHEAD


@pytest.mark.slow
def test_a_starved_node_makes_a_lockstep_run_slower_never_a_fault(tmp_path):
    """Each node stopped (SIGSTOP) in turn for longer than every wall-clock timeout (PWM_WAIT,
    HEARTBEAT_TIMEOUT): the others wait for it, the run completes, and its trace holds every
    frame the nodes sent."""
    from test_multiproc import _start_rig
    p, pids = _start_rig(tmp_path, f"hil_uds:t{uuid.uuid4().hex[:8]}", duration=2.0)
    try:
        for role, pause in (("target", 4.5), ("bench", 4.5), ("manager", 3.0)):
            os.kill(pids[role], signal.SIGSTOP)
            time.sleep(pause)
            os.kill(pids[role], signal.SIGCONT)
        out, err = p.communicate(timeout=300)
    finally:
        for pid in pids.values():
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, (out[-2000:], err[-2000:])
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["ended"] == "completed" and m["samples"] == 8000
    assert m["nodes"]["exit_codes"] == {"manager": 0, "target": 0, "bench": 0}
    assert m["trace_complete"] is True and m["frame_loss"]["lost_total"] == 0
    assert m["frame_loss"]["frames_in_trace"] == m["nodes"]["recorder"]["frames"]


@pytest.mark.slow
def test_loss_accounting_of_a_clean_rig_run_is_exact(tmp_path):
    """Every frame the nodes sent is in the trace, counted per ID by the senders."""
    from test_multiproc import short

    from hil.running.multiproc import run_rig
    from hil.traces.readers import read_frames
    res = run_rig(short("hgo_sensored_step", 0.1), tmp_path, f"hil_uds:t{uuid.uuid4().hex[:8]}",
                  log=lambda *a: None)
    m = res.metrics
    assert m["trace_complete"] is True
    in_trace: dict[int, int] = {}
    for f in read_frames(res.trace):
        in_trace[f.arbitration_id] = in_trace.get(f.arbitration_id, 0) + 1
    sent: dict[int, int] = {}
    for role in ("bench", "target", "recorder"):
        for k, v in m["nodes"][role]["frames_sent"].items():
            sent[int(k)] = sent.get(int(k), 0) + v
    assert sent == in_trace            # per ID: the senders' counts are the trace's
    assert m["frame_loss"]["frames_sent"] == sum(in_trace.values()) == m["frame_loss"]["frames_in_trace"]
