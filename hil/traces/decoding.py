"""Decoding a trace's frames with the DBC: frame by frame (``iter_decoded``, for ``hil decode``)
or into the rig's signal table (``trace_signals``, for ``hil plot`` and the reports).

Frames the DBC cannot use (IDs not in it, payloads that do not fit their message, error and
remote frames) are counted in a :class:`FrameCounts` and reported through ``warn`` once the
whole trace has been read.
"""

from __future__ import annotations

import contextlib
import json
import math
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np

from dbc import DBC_PATH
from dbc.codec import FrameDecodeError, MessageCodec, RigCodec
from dbc.seq import MOD, SEQ_MOD, unwrap
from hil.errors import HilError
from hil.traces.frames import Warn, check_trace_path, read_frames, warn_stderr
from hil.traces.xcp_dissect import describe

# CAN FD payload sizes: a frame of a DBC message of length L carries the smallest one >= L.
_FD_SIZES = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
# The messages sent once per sample, whose sequence counter gives the number of samples.
_PER_SAMPLE = ("BENCH_Meas", "BENCH_Adc", "BENCH_Truth", "TGT_Pwm", "TGT_Telemetry")
Rows = dict[int, list[tuple[float, ...]]]
Tables = dict[str, tuple[tuple[str, ...], np.ndarray]]


def payload_fits(codec: MessageCodec, n: int) -> bool:
    """Does a payload of n bytes fit the message (its length, or its CAN FD padded size)? XCP's
    packets are 1 to 64 bytes (its DBC messages hold the packet identifier only)."""
    if n == codec.length or (codec.name.startswith("XCP_") and 1 <= n <= 64):
        return True
    padded = next((s for s in _FD_SIZES if s >= codec.length), codec.length)
    return codec.length < n <= padded


class FrameCounts:
    """Frames a decode could not use: IDs not in the DBC, payloads that do not fit their message."""

    def __init__(self) -> None:
        self.unknown: Counter[int] = Counter()
        self.bad: Counter[str] = Counter()
        self.other: Counter[str] = Counter()    # error and remote frames

    def summary(self, dbc: str | Path) -> str | None:
        """The counts in one line (None if every frame was used)."""
        parts = []
        if self.unknown:
            ids = ", ".join(f"{i:03X}" for i in sorted(self.unknown)[:8]) + (", ..." if len(self.unknown) > 8 else "")
            parts.append(f"{sum(self.unknown.values())} frames of IDs not in {Path(dbc).name} ({ids})")
        if self.bad:
            names = ", ".join(f"{n} x{c}" for n, c in sorted(self.bad.items()))
            parts.append(f"{sum(self.bad.values())} frames whose length does not fit their message ({names})")
        if self.other:
            parts.append(", ".join(f"{c} {k} frames" for k, c in sorted(self.other.items())))
        return "; ".join(parts) or None


def _kind(msg: can.Message) -> str | None:
    """"error" or "remote" for those frames, None for a data frame."""
    if msg.is_error_frame:
        return "error"
    if msg.is_remote_frame:
        return "remote"
    return None


def wanted_ids(codec: RigCodec, only: list[str] | None, dbc: str | Path) -> set[int] | None:
    """Frame IDs of the message names or hex IDs in ``only`` (None: every frame)."""
    if not only:
        return None
    wanted = set()
    for n in only:
        if n in codec.by_name:
            wanted.add(codec.by_name[n].frame_id)
        else:
            try:
                v = int(n, 16)
            except ValueError:
                raise HilError(f"--id {n!r}: neither a message of {dbc} nor a hex ID") from None
            if not 0 <= v < 1 << 29:
                raise HilError(f"--id {n!r}: not a CAN identifier (0 to 0x1FFFFFFF)")
            wanted.add(v)
    return wanted


def iter_decoded(path: str | Path, dbc: str | Path = DBC_PATH, only: list[str] | None = None,
                 decode_choices: bool = True, warn: Warn = warn_stderr,
                 ) -> Iterator[tuple[float, int, str | None, dict | None]]:
    """(timestamp, arbitration ID, message name, signals) for each frame of a trace; with
    ``decode_choices`` signals with a DBC value table show its label (Ref_Mode=RUN).

    A frame of an ID not in the DBC has name and signals None; an error or remote frame has
    signals ``{"frame": "error"|"remote"}``; one whose payload does not fit its message has
    signals ``{"error": why}``. They are counted, and ``warn`` gets the counts at the end.
    """
    path = check_trace_path(path)
    codec = RigCodec(dbc, protocol=False)
    wanted = wanted_ids(codec, only, dbc)
    # Value tables (e.g. Ref_Mode 2 -> RUN) by message, for readable output.
    choices = {c.frame_id: {s.name: s.choices for s in c.message.signals if s.choices}
               for c in codec.by_name.values()}
    counts = FrameCounts()
    for msg in read_frames(path, warn):
        if wanted is not None and msg.arbitration_id not in wanted:
            continue
        c = codec.by_id.get(msg.arbitration_id)
        kind = _kind(msg)
        if c is None or kind:
            if kind:
                counts.other[kind] += 1
                yield msg.timestamp, msg.arbitration_id, c.name if c else None, {"frame": kind}
            else:
                counts.unknown[msg.arbitration_id] += 1
                yield msg.timestamp, msg.arbitration_id, None, None
            continue
        if not payload_fits(c, len(msg.data)):
            counts.bad[c.name] += 1
            yield msg.timestamp, msg.arbitration_id, c.name, {
                "error": f"{len(msg.data)} bytes, {c.name} has {c.length}"}
            continue
        try:
            values = c.decode_dict(msg.data)
        except FrameDecodeError as exc:
            counts.bad[c.name] += 1
            yield msg.timestamp, msg.arbitration_id, c.name, {"error": str(exc)}
            continue
        if decode_choices:
            for name, table in choices[c.frame_id].items():
                label = table.get(int(values[name]))
                if label is not None:
                    values[name] = str(label)
        xcp = describe(c.name, msg.data) if c.name.startswith("XCP_") else None
        if xcp is not None:
            values["xcp"] = xcp
        yield msg.timestamp, msg.arbitration_id, c.name, values
    s = counts.summary(dbc)
    if s:
        warn(f"{path}: {s}")


def trace_signals(path: str | Path, dbc: str | Path = DBC_PATH, rate: float | None = None,
                  warn: Warn = warn_stderr) -> tuple[dict, float]:
    """Decode a whole trace into the rig's signal table (one row per sample, time = k T_s).

    The sample rate comes from ``rate``, else from ``run.json`` beside the trace, else from the
    median spacing of the ``BENCH_Meas`` timestamps; the SI columns of the measurements need
    the run's calibration (``run.json``). Frames the DBC cannot decode are skipped and
    counted (``warn``). Returns (signals, T_s).
    """
    from hil.results.signals import build_signals
    path = check_trace_path(path)
    if rate is not None and not (rate > 0 and math.isfinite(rate)):
        raise HilError(f"--rate {rate}: expected a positive sample rate in Hz")
    codec = RigCodec(dbc, protocol=False)
    rows, meas_ts = _decode_rows(path, codec, dbc, warn)
    run_rate, calibration = _run_json(path, warn)
    if rate is not None:
        _check_rate(path, rate, run_rate, meas_ts, warn)
    T_s = 1.0 / _sample_rate(path, run_rate if rate is None else rate, meas_ts)
    tables = _tables(codec, rows)
    return build_signals(tables, T_s, _sample_count(path, tables, dbc), calibration), T_s


def _decode_rows(path: Path, codec: RigCodec, dbc: str | Path, warn: Warn) -> tuple[Rows, list[float]]:
    """Every decodable frame of the trace as a row (timestamp, raw signal values...) by frame
    ID, and the ``BENCH_Meas`` timestamps; ``warn`` gets the counts of the frames skipped."""
    rows: Rows = {}
    meas_ts = []
    meas_ids = {codec.by_name[n].frame_id for n in ("BENCH_Meas", "BENCH_Adc") if n in codec.by_name}
    counts = FrameCounts()
    for msg in read_frames(path, warn):
        c = codec.by_id.get(msg.arbitration_id)
        kind = _kind(msg)
        if c is None or kind:
            if kind:
                counts.other[kind] += 1
            else:
                counts.unknown[msg.arbitration_id] += 1
            continue
        if not payload_fits(c, len(msg.data)):
            counts.bad[c.name] += 1
            continue
        try:
            rows.setdefault(c.frame_id, []).append((msg.timestamp, *c.decode(msg.data)))
        except FrameDecodeError:
            counts.bad[c.name] += 1
            continue
        if msg.arbitration_id in meas_ids:
            meas_ts.append(msg.timestamp)
    s = counts.summary(dbc)
    if s:
        warn(f"{path}: skipped {s}")
    return rows, meas_ts


def _run_json(path: Path, warn: Warn) -> tuple[float | None, dict[str, float] | None]:
    """The sample rate and sensor calibration of the run from ``run.json`` beside the trace;
    what it cannot give (no file, a bad one) is None. A ``board.f_s`` that is not a rate (NaN,
    0, negative: a file edited by hand) is warned about and not used."""
    calibration = rate = None
    if (path.parent / "run.json").is_file():      # the run's own rate and sensor calibration
        try:
            run = json.loads((path.parent / "run.json").read_text())
            with contextlib.suppress(KeyError, TypeError, ValueError):   # the calibration may still be there
                f_s = run["board"]["f_s"]
                rate = float("nan") if isinstance(f_s, bool) else float(f_s)
                if not (math.isfinite(rate) and rate > 0):
                    warn(f"{path.parent / 'run.json'}: board.f_s is {f_s!r}, not a sample rate: not used")
                    rate = None
            from hil.experiment import Experiment
            from hil.running import build
            calibration = build.calibration_dict(Experiment.from_dict(run["experiment"]))
        except (OSError, ValueError, KeyError, TypeError, HilError):
            pass
    return rate, calibration


def _check_rate(path: Path, rate: float, run_rate: float | None, meas_ts: list[float], warn: Warn) -> None:
    """Warn when a ``--rate`` given differs from the run's own (``run.json``) by more than 1 %:
    the signals' time axis k T_s is then stretched by the ratio. Without run.json, the rate the
    measurement frames suggest, their count over their time span, is a weaker witness (a wall-clock
    run's frames jitter; lost frames lower it): warned past 5 %."""
    if run_rate is not None and math.isfinite(run_rate) and run_rate > 0:
        if abs(rate / run_rate - 1.0) > 0.01:
            warn(f"{path}: --rate {rate:g} Hz differs from the run's (run.json) {run_rate:g} Hz: the "
                 f"signals' time axis is stretched by {run_rate / rate:.4g}")
    elif len(meas_ts) >= 10 and (span := meas_ts[-1] - meas_ts[0]) > 0:
        seen = (len(meas_ts) - 1) / span
        if abs(rate / seen - 1.0) > 0.05:
            warn(f"{path}: --rate {rate:g} Hz differs from the {seen:.6g} Hz that the measurement frames "
                 f"suggest ({len(meas_ts)} over {span:.6g} s): if it is not the run's rate, the signals' "
                 f"time axis is stretched by {seen / rate:.4g}")


def _sample_rate(path: Path, rate: float | None, meas_ts: list[float]) -> float:
    """``rate``, else the inverse of the median spacing of the ``BENCH_Meas`` frames; checked."""
    if rate is None:
        if len(meas_ts) < 2:
            raise HilError(f"{path}: cannot tell the sample rate (fewer than two measurement frames, "
                           f"BENCH_Adc or BENCH_Meas); give --rate")
        spacing = float(np.median(np.diff(meas_ts)))
        if not spacing > 0:
            raise HilError(f"{path}: cannot tell the sample rate (the measurement frames' median spacing is "
                           f"{spacing:g} s); give --rate")
        rate = 1.0 / spacing
    if not (rate > 0 and math.isfinite(rate)):
        raise HilError(f"{path}: bad sample rate {rate}; give --rate")
    return rate


def _tables(codec: RigCodec, rows: Rows) -> Tables:
    """The rows as one table per message: (column names, array of rows)."""
    return {codec.by_id[fid].name: (("timestamp", *codec.by_id[fid].signal_names), np.asarray(r, dtype=float))
            for fid, r in rows.items()}


def _sample_count(path: Path, tables: Tables, dbc: str | Path) -> int:
    """The number of samples: one more than the highest (unwrapped) sequence counter of the
    per-sample messages."""
    n = 0
    for name in _PER_SAMPLE:
        if name in tables and len(tables[name][1]):
            n = max(n, int(unwrap(tables[name][1][:, 1], SEQ_MOD.get(name, MOD)).max()) + 1)
    if n == 0:
        raise HilError(f"{path}: no per-sample frames of {dbc} in this trace")
    return n
