"""Decoded frame rows of a run, one column per signal at the width of its raw value, on disk.

The recorder appends each batch of decoded frames here to one raw file per message in a
private temporary directory, a block per batch (the batch's columns one after the other),
so that the memory a run uses does not grow with its length. A column holds what the frame
carried: the raw integer of a DBC signal (``int16`` for a 16-bit signed one) with its
``(scale, offset)``, as the DBC and MF4 hold it, so that a 16-bit signal takes 2 bytes a row
rather than 8; timestamps and the signals of messages the fast codec does not lay out are
float64 with scale 1. :meth:`ColumnTable.column` gives the physical value
``raw * scale + offset`` computed as :meth:`dbc.codec.MessageCodec.decode_columns` does, so the
values are those of a float64 decode, bit for bit; :meth:`ColumnTable.raw` the raw values.
Both read any range of rows (a column is a file of its own). The directory goes when the store is garbage-collected or
closed, or stays where :meth:`ColumnStore.keep` puts it (the cross-process handoff), and
:meth:`ColumnStore.open` reads it back from its manifest.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import weakref
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import BinaryIO

import numpy as np

F8 = np.dtype("<f8")
MANIFEST = "manifest.json"


def _close_each(closers: Iterable[Callable[[], None]]) -> None:
    """Call every closer; the first OSError is raised after all have run."""
    error = None
    for close in closers:
        try:
            close()
        except OSError as exc:
            error = error or exc
    if error is not None:
        raise error


class ColumnTable:
    """The rows of one message: ``len()`` rows; ``column(j, start, stop)`` the j-th column's
    physical values, ``raw(j, start, stop)`` its raw ones, ``scaling[j]`` its (scale, offset),
    ``dtypes[j]`` its raw dtype; ``array()`` all of them as a (rows, columns) float64 array
    (for small tables and tests). One file per column (``<path>.<j>``), row r at byte
    r * itemsize: a range of rows is one read, and nothing is kept per batch."""

    def __init__(self, names: tuple[str, ...], path: Path, dtypes: Sequence[np.dtype] | None = None,
                 scaling: Sequence[tuple[float, float]] | None = None) -> None:
        self.names = names
        self.path = path
        self.dtypes = tuple(np.dtype(d) for d in dtypes) if dtypes is not None else (F8,) * len(names)
        self.scaling = tuple(scaling) if scaling is not None else ((1.0, 0.0),) * len(names)
        self.rows = 0
        self._fh: list[BinaryIO] | None = None
        self.store: ColumnStore | None = None        # keeps the directory alive while read

    def file(self, j: int) -> Path:
        return self.path.with_name(f"{self.path.name}.{j}")

    def append(self, cols: Sequence[np.ndarray]) -> None:
        """Append rows given as one array per column (all of the same length), each cast to
        its column's dtype (raw values for a scaled column)."""
        n = len(cols[0])
        if not n:
            return
        if self._fh is None:        # (the first append starts the files afresh: closed by close())
            self._fh = [open(self.file(j), "ab" if self.rows else "wb") for j in range(len(self.names))]
        for f, c, dt in zip(self._fh, cols, self.dtypes, strict=True):
            f.write(np.ascontiguousarray(c, dtype=dt).tobytes())
        self.rows += n

    def close(self) -> None:
        """Close the files for appending (reading works before and after)."""
        if self._fh is not None:
            fh, self._fh = self._fh, None
            _close_each(f.close for f in fh)

    def __len__(self) -> int:
        return self.rows

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, len(self.names))

    def raw(self, j: int, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Raw values of column j for rows [start, stop), in the column's dtype."""
        stop = self.rows if stop is None else min(stop, self.rows)
        start = max(0, start)
        dt = self.dtypes[j]
        out = np.empty(max(0, stop - start), dt)
        if start >= stop:
            return out
        if self._fh is not None:
            self._fh[j].flush()
        with open(self.file(j), "rb") as f:
            f.seek(dt.itemsize * start)
            got = f.readinto(memoryview(out).cast("B"))
        if got != out.nbytes:
            raise OSError(f"{self.file(j)}: {got} of {out.nbytes} bytes read (the file is short)")
        return out

    def column(self, j: int, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Physical values (float64) of column j for rows [start, stop): raw * scale + offset,
        in the order the codec's column decoder computes them."""
        col = self.raw(j, start, stop).astype(np.float64)
        scale, offset = self.scaling[j]
        if scale != 1.0:
            col *= scale
        if offset != 0.0:
            col += offset
        return col

    def array(self) -> np.ndarray:
        if not self.rows:
            return np.empty((0, len(self.names)))
        return np.column_stack([self.column(j) for j in range(len(self.names))])

    def manifest(self) -> dict:
        return {"names": list(self.names), "file": self.path.name, "dtypes": [d.str for d in self.dtypes],
                "scaling": [list(s) for s in self.scaling], "rows": self.rows}

    @classmethod
    def from_manifest(cls, d: Mapping, directory: Path) -> ColumnTable:
        """The table a manifest entry describes; rows that a file lacks (its writer stopped by a
        full disk) are cut from every column (the table keeps the rows all its columns have)."""
        t = cls(tuple(d["names"]), directory / str(d["file"]), [np.dtype(x) for x in d["dtypes"]],
                [(float(a), float(b)) for a, b in d["scaling"]])
        if len(t.dtypes) != len(t.names) or len(t.scaling) != len(t.names):
            raise ValueError(f"{d['file']}: {len(t.names)} columns, {len(t.dtypes)} dtypes, {len(t.scaling)} scalings")
        t.rows = int(d["rows"])
        for j, dt in enumerate(t.dtypes):
            have = t.file(j).stat().st_size // dt.itemsize if t.rows else 0
            t.rows = min(t.rows, have)
        return t


class ColumnStore:
    """One :class:`ColumnTable` per message name, in a temporary directory of its own.
    ``tables`` maps a name to its column names, or to (names, dtypes, scaling)."""

    def __init__(self, tables: Mapping[str, tuple], prefix: str = "hil-rows-",
                 directory: Path | None = None) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix=prefix)) if directory is None else Path(directory)
        self.tables: dict[str, ColumnTable] = {}
        for t, (name, spec) in enumerate(tables.items()):
            if spec and isinstance(spec[0], str):
                spec = (spec,)
            self.tables[name] = ColumnTable(tuple(spec[0]), self.dir / f"{t}.col", *spec[1:])
            self.tables[name].store = self
        # The callback holds the path only (the tables refer to the store: no cycle through it).
        self._cleanup = weakref.finalize(self, shutil.rmtree, self.dir, ignore_errors=True)

    def close_files(self) -> None:
        """End of the run: no more appends (the tables stay readable); every table's files closed,
        the first error raised after."""
        _close_each(t.close for t in self.tables.values())

    def close(self) -> None:
        """Delete the files (the tables cannot be read after this)."""
        self.close_files()
        self._cleanup()

    def keep(self) -> Path:
        """Close for appending, write the manifest and keep the directory after this store goes
        (for another process to :meth:`open`); its path."""
        self.close_files()
        tmp = self.dir / (MANIFEST + ".tmp")
        tmp.write_text(json.dumps({n: t.manifest() for n, t in self.tables.items()}))
        tmp.replace(self.dir / MANIFEST)
        self._cleanup.detach()          # (only once the manifest is there: else the files go)
        return self.dir

    @classmethod
    def open(cls, directory: str | Path, remove: bool = True) -> ColumnStore:
        """The store kept in ``directory`` (deleted with the store when ``remove``); a missing
        or bad manifest, or a file shorter than it says, raises OSError or ValueError."""
        directory = Path(directory)
        self = cls.__new__(cls)
        self.dir = directory
        self.tables = {}
        # first: a directory whose manifest is bad goes too (with remove)
        self._cleanup = weakref.finalize(self, shutil.rmtree, directory, ignore_errors=True)
        if not remove:
            self._cleanup.detach()
        d = json.loads((directory / MANIFEST).read_text())
        if not isinstance(d, dict) or not all(isinstance(m, dict) for m in d.values()):
            raise ValueError(f"{directory / MANIFEST}: not a manifest of tables")
        for name, m in d.items():
            try:
                self.tables[name] = ColumnTable.from_manifest(m, directory)
            except (KeyError, TypeError) as exc:
                raise ValueError(f"{directory / MANIFEST}: table {name}: bad entry ({exc})") from None
            self.tables[name].store = self
        return self
