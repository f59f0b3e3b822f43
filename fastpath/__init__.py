"""Optional compilation of the rig's numeric kernels (numba), shared by the bench and the target.

A kernel is a plain function in the subset of Python that numba compiles (scalars and
tuples in, a tuple out, no objects, no allocation): the same source is the pure-Python path
(run by CPython, always there, the reference) and, with the optional ``fast`` extra
(``pip install '.[fast]'``: numba), a compiled one. A kernel that calls another kernel
marks the callee with :func:`jitable`.

Which one runs is the ``kernel`` option of the object that owns the kernel: ``"auto"`` (the
default: compiled if numba is installed, unless the environment says
``HIL_KERNELS=python``), ``"python"`` or ``"numba"`` (an error if numba is missing).
Compiled kernels are cached on disk (numba's ``cache=True``) and use IEEE arithmetic as
CPython does (no fastmath), so both paths give the same numbers to rounding
(``tests/test_kernels.py``).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])
KERNEL_CHOICES = ("auto", "python", "numba")
_compiled: dict[Callable[..., Any], Callable[..., Any]] = {}
_uncached: list[str] = []      # the kernels compiled without a disk cache (numba found no writable place)


def numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def resolve(kernel: str) -> str:
    """The kernel an object asking for ``kernel`` runs: "python" or "numba"."""
    if kernel not in KERNEL_CHOICES:
        raise ValueError(f"kernel must be one of {', '.join(KERNEL_CHOICES)}, not {kernel!r}")
    if kernel == "python":
        return "python"
    if kernel == "numba":
        if not numba_available():
            raise ValueError("kernel 'numba' needs numba: pip install '.[fast]'")
        return "numba"
    return "numba" if os.environ.get("HIL_KERNELS", "auto") != "python" and numba_available() else "python"


def compiled(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` compiled by numba (nopython, cached on disk, no fastmath). Where numba finds no
    writable place for its cache (the package's ``__pycache__`` read-only and no writable home:
    a read-only container, a shared install), the kernels are compiled in memory each run, and
    the first such kernel says so on stderr (``NUMBA_CACHE_DIR`` names a writable cache)."""
    c = _compiled.get(fn)
    if c is None:
        import numba
        try:
            c = numba.njit(cache=True, fastmath=False, nogil=True)(fn)
        except RuntimeError as exc:         # "cannot cache function ...: no locator available"
            if "cannot cache" not in str(exc):
                raise
            if not _uncached:
                print(f"hil: numba cannot cache its compiled kernels here ({exc}); they are compiled "
                      "in memory for this run (set NUMBA_CACHE_DIR to a writable directory to keep them)",
                      file=sys.stderr, flush=True)
            _uncached.append(fn.__name__)
            c = numba.njit(cache=False, fastmath=False, nogil=True)(fn)
        _compiled[fn] = c
    return c


def kernel_for(fn: Callable[..., Any], kernel: str) -> tuple[Callable[..., Any], str]:
    """(the function to call, "python" or "numba") for an object's ``kernel`` option."""
    which = resolve(kernel)
    return (compiled(fn) if which == "numba" else fn), which


def jitable(fn: F) -> F:
    """Mark a kernel that other kernels call: unchanged for Python, callable from compiled
    kernels too (numba's ``register_jitable``) when numba is installed."""
    try:
        from numba.extending import register_jitable
    except ImportError:
        return fn
    return register_jitable(fn)
