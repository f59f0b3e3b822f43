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
