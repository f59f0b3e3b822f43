"""Units and comments of the signal table reach every export format, from the DBC (a user's
too) and from the derived columns' declarations, and reading the signals is unchanged."""

from __future__ import annotations

import importlib.util
import json
import zipfile

import numpy as np
import pytest

from dbc import DBC_PATH
from hil import load_experiment
from hil.errors import HilError
from hil.results.signals import SIGNAL_FORMATS, SignalTable, column_info, read_signals, write_signals
from hil.results.units import ColumnInfo, read_units
from hil.running.inprocess import run_experiment

_MODULE = {"parquet": "pyarrow", "mf4": "asammdf"}
FORMATS = [pytest.param(f, marks=pytest.mark.skipif(
    f in _MODULE and importlib.util.find_spec(_MODULE[f]) is None, reason=f"needs {_MODULE.get(f)}"))
    for f in SIGNAL_FORMATS]

EXPECTED = {        # column: (unit, a word of its comment)
    "Tel_SpeedEst": ("rad/s", "estimator"),
    "Meas_IaAdc": ("count", "Hall"),
    "Tru_Speed": ("rad/s", "BENCH_Truth"),      # no signal comment: the message's
    "Meas_Ia": ("A", "Meas_IaAdc"),             # derived from the ADC counts
    "Meas_Vdc": ("V", "DC-link"),
    "Tru_FluxMag": ("Wb", "flux"),
    "t": ("s", "Time"),
}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return run_experiment(load_experiment("eckf_sensored_step").truncated(0.05), tmp_path_factory.mktemp("u") / "r")


def _check(info: dict[str, ColumnInfo]) -> None:
    for name, (unit, word) in EXPECTED.items():
        assert info[name].unit == unit, (name, info[name])
        assert word.lower() in info[name].comment.lower(), (name, info[name])
    assert all(i.comment for n, i in info.items() if n != "k"), [n for n, i in info.items() if not i.comment]


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_carries_units_and_comments(run, tmp_path, fmt):
    path = write_signals(tmp_path / "s", run.signals, fmt)
    info = read_units(path)
    _check(info)
    assert list(info) == list(run.signals)                # every column, in order
    if fmt == "mf4":                                      # asammdf's own view of the channels
        from asammdf import MDF
        with MDF(path) as mdf:
            s = mdf.get("Tel_SpeedEst")
            assert s.unit == "rad/s" and "estimator" in s.comment
            assert mdf.get("Meas_IaAdc").unit == "count" and mdf.get("Meas_Ia").unit == "A"


def test_the_run_directory_signals_have_units(run):
    assert run.signals_path.suffix == ".npz"
    _check(read_units(run.signals_path))


@pytest.mark.parametrize("fmt", FORMATS)
def test_read_signals_gives_the_same_columns_and_values(run, tmp_path, fmt):
    whole = dict(run.signals)
    back = read_signals(write_signals(tmp_path / "s", run.signals, fmt))
    assert list(back) == list(whole)
    for name, col in whole.items():
        assert np.allclose(back[name], col, rtol=1e-8, atol=0, equal_nan=True), name
        if fmt != "csv":                                  # CSV holds 9 significant digits
            assert np.array_equal(back[name], col, equal_nan=True), name


def test_each_format_stores_them_where_documented(run, tmp_path):
    p = write_signals(tmp_path / "s", run.signals, "npz")
    computed = {"t", "k", "Tru_FluxMag", "Meas_Ia", "Meas_Ib", "Meas_Torque", "Meas_Vdc"}
    with np.load(p) as z:       # the decoded columns' raw values (and presence bits where some lack)
        stored = [f for f in z.files if not f.endswith(".present")]
        assert stored == [c for c in run.signals if c not in computed]
        assert all(f[:-len(".present")] in stored for f in z.files if f.endswith(".present"))
        assert z["Tel_SpeedEst"].dtype == np.int32 and z["Adc_IaAdc"].dtype == np.int16
    with zipfile.ZipFile(p) as zf:
        meta = json.loads(zf.getinfo("Tel_SpeedEst.npy").comment)
        assert meta["unit"] == "rad/s" and meta["scale"] == 1e-5 and meta["offset"] == 0
        doc = json.loads(zf.comment)        # the computed columns' recipes and the table's order
        assert doc["columns"] == list(run.signals) and set(doc["computed"]) == computed & set(run.signals)
        assert doc["computed"]["Tru_FluxMag"]["fn"] == "hypot" and doc["computed"]["Meas_Ia"]["unit"] == "A"
    p = write_signals(tmp_path / "s", run.signals, "csv")
    side = json.loads((tmp_path / "s.units.json").read_text())
    assert side["file"] == "s.csv" and side["columns"]["Meas_IaAdc"]["unit"] == "count"
    assert p.read_text().splitlines()[0] == ",".join(run.signals)      # one header row, as before
    from scipy.io import loadmat
    m = loadmat(write_signals(tmp_path / "s", run.signals, "mat"), simplify_cells=True)
    assert m["units"]["Tel_SpeedEst"] == "rad/s" and m["units"]["Meas_Ia"] == "A"
    assert "estimator" in m["descriptions"]["Tel_SpeedEst"]
    if importlib.util.find_spec("pyarrow"):
        import pyarrow.parquet as pq
        field = pq.read_schema(write_signals(tmp_path / "s", run.signals, "parquet")).field("Meas_IaAdc")
        assert field.metadata[b"unit"] == b"count" and b"Hall" in field.metadata[b"comment"]


@pytest.mark.parametrize("fmt", FORMATS)
def test_a_users_dbc_gives_its_units(run, tmp_path, fmt):
    text = DBC_PATH.read_text()
    assert '"rad/s"' in text
    dbc = tmp_path / "user.dbc"
    dbc.write_text(text.replace('CM_ SG_ 384 Tel_SpeedEst "Speed estimate', 'CM_ SG_ 384 Tel_SpeedEst "User speed')
                   .replace('"rad/s"', '"1/s"'))
    sig = run.signals
    table = SignalTable(sig.tables, sig.T_s, sig.n, sig.calibration, dbc=dbc)
    info = read_units(write_signals(tmp_path / "a", table, fmt))                      # the table's DBC
    assert info["Tel_SpeedEst"] == ("1/s", info["Tel_SpeedEst"].comment)
    assert info["Tel_SpeedEst"].comment.startswith("User speed")
    assert info["Meas_Ia"].unit == "A" and info["Meas_IaAdc"].unit == "count"
    info = read_units(write_signals(tmp_path / "b", dict(sig), fmt, dbc=dbc))          # given to the writer
    assert info["Tru_Speed"].unit == "1/s"
    assert read_units(write_signals(tmp_path / "c", dict(sig), fmt))["Tru_Speed"].unit == "rad/s"


def test_columns_of_no_dbc_signal_and_an_unreadable_dbc(tmp_path):
    table = {"t": np.arange(3.0), "mine": np.ones(3), "Tel_SpeedEst": np.zeros(3)}
    info = read_units(write_signals(tmp_path / "x", table, "npz"))
    assert info["mine"] == ColumnInfo("", "") and info["Tel_SpeedEst"].unit == "rad/s"
    with pytest.warns(UserWarning, match="cannot read the units"):
        info = column_info(table, tmp_path / "missing.dbc")
    assert info["Tel_SpeedEst"] == ColumnInfo() and info["t"].unit == "s"


def test_reserved_mat_names_and_files_without_units(tmp_path):
    with pytest.raises(HilError, match="reserved"):
        write_signals(tmp_path / "x", {"t": np.arange(3.0), "units": np.ones(3)}, "mat")
    np.savez(tmp_path / "old.npz", t=np.arange(3.0), a=np.ones(3))          # written before units
    assert read_units(tmp_path / "old.npz") == {"t": ColumnInfo(), "a": ColumnInfo()}
    (tmp_path / "old.csv").write_text("t,a\n0,1\n")
    assert read_units(tmp_path / "old.csv") == {"t": ColumnInfo(), "a": ColumnInfo()}
    with pytest.raises(HilError, match="unknown signals file type"):
        read_units(tmp_path / "x.txt")


def test_a_long_comment_fits_the_npz(tmp_path, monkeypatch):
    from hil.results.formats import npz
    monkeypatch.setattr(npz, "_ZIP_COMMENT_MAX", 200)
    raw = npz.zip_comment(ColumnInfo("A", "é" * 500))
    assert len(raw) <= 200 and json.loads(raw)["unit"] == "A" and json.loads(raw)["comment"].startswith("é")


def test_one_module_per_format_behind_the_registry():
    from hil.results import units
    from hil.results.formats import FORMATS, by_suffix, csv, mat
    assert tuple(FORMATS) == SIGNAL_FORMATS
    for name, module in FORMATS.items():
        assert module.SUFFIX == "." + name and by_suffix(module.SUFFIX.upper()) is module
        assert all(callable(getattr(module, f)) for f in ("write", "read", "read_units"))
    assert by_suffix(".txt") is None
    # the names that moved to the format modules are still importable from units
    assert (units.MAT_UNITS, units.MAT_DESCRIPTIONS, units.mat_structs) == (mat.MAT_UNITS, mat.MAT_DESCRIPTIONS,
                                                                           mat.mat_structs)
    assert units.SIDECAR == csv.SIDECAR == ".units.json" and units.sidecar_path is csv.sidecar_path
    with pytest.raises(AttributeError):
        _ = units.no_such_name


def test_an_mf4_that_is_not_a_signal_table(tmp_path):
    pytest.importorskip("asammdf")
    (tmp_path / "junk.mf4").write_bytes(b"not an mdf")
    with pytest.raises(HilError, match=r"junk\.mf4: cannot read signals"):
        read_signals(tmp_path / "junk.mf4")


@pytest.mark.parametrize("suffix", [".npz", ".mat", ".parquet", ".mf4"])
def test_a_corrupt_signals_file_is_a_clear_error(tmp_path, suffix):
    """Not a traceback from numpy, scipy, pyarrow or asammdf: one HilError naming the file."""
    from hil.errors import HilError
    from hil.results.signals import check_format, read_signals
    from hil.results.units import read_units
    try:
        check_format(suffix[1:])
    except HilError:
        pytest.skip(f"{suffix} needs an optional package")
    p = tmp_path / f"bad{suffix}"
    p.write_bytes(b"PK\x03\x04 this is not a signals file " * 4)
    for read in (read_signals, read_units):
        try:
            read(p)
        except HilError as exc:
            assert str(p) in str(exc)
        else:
            raise AssertionError(f"{read.__name__} read a corrupt {suffix}")
