"""NPZ, the default format: a zip of ``.npy`` members as ``np.savez_compressed`` writes, each
column stored at the width of its source and deflated, written a block at a time.

- A decoded column is its frames' **raw values** (``Tru_Speed.npy`` is the int32 that
  ``BENCH_Truth`` carried), with ``scale`` and ``offset`` in the member's comment, the JSON
  object ``{"unit", "comment", "scale", "offset"}``: physical = raw * scale + offset, as in the
  DBC (and MF4). A 16-bit signal takes 2 bytes a sample before compression, not 8.
- A column some samples lack (a lost frame, a held message before its first frame) has a
  member ``<name>.present.npy``: one bit per sample (``np.packbits``); the reader puts NaN
  where the bit is 0.
- A computed column (``t``, ``k``, ``Tru_FluxMag``, ``Meas_Ia``...) is stored as its recipe
  (:mod:`hil.results.derived`), in the zip archive's comment: the JSON object
  ``{"hil_signals": 2, "n": ..., "columns": [...], "computed": {name: recipe with unit and
  comment}}``, which also keeps the table's column order.

:func:`read` gives the float64 physical columns, equal bit for bit to the table written
(``np.load`` gives the raw members: read with this module, or
:func:`hil.results.signals.read_signals`). Files of the earlier layout (float64 members, no
archive comment) are read as they are.
"""

from __future__ import annotations

import json
import time
import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from hil.results import derived
from hil.results.formats.view import TableView
from hil.results.units import NONE, ColumnInfo

SUFFIX = ".npz"
NEEDS = None
SIDECARS = ()
_ZIP_COMMENT_MAX = 0xFFFF
LEVEL = 1           # zlib level: 6 makes the file about 10 % smaller and takes three times as long
VERSION = 2
PRESENT = ".present"


def zip_comment(info: ColumnInfo, extra: Mapping | None = None) -> bytes:
    """The NPZ member comment of a column: its JSON, the comment cut to fit a zip comment."""
    comment = info.comment.encode()
    while True:
        text = comment.decode(errors="ignore")          # a character cut in two is dropped
        raw = json.dumps({"unit": info.unit, "comment": text, **(extra or {})}, ensure_ascii=False).encode()
        if len(raw) <= _ZIP_COMMENT_MAX or not comment:
            return raw
        comment = comment[:max(0, len(comment) - (len(raw) - _ZIP_COMMENT_MAX))]


def _member(zf: zipfile.ZipFile, name: str, dtype: np.dtype, n: int, parts: Iterable[np.ndarray],
            comment: bytes) -> None:
    """One ``.npy`` member of shape (n,), its data written a part at a time."""
    if dtype.hasobject:         # (np.save refuses them without pickling too)
        raise ValueError(f"column {name}: an object array cannot be stored")
    member = zipfile.ZipInfo(name + ".npy", time.localtime(time.time())[:6])
    member.compress_type, member.external_attr = zipfile.ZIP_DEFLATED, 0o600 << 16
    member._compresslevel = LEVEL           # what ZipFile.writestr sets from its compresslevel
    member.comment = comment
    with zf.open(member, "w", force_zip64=True) as f:
        np.lib.format.write_array_header_1_0(
            f, {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False, "shape": (n,)})
        for p in parts:
            f.write(np.ascontiguousarray(p, dtype=dtype).tobytes())


def write(path: Path, signals: Mapping[str, np.ndarray], info: Mapping[str, ColumnInfo],
          name: str | None = None) -> None:
    """The table's columns a block at a time (a :class:`~hil.results.signals.SignalTable` is never
    whole in memory): raw members, presence bits, recipes (see the module's docstring)."""
    v = TableView(signals)
    computed = {}
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for col in v.names:
            ci = info.get(col, NONE)
            recipe = v.recipe(col)
            if recipe is not None:
                computed[col] = {**recipe, "unit": ci.unit, "comment": ci.comment}
                continue
            dtype, scale, offset = v.scaling(col)
            bits: list[np.ndarray] | None = None if v.complete(col) else []   # n/8 bytes, where some lack

            def parts(col: str = col, bits: list | None = bits) -> Iterable[np.ndarray]:
                for b in range(v.n_blocks):
                    raw, present = v.raw(col, b)
                    if bits is not None:
                        bits.append(np.packbits(np.ones(len(raw), bool) if present is None else present))
                    yield raw
            _member(zf, col, dtype, v.n, parts(), zip_comment(ci, {"scale": scale, "offset": offset}))
            if bits is not None:
                packed = np.concatenate(bits) if bits else np.empty(0, np.uint8)
                _member(zf, col + PRESENT, np.dtype("u1"), len(packed), [packed],
                        json.dumps({"present_of": col, "n": v.n}).encode())
        zf.comment = _archive_comment(v, computed)


def _archive_comment(v: TableView, computed: dict) -> bytes:
    doc = {"hil_signals": VERSION, "n": v.n, "columns": v.names, "computed": computed}
    raw = json.dumps(doc, ensure_ascii=False).encode()
    if len(raw) > _ZIP_COMMENT_MAX:     # the comments go first (the recipes are what is needed)
        doc["computed"] = {k: {**r, "comment": ""} for k, r in computed.items()}
        raw = json.dumps(doc, ensure_ascii=False).encode()
    return raw


def _layout(zf: zipfile.ZipFile) -> tuple[dict | None, dict[str, dict]]:
    """The archive's JSON (None: a file of the earlier layout) and each member's."""
    try:
        doc = json.loads(zf.comment.decode()) if zf.comment else None
    except ValueError:
        doc = None
    if not isinstance(doc, dict) or "hil_signals" not in doc:
        doc = None
    members = {}
    for m in zf.infolist():
        name = m.filename[:-4] if m.filename.endswith(".npy") else m.filename
        try:
            members[name] = json.loads(m.comment.decode()) if m.comment else {}
        except ValueError:
            members[name] = {}
    return doc, members


def read(path: Path) -> dict[str, np.ndarray]:
    """The physical columns (float64, NaN where absent), in the table's order."""
    table = LazyColumns(path)
    try:
        return {c: table[c] for c in table}
    finally:
        table.close()


class LazyColumns(Mapping):
    """The physical columns of a file written by :func:`write`, each read when first asked for
    (a computed column from its sources): what a figure of a few columns needs, not the table.
    Files of the earlier layout are read whole. :meth:`close` when done."""

    def __init__(self, path: Path) -> None:
        with zipfile.ZipFile(path) as zf:
            self.doc, self.members = _layout(zf)
        self.path = path
        self.z = np.load(path)
        self.cols: dict[str, np.ndarray] = {}
        self.order = list(self.doc["columns"]) if self.doc is not None else list(self.z.files)

    def __getitem__(self, key: str) -> np.ndarray:
        got = self.cols.get(key)
        if got is None:
            doc = self.doc
            if key not in self.order:
                raise KeyError(key)
            if doc is None:
                got = self.z[key]
            elif key in doc["computed"]:
                got = derived.compute(doc["computed"][key], 0, int(doc["n"]), self.__getitem__)
            else:
                got = _physical(self.z, key, self.members.get(key, {}), int(doc["n"]))
            self.cols[key] = got
        return got

    def __iter__(self):
        return iter(self.order)

    def __len__(self) -> int:
        return len(self.order)

    def __contains__(self, key: object) -> bool:
        return key in self.order

    def reopen(self) -> None:
        """A file handle of its own (in a forked process: the parent's shares its offset)."""
        self.z = np.load(self.path)

    def close(self) -> None:
        self.z.close()


def _physical(z: np.lib.npyio.NpzFile, col: str, meta: dict, n: int) -> np.ndarray:
    """A stored column's physical values: raw * scale + offset (as the codec computes them)."""
    x = z[col].astype(np.float64)
    scale, offset = float(meta.get("scale", 1.0)), float(meta.get("offset", 0.0))
    if scale != 1.0:
        x *= scale
    if offset != 0.0:
        x += offset
    if col + PRESENT in z.files:
        present = np.unpackbits(z[col + PRESENT], count=n).astype(bool)
        x[~present] = np.nan
    return x


def read_units(path: Path) -> dict[str, ColumnInfo]:
    """Each column's unit and comment (none for a member without a JSON comment)."""
    with zipfile.ZipFile(path) as zf:
        doc, members = _layout(zf)
    if doc is None:
        return {n: ColumnInfo.from_dict(m) if m else NONE for n, m in members.items()}
    return {c: ColumnInfo.from_dict(doc["computed"][c] if c in doc["computed"] else members.get(c, {}))
            for c in doc["columns"]}

