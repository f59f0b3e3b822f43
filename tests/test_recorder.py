"""The recorder's fast paths against the libraries they stand in for: the batched BLF writer
against python-can's BLFWriter (byte for byte), the batch decoder against the frame-by-frame
codec, the on-disk columns, the in-process bus's acceptance filters, the lazy signal table."""

from __future__ import annotations

import gc
import random
import time
import warnings

import can
import numpy as np
import pytest

from dbc.codec import RigCodec
from hil import load_experiment
from hil.interfaces.virtual import LockstepVirtualBus
from hil.results.signals import SignalTable, build_signals, read_signals
from hil.running.inprocess import run_experiment
from hil.traces.blf_batch import BatchBLFWriter
from hil.traces.columns import ColumnStore

CODEC = RigCodec()


def _frames(n: int, seed: int = 1) -> list[can.Message]:
    """Random valid frames of the rig's DBC, with the flags a trace can hold."""
    r = random.Random(seed)
    out, t = [], 1.7e9 + r.random()
    codecs = list(CODEC.by_name.values())
    for _ in range(n):
        c = r.choice(codecs)
        t += r.random() * 1e-4
        out.append(can.Message(timestamp=t, arbitration_id=c.frame_id, data=r.randbytes(c.length),
                               is_fd=True, bitrate_switch=r.random() < 0.8,
                               error_state_indicator=r.random() < 0.1, is_rx=r.random() < 0.7,
                               is_extended_id=r.random() < 0.1, check=False))
    return out


@pytest.mark.parametrize("n, batch", [(1, 1), (3000, 7), (3000, 3000), (20000, 4096)])
def test_batch_blf_is_byte_identical_to_python_cans_writer(tmp_path, n, batch):
    msgs = _frames(n)
    stock, fast = tmp_path / "stock.blf", tmp_path / "fast.blf"
    w = can.BLFWriter(stock, compression_level=1)
    for m in msgs:
        w.on_message_received(m)
    w.stop()
    w = BatchBLFWriter(fast, compression_level=1)
    for i in range(0, n, batch):
        w.write_batch(msgs[i:i + batch])
    w.stop()
    assert fast.read_bytes()[:112] == stock.read_bytes()[:112]     # header bar the file times
    assert fast.read_bytes()[144:] == stock.read_bytes()[144:]
    back = list(can.BLFReader(fast))
    key = lambda m: (m.arbitration_id, m.is_extended_id, bytes(m.data), m.is_rx, m.bitrate_switch,  # noqa: E731
                     m.error_state_indicator, m.is_fd)
    assert len(back) == n and [key(m) for m in back] == [key(m) for m in msgs]


def test_batch_blf_takes_classic_frames_through_the_stock_path(tmp_path):
    msgs = [*_frames(10), can.Message(timestamp=1.7e9 + 1, arbitration_id=0x12, data=b"\x01\x02"),
            can.Message(timestamp=1.7e9 + 2, arbitration_id=0x13, is_remote_frame=True)]
    w = BatchBLFWriter(tmp_path / "x.blf")
    w.write_batch(msgs)
    w.stop()
    back = list(can.BLFReader(tmp_path / "x.blf"))
    assert [m.arbitration_id for m in back] == [m.arbitration_id for m in msgs]
    assert back[-1].is_remote_frame and not back[-2].is_fd


def test_batch_decode_is_the_frame_decoder():
    r = random.Random(5)
    for c in CODEC.by_name.values():
        assert c.compiled
        payloads = [r.randbytes(c.length) for _ in range(300)]
        with warnings.catch_warnings():
            warnings.simplefilter("error")      # random float32 payloads hold signalling NaNs: no warning
            cols = c.decode_columns(b"".join(payloads), len(payloads))
        ref = np.array([c.decode(p) for p in payloads], dtype=np.float64)
        assert np.array_equal(np.column_stack(cols), ref, equal_nan=True), c.name
    with pytest.raises(ValueError, match="frames of"):
        CODEC["BENCH_Meas"].decode_columns(b"\0" * 17, 1)


def test_column_store_round_trip_and_cleanup():
    store = ColumnStore({"A": ("timestamp", "x", "y"), "B": ("timestamp",)})
    a = store.tables["A"]
    blocks = [np.arange(12.0).reshape(3, 4) + 100 * i for i in range(5)]
    for b in blocks:
        a.append(list(b))
    want = np.concatenate([b.T for b in blocks])
    assert len(a) == 20 and a.shape == (20, 3)
    assert np.array_equal(a.array(), want) and np.array_equal(a.column(1), want[:, 1])
    assert len(store.tables["B"]) == 0 and store.tables["B"].array().shape == (0, 1)
    path = store.dir
    assert path.is_dir()
    del store, a
    gc.collect()
    assert not path.exists()        # the directory goes with the last reference


def test_acceptance_filters_act_on_delivery():
    ch = "filters-test"
    tx = LockstepVirtualBus(ch, preserve_timestamps=True)
    rx = LockstepVirtualBus(ch, can_filters=[{"can_id": 0x80, "can_mask": 0x7FF, "extended": False}])
    rx2 = LockstepVirtualBus(ch)
    stock = can.Bus(interface="virtual", channel=ch)        # a stock peer sending into our queue
    try:
        rx2.set_filters([{"can_id": 0x100, "can_mask": 0x700}])
        for aid, ext in ((0x80, False), (0x81, False), (0x80, True), (0x1FF, False)):
            tx.send(can.Message(arbitration_id=aid, is_extended_id=ext, data=b"\x01"))
        stock.send(can.Message(arbitration_id=0x80, is_extended_id=False, data=b"\x02"))
        stock.send(can.Message(arbitration_id=0x80, data=b"\x03"))      # extended: filtered out
        got = [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in iter(lambda: rx.recv(0), None)]
        assert got == [(0x80, False, b"\x01"), (0x80, False, b"\x02")]
        got2 = [m.arbitration_id for m in iter(lambda: rx2.recv(0), None)]
        assert got2 == [0x1FF]
        rx.set_filters(None)            # filters off: everything again
        tx.send(can.Message(arbitration_id=0x81, is_extended_id=False, data=b""))
        assert rx.recv(0).arbitration_id == 0x81
    finally:
        for b in (tx, rx, rx2, stock):
            b.shutdown()


def test_signal_table_is_lazy_and_equals_the_materialised_table(tmp_path):
    res = run_experiment(load_experiment("eckf_sensored_step").truncated(0.2), tmp_path, trace_format="asc")
    sig = res.signals
    assert isinstance(sig, SignalTable)
    whole = build_signals(sig.tables, sig.T_s, sig.n, sig.calibration)
    assert list(sig) == list(whole) and len(sig) == len(whole) and "Meas_Ia" in sig
    for name in whole:
        assert np.array_equal(sig[name], whole[name], equal_nan=True), name
    back = read_signals(res.signals_path)
    assert list(back) == list(whole)
    for name in whole:
        assert np.array_equal(back[name], whole[name], equal_nan=True), name
    with np.load(res.signals_path) as z:        # the members hold the frames' raw values
        assert z["Tru_Speed"].dtype == np.int32 and z["Adc_IaAdc"].dtype == np.int16
        assert np.array_equal(z["Tru_Speed"] * 1e-5, whole["Tru_Speed"])
    # The ASC trace (stock writer path) holds every frame the recorder counted.
    assert sum(1 for _ in can.ASCReader(res.trace)) == res.metrics["nodes"]["recorder"]["frames"]


def test_signals_wait_while_a_batch_is_written():
    """Ctrl-C (or SIGTERM) during a batch write is delivered after it, never inside it: a
    trace is not left with half a BLF container (what a SIGTERM mid-flush once did)."""
    import os
    import signal

    from hil.traces.recorder import signals_held
    done = False
    with pytest.raises(KeyboardInterrupt):
        with signals_held():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)            # a handler would have run by now
            done = True
    assert done
