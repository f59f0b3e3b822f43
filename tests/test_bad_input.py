"""Bad input everywhere (issue 7): a clear error that names what is wrong, a non-zero exit,
no traceback, and nothing already written lost.

The CLI runs in-process (``hil.cli.main``): an uncaught exception fails the test with its
traceback. Covered here, beyond tests/test_cli.py: damaged trace files of every format
(truncated and corrupt BLF, empty files, malformed ASC and candump lines, binary data, a
directory), frames the DBC cannot decode, bad arguments of every subcommand, and earlier run
directories and export files that a failing command must leave as they were.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import struct
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main

PRESET = "eckf_sensored_step"
DURATION = "0.05"          # 500 samples at 10 kHz


def cli(capsys, *args: object) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of ``hil ARGS`` run in-process."""
    capsys.readouterr()
    try:
        rc = main([str(a) for a in args])
    except SystemExit as exc:        # argparse's own errors
        rc = exc.code
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err, err
    return rc, out, err


def errors(err: str) -> list[str]:
    """stderr without argparse's usage lines."""
    return [x for x in err.splitlines() if x and not x.startswith(("usage:", " "))]


def assert_error(rc: int, err: str, *fragments: str) -> str:
    """Non-zero exit, exactly one line 'hil: error: ...' (after any usage), with the fragments."""
    assert rc not in (0, None), err
    lines = errors(err)
    assert len(lines) == 1 and lines[0].startswith("hil: error: "), err
    for f in fragments:
        assert f in lines[0], lines[0]
    return lines[0]


def warnings(err: str) -> list[str]:
    return [x for x in err.splitlines() if x.startswith("hil: warning: ")]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """A short real run per trace format, written by ``hil run``: format -> run directory."""
    base = tmp_path_factory.mktemp("bad-input")
    out = {}
    for fmt in ("blf", "asc", "log"):
        out[fmt] = base / fmt
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            rc = main(["run", PRESET, "--duration", DURATION, "--out", str(out[fmt]), "--trace-format", fmt,
                       "--no-report", "--no-figures", "--no-progress"])
        assert rc == 0
    return out


@pytest.fixture(scope="module")
def full(runs) -> dict[str, list[str]]:
    """Every decoded line of each run's trace."""
    lines = {}
    for fmt, d in runs.items():
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert main(["decode", str(d / f"trace.{fmt}")]) == 0
        lines[fmt] = buf.getvalue().splitlines()
        assert len(lines[fmt]) > 1000
    return lines


def blf_objects(data: bytes) -> tuple[int, list[int]]:
    """(file header size, offsets of the top-level objects: the log containers) of a BLF."""
    header_size = struct.unpack_from("<4sL", data)[1]
    pos, offsets = header_size, []
    while pos < len(data):
        offsets.append(pos)
        size = struct.unpack_from("<4sHHLL", data, pos)[3]
        pos += size + size % 4
    return header_size, offsets


# -- trace files: truncated BLF -------------------------------------------------------------------
# Where a copy of the BLF is cut: (name, offset from the data) -> frames expected before it?
CUTS = {
    "in-file-header": (lambda h, o, n: 100, False),
    "after-file-header": (lambda h, o, n: h + 5, False),
    "in-first-container": (lambda h, o, n: o[0] + 600, True),
    "half": (lambda h, o, n: n // 2, True),
    "in-second-object-header": (lambda h, o, n: o[1] + 8, True),   # python-can: struct.error
    "one-byte-short": (lambda h, o, n: n - 1, True),               # python-can: silent
}


@pytest.mark.parametrize("cut", sorted(CUTS))
def test_truncated_blf_gives_the_frames_before_the_cut_with_a_warning(runs, full, tmp_path, capsys, cut):
    data = (runs["blf"] / "trace.blf").read_bytes()
    h, offsets = blf_objects(data)
    assert len(offsets) >= 2
    where, has_frames = CUTS[cut]
    n = where(h, offsets, len(data))
    path = tmp_path / "cut.blf"
    path.write_bytes(data[:n])
    rc, out, err = cli(capsys, "decode", path)
    if not has_frames:
        assert_error(rc, err, "cut.blf: no CAN frames could be read", "truncated", f"{n} of the {len(data)} bytes")
        assert not out
        return
    lines = out.splitlines()
    assert rc == 0, err
    assert 0 < len(lines) <= len(full["blf"]) and lines == full["blf"][: len(lines)]
    (w,) = warnings(err)
    assert "cut.blf: the file is truncated" in w and f"{n} of the {len(data)} bytes" in w
    assert f"read the {len(lines)} frames before the cut" in w


def test_truncated_blf_plots_exports_and_replays_its_prefix(runs, tmp_path, capsys):
    data = (runs["blf"] / "trace.blf").read_bytes()
    _, offsets = blf_objects(data)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    shutil.copy(runs["blf"] / "run.json", run_dir)          # the run's rate and calibration
    cut = run_dir / "trace.blf"
    cut.write_bytes(data[: offsets[1] + 8])
    rc, out, err = cli(capsys, "plot", cut, "Tru_Speed", "--export", tmp_path / "sig.csv", "--out",
                       tmp_path / "speed.png")
    assert rc == 0, err
    assert "truncated" in warnings(err)[0]
    sig = np.genfromtxt(tmp_path / "sig.csv", delimiter=",", names=True)
    assert 0 < len(sig) < 500 and (tmp_path / "speed.png").stat().st_size > 0
    rc, out, err = cli(capsys, "replay", cut, "--bus", f"virtual:bad{uuid.uuid4().hex[:8]}", "--fast")
    assert rc == 0, err
    assert out.startswith("replayed ") and "truncated" in warnings(err)[0]


def test_blf_its_writer_never_closed(runs, full, tmp_path, capsys):
    """A logger killed mid-run: the header still has the writer's first one (no size, no
    count) and the last container is cut."""
    data = bytearray((runs["blf"] / "trace.blf").read_bytes())
    h, offsets = blf_objects(bytes(data))
    struct.pack_into("<QQL", data, 16, h, 0, 0)             # file size = the header's, nothing counted
    path = tmp_path / "killed.blf"
    path.write_bytes(data[: offsets[-1] + 200])
    rc, out, err = cli(capsys, "decode", path)
    assert rc == 0, err
    lines = out.splitlines()
    assert 0 < len(lines) < len(full["blf"]) and lines == full["blf"][: len(lines)]
    (w,) = warnings(err)
    assert "killed.blf: the file is truncated (its writer did not close it" in w


# -- trace files: corrupt BLF --------------------------------------------------------------------------
def _garbage(data: bytes, at: int, n: int) -> bytes:
    g = bytearray(data)
    g[at: at + n] = bytes((37 * i + 11) % 256 for i in range(n))
    return bytes(g)


@pytest.mark.parametrize("where", ["second-container-signature", "first-container-data"])
def test_blf_with_garbage_in_the_middle(runs, full, tmp_path, capsys, where):
    data = (runs["blf"] / "trace.blf").read_bytes()
    _, offsets = blf_objects(data)
    at = offsets[1] if where == "second-container-signature" else offsets[0] + 3000
    path = tmp_path / "bad.blf"
    path.write_bytes(_garbage(data, at, 64))
    rc, out, err = cli(capsys, "decode", path)
    line = assert_error(rc, err, "bad.blf: corrupt BLF at byte", f"of {len(data)}")
    lines = out.splitlines()
    assert lines == full["blf"][: len(lines)]                  # the readable part was decoded
    assert f"after {len(lines)} frames" in line
    if where == "second-container-signature":
        assert lines and "signature 'LOBJ'" in line
    else:
        assert not lines and "does not decompress" in line
    rc, out, err = cli(capsys, "plot", path, "--export", tmp_path / "sig.csv")
    assert_error(rc, err, "corrupt BLF")
    assert not (tmp_path / "sig.csv").exists()


# -- trace files: empty, binary, malformed text, directories -------------------------------------------
@pytest.mark.parametrize("suffix", [".asc", ".log"])
def test_zero_length_text_trace(tmp_path, capsys, suffix):
    path = tmp_path / f"empty{suffix}"
    path.write_bytes(b"")
    for cmd in ("decode", "plot"):
        rc, out, err = cli(capsys, cmd, path)
        assert_error(rc, err, f"empty{suffix}: cannot open trace: empty file (0 bytes)")
        assert not out


@pytest.mark.parametrize("suffix", [".asc", ".log"])
def test_random_bytes_as_a_text_trace(tmp_path, capsys, suffix):
    path = tmp_path / f"random{suffix}"
    path.write_bytes(np.random.default_rng(3).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    rc, _out, err = cli(capsys, "decode", path)
    assert_error(rc, err, f"random{suffix}: cannot open trace: binary data")


MALFORMED = {
    "asc": [" 0.000500 CANFD   1 Rx  zz garbage here\n",
            " 0.000500 CANFD   1 Rx        90                                   1 0 9 zz 00\n"],
    "log": ["this is not a candump line\n", "(0.000500) hil0 1G0#XYZ\n", "(0.000500) hil0 090#ZZ\n"],
}


@pytest.mark.parametrize(("fmt", "i"), [(f, i) for f in MALFORMED for i in range(len(MALFORMED[f]))])
def test_malformed_line_is_skipped_and_named(runs, full, tmp_path, capsys, fmt, i):
    lines = (runs[fmt] / f"trace.{fmt}").read_text().splitlines(keepends=True)
    k = 20                                               # a frame line in both formats
    lines[k] = MALFORMED[fmt][i]
    path = tmp_path / f"bad.{fmt}"
    path.write_text("".join(lines))
    rc, out, err = cli(capsys, "decode", path)
    assert rc == 0, err
    assert len(out.splitlines()) == len(full[fmt]) - 1
    (w,) = warnings(err)
    assert f"bad.{fmt}: skipped 1 malformed line (first: line {k + 1}: " in w
    assert repr(MALFORMED[fmt][i].strip()[:20])[:-1] in w
    rc, out, err = cli(capsys, "plot", path, "--export", tmp_path / "sig.npz")
    assert rc == 0 and "malformed line" in warnings(err)[0], err


def test_text_trace_without_a_single_frame(runs, tmp_path, capsys):
    asc_as_log = tmp_path / "asc.log"                       # an ASC file named .log: every line malformed
    shutil.copy(runs["asc"] / "trace.asc", asc_as_log)
    rc, _out, err = cli(capsys, "decode", asc_as_log)
    assert_error(rc, err, "asc.log: no CAN frames could be read", "malformed lines (first: line 1: 'date ")
    header = tmp_path / "header.asc"                        # an ASC header and no frame line
    header.write_text("".join((runs["asc"] / "trace.asc").read_text().splitlines(keepends=True)[:5]))
    rc, _out, err = cli(capsys, "decode", header)
    assert_error(rc, err, "header.asc: no CAN frames could be read", "ASC")


def test_trace_that_is_a_directory(tmp_path, capsys):
    (tmp_path / "trace.blf").mkdir()
    for args in (["decode"], ["plot"], ["replay", "--bus", "virtual:x"]):
        rc, _out, err = cli(capsys, args[0], tmp_path / "trace.blf", *args[1:])
        assert_error(rc, err, "trace.blf: is a directory, not a trace file")


# -- frames the DBC cannot decode -----------------------------------------------------------------------
def _bad_frames_log(runs, tmp_path) -> Path:
    """The run's candump log with an unknown ID, a short BENCH_Meas and an over-long TGT_Pwm
    (Seq 3, garbage after it) slipped in, beside the run's run.json."""
    lines = (runs["log"] / "trace.log").read_text().splitlines(keepends=True)
    inject = ["(0.000310) hil0 7FF#0102\n", "(0.000320) hil0 080#00\n",
              "(0.000330) hil0 090##10300" + "EE" * 62 + "\n"]
    d = tmp_path / "run"
    d.mkdir()
    shutil.copy(runs["log"] / "run.json", d)
    path = d / "trace.log"
    path.write_text("".join(lines[:40] + inject + lines[40:]))
    return path


def test_decode_counts_unknown_ids_and_wrong_lengths(runs, full, tmp_path, capsys):
    rc, out, err = cli(capsys, "decode", _bad_frames_log(runs, tmp_path))
    assert rc == 0, err
    lines = out.splitlines()
    assert len(lines) == len(full["log"]) + 3
    assert sum("7FF ? (unknown ID)" in x for x in lines) == 1
    assert sum(" BENCH_Meas error=" in x for x in lines) == 1 and sum(" TGT_Pwm error=" in x for x in lines) == 1
    (w,) = warnings(err)
    assert "1 frames of IDs not in rig.dbc (7FF)" in w
    assert "2 frames whose length does not fit their message (BENCH_Meas x1, TGT_Pwm x1)" in w


def test_plot_skips_frames_that_do_not_decode(runs, tmp_path, capsys):
    rc, _, err = cli(capsys, "plot", runs["log"] / "trace.log", "--export", tmp_path / "clean.npz")
    assert rc == 0 and not err, err
    rc, _, err = cli(capsys, "plot", _bad_frames_log(runs, tmp_path), "--export", tmp_path / "bad.npz")
    assert rc == 0, err
    assert "skipped 1 frames of IDs not in rig.dbc" in warnings(err)[0]
    with np.load(tmp_path / "clean.npz") as a, np.load(tmp_path / "bad.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for n in a.files:                                   # the bad frames changed nothing
            np.testing.assert_array_equal(a[n], b[n], err_msg=n)


def test_plot_cannot_tell_the_rate_from_equal_timestamps(runs, tmp_path, capsys):
    path = tmp_path / "same.log"                              # no run.json beside it
    lines = (runs["log"] / "trace.log").read_text().splitlines()
    path.write_text("".join("(1.000000)" + x.split(")", 1)[1] + "\n" for x in lines))
    rc, out, err = cli(capsys, "plot", path)
    assert_error(rc, err, "same.log: cannot tell the sample rate", "give --rate")
    rc, out, err = cli(capsys, "plot", path, "--rate", "10000")
    assert rc == 0 and out.startswith("signals: "), err


def test_plot_warns_when_rate_contradicts_the_run(runs, tmp_path, capsys):
    """--rate overrides run.json's rate; one that differs from it (or, without run.json, from the
    measurement frames' spacing) stretches the time axis: said, not silent."""
    f_s = json.loads((runs["log"] / "run.json").read_text())["board"]["f_s"]
    rc, _, err = cli(capsys, "plot", runs["log"] / "trace.log", "--rate", str(f_s))
    assert rc == 0 and not err, err
    rc, _, err = cli(capsys, "plot", runs["log"] / "trace.log", "--rate", str(f_s / 10))
    assert rc == 0 and f"differs from the run's (run.json) {f_s:g} Hz" in warnings(err)[0], err
    alone = tmp_path / "trace.log"                             # no run.json: the frames' spacing
    alone.write_bytes((runs["log"] / "trace.log").read_bytes())
    rc, _, err = cli(capsys, "plot", alone, "--rate", str(f_s / 10))
    assert rc == 0 and "that the measurement frames suggest" in warnings(err)[0], err
    rc, _, err = cli(capsys, "plot", alone, "--rate", str(f_s))
    assert rc == 0 and not err, err
    # a run.json without the rate still gives the calibration: the same signals as the run's own
    no_rate = tmp_path / "no-rate"
    no_rate.mkdir()
    (no_rate / "trace.log").write_bytes((runs["log"] / "trace.log").read_bytes())
    run = json.loads((runs["log"] / "run.json").read_text())
    del run["board"]["f_s"]
    (no_rate / "run.json").write_text(json.dumps(run))
    rc, _, err = cli(capsys, "plot", no_rate / "trace.log", "--rate", str(f_s), "--export", tmp_path / "a.npz")
    assert rc == 0, err
    rc, _, err = cli(capsys, "plot", runs["log"] / "trace.log", "--export", tmp_path / "b.npz")
    assert rc == 0, err
    with np.load(tmp_path / "a.npz") as a, np.load(tmp_path / "b.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for n in a.files:
            np.testing.assert_array_equal(a[n], b[n], err_msg=n)



@pytest.mark.parametrize("f_s", [float("nan"), 0.0, -4000.0, True])
def test_plot_does_not_take_a_run_json_rate_that_is_not_one(runs, tmp_path, capsys, f_s):
    """A run.json edited by hand with board.f_s NaN, 0 or negative: warned about, and the
    measurement frames' spacing gives the rate (as without run.json), not an error."""
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "trace.log").write_bytes((runs["log"] / "trace.log").read_bytes())
    run = json.loads((runs["log"] / "run.json").read_text())
    good = run["board"]["f_s"]
    run["board"]["f_s"] = f_s
    (bad / "run.json").write_text(json.dumps(run))      # json writes NaN as NaN, which it reads back
    rc, _, err = cli(capsys, "plot", bad / "trace.log", "--export", tmp_path / "a.npz")
    assert rc == 0, err
    assert "board.f_s is" in err and "not a sample rate: not used" in err, err
    rc, _, err = cli(capsys, "plot", runs["log"] / "trace.log", "--export", tmp_path / "b.npz")
    assert rc == 0, err
    with np.load(tmp_path / "a.npz") as a, np.load(tmp_path / "b.npz") as b:
        np.testing.assert_allclose(a["t"], b["t"], rtol=1e-6)
    assert good > 0

# -- arguments of every subcommand --------------------------------------------------------------------
BAD_ARGS = [
    (["run", PRESET, "--duration", "-1"], "argument --duration"),
    (["run", PRESET, "--duration", "nan"], "argument --duration"),
    (["run", PRESET, "--duration", "inf"], "argument --duration"),
    (["run", PRESET, "--duration", "1e-7", "--out", "{tmp}/new"], "--duration 1e-07: shorter than one sample"),
    (["run", PRESET, "--seed", "1e3"], "argument --seed"),
    (["run", PRESET, "--seed", str(2**64)], "argument --seed: expected an integer from 0 to 2**63-1"),
    (["run", PRESET, "--signals-format", "xlsx"], "argument --signals-format: invalid choice: 'xlsx'"),
    (["run", PRESET, "--bus", "socketcan:vcan0"], "argument --bus: invalid choice"),
    (["run", PRESET, "--out", "{file}"], "--out {file}: exists and is not a directory"),
    (["run", PRESET, "--out", "{file}/sub"], "--out {file}/sub: {file} is not a directory"),
    (["run", "eckf_table2_150", "--out", "{file}"], "--out {file}: exists and is not a directory"),
    (["bench", PRESET], "the following arguments are required: --bus"),     # hil rig: a hil_uds channel of its own
    (["rig", PRESET, "--bus", "socketcan"], "--bus 'socketcan': expected INTERFACE:CHANNEL"),
    (["rig", PRESET, "--bus", ":vcan0"], "--bus ':vcan0': empty interface"),
    (["rig", PRESET, "--bus", "foo:bar:baz"], "--bus 'foo:bar:baz': unknown python-can interface 'foo'"),
    (["rig", PRESET, "--bus", "socketcan:"], "--bus 'socketcan:': empty or blank channel"),
    (["rig", PRESET, "--bus", "socketcan:vcan0:x"], "'vcan0:x' is not a network interface name"),
    (["rig", PRESET, "--bus", "virtual:x"], "does not cross processes"),
    (["rig", PRESET, "--bus", "socketcan:hilnosuch0", "--out", "{tmp}/new"], "--bus socketcan:hilnosuch0: cannot open"),
    (["rig", PRESET, "--bus", "hil_uds:x", "--out", "{file}"], "--out {file}: exists and is not a directory"),
    (["rig", PRESET, "--bus", "hil_uds:x", "--duration", "0"], "argument --duration"),
    (["rig", PRESET, "--bus", "hil_uds:x", "--max-overruns", "-1"], "argument --max-overruns"),
    (["rig", PRESET, "--bus", "hil_uds:x", "--clock", "cpu"], "argument --clock: invalid choice: 'cpu'"),
    (["rig", PRESET, "--bus", "hil_uds:x", "--overrun", "skip"], "argument --overrun: invalid choice: 'skip'"),
    (["report", "{file}"], "{file}: not a directory"),
    (["report", "{tmp}/nothing"], "no such run directory"),
    (["compare", "{run}", "{file}"], "{file}: not a directory"),
    (["compare", "{run}", "{run}", "--out", "{dir}"], "--out {dir}: no extension (expected one of .html"),
    (["compare", "{run}", "{run}", "--out", "{file}/c.html"], "{file} is not a directory"),
    (["compare", "{run}", "{run}", "--out", "{tmp}/c.png"], "--out {tmp}/c.png: unknown extension '.png'"),
    (["plot", "{blf}", "NoSuchSignal"], "unknown signal(s) NoSuchSignal"),
    (["plot", "{blf}", "Tru_Speed", "--out", "{tmp}/x.xyz"], "--out {tmp}/x.xyz: unknown extension '.xyz'"),
    (["plot", "{blf}", "Tru_Speed", "--out", "{dir}"], "--out {dir}: no extension"),
    (["plot", "{blf}", "Tru_Speed", "--out", "{file}/x.png"], "{file} is not a directory"),
    (["plot", "{blf}", "--export", "{tmp}/x.xlsx"], "--export {tmp}/x.xlsx: unknown extension '.xlsx'"),
    (["plot", "{blf}", "--export", "{tmp}/noext"], "--export {tmp}/noext: no extension"),
    (["plot", "{blf}", "--export", "{csvdir}"], "--export {csvdir}: is a directory"),
    (["plot", "{blf}", "--export", "{file}/x.csv"], "{file} is not a directory"),
    (["plot", "{blf}", "--rate", "0"], "argument --rate"),
    (["plot", "{blf}", "--rate", "-10"], "argument --rate"),
    (["plot", "{blf}", "--rate", "fast"], "argument --rate: expected a positive number, got 'fast'"),
    (["plot", "{blf}", "--dbc", "{tmp}/none.dbc"], "DBC file not found"),
    (["plot", "{blf}", "--dbc", "{file}"], "cannot load DBC"),
    (["plot", "{blf}", "Tru_Speed", "--bogus"], "unrecognized arguments: --bogus"),
    (["decode", "{blf}", "--dbc", "{dir}"], "cannot load DBC"),
    (["decode", "{blf}", "--limit", "many"], "argument --limit"),
    (["decode", "{blf}", "extra"], "unrecognized arguments: extra"),
    (["replay", "{blf}"], "the following arguments are required: --bus"),
    (["replay", "{blf}", "--bus", "socketcan"], "--bus 'socketcan': expected INTERFACE:CHANNEL"),
    (["replay", "{blf}", "--bus", ":vcan0"], "--bus ':vcan0': empty interface"),
    (["replay", "{blf}", "--bus", "foo:bar:baz"], "unknown python-can interface 'foo'"),
    (["replay", "{blf}", "--bus", "socketcan:"], "--bus 'socketcan:': empty or blank channel"),
    (["replay", "{blf}", "--bus", "socketcan:hilnosuch0"], "--bus socketcan:hilnosuch0: cannot open"),
    (["replay", "{tmp}/missing.blf", "--bus", "socketcan:hilnosuch0"], "missing.blf: no such trace file"),
    (["replay", "{blf}", "--bus", "virtual:x", "--speed", "0"], "argument --speed"),
    (["replay", "{blf}", "--bus", "virtual:x", "--speed", "nan"], "argument --speed"),
    (["replay", "{blf}", "--bus", "virtual:x", "--id", "NoSuchMsg"], "--id 'NoSuchMsg': neither a message"),
    (["vcan", "up", "bad name"], "interface name 'bad name'"),
    (["vcan", "sideways"], "argument action: invalid choice: 'sideways'"),
    (["list", "extra"], "unrecognized arguments: extra"),
    (["a2l", "nosuchpreset"], "'nosuchpreset' is neither an experiment file nor a preset"),
    (["a2l", "eckf_table2_150"], "a sweep; give one of its variants"),
    (["a2l", PRESET, "-o", "{file}/x.a2l"], "cannot write {file}/x.a2l"),
    (["a2l", "{tmp}/badxcp.toml"], "[xcp] dto_rate"),
    (["rig", "{tmp}/longhold.toml"], "[xcp] hold_timeout: expected a number >= 0.1 and <= 100"),
    (["rig", "{tmp}/hold.toml", "--clock", "wall"], "[xcp] hold: only in lockstep"),
    (["target", "{tmp}/hold.toml", "--bus", "hil_uds:x", "--clock", "wall"], "[xcp] hold: only in lockstep"),
    (["target", PRESET, "--bus", "hil_uds:x", "--clock", "wall", "--cpu", "-1"], "argument --cpu: CPU numbers"),
    (["rig", PRESET, "--bus", "hil_uds:x", "--cpus", "none", "--overrun", "stop"],
     "--overrun, --cpus: only with --clock wall"),
    (["replay", "{blf}", "--bus", "virtual:x", "--fast", "--speed", "2"], "--speed 2 with --fast"),
    (["decode", "{blf}", "--id", "0xFFFFFFFFFF"], "--id '0xFFFFFFFFFF': not a CAN identifier"),
    (["run", "{tmp}/bigparam.toml"], "does not fit HIL_Param's float32 Param_Value"),
    (["run", "{tmp}/novariants.toml"], "[sweep] variants: empty; give at least one variant"),
    (["target", PRESET, "--bus", "hil_uds:x", "--out", ""], "argument --out: expected a directory, got an empty"),
    (["run", PRESET, "--out", ""], "argument --out: expected a directory, got an empty path"),
    (["run", "{tmp}/dotdot.toml"], "experiment name '..' cannot be a directory under runs/"),
    (["run", "{tmp}/slash.toml"], "experiment name '/tmp/x' cannot be a directory under runs/"),
    (["target", "{tmp}/slash.toml", "--bus", "hil_uds:x"], "experiment name '/tmp/x' cannot be a directory"),
]


@pytest.mark.parametrize(("args", "fragment"), BAD_ARGS, ids=[" ".join(a) for a, _ in BAD_ARGS])
def test_bad_arguments(runs, tmp_path, capsys, args, fragment):
    (tmp_path / "file").write_text("not a directory\n")
    (tmp_path / "dir").mkdir()
    (tmp_path / "out.csv").mkdir()
    preset = (Path(__file__).resolve().parents[1] / "experiments" / "hgo_fig3_4_xcp.toml").read_text()
    on = "[xcp]\nenabled = true"
    (tmp_path / "hold.toml").write_text(preset.replace(on, on + "\nhold = true"))
    (tmp_path / "badxcp.toml").write_text(preset.replace(on, on + "\ndto_rate = -1"))
    (tmp_path / "longhold.toml").write_text(preset.replace(on, on + "\nhold = true\nhold_timeout = 300"))
    head = 'board = "DS1103"\nmotor = "alonge2014"\nduration = 0.01\n'
    (tmp_path / "bigparam.toml").write_text('name = "p"\n' + head + '[[schedule]]\nt = 0.0\n'
                                            'param = { "fault.ia_offset" = 1e39 }\n')
    (tmp_path / "novariants.toml").write_text('name = "v"\n' + head + "[sweep]\nvariants = []\n")
    for stem, name in (("dotdot", ".."), ("slash", "/tmp/x")):
        (tmp_path / f"{stem}.toml").write_text(f'name = "{name}"\nboard = "DS1103"\nmotor = "alonge2014"\n'
                                               'duration = 0.01\n')
    subs = {"{tmp}": str(tmp_path), "{file}": str(tmp_path / "file"), "{dir}": str(tmp_path / "dir"),
            "{csvdir}": str(tmp_path / "out.csv"),
            "{blf}": str(runs["blf"] / "trace.blf"), "{run}": str(runs["blf"])}

    def sub(s: str) -> str:
        for k, v in subs.items():
            s = s.replace(k, v)
        return s
    before = sorted(p.name for p in tmp_path.iterdir())
    rc, _out, err = cli(capsys, *map(sub, args))
    assert_error(rc, err, sub(fragment))
    assert sorted(p.name for p in tmp_path.iterdir()) == before      # nothing was written
    assert (tmp_path / "file").read_text() == "not a directory\n" and not any((tmp_path / "dir").iterdir())


def test_plot_takes_signal_names_after_options(runs, tmp_path, capsys):
    rc, _out, err = cli(capsys, "plot", runs["blf"] / "trace.blf", "--rate", "10000", "Tru_Speed", "--out",
                       tmp_path / "a.svg", "Tel_SpeedEst")
    assert rc == 0, err
    assert (tmp_path / "a.svg").read_text().lstrip().startswith("<?xml")


def test_replay_onto_a_bus_without_a_tx_buffer(runs, capsys):
    import can
    ch = f"bad{uuid.uuid4().hex[:8]}"
    with can.Bus(interface="virtual", channel=ch) as rx:
        rc, out, err = cli(capsys, "replay", runs["blf"] / "trace.blf", "--bus", f"virtual:{ch}", "--fast",
                           "--id", "HIL_Ref")
        assert rc == 0, err
        n = int(out.split()[1])
        got = 0
        while rx.recv(0.0) is not None:
            got += 1
    assert n > 0 and got == n


# -- nothing already written lost ---------------------------------------------------------------------
def snapshot(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.fixture
def earlier(runs, tmp_path) -> Path:
    """An earlier run directory (a copy of the module's BLF run)."""
    d = tmp_path / "earlier"
    shutil.copytree(runs["blf"], d)
    return d


BAD_RUNS = {
    "invalid-experiment": (['name = "x"\nboard = "DS1103"\nmotor = "alonge2014"\nduration = "long"\n'],
                           "duration: expected a number"),
    "duration-under-a-sample": (["--duration", "1e-6"], "--duration 1e-06: shorter than one sample"),
    "parquet-without-pyarrow": (["--signals-format", "parquet"], "--signals-format 'parquet' needs pyarrow"),
    "mf4-without-asammdf": (["--signals-format", "mf4"], "--signals-format 'mf4' needs asammdf"),
}


@pytest.mark.parametrize("case", sorted(BAD_RUNS))
def test_failed_run_leaves_the_earlier_run_as_it_was(earlier, tmp_path, capsys, monkeypatch, case):
    monkeypatch.setitem(sys.modules, "pyarrow", None)          # as if pyarrow were not installed
    monkeypatch.setitem(sys.modules, "asammdf", None)          # and asammdf
    extra, fragment = BAD_RUNS[case]
    exp = PRESET
    if case == "invalid-experiment":
        exp = tmp_path / "bad.toml"
        exp.write_text(extra[0])
        extra = []
    before = snapshot(earlier)
    rc, _out, err = cli(capsys, "run", exp, "--out", earlier, "--no-progress", *extra)
    assert_error(rc, err, fragment)
    assert snapshot(earlier) == before


def test_rig_with_a_bus_that_does_not_open_leaves_the_earlier_run(earlier, capsys):
    for name in ("node-bench.json", "node-target.json", "node-manager.json", "experiment.json"):
        (earlier / name).write_text('{"earlier": true}\n')
    before = snapshot(earlier)
    rc, _out, err = cli(capsys, "rig", PRESET, "--bus", "socketcan:hilnosuch0", "--out", earlier)
    assert_error(rc, err, "--bus socketcan:hilnosuch0: cannot open")
    assert snapshot(earlier) == before


def test_failed_plot_keeps_existing_outputs(runs, tmp_path, capsys):
    trace = runs["blf"] / "trace.blf"
    keep = {tmp_path / "sig.xyz": b"keep me 1", tmp_path / "sig.csv": b"keep me 2", tmp_path / "fig.png": b"keep 3"}
    for p, b in keep.items():
        p.write_bytes(b)
    for args, fragment in ((["--export", tmp_path / "sig.xyz"], "unknown extension '.xyz'"),
                           (["NoSuchSignal", "--export", tmp_path / "sig.csv"], "unknown signal(s) NoSuchSignal"),
                           (["NoSuchSignal", "--out", tmp_path / "fig.png"], "unknown signal(s) NoSuchSignal")):
        rc, out, err = cli(capsys, "plot", trace, *args)
        assert_error(rc, err, fragment)
        assert not out
    assert {p: p.read_bytes() for p in keep} == keep


def test_a_failed_signal_write_leaves_the_earlier_file(tmp_path):
    from hil.results.signals import write_signals
    path = tmp_path / "signals.npz"
    write_signals(path, {"t": np.arange(3.0)})
    before = path.read_bytes()
    with pytest.raises(Exception):                          # noqa: B017 - whatever pickle raises
        write_signals(path, {"t": np.arange(3.0), "bad": np.array([lambda: 0], dtype=object)})
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["signals.npz"]      # no temporary left
    assert write_signals(tmp_path / "x.CSV", {"t": np.arange(3.0)}, "csv") == tmp_path / "x.CSV"


@pytest.mark.skipif(not Path("/sys/class/net/lo").exists(), reason="needs Linux's lo interface")
@pytest.mark.parametrize("action", ["up", "down"])
def test_vcan_never_touches_an_interface_that_is_not_can(capsys, monkeypatch, action):
    from hil.interfaces import vcan
    ran = []
    monkeypatch.setattr(vcan, "_run", lambda cmd: ran.append(cmd) or pytest.fail(f"ran {cmd}"))
    rc, _out, err = cli(capsys, "vcan", action, "lo")
    assert_error(rc, err, "lo: exists and is not a CAN interface")
    assert not ran and Path("/sys/class/net/lo").exists()
    rc, out, _err = cli(capsys, "vcan", "status", "lo")
    assert rc == 1 and out.startswith("lo: not a CAN interface")


def test_a_bus_on_a_kernel_without_socketcan_says_so():
    from hil.running.multiproc import bus_open_error
    exc = OSError(97, "Address family not supported by protocol")
    msg = bus_open_error("socketcan:vcan0", "socketcan", exc)
    assert msg.startswith("--bus socketcan:vcan0: cannot open: [Errno 97]") and "this kernel has no SocketCAN" in msg
    assert "no SocketCAN" not in bus_open_error("socketcan:vcan0", "socketcan", OSError(19, "No such device"))


def test_vcan_up_on_a_kernel_without_socketcan_says_so(capsys, monkeypatch):
    from hil.interfaces import vcan
    monkeypatch.setattr(vcan, "status", lambda iface: {"iface": iface, "exists": False, "socketcan": False})
    monkeypatch.setattr(vcan.shutil, "which", lambda name: None)
    monkeypatch.setattr(vcan, "_run", lambda cmd: pytest.fail(f"ran {cmd}"))
    if Path("/sys/module/vcan").exists():
        pytest.skip("this kernel has the vcan module loaded")
    rc, _out, err = cli(capsys, "vcan", "up", "vcan0")
    assert_error(rc, err, "this kernel has no SocketCAN (no /proc/net/can) and there is no modprobe")
