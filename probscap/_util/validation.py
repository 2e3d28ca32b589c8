"""Shared argument validators with fixed wording.

Every public function checks its inputs with these, so the messages read the
same everywhere: ``parameter `points` must have shape (K, 3), got (4, 2)``.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import numpy as np

from probscap.errors import InputError

__all__ = ["as_array", "as_rng", "check_positive", "check_in", "check_probability"]


def _shape_text(shape: Sequence[int | str | None]) -> str:
    parts = []
    for s in shape:
        parts.append(str(s) if isinstance(s, (int, str)) else "any")
    return "(" + ", ".join(parts) + (",)" if len(parts) == 1 else ")")


def as_array(
    value,
    name: str,
    *,
    shape: Sequence[int | str | None] | None = None,
    ndim: int | None = None,
    dtype=np.float64,
    finite: bool = True,
    copy: bool = False,
) -> np.ndarray:
    """Convert ``value`` to an array and check it, or raise :class:`InputError`.

    Parameters
    ----------
    value : array_like
        What the caller passed.
    name : str
        The parameter's name, used in the message.
    shape : sequence of int, str or None, optional
        Expected shape; ``None`` or a letter (``"K"``) matches any length on
        that axis, and equal letters must have equal lengths.
    ndim : int, optional
        Expected number of dimensions (when ``shape`` is not given).
    dtype : numpy dtype, default float64
        Target dtype. Floating input of lower precision is promoted, so the
        maths always runs in float64.
    finite : bool, default True
        Reject NaN and infinite entries.
    copy : bool, default False
        Always return a copy.

    Returns
    -------
    ndarray
        The validated array, of ``dtype``.
    """
    try:
        arr = np.array(value, dtype=dtype, copy=True) if copy else np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise InputError(f"parameter `{name}` must be a numeric array, got {type(value).__name__}: {exc}") from exc
    if shape is not None:
        letters: dict[str, int] = {}
        ok = arr.ndim == len(shape)
        if ok:
            for want, got in zip(shape, arr.shape):
                if isinstance(want, int) and want != got:
                    ok = False
                elif isinstance(want, str):
                    if letters.setdefault(want, got) != got:
                        ok = False
        if not ok:
            raise InputError(f"parameter `{name}` must have shape {_shape_text(shape)}, got {tuple(arr.shape)}")
    elif ndim is not None and arr.ndim != ndim:
        raise InputError(f"parameter `{name}` must be {ndim}-dimensional, got {arr.ndim} dimensions")
    if finite and np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise InputError(f"parameter `{name}` must be finite, got {bad} NaN or infinite entries")
    return arr


def as_rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    """Return a :class:`numpy.random.Generator` from a generator, a seed or ``None``.

    ``None`` gives a fresh, unseeded generator; numpy's global state is never used.
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (numbers.Integral, np.random.SeedSequence)):
        return np.random.default_rng(rng)
    raise InputError(
        f"parameter `rng` must be a numpy.random.Generator, an integer seed or None, got {type(rng).__name__}"
    )


def check_positive(value, name: str, *, strict: bool = True) -> float:
    """Return ``value`` as a float, checking it is finite and > 0 (or >= 0)."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"parameter `{name}` must be a number, got {value!r}") from exc
    if not np.isfinite(v) or (v <= 0 if strict else v < 0):
        rel = "> 0" if strict else ">= 0"
        raise InputError(f"parameter `{name}` must be finite and {rel}, got {value!r}")
    return v


def check_probability(value, name: str) -> float:
    """Return ``value`` as a float in the open interval (0, 1)."""
    v = check_positive(value, name)
    if not v < 1:
        raise InputError(f"parameter `{name}` must lie in (0, 1), got {value!r}")
    return v


def check_in(value, name: str, allowed: Sequence) -> object:
    """Check that ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise InputError(f"parameter `{name}` must be one of {list(allowed)}, got {value!r}")
    return value
