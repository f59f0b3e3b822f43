"""A minimal progress bar on stderr (no dependency)."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, *, enabled: bool = True, label: str = "") -> None:
        self.total = max(total, 1)
        self.enabled = enabled
        self.label = label
        self.t0 = time.perf_counter()
        self._last = -1.0

    def update(self, done: int) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < 0.2 and done < self.total:
            return
        self._last = now
        frac = done / self.total
        width = 30
        bar = "#" * int(frac * width)
        el = now - self.t0
        eta = el / frac - el if frac > 0 else 0.0
        sys.stderr.write(f"\r{self.label} [{bar:<{width}}] {100 * frac:5.1f} %  eta {eta:5.1f} s")
        sys.stderr.flush()

    def clear(self) -> None:
        """Erase the bar's line (a line of text is printed where it was; the next update redraws it)."""
        if self.enabled:
            sys.stderr.write("\r\033[K")
            self._last = -1.0
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            self.update(self.total)
            sys.stderr.write("\n")
            sys.stderr.flush()
