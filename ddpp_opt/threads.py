"""BLAS thread pools: one thread for the small and medium problems of :func:`ddpp_opt.place`.

numpy and SciPy wheels each load their own OpenBLAS, with separate thread pools whose workers
busy-wait for a while after every call. With several threads on a small machine the two pools
(and other processes) then wait for each other: at n = 20, m = 4, N = 2000 a ``place()`` call
took 0.2 s with one thread and 0.5-3 s with two on the 2-core project machine
(docs/benchmarks.md). Every matrix :func:`ddpp_opt.place` factors for such problems is at most
a few hundred columns wide, where a second thread gains little, so it runs them with one thread
in every loaded BLAS (threadpoolctl), and restores the user's setting on return.
"""

from __future__ import annotations

import contextlib
from typing import Any

__all__ = ["MULTI_THREAD_MIN_P", "blas_limit", "single_blas_thread"]

MULTI_THREAD_MIN_P = 2000
"""From this many unknowns ``p = n (n + m)`` (n = 40, m = 10) on, :func:`blas_limit` leaves the
BLAS thread pools as they are: the O(p^3) factorizations are then large enough for threads.
Measured (SciPy ``dgeqrf``, 2 cores, other jobs running): 880 x 481 (the compressed system at
n = 20, m = 4) 9.6 ms with 1 thread, 34 ms with 2; 2000 x 1000: 82 / 485 ms; 4000 x 2000:
707 / 491 ms."""

_CONTROLLER: Any = None


def single_blas_thread() -> Any:
    """A context with one thread in every loaded BLAS (threadpoolctl; a no-op without it)."""
    global _CONTROLLER
    if _CONTROLLER is None:
        try:
            import scipy.linalg  # noqa: F401  (load SciPy's OpenBLAS before looking)
            from threadpoolctl import ThreadpoolController
        except ImportError:  # pragma: no cover - threadpoolctl is a dependency
            return contextlib.nullcontext()
        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER.limit(limits=1)


def blas_limit(n: int, m: int) -> Any:
    """:func:`single_blas_thread` for problems with fewer than :data:`MULTI_THREAD_MIN_P`
    unknowns ``n (n + m)``, else a no-op context."""
    return single_blas_thread() if n * (n + m) < MULTI_THREAD_MIN_P else contextlib.nullcontext()
