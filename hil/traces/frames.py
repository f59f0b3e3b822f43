"""Reading a trace file's CAN frames: any python-can log format, with clear errors.

Bad trace files get a :class:`~hil.errors.HilError` that names the file and what is wrong
with it, never a traceback; what can still be read of a damaged file is read:

- a truncated BLF (a copy cut short, a logger killed before it closed the file) gives the
  frames before the cut, with a warning that says the file is truncated;
- a BLF corrupt in the middle gives the frames before the damage, then an error that says
  where (byte offset) and after how many frames;
- a malformed line of an ASC or candump ``.log`` trace is skipped and counted, with a
  warning that names the first one (line number and text);
- a missing, empty, unknown or directory "file", or one with no CAN frame at all, is an error.

Warnings go through ``warn`` (default: one ``hil: warning: ...`` line on stderr), once the
whole file has been read. Decoding the frames with the DBC is :mod:`hil.traces.decoding`.
"""

from __future__ import annotations

import struct
import sys
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TextIO

import can

from hil.errors import HilError

READABLE = (".blf", ".asc", ".log", ".csv", ".trc", ".mf4", ".db")
TEXT = (".asc", ".log")
Warn = Callable[[str], None]


def warn_stderr(msg: str) -> None:
    """The default ``warn``: one line on stderr."""
    print(f"hil: warning: {msg}", file=sys.stderr, flush=True)


def _one_line(exc: BaseException) -> str:
    """An exception as one line: its type, then its text with the whitespace collapsed."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def check_trace_path(path: str | Path) -> Path:
    """The trace file, checked: exists, is a file, has a readable extension, is not empty."""
    path = Path(path)
    if path.is_dir():
        raise HilError(f"{path}: is a directory, not a trace file")
    if not path.exists():
        raise HilError(f"{path}: no such trace file")
    if path.suffix.lower() not in READABLE:
        raise HilError(f"{path}: unknown trace format {path.suffix!r} (expected one of {', '.join(READABLE)})")
    try:
        size = path.stat().st_size
        with open(path, "rb"):
            pass
    except OSError as exc:
        raise HilError(f"{path}: cannot open trace: {exc.strerror or exc}") from None
    if size == 0:
        raise HilError(f"{path}: cannot open trace: empty file (0 bytes)")
    return path


class _Read:
    """What reading one file found: frames, and problems that did not stop it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.frames = 0
        self.truncated: str | None = None      # "the file is truncated (...)"
        self.malformed: list[tuple[int, str, str]] = []   # (line number, line, why)
        self.note: str | None = None           # a hint when no frame was found

    def malformed_text(self) -> str:
        """How many lines were malformed, and the first one."""
        lineno, line, why = self.malformed[0]
        n = len(self.malformed)
        return (f"{n} malformed line{'s' if n != 1 else ''} (first: line {lineno}: {_clip(line)!r}: {why})")

    def finish(self, warn: Warn) -> None:
        """At the end of the file: warnings for what was skipped, an error if nothing was read."""
        path = self.path
        if self.frames == 0:
            why = "; ".join(p for p in (self.truncated, self.malformed and self.malformed_text()) if p)
            raise HilError(f"{path}: no CAN frames could be read: {why or self.note or 'the file holds none'}")
        if self.truncated:
            warn(f"{path}: {self.truncated}; read the {self.frames} frames before the cut")
        if self.malformed:
            warn(f"{path}: skipped {self.malformed_text()}; read {self.frames} frames")


def _clip(s: str, n: int = 60) -> str:
    """A line for a message: stripped, cut to n characters."""
    s = s.strip()
    return s if len(s) <= n else s[: n - 3] + "..."


def read_frames(path: str | Path, warn: Warn = warn_stderr) -> Iterator[can.Message]:
    """Frames of a trace file, with a clear error for a missing, unknown, empty or corrupt file
    and a warning for a truncated file or skipped malformed lines (see the module's doc)."""
    path = check_trace_path(path)
    st = _Read(path)
    suffix = path.suffix.lower()
    if suffix == ".blf":
        frames = _blf_frames(path, st)
    elif suffix in TEXT:
        frames = _text_frames(path, st)
    else:
        frames = _other_frames(path, st)
    for msg in frames:
        st.frames += 1
        yield msg
    st.finish(warn)


# -- BLF ---------------------------------------------------------------------------------------
def _blf_frames(path: Path, st: _Read) -> Iterator[can.Message]:
    """A BLF's frames: up to the cut of a truncated file, an error at damage before it."""
    from can.io.blf import FILE_HEADER_SIZE, FILE_HEADER_STRUCT, BLFParseError
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(FILE_HEADER_STRUCT.size)
    if head[:4] != b"LOGG":
        raise HilError(f"{path}: cannot open trace: not a BLF file (it does not start with the BLF signature 'LOGG')")
    if len(head) < FILE_HEADER_STRUCT.size:
        raise HilError(f"{path}: cannot open trace: truncated BLF: {size} bytes, shorter than the BLF file header "
                       f"({FILE_HEADER_STRUCT.size} bytes)")
    try:
        reader = can.BLFReader(str(path))
    except Exception as exc:  # python-can raises struct.error, BLFParseError, ...
        raise HilError(f"{path}: cannot open trace: cannot read the BLF header: {_one_line(exc)}") from None
    declared = int(reader.file_size)
    if declared > size:
        st.truncated = f"the file is truncated ({size} of the {declared} bytes its header gives)"
    elif declared <= FILE_HEADER_SIZE < size:   # the writer never closed it: the header has no size
        st.truncated = "the file is truncated (its writer did not close it: the header gives no size)"
    it = iter(reader)
    try:
        while True:
            try:
                msg = next(it)
            except StopIteration:
                break
            except (struct.error, zlib.error, BLFParseError, ValueError, EOFError) as exc:
                try:
                    pos = reader.file.tell()
                except (OSError, ValueError):
                    pos = size
                if st.truncated and pos >= size:     # the cut: what came before it is good
                    break
                raise HilError(f"{path}: corrupt BLF at byte {pos} of {size}, after {st.frames} frames: "
                               f"{_blf_reason(exc)}") from None
            yield msg
    finally:
        reader.stop()


def _blf_reason(exc: BaseException) -> str:
    """What python-can's exception says about the damage in a BLF, in words."""
    if isinstance(exc, zlib.error):
        return f"a compressed container does not decompress ({exc})"
    if isinstance(exc, struct.error):
        return f"an object is shorter than its header says ({exc})"
    if type(exc).__name__ == "BLFParseError":
        return f"an object does not start with the signature 'LOBJ'{': ' + str(exc) if str(exc) else ''}"
    return _one_line(exc)


# -- ASC and candump .log: line by line, malformed lines skipped -------------------------------------
class _Lines:
    """A text file's lines for python-can's text readers, counted (1-based) for the errors. A last
    line without its end of line may be a line cut short (a copy or a write broken off): it is
    handed on (a complete frame is not lost; a fragment is caught by the length checks of the
    decoder and the replay) and recorded in ``cut``, unless it is the ASC's ``End TriggerBlock``;
    ``ended`` says whether that line was seen (any case, any indentation)."""

    def __init__(self, f: TextIO) -> None:
        self.f = f
        self.lineno = 0
        self.line = ""
        self.cut: tuple[int, str] | None = None
        self.ended = False

    def __iter__(self) -> _Lines:
        return self

    def __next__(self) -> str:
        line = next(self.f)
        self.lineno += 1
        self.line = line
        if line.lstrip().lower().startswith("end triggerblock"):
            self.ended = True
        elif not line.endswith(("\n", "\r")) and line.strip():
            self.cut = (self.lineno, line)
        return line

    def close(self) -> None:
        """Nothing: python-can's reader closes its file when done; the caller does."""


class _ASCReader(can.ASCReader):
    """python-can's ASC reader, skipping (and recording) a frame line it cannot parse."""

    def __init__(self, lines: _Lines, st: _Read) -> None:
        super().__init__(lines)
        self._lines, self._st = lines, st

    def _bad(self, exc: Exception) -> None:
        """Record the current line as malformed."""
        self._st.malformed.append((self._lines.lineno, self._lines.line, _one_line(exc)))

    def _process_classic_can_frame(self, line: str, msg_kwargs: dict[str, Any]) -> can.Message | None:
        """A classic CAN frame line's frame; None (recorded) if it is malformed."""
        try:
            return super()._process_classic_can_frame(line, msg_kwargs)
        except (ValueError, IndexError, KeyError, TypeError) as exc:
            self._bad(exc)
            return None

    def _process_fd_can_frame(self, line: str, msg_kwargs: dict[str, Any]) -> can.Message | None:
        """A CAN FD frame line's frame; None (recorded) if it is malformed."""
        try:
            return super()._process_fd_can_frame(line, msg_kwargs)
        except (ValueError, IndexError, KeyError, TypeError) as exc:
            self._bad(exc)
            return None


def _text_frames(path: Path, st: _Read) -> Iterator[can.Message]:
    """An ASC or candump -L trace's frames, malformed frame lines skipped and recorded."""
    kind = "ASC" if path.suffix.lower() == ".asc" else "candump -L"
    with open(path, "rb") as f:
        head = f.read(1 << 16)
    if b"\x00" in head:
        raise HilError(f"{path}: cannot open trace: binary data, not {'an ASC' if kind == 'ASC' else 'a candump -L'} "
                       "text trace")
    # Undecodable bytes become U+FFFD: a comment in another encoding is harmless, a frame
    # line with one is malformed and skipped like any other.
    with open(path, encoding="utf-8", errors="replace") as f:
        lines = _Lines(f)
        if kind == "ASC":
            st.note = "no frame line in ASC format (is it an ASC file?)"
            reader = _ASCReader(lines, st)
            try:
                yield from reader
            except (ValueError, IndexError, KeyError, TypeError) as exc:
                raise HilError(f"{path}: line {lines.lineno}: cannot read {_clip(lines.line)!r}: "
                               f"{_one_line(exc)}") from None
            _text_end(lines, st, "no 'End TriggerBlock' line, which ends every ASC trace" if not lines.ended else None)
            return
        st.note = "no line in candump -L format '(TIME) IFACE ID#DATA'"
        while True:   # a candump line stands alone: after a bad one, a new reader goes on
            try:
                yield from can.CanutilsLogReader(lines)
                _text_end(lines, st, None)
                return
            except (ValueError, IndexError, KeyError, TypeError) as exc:
                st.malformed.append((lines.lineno, lines.line, _one_line(exc)))


def _text_end(lines: _Lines, st: _Read, missing_end: str | None) -> None:
    """A text trace read to its end: cut short if its last line has no end of line (that line is
    left out) or, for ASC, if it has no ``End TriggerBlock``."""
    if lines.cut is not None:
        lineno, line = lines.cut
        st.truncated = (f"the file may be truncated (its last line, line {lineno} {_clip(line)!r}, has no end of "
                        f"line: its frame may be cut short)")
    elif missing_end:
        st.truncated = f"the file may be truncated ({missing_end})"


# -- the other python-can formats (.csv, .trc, .mf4, .db) --------------------------------------------
def _other_frames(path: Path, st: _Read) -> Iterator[can.Message]:
    """The frames of a .csv, .trc, .mf4 or .db trace, through python-can's LogReader."""
    try:
        reader = can.LogReader(str(path))
    except Exception as exc:  # python-can raises various types for bad files
        raise HilError(f"{path}: cannot open trace: {_one_line(exc)}") from None
    try:
        with reader:
            yield from reader
    except GeneratorExit:
        raise
    except Exception as exc:
        raise HilError(f"{path}: corrupt or truncated trace after {st.frames} frames: {_one_line(exc)}") from None
