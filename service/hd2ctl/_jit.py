"""The one place that configures numba for the numerical kernels.

The kernels are plain loops over small arrays; numba compiles them once (cached on disk next
to the source, in __pycache__) and a step then costs microseconds instead of the tens of
microseconds that small-array numpy calls cost (docs/benchmarks.md). ``NUMBA_DISABLE_JIT=1``
runs the very same code as plain Python (for debugging, and for the mutation campaign,
tests/mutation/run.py), with numpy's floating-point warnings off as they are in the compiled
code (a kernel's guards handle the non-finite values itself).

Each kernel is written as a plain, undecorated function ``name_py`` and compiled by
assignment, ``name = kernel(name_py)``: mutmut cannot mutate a decorated function, and this
way it mutates ``name_py`` (the compiled object is built from whatever ``name_py`` is at
import).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

import numba
import numpy as np

F = TypeVar("F", bound=Callable[..., Any])


def kernel(fn: F) -> F:
    """Compile ``fn`` in nopython mode, cached, releasing the GIL, with numpy's division
    semantics (with ``NUMBA_DISABLE_JIT``:
    ``fn`` itself, run without numpy's floating-point warnings)."""
    if numba.config.DISABLE_JIT:  # type: ignore[attr-defined]

        @functools.wraps(fn)
        def plain(*args: Any) -> Any:
            with np.errstate(all="ignore"):
                return fn(*args)

        return plain  # type: ignore[return-value]
    # error_model="numpy": a division by zero gives inf or nan, as numpy's arithmetic does
    # (and as the kernel's plain-Python run does, on numpy scalars), never a
    # ZeroDivisionError: the tick's finiteness checks then fault it (a raise in the control
    # thread would stop the service instead: schemathesis found that with gains edits)
    compiled: F = numba.njit(cache=True, nogil=True, error_model="numpy")(fn)  # type: ignore[assignment]
    return compiled
