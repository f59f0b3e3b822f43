"""End-to-end tests of the ``hil`` CLI, run in a subprocess (``python -m hil``): exit codes,
one-line errors without a traceback, the run directory, the trace formats and ``hil decode``;
and that ``cantools decode`` reads our candump trace with the DBC as it is."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import can
import pytest

from dbc import DBC_PATH
from experiments import presets

PRESET = "eckf_sensored_step"
DURATION = "0.05"        # 500 samples at 10 kHz: ~0.3 s of wall time per run
LINE = re.compile(r"^\s*\d+\.\d{6} [0-9A-F]{3} (\w+|\?) ")


def hil(*args: object, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil", *map(str, args)], capture_output=True,
                          text=True, timeout=120, cwd=cwd)


def assert_user_error(r: subprocess.CompletedProcess, *fragments: str) -> None:
    """Exit 2, 'hil: error: ...' on stderr, the fragments in it, no traceback anywhere."""
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stdout + r.stderr, r.stderr
    assert "hil: error: " in r.stderr, r.stderr
    for f in fragments:
        assert f in r.stderr, r.stderr


def run(out: Path, *extra: object, experiment: object = PRESET) -> subprocess.CompletedProcess:
    r = hil("run", experiment, "--duration", DURATION, "--out", out, *extra, cwd=out.parent)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stdout + r.stderr
    return r


def decoded(r: subprocess.CompletedProcess) -> list[str]:
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    lines = r.stdout.splitlines()
    assert all(LINE.match(x) for x in lines), lines[:3]
    return lines


def names(lines: list[str]) -> set[str]:
    return {x.split()[2] for x in lines}


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """One short run per trace format: format -> run directory."""
    base = tmp_path_factory.mktemp("runs")
    out = {}
    for fmt in ("blf", "asc", "log"):
        out[fmt] = base / fmt
        r = run(out[fmt], "--trace-format", fmt)
        assert "wrote" in r.stdout and PRESET in r.stdout
    return out


# -- list -----------------------------------------------------------------------------------
def test_list():
    r = hil("list")
    assert r.returncode == 0 and not r.stderr
    shown, _, prof = r.stdout.partition("\nrealism profiles")
    listed = {line.split()[0] for line in shown.splitlines() if line and not line[0].isspace()}
    assert listed == set(presets()) >= {"eckf_sensored_step", "hgo_sensored_step"}
    prof, _, est = prof.partition("\nestimators")
    named = {line.split()[0] for line in prof.splitlines()[1:] if line and not line[0].isspace()}
    assert named == {"ds1103_realistic", "ds1104_realistic"}
    builtin = {line.split()[0] for line in est.splitlines()[1:] if "built-in:" in line}
    assert builtin == {"eckf", "ekf5", "hgo", "adaptive", "current_model"}
    assert re.search(r"^eckf_sensored_step\s+DS1103\s+alonge2014\s+3\.0 s$", r.stdout, re.M)
    assert re.search(r"^hgo_sensored_step\s+DS1104\s+wang2016\s+3\.5 s$", r.stdout, re.M)


# -- user errors: exit 2, one message, no traceback -----------------------------------------------
BAD_FILES = {
    "unknown-key": ('name = "x"\nboard = "DS1103"\nmotor = "alonge2014"\nduration = 1.0\ncolour = 1\n',
                    "colour: unknown key"),
    "wrong-type": ('name = "x"\nboard = "DS1103"\nmotor = "alonge2014"\nduration = "long"\n',
                   "duration: expected a number"),
    "schedule": ('name = "x"\nboard = "DS1103"\nmotor = "alonge2014"\nduration = 1.0\n[bench]\nu_dc = 560.0\n'
                 '[[schedule]]\nt = 0.0\n[[schedule]]\nspeed = 3.0\n', "[schedule #2] t: required key is missing"),
    "not-toml": ("this is [not toml\n", "not valid TOML"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_run_bad_experiment_file(tmp_path, case):
    text, fragment = BAD_FILES[case]
    path = tmp_path / f"{case}.toml"
    path.write_text(text)
    r = hil("run", path, "--out", tmp_path / "out", cwd=tmp_path)
    assert_user_error(r, str(path), fragment)
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("hil: error: ")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("target", "fragment"), [
    ("missing.toml", "missing.toml: no such experiment file"),
    ("no_such_preset", "neither an experiment file nor a preset"),
])
def test_run_missing_experiment(tmp_path, target, fragment):
    assert_user_error(hil("run", target, cwd=tmp_path), fragment)


@pytest.mark.parametrize(("args", "fragment"), [
    (["run", PRESET, "--seed", "-1"], "argument --seed: expected a non-negative integer, got '-1'"),
    (["run", PRESET, "--seed", "one"], "argument --seed"),
    (["run", PRESET, "--duration", "abc"], "argument --duration: expected a positive number, got 'abc'"),
    (["run", PRESET, "--duration", "0"], "argument --duration"),
    (["run", PRESET, "--trace-format", "xyz"], "argument --trace-format: invalid choice: 'xyz'"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
    ([], "required"),
    (["decode", "x.blf", "--limit", "-5"], "argument --limit"),
])
def test_bad_cli_arguments(tmp_path, args, fragment):
    r = hil(*args, cwd=tmp_path)
    assert_user_error(r, fragment)
    assert "usage: hil" in r.stderr
    assert not r.stdout and not (tmp_path / "runs").exists()


# -- run ------------------------------------------------------------------------------------
FIGURES = ["currents.png", "duties.png", "flux.png", "speed.png", "torque.png", "report.html"]


@pytest.mark.slow
def test_run_writes_the_run_directory(runs):
    out = runs["blf"]
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["metrics.json", "run.json", "signals.npz", "trace.blf", *FIGURES])
    m = json.loads((out / "metrics.json").read_text())
    assert m["experiment"] == PRESET and m["ended"] == "completed" and m["samples"] == 500
    assert isinstance(m["real_time_factor"], float) and m["real_time_factor"] > 0
    assert isinstance(m["bus"]["load_worst_case"], float) and m["bus"]["load_worst_case"] > 0
    assert isinstance(m["speed_tracking"], dict) and "settle_s" in m["speed_tracking"]
    assert m["nodes"]["recorder"]["frames"] == sum(m["bus"]["frames"].values())
    run_ = json.loads((out / "run.json").read_text())
    assert run_["seed"] == 1 == run_["experiment"]["seed"]                  # the preset's seed
    assert run_["experiment"]["duration"] == float(DURATION)
    assert run_["trace"] == "trace.blf" and run_["signals"] == "signals.npz"
    assert run_["ended"] == "completed" and run_["samples_done"] == run_["samples_planned"] == 500
    v = run_["versions"]
    for pkg in ("python", "sensorless-hil-rig", "python-can", "cantools", "numpy"):
        assert v[pkg] and v[pkg] != "not installed", (pkg, v)
    assert v["python-can"] == can.__version__


@pytest.mark.parametrize("fmt", ["asc", "log"])
def test_run_other_trace_formats(runs, fmt):
    files = sorted(p.name for p in runs[fmt].iterdir())
    assert files == sorted(["metrics.json", "run.json", "signals.npz", f"trace.{fmt}", *FIGURES])
    assert json.loads((runs[fmt] / "run.json").read_text())["trace_format"] == fmt


@pytest.mark.slow
def test_seed_is_recorded(tmp_path):
    run(tmp_path / "s5", "--seed", "5")
    run_ = json.loads((tmp_path / "s5" / "run.json").read_text())
    assert run_["seed"] == 5 == run_["experiment"]["seed"]


@pytest.mark.slow
@pytest.mark.parametrize("override", [["--seed", "5"], ["--duration", "0.04"]])
def test_override_with_a_load_step(tmp_path, override):
    exp = tmp_path / "load.toml"
    exp.write_text('name = "load"\nboard = "DS1103"\nmotor = "alonge2014"\nduration = 0.05\n'
                   '[bench]\nu_dc = 560.0\n[[schedule]]\nt = 0.0\nmode = "RUN"\nflux = 1.0\nspeed = 0.0\n'
                   '[[schedule]]\nt = 0.02\nload = 1.0\n')
    r = hil("run", exp, "--out", tmp_path / "out", *override, cwd=tmp_path)
    assert r.returncode == 0, r.stderr


# -- decode ---------------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["blf", "asc", "log"])
def test_decode_every_frame(runs, fmt):
    frames = json.loads((runs[fmt] / "metrics.json").read_text())["bus"]["frames"]
    lines = decoded(hil("decode", runs[fmt] / f"trace.{fmt}"))
    assert len(lines) == sum(frames.values())
    assert names(lines) == set(frames)
    assert {"BENCH_Adc", "BENCH_Aux", "TGT_Pwm", "HIL_Ref", "TGT_Telemetry"} <= names(lines)
    pwm = next(x for x in lines if " TGT_Pwm " in x)
    assert "Pwm_DutyA=" in pwm and "Pwm_Enable=" in pwm


@pytest.mark.slow
def test_decode_limit_and_id(runs):
    trace = runs["blf"] / "trace.blf"
    frames = json.loads((runs["blf"] / "metrics.json").read_text())["bus"]["frames"]
    assert len(decoded(hil("decode", trace, "--limit", "5"))) == 5
    pwm = decoded(hil("decode", trace, "--id", "TGT_Pwm"))
    assert names(pwm) == {"TGT_Pwm"} and len(pwm) == frames["TGT_Pwm"]
    assert decoded(hil("decode", trace, "--id", "0x90", "--limit", "3")) == pwm[:3]   # hex ID of TGT_Pwm
    two = decoded(hil("decode", trace, "--id", "TGT_Pwm", "--id", "BENCH_Adc"))
    assert names(two) == {"TGT_Pwm", "BENCH_Adc"} and len(two) == frames["TGT_Pwm"] + frames["BENCH_Adc"]
    assert_user_error(hil("decode", trace, "--id", "NoSuchMsg"), "--id 'NoSuchMsg'", "neither a message")


@pytest.mark.parametrize(("name", "content", "fragment"), [
    ("missing.blf", None, "missing.blf: no such trace file"),
    ("x.blf", bytes(range(256)) * 8, "x.blf: cannot open trace"),
    ("empty.blf", b"", "empty.blf: cannot open trace"),
    ("trace.txt", b"(0.0) vcan0 123#00\n", "trace.txt: unknown trace format '.txt'"),
])
def test_decode_bad_files(tmp_path, name, content, fragment):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    r = hil("decode", path)
    assert_user_error(r, fragment)
    assert not r.stdout


def test_decode_truncated_blf(runs, tmp_path):
    # python-can's BLFReader does not detect a truncated BLF (it stops at the last complete
    # object container without an error), so a trace cut in half decodes to fewer frames with
    # exit 0 rather than the "corrupt or truncated trace" error of hil.traces.readers.read_frames.
    data = (runs["blf"] / "trace.blf").read_bytes()
    cut = tmp_path / "cut.blf"
    cut.write_bytes(data[: len(data) // 2])
    full = decoded(hil("decode", runs["blf"] / "trace.blf"))
    half = decoded(hil("decode", cut))
    assert 0 < len(half) < len(full)
    assert half == full[: len(half)]




def test_trace_frames_have_a_consistent_dlc(runs):
    with can.LogReader(str(runs["blf"] / "trace.blf")) as reader:
        bad = [(hex(m.arbitration_id), m.dlc, len(m.data)) for m in reader if m.dlc != len(m.data)]
    assert not bad, bad[:5]


def test_decode_asc_is_quiet(runs):
    r = hil("decode", runs["asc"] / "trace.asc", "--limit", "5")
    assert r.returncode == 0 and not r.stderr, r.stderr[:300]


# -- the DBC with cantools' own tools ----------------------------------------------------------
def test_cantools_decodes_our_candump_log(runs):
    lines = (runs["log"] / "trace.log").read_text().splitlines()[:12]
    assert all(re.match(r"^\(\d+\.\d{6}\) \S+ [0-9A-F]{3}##[0-9A-F]+( [RT])?$", x) for x in lines), lines[:3]
    r = subprocess.run([sys.executable, "-m", "cantools", "decode", str(DBC_PATH)], input="\n".join(lines) + "\n",
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "Unknown frame" not in r.stdout
    for message in ("HIL_Ref(", "BENCH_Adc(", "BENCH_Aux(", "TGT_Pwm(", "TGT_Telemetry("):
        assert message in r.stdout
    for signal in ("Ref_Mode: RUN", "Adc_IaAdc:", "Aux_VdcAdc:", "Pwm_DutyA:", "Tel_State:"):
        assert signal in r.stdout


def test_no_figures(tmp_path):
    run(tmp_path / "nf", "--no-figures")
    assert not list((tmp_path / "nf").glob("*.png"))


# -- budget -----------------------------------------------------------------------------------
@pytest.mark.slow
def test_budget_prints_the_layout_and_refuses_the_old_one_at_10_khz():
    """``hil budget``: the board's layout fits (exit 0, every channel listed with its frames, the
    loop latency and its periods); the rig-2025 layout at 10 kHz is refused with the figures;
    a bad layout name is a usage error; at 4 kHz the old layout only warns."""
    r = hil("budget", "eckf_exp_fig7")
    assert r.returncode == 0 and not r.stderr, r.stderr
    for text in ("CAN layout ds1103-fd5-2ch at 10000 Hz", "channel A 1/5 Mbit/s", "channel B", "channel L",
                 "channel T", "0x040 BENCH_Adc", "0x090 TGT_Pwm", "141.2 us", "2 period(s)"):
        assert text in r.stdout, (text, r.stdout)
    r = hil("budget", "eckf_exp_fig7", "--layout", "rig-2025")
    assert_user_error(r, "refused", "BENCH_Meas 72.6 us + TGT_Pwm 64.6 us = 137.2 us per 100 us period",
                      "at most 7289 Hz")
    r = hil("budget", "hgo_fig3_4", "--layout", "rig-2025", "--logging", "decimated")
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr
    r = hil("budget", "eckf_exp_fig7", "--layout", "nosuch")
    assert r.returncode == 2 and "invalid choice" in r.stderr and "Traceback" not in r.stderr


def test_run_with_a_layout_that_cannot_carry_its_hot_path_is_refused(tmp_path):
    exp = tmp_path / "old.toml"
    exp.write_text('name = "old"\nboard = "DS1103"\nmotor = "alonge2014"\nduration = 0.05\n'
                   '[can]\nlayout = "rig-2025"\n')
    r = hil("run", exp, "--out", tmp_path / "out")
    assert_user_error(r, "old.toml", "137.2 us per 100 us period", "hil budget")
    assert not (tmp_path / "out").exists()
