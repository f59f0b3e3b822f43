"""The signal table built a block at a time equals the table built whole, column by column, for
messages with lost, repeated and reordered frames, short counters and held values; its files read
back bit for bit; the metrics do not depend on the block size."""

from __future__ import annotations

import numpy as np
import pytest

from dbc.seq import unwrap, unwrap_by_reference
from hil.results import formats, metrics, sample_index, signals
from hil.results.formats import view
from hil.results.signals import HELD, SignalTable, read_signals, write_signals
from hil.traces.columns import ColumnStore

N = 5000
T_S = 1e-4


def _reference(tables: dict, n: int) -> dict[str, np.ndarray]:
    """The whole-column algorithm (as the table was built before it was built by blocks)."""
    out = {}
    for name, (cols, rows) in tables.items():
        if name == "BENCH_Status":
            continue
        seq = rows.column(1)
        if name == "BENCH_Adc":
            hb = tables["BENCH_Status"][1]
            idx = unwrap_by_reference(seq, rows.column(0), hb.column(0), hb.column(2), 256)
        else:
            idx = unwrap(seq)
        ok = np.flatnonzero((idx >= 0) & (idx < n))
        idx = idx[ok]
        if name in HELD:
            order = np.argsort(idx, kind="stable")
            ok, idx = ok[order], idx[order]
        for j, c in enumerate(cols[1:], 1):
            vals = rows.column(j)[ok]
            col = np.full(n, np.nan)
            if name in HELD:
                pos = np.searchsorted(idx, np.arange(n), side="right") - 1
                col[pos >= 0] = vals[pos[pos >= 0]]
            else:
                col[idx] = vals
            out[c] = col
    return out


def _tables(rng: np.random.Generator) -> ColumnStore:
    store = ColumnStore({
        "BENCH_Status": (("timestamp", "BenchSts_Seq", "BenchSts_Sample"), ("<f8", "<u2", "<u4"), None),
        "BENCH_Adc": (("timestamp", "Adc_Seq", "Adc_IaAdc"), ("<f8", "u1", "<i2"), ((1, 0), (1, 0), (1, 0))),
        "TGT_Telemetry": (("timestamp", "Tel_Seq", "Tel_SpeedEst"), ("<f8", "<u2", "<i4"),
                          ((1, 0), (1, 0), (1e-5, 0.0))),
        "BENCH_Aux": (("timestamp", "Aux_Seq", "Aux_TorqueAdc"), ("<f8", "<u2", "<i2"), ((1, 0), (1, 0), (0.5, -3.0))),
        "HIL_Ref": (("timestamp", "Ref_Seq", "Ref_Speed"), ("<f8", "<u2", "<i4"), ((1, 0), (1, 0), (1e-5, 0.0))),
    })
    k = np.arange(N)
    hb = k[::100]
    store.tables["BENCH_Status"].append([hb * T_S, hb & 0xFFFF, hb])
    adc = np.delete(k, rng.choice(N, 40, replace=False))                  # 40 frames lost
    store.tables["BENCH_Adc"].append([adc * T_S, adc & 0xFF, rng.integers(-3000, 3000, len(adc))])
    tel = np.delete(k, rng.choice(N, 25, replace=False))
    tel = np.insert(tel, [100, 2000, 4000], tel[[99, 1999, 3999]])       # three frames twice
    for i in rng.choice(len(tel) - 1, 30, replace=False):                 # thirty swapped with the next
        tel[[i, i + 1]] = tel[[i + 1, i]]
    tel = np.r_[tel, N + 5]                                                # one beyond the table's end
    vals = rng.integers(-10_000_000, 10_000_000, len(tel))
    for lo in range(0, len(tel), 700):                                     # in batches, as the recorder appends
        store.tables["TGT_Telemetry"].append([tel[lo:lo + 700] * T_S, tel[lo:lo + 700] & 0xFFFF, vals[lo:lo + 700]])
    aux = np.delete(k[5::10], [3, 200, 201])
    store.tables["BENCH_Aux"].append([aux * T_S, aux & 0xFFFF, rng.integers(-100, 100, len(aux))])
    ref = np.array([0, 1500, 1500, 2600, 4999])
    store.tables["HIL_Ref"].append([ref * T_S, ref, [0, 10_000_000, 12_000_000, -5_000_000, 3]])
    store.close_files()
    return store


@pytest.fixture
def small_blocks(monkeypatch):
    for mod in (sample_index, signals, view):
        monkeypatch.setattr(mod, "BLOCK", 512)
    monkeypatch.setattr(sample_index, "CHUNK", 700)


@pytest.mark.parametrize("seed", [1, 2])
def test_blocks_equal_the_whole_column_algorithm(small_blocks, tmp_path, seed):
    store = _tables(np.random.default_rng(seed))
    tables = {n: (t.names, t) for n, t in store.tables.items()}
    sig = SignalTable(tables, T_S, N)
    want = _reference(tables, N)
    assert sig.n_blocks == 10
    for name, col in want.items():
        assert np.array_equal(sig[name], col, equal_nan=True), name
        assert np.array_equal(np.concatenate([sig.block(name, b) for b in range(10)]), col, equal_nan=True)
    assert not sig.complete("Tel_SpeedEst") and not sig.complete("Aux_TorqueAdc")
    assert np.isnan(sig["Tel_SpeedEst"]).sum() == 25 and np.isnan(sig["Adc_IaAdc"]).sum() == 40
    seq = sig.sequence()        # from the counters: the 40 lost frames, the repeats, the swaps
    assert seq["BENCH_Adc"] == {"frames": N - 40, "gaps": 40, "repeats": 0, "out_of_order": 0}
    tel = seq["TGT_Telemetry"]       # (the frame beyond the end is not in the table)
    assert tel["frames"] == N - 25 + 3 + 1 and tel["gaps"] == 25 and tel["repeats"] == 3
    assert 25 <= tel["out_of_order"] <= 30
    for fmt in formats.FORMATS:
        if fmt in ("parquet", "mf4") and not _has(fmt):
            continue
        back = read_signals(write_signals(tmp_path / f"s_{fmt}", sig, fmt))
        for name, col in want.items():
            ok = np.allclose if fmt == "csv" else np.array_equal
            assert ok(back[name], col, equal_nan=True), (fmt, name)


def _has(fmt: str) -> bool:
    import importlib.util
    return importlib.util.find_spec(formats.FORMATS[fmt].NEEDS[0]) is not None


def test_metrics_do_not_depend_on_the_block_size(monkeypatch):
    rng = np.random.default_rng(3)
    t = np.arange(N) * T_S
    ref = np.where(t < 0.2, 0.0, 100.0)
    true = ref + rng.normal(0, 0.5, N)
    sig = {"t": t, "k": np.arange(N, dtype=float), "Ref_Speed": ref, "Tru_Speed": true,
           "Tel_State": np.full(N, 2.0), "Tru_FluxMag": np.ones(N),
           "Tel_SpeedEst": true + rng.normal(0, 3, N), "Tel_FluxEst": np.ones(N) + rng.normal(0, 0.01, N)}
    sig["Tel_SpeedEst"][::97] = np.nan
    whole = metrics.summary(sig, 0.05, ["eckf"], {"w": (0.1, 0.4)}, 2.0)
    monkeypatch.setattr(metrics, "_PIECE", 333)
    pieces = metrics.summary(sig, 0.05, ["eckf"], {"w": (0.1, 0.4)}, 2.0)
    _close(whole, pieces)
    e = sig["Tru_Speed"] - sig["Tel_SpeedEst"]
    m = (t - np.where(t >= t[2000], t[2000], 0.0) >= 0.05) & np.isfinite(e)       # settled after each change
    got = whole["estimation"]["steady"]["eckf"]["speed_error"]
    assert got["n"] == m.sum() and got["std"] == pytest.approx(e[m].std(), rel=1e-12)
    assert got["rms"] == pytest.approx(np.sqrt(np.mean(e[m] ** 2)), rel=1e-12)
    assert whole["estimation"]["transients"][0]["t"] == pytest.approx(0.2)


def _close(a, b, path=""):
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float):
        assert a == pytest.approx(b, rel=1e-12, abs=1e-15), path
    else:
        assert a == b, path
