"""Reading traces back: any python-can log format, decoded with the DBC."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import can

from dbc import DBC_PATH
from dbc.codec import FrameDecodeError, RigCodec
from hil.errors import HilError

READABLE = (".blf", ".asc", ".log", ".csv", ".trc", ".mf4", ".db")


def read_frames(path: str | Path) -> Iterator[can.Message]:
    """Frames of a trace file, with a clear error for a missing, unknown or corrupt file."""
    path = Path(path)
    if not path.is_file():
        raise HilError(f"{path}: no such trace file")
    if path.suffix.lower() not in READABLE:
        raise HilError(f"{path}: unknown trace format {path.suffix!r} (expected one of {', '.join(READABLE)})")
    try:
        reader = can.LogReader(str(path))
    except Exception as exc:  # python-can raises various types for bad files
        raise HilError(f"{path}: cannot open trace: {exc}") from None
    try:
        with reader:
            yield from reader
    except (HilError, GeneratorExit):
        raise
    except Exception as exc:
        raise HilError(f"{path}: corrupt or truncated trace: {type(exc).__name__}: {exc}") from None


def iter_decoded(path: str | Path, dbc: str | Path = DBC_PATH, only: list[str] | None = None,
                 decode_choices: bool = True) -> Iterator[tuple[float, int, str | None, dict | None]]:
    """(timestamp, arbitration ID, message name, signals) for each frame of a trace; with
    ``decode_choices`` signals with a DBC value table show its label (Ref_Mode=RUN)."""
    codec = RigCodec(dbc, required={})
    wanted: set[int] | None = None
    if only:
        wanted = set()
        for n in only:
            if n in codec.by_name:
                wanted.add(codec.by_name[n].frame_id)
            else:
                try:
                    wanted.add(int(n, 16))
                except ValueError:
                    raise HilError(f"--id {n!r}: neither a message of {dbc} nor a hex ID") from None
    # Value tables (e.g. Ref_Mode 2 -> RUN) by message, for readable output.
    choices = {c.frame_id: {s.name: s.choices for s in c.message.signals if s.choices}
               for c in codec.by_name.values()}
    for msg in read_frames(path):
        if wanted is not None and msg.arbitration_id not in wanted:
            continue
        c = codec.by_id.get(msg.arbitration_id)
        if c is None:
            yield msg.timestamp, msg.arbitration_id, None, None
            continue
        try:
            values = c.decode_dict(msg.data)
        except FrameDecodeError as exc:
            yield msg.timestamp, msg.arbitration_id, c.name, {"error": str(exc)}
            continue
        if decode_choices:
            for name, table in choices[c.frame_id].items():
                label = table.get(int(values[name]))
                if label is not None:
                    values[name] = str(label)
        yield msg.timestamp, msg.arbitration_id, c.name, values


def trace_signals(path: str | Path, dbc: str | Path = DBC_PATH, rate: float | None = None) -> tuple[dict, float]:
    """Decode a whole trace into the rig's signal table (one row per sample, time = k T_s).

    The sample rate comes from ``rate``, else from ``run.json`` beside the trace, else from the
    median spacing of the ``BENCH_Meas`` timestamps; the SI columns of the measurements need
    the run's calibration (``run.json``). Returns (signals, T_s).
    """
    import json

    import numpy as np

    from hil.signals import build_signals
    path = Path(path)
    codec = RigCodec(dbc, required={})
    rows: dict[int, list] = {}
    meas_ts = []
    meas_id = codec.by_name["BENCH_Meas"].frame_id if "BENCH_Meas" in codec.by_name else None
    for msg in read_frames(path):
        c = codec.by_id.get(msg.arbitration_id)
        if c is None:
            continue
        try:
            rows.setdefault(c.frame_id, []).append((msg.timestamp, *c.decode(msg.data)))
        except FrameDecodeError:
            continue
        if msg.arbitration_id == meas_id:
            meas_ts.append(msg.timestamp)
    calibration = None
    if (path.parent / "run.json").exists():      # the run's own rate and sensor calibration
        try:
            run = json.loads((path.parent / "run.json").read_text())
            if rate is None:
                rate = float(run["board"]["f_s"])
            from hil import build
            from hil.experiment import Experiment
            calibration = build.calibration_dict(Experiment.from_dict(run["experiment"]))
        except (ValueError, KeyError, TypeError, HilError):
            pass
    if rate is None:
        if len(meas_ts) < 2:
            raise HilError(f"{path}: cannot tell the sample rate (no BENCH_Meas frames); give --rate")
        rate = 1.0 / float(np.median(np.diff(meas_ts)))
    if not rate > 0:
        raise HilError(f"{path}: bad sample rate {rate}")
    T_s = 1.0 / rate
    tables = {codec.by_id[fid].name: (("timestamp", *codec.by_id[fid].signal_names), np.asarray(r, dtype=float))
              for fid, r in rows.items()}
    n = 0
    for name in ("BENCH_Meas", "BENCH_Truth", "TGT_Pwm", "TGT_Telemetry"):
        if name in tables and len(tables[name][1]):
            from dbc.seq import unwrap
            n = max(n, int(unwrap(tables[name][1][:, 1]).max()) + 1)
    if n == 0:
        raise HilError(f"{path}: no per-sample frames of {dbc} in this trace")
    return build_signals(tables, T_s, n, calibration), T_s
