"""One way for every format's writer to read a signal table a block at a time.

:class:`TableView` wraps a :class:`~hil.results.signals.SignalTable` (decoded columns with their
raw values and scaling, computed columns with their recipes, built a block at a time) or a plain
mapping of whole columns (each one physical, complete, without a recipe), so that a writer holds a
block of samples, not the table.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from hil.results.sample_index import BLOCK


class TableView:
    """The columns of ``signals`` by block: ``names``, ``n`` samples, ``n_blocks``."""

    def __init__(self, signals: Mapping[str, np.ndarray]) -> None:
        self._table = signals if hasattr(signals, "raw_block") else None
        self._cols = None if self._table is not None else {k: np.asarray(v) for k, v in signals.items()}
        self.names: list[str] = list(signals)
        if self._table is not None:
            self.n = self._table.n
            self._recipes = self._table.recipes()
        else:
            self.n = len(next(iter(self._cols.values()))) if self._cols else 0
            self._recipes = {}
        self.n_blocks = -(-self.n // BLOCK)

    def bounds(self, b: int) -> tuple[int, int]:
        return b * BLOCK, min(self.n, (b + 1) * BLOCK)

    def block(self, name: str, b: int) -> np.ndarray:
        """Physical values of samples [k0, k1) (NaN where absent)."""
        if self._table is not None:
            return self._table.block(name, b)
        k0, k1 = self.bounds(b)
        return self._cols[name][k0:k1]

    def blocks(self, name: str) -> Iterator[np.ndarray]:
        for b in range(self.n_blocks):
            yield self.block(name, b)

    def recipe(self, name: str) -> dict[str, Any] | None:
        """How a computed column is computed (:mod:`hil.results.derived`); None for the others."""
        return self._recipes.get(name)

    def scaling(self, name: str) -> tuple[np.dtype, float, float]:
        """(raw dtype, scale, offset) of a stored column (a plain column: its dtype, 1, 0)."""
        if self._table is not None:
            s = self._table.scaling(name)
            if s is not None:
                return s
            return np.dtype("<f8"), 1.0, 0.0
        return self._cols[name].dtype, 1.0, 0.0

    def complete(self, name: str) -> bool:
        """Whether every sample of the column has a value (no presence mask needed)."""
        return self._table.complete(name) if self._table is not None else True

    def raw(self, name: str, b: int) -> tuple[np.ndarray, np.ndarray | None]:
        """(raw values, present or None) of samples [k0, k1)."""
        if self._table is not None and self._table.scaling(name) is not None:
            return self._table.raw_block(name, b)
        return self.block(name, b), None
