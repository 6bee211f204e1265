"""The one place that configures numba for the numerical kernels.

The kernels are plain loops over small arrays; numba compiles them once (cached on disk next
to the source, in __pycache__) and a step then costs microseconds instead of the tens of
microseconds that small-array numpy calls cost (docs/benchmarks.md). ``NUMBA_DISABLE_JIT=1``
runs the very same code as plain Python, for debugging.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])


def kernel(fn: F) -> F:
    """Compile ``fn`` in nopython mode, cached, releasing the GIL."""
    compiled: F = numba.njit(cache=True, nogil=True)(fn)  # type: ignore[assignment]
    return compiled
