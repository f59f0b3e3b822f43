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
Both read any range of rows. The directory goes when the store is garbage-collected or
closed, or stays where :meth:`ColumnStore.keep` puts it (the cross-process handoff), and
:meth:`ColumnStore.open` reads it back from its manifest.
"""

from __future__ import annotations

import bisect
import json
import shutil
import tempfile
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import BinaryIO

import numpy as np

F8 = np.dtype("<f8")
MANIFEST = "manifest.json"


class ColumnTable:
    """The rows of one message: ``len()`` rows; ``column(j, start, stop)`` the j-th column's
    physical values, ``raw(j, start, stop)`` its raw ones, ``scaling[j]`` its (scale, offset),
    ``dtypes[j]`` its raw dtype; ``array()`` all of them as a (rows, columns) float64 array
    (for small tables and tests)."""

    def __init__(self, names: tuple[str, ...], path: Path, dtypes: Sequence[np.dtype] | None = None,
                 scaling: Sequence[tuple[float, float]] | None = None) -> None:
        self.names = names
        self.path = path
        self.dtypes = tuple(np.dtype(d) for d in dtypes) if dtypes is not None else (F8,) * len(names)
        self.scaling = tuple(scaling) if scaling is not None else ((1.0, 0.0),) * len(names)
        self._pos = np.cumsum([0] + [d.itemsize for d in self.dtypes]).tolist()   # byte offsets in a row
        self.rows = 0
        self._blocks: list[tuple[int, int]] = []     # (file offset, rows) of each batch
        self._starts: list[int] = []                 # first row of each batch
        self._size = 0
        self._fh: BinaryIO | None = None
        self.store: ColumnStore | None = None        # keeps the directory alive while read

    def append(self, cols: Sequence[np.ndarray]) -> None:
        """Append rows given as one array per column (all of the same length), each cast to
        its column's dtype (raw values for a scaled column)."""
        n = len(cols[0])
        if not n:
            return
        if self._fh is None:        # (the first append starts the file afresh: closed by close())
            self._fh = open(self.path, "ab" if self.rows else "wb")
        for c, dt in zip(cols, self.dtypes, strict=True):
            self._fh.write(np.ascontiguousarray(c, dtype=dt).tobytes())
        self._blocks.append((self._size, n))
        self._starts.append(self.rows)
        self._size += self._pos[-1] * n
        self.rows += n

    def close(self) -> None:
        """Close the file for appending (reading works before and after)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None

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
            self._fh.flush()
        size = dt.itemsize
        with open(self.path, "rb") as f:
            b = bisect.bisect_right(self._starts, start) - 1
            while b < len(self._blocks) and self._starts[b] < stop:
                offset, n = self._blocks[b]
                r0 = self._starts[b]
                lo, hi = max(start, r0), min(stop, r0 + n)
                f.seek(offset + self._pos[j] * n + size * (lo - r0))
                f.readinto(memoryview(out[lo - start:hi - start]).cast("B"))
                b += 1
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
                "scaling": [list(s) for s in self.scaling], "blocks": self._blocks}

    @classmethod
    def from_manifest(cls, d: Mapping, directory: Path) -> ColumnTable:
        t = cls(tuple(d["names"]), directory / d["file"], [np.dtype(x) for x in d["dtypes"]],
                [tuple(s) for s in d["scaling"]])
        for offset, n in d["blocks"]:
            t._blocks.append((int(offset), int(n)))
            t._starts.append(t.rows)
            t.rows += int(n)
        t._size = t._pos[-1] * t.rows
        if t.rows and (not t.path.is_file() or t.path.stat().st_size < t._size):
            raise ValueError(f"{t.path.name}: shorter than its {t.rows} rows")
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
        """End of the run: no more appends (the tables stay readable)."""
        for t in self.tables.values():
            t.close()

    def close(self) -> None:
        """Delete the files (the tables cannot be read after this)."""
        self.close_files()
        self._cleanup()

    def keep(self) -> Path:
        """Close for appending, write the manifest and keep the directory after this store goes
        (for another process to :meth:`open`); its path."""
        self.close_files()
        self._cleanup.detach()
        tmp = self.dir / (MANIFEST + ".tmp")
        tmp.write_text(json.dumps({n: t.manifest() for n, t in self.tables.items()}))
        tmp.replace(self.dir / MANIFEST)
        return self.dir

    @classmethod
    def open(cls, directory: str | Path, remove: bool = True) -> ColumnStore:
        """The store kept in ``directory`` (deleted with the store when ``remove``); a missing
        or bad manifest, or a file shorter than it says, raises OSError or ValueError."""
        directory = Path(directory)
        d = json.loads((directory / MANIFEST).read_text())
        self = cls.__new__(cls)
        self.dir = directory
        self.tables = {}
        for name, m in d.items():
            self.tables[name] = ColumnTable.from_manifest(m, directory)
            self.tables[name].store = self
        self._cleanup = weakref.finalize(self, shutil.rmtree, directory, ignore_errors=True)
        if not remove:
            self._cleanup.detach()
        return self
