"""Bring your own target (issue 16): ``hil bench`` with a target that is not the rig's, written only
with python-can and cantools (examples/foreign-target/vf_target.py, an open-loop V/f drive), in
both clock modes; and ``hil bench`` + ``hil target`` as two commands."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from hil.results.signals import read_signals

ROOT = Path(__file__).resolve().parents[1]
VF = ROOT / "examples" / "foreign-target" / "vf_target.py"
F_HZ, P = 10.0, 2          # the V/f's final frequency, the wang2016 motor's pole pairs
W_SYNC = 2 * math.pi * F_HZ / P


def _hil(*args: str) -> list[str]:
    return [sys.executable, "-m", "hil", *args]


def _bench_and(target_cmd: list[str], tmp: Path, bus: str, clock: str, duration: float = 1.2) -> tuple:
    out = tmp / f"bench-{clock}"
    bench = subprocess.Popen(_hil("bench", "hgo_sensored_step", "--bus", bus, "--clock", clock, "--duration",
                                  str(duration), "--out", str(out), "--no-figures", "--no-report"),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    target = subprocess.Popen(target_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # Start-up is not under test: in the vcan guest each process takes about 8 s to import (measured
    # here), and a CI guest 2-3 times that, so the bench is waited for as long as it runs (900 s at
    # most), and the target for 60 s after the bench has ended (it ends on the bench's DONE, or 30 s
    # after the bench went quiet).
    try:
        b_out, b_err = bench.communicate(timeout=900)
    except subprocess.TimeoutExpired:
        bench.kill()
        target.kill()
        bench.communicate()
        target.communicate()
        raise
    try:
        t_out, t_err = target.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        target.kill()
        t_out, t_err = target.communicate()
        t_err += "\n(the test killed the target: still running 60 s after the bench ended)"
    done = subprocess.CompletedProcess(target_cmd, target.returncode, t_out, t_err)
    return bench.returncode, b_out + b_err, done, out


def _vf(bus: str) -> list[str]:
    """The foreign target's command: no project import, only the DBC file and the bus name."""
    return [sys.executable, str(VF), "--bus", bus, "--dbc", str(ROOT / "dbc" / "rig.dbc"), "--fs", "4000",
            "--f", str(F_HZ), "--ramp", "0.5"]


def test_the_foreign_target_imports_nothing_of_the_rig():
    src = VF.read_text()
    imports = {line.split()[1].split(".")[0] for line in src.splitlines() if line.startswith(("import ", "from "))}
    assert imports <= {"__future__", "argparse", "math", "sys", "time", "can", "cantools"}


@pytest.mark.slow
def test_a_foreign_v_f_target_drives_the_bench_in_lockstep(tmp_path):
    """The motor follows the V/f's frequency: at the end (0.7 s after the ramp) within 3 % below
    the synchronous speed 2 pi 10 / 2 = 31.4 rad/s (no load: a slip of a few tenths of a rad/s,
    measured 31.23), and never above it; every sample had its duties in time."""
    bus = f"hil_uds:f{uuid.uuid4().hex[:8]}"
    rc, said, target, out = _bench_and(_vf(bus), tmp_path, bus, "lockstep")
    assert rc == 0, said
    assert target.returncode == 0, target.stderr
    assert "vf_target: 4800 duty frames" in target.stdout
    w = read_signals(out / "signals.npz")["Tru_Speed"]
    assert len(w) == 4800
    assert 0.97 * W_SYNC < w[-400:].mean() < W_SYNC
    m = json.loads((out / "metrics.json").read_text())
    assert m["target"] == "external" and "external_target" in m["frame_loss"]
    assert m["frame_loss"]["not_from_the_rig"]["TGT_Pwm"] == 4800
    assert m["nodes"]["bench"].get("pwm_missing", 0) == 0


@pytest.mark.slow
def test_a_foreign_v_f_target_on_the_wall_clock(tmp_path):
    """On the wall clock the bench does not wait: what a busy machine does to the timing (late or
    missing duties, a 50 ms gap that sends the bench SAFE) is the measurement, not a failure.
    What must hold: the run ends as the protocol says (completed, or fault after a gap), the
    target's duties reached the bench (at least half the samples run had theirs in the trace), and
    a completed run drove the motor forward (measured here unloaded: 31.23 rad/s at the end on a
    quiet machine). With the 2 cores loaded, the duties come late and are held over several
    periods, so the voltage vector stalls and jumps. Measured then: 11.2 rad/s, still
    accelerating, with three test suites running; overshoots past the synchronous speed to 33.6
    and 52.0 rad/s with two busy loops. So no upper bound holds here. The lockstep test above
    checks the 3 % band."""
    bus = f"hil_uds:w{uuid.uuid4().hex[:8]}"
    rc, said, target, out = _bench_and(_vf(bus), tmp_path, bus, "wall")
    m = json.loads((out / "metrics.json").read_text())
    assert (rc, m["ended"]) in ((0, "completed"), (1, "fault")), said
    assert target.returncode == 0, target.stderr
    assert m["target"] == "external"
    done = m["nodes"]["bench"]["samples_done"]
    assert done > 0 and m["frame_loss"]["not_from_the_rig"].get("TGT_Pwm", 0) >= done // 2
    if m["ended"] == "completed":
        w = read_signals(out / "signals.npz")["Tru_Speed"]
        assert np.isfinite(w).all() and w.max() > 0.1 * W_SYNC


@pytest.mark.slow
def test_hil_bench_and_hil_target_as_two_commands_equal_hil_rig(tmp_path):
    """The rig's own target started apart (``hil target``) against ``hil bench``: the same drive as
    ``hil rig`` (lockstep is deterministic: the same true speed, sample for sample)."""
    bus = f"hil_uds:g{uuid.uuid4().hex[:8]}"
    tgt = _hil("target", "hgo_sensored_step", "--bus", bus, "--duration", "0.4", "--out", str(tmp_path / "tgt"))
    rc, said, target, out = _bench_and(tgt, tmp_path, bus, "lockstep", duration=0.4)
    assert rc == 0 and target.returncode == 0, said + target.stderr
    assert "the bench said DONE: 1600 samples" in target.stdout
    rig = subprocess.run(_hil("rig", "hgo_sensored_step", "--bus", f"hil_uds:h{uuid.uuid4().hex[:8]}", "--duration",
                              "0.4", "--out", str(tmp_path / "rig"), "--no-figures", "--no-report"),
                         capture_output=True, text=True, timeout=300)
    assert rig.returncode == 0, rig.stderr
    a, b = read_signals(out / "signals.npz"), read_signals(tmp_path / "rig" / "signals.npz")
    assert (a["Tru_Speed"] == b["Tru_Speed"]).all() and (a["Pwm_DutyA"] == b["Pwm_DutyA"]).all()


@pytest.mark.vcan
def test_a_foreign_target_on_socketcan(tmp_path):
    rc, said, target, out = _bench_and(_vf("socketcan:vcan0"), tmp_path, "socketcan:vcan0", "lockstep")
    assert rc == 0 and target.returncode == 0, said + target.stderr
    w = read_signals(out / "signals.npz")["Tru_Speed"]
    assert 0.97 * W_SYNC < w[-400:].mean() < W_SYNC
