"""Limiting BLAS threads for the small-matrix work of reconstruction and sampling."""

from __future__ import annotations

import contextlib

__all__ = ["blas_threads"]


def blas_threads(n: int):
    """A context limiting BLAS to ``n`` threads (no-op for 0 or without threadpoolctl)."""
    if n <= 0:
        return contextlib.nullcontext()
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        return contextlib.nullcontext()
    import scipy.linalg  # noqa: F401 - load scipy's own BLAS now: a library loaded inside the context is not limited

    return threadpool_limits(limits=int(n), user_api="blas")
