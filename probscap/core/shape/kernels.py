"""Matrix-valued covariance kernels for 3D deformation fields, combined by ``+`` and ``*``.

A kernel ``k(x, y)`` gives the 3x3 covariance (mm²) between the displacement
at point ``x`` and the displacement at point ``y`` (both mm, LPS). Kernels
add (``k1 + k2``: independent fields summed), multiply (``k1 * k2``: the
element-wise product, positive definite by the Schur product theorem) and
scale by a non-negative number (``4.0 * k``). Three kinds are built in:

- :class:`GaussianKernel` (smooth, local): ``sd² exp(-|x - y|² / (2 ℓ²)) I``,
  a *scalar* kernel (a scalar function times the 3x3 identity). Scalismo's
  ``GaussianKernel3D(σ)`` is ``exp(-|x - y|² / σ²)``, i.e. ``ℓ = σ / √2``.
- :class:`ScalingKernel` (whole-bone size): ``u(x) = s (x - c)`` with
  ``s ~ N(0, sd²)``; exactly rank 1.
- :class:`AffineKernel` (whole-bone linear maps): ``u(x) = R A Rᵀ (x - c)``
  with independent entries ``A_ij ~ N(0, S_ij²)`` in the frame whose axes
  are the columns of ``R``; exactly rank ≤ 9.
- :class:`WindowedKernel` (spatially varying amplitude): a scalar kernel
  seen through a Gaussian window about a centre, ``w(x) w(y) s(x, y) I``,
  for variability concentrated in one region (a process, an angle).

Finite-rank kernels expose their feature map (``k(x, y) = Φ(x) Φ(y)ᵀ``), and
scalar kernels their scalar part, so :mod:`probscap.core.shape.lowrank`
treats each exactly and cheaply.
"""

from __future__ import annotations

import numbers

import numpy as np

from probscap._util.validation import as_array, check_positive
from probscap.errors import InputError

__all__ = [
    "Kernel",
    "ScalarKernel",
    "FeatureKernel",
    "GaussianKernel",
    "ScalingKernel",
    "AffineKernel",
    "SumKernel",
    "ProductKernel",
    "ScaledKernel",
    "WindowedKernel",
    "multiscale_gaussian",
]


def _points(x, name: str) -> np.ndarray:
    return as_array(x, name, shape=(None, 3))


class Kernel:
    """Base of matrix-valued kernels ``k(x, y) -> (3, 3)`` mm².

    Subclasses implement :meth:`block`. Everything else (the interleaved
    Gram matrix, the diagonal, ``+``, ``*``) follows.
    """

    #: True when ``k(x, y) = s(x, y) I`` for a scalar kernel ``s``.
    is_scalar: bool = False

    def block(self, x, y) -> np.ndarray:
        """Covariance blocks between two point sets.

        Parameters
        ----------
        x : ndarray of shape (n, 3), float64, mm
        y : ndarray of shape (m, 3), float64, mm

        Returns
        -------
        ndarray of shape (n, m, 3, 3), float64, mm²
        """
        raise NotImplementedError

    def matrix(self, x, y=None) -> np.ndarray:
        """The Gram matrix (3n, 3m), rows and columns interleaved x1, y1, z1, x2, ..., mm²."""
        x = _points(x, "x")
        y = x if y is None else _points(y, "y")
        b = self.block(x, y)
        return b.transpose(0, 2, 1, 3).reshape(3 * len(x), 3 * len(y))

    def diagonal(self, x) -> np.ndarray:
        """``k(x_i, x_i)`` for each point: ndarray of shape (n, 3, 3), mm²."""
        x = _points(x, "x")
        return np.stack([self.block(p[None], p[None])[0, 0] for p in x]) if len(x) else np.zeros((0, 3, 3))

    def features(self, x) -> np.ndarray | None:
        """An exact finite feature map ``Φ (n, 3, p)`` with ``k(x, y) = Φ(x) Φ(y)ᵀ``, or ``None``."""
        return None

    def terms(self) -> list[Kernel]:
        """The additive terms of this kernel (itself unless it is a sum)."""
        return [self]

    # ------------------------------------------------------------------ algebra
    def __add__(self, other) -> Kernel:
        if not isinstance(other, Kernel):
            return NotImplemented
        return SumKernel([self, other])

    def __mul__(self, other) -> Kernel:
        if isinstance(other, Kernel):
            return ProductKernel(self, other)
        if isinstance(other, numbers.Real):
            return ScaledKernel(self, other)
        return NotImplemented

    __rmul__ = __mul__

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class ScalarKernel(Kernel):
    """A kernel ``s(x, y) I``: the three displacement components independent and alike.

    Subclasses implement :meth:`scalar`.
    """

    is_scalar = True

    def scalar(self, x, y) -> np.ndarray:
        """The scalar kernel matrix (n, m), mm², between point sets (n, 3) and (m, 3) mm."""
        raise NotImplementedError

    def scalar_diagonal(self, x) -> np.ndarray:
        """``s(x_i, x_i)`` (n,), mm²."""
        x = _points(x, "x")
        return np.array([self.scalar(p[None], p[None])[0, 0] for p in x])

    def block(self, x, y) -> np.ndarray:
        s = self.scalar(_points(x, "x"), _points(y, "y"))
        return s[:, :, None, None] * np.eye(3)

    def diagonal(self, x) -> np.ndarray:
        return self.scalar_diagonal(x)[:, None, None] * np.eye(3)


class FeatureKernel(Kernel):
    """A finite-rank kernel ``k(x, y) = Φ(x) Φ(y)ᵀ``; subclasses implement :meth:`features`."""

    def block(self, x, y) -> np.ndarray:
        fx = self.features(_points(x, "x"))
        fy = self.features(_points(y, "y"))
        return np.einsum("iap,jbp->ijab", fx, fy)

    def diagonal(self, x) -> np.ndarray:
        f = self.features(_points(x, "x"))
        return np.einsum("iap,ibp->iab", f, f)


class GaussianKernel(ScalarKernel):
    """``sd² exp(-|x - y|² / (2 length_scale²)) I``.

    Parameters
    ----------
    length_scale : float, mm
        Distance over which displacements stay correlated (> 0).
    sd : float, mm, default 1
        Standard deviation of each displacement component.
    """

    def __init__(self, length_scale: float, sd: float = 1.0):
        self.length_scale = check_positive(length_scale, "length_scale")
        self.sd = check_positive(sd, "sd", strict=False)

    def scalar(self, x, y) -> np.ndarray:
        from scipy.spatial.distance import cdist

        return self.from_distances(cdist(_points(x, "x"), _points(y, "y")))

    def from_distances(self, dist: np.ndarray) -> np.ndarray:
        """The kernel of Euclidean distances (mm), any shape."""
        # distances over length (never squared distances over squared length): no 0/0 for tiny scales
        t = dist / self.length_scale
        with np.errstate(over="ignore"):  # t² = inf for tiny scales: exp(-inf) = 0, exactly right
            t *= t
            t *= -0.5
            np.exp(t, out=t)
        t *= self.sd**2
        return t

    def scalar_diagonal(self, x) -> np.ndarray:
        return np.full(len(_points(x, "x")), self.sd**2)

    def __repr__(self) -> str:
        return f"GaussianKernel(length_scale={self.length_scale:g}, sd={self.sd:g})"


def multiscale_gaussian(scales) -> Kernel:
    """A sum of Gaussian kernels, one per ``(length_scale mm, sd mm)`` pair.

    Examples
    --------
    >>> k = multiscale_gaussian([(60.0, 2.5), (25.0, 1.2), (10.0, 0.5)])
    """
    pairs = list(scales)
    if not pairs:
        raise InputError("parameter `scales` must hold at least one (length_scale, sd) pair")
    kernels = []
    for k, pair in enumerate(pairs):
        try:
            ls, sd = pair
        except (TypeError, ValueError) as exc:
            raise InputError(f"parameter `scales[{k}]` must be a (length_scale, sd) pair, got {pair!r}") from exc
        kernels.append(GaussianKernel(ls, sd))
    return kernels[0] if len(kernels) == 1 else SumKernel(kernels)


class WindowedKernel(ScalarKernel):
    """A scalar kernel localised about a centre: ``w(x) w(y) s(x, y) I``, ``w(x) = exp(-|x - c|² / (2 radius²))``.

    The displacement field is ``u(x) = w(x) v(x)`` with ``v`` a field of the
    scalar kernel ``s``: its SD is ``w(x) sd`` (full at the centre, 61 % at
    one radius, 14 % at two), so variability can be concentrated where it
    is (the processes and angles of a bone) without changing it elsewhere.
    The Gram matrix is ``D S D`` with ``D = diag(w)``: positive
    semi-definite whenever ``S`` is (a congruence).

    Parameters
    ----------
    kernel : ScalarKernel
        The field inside the window (a :class:`GaussianKernel`, a sum of them, ...).
    center : ndarray of shape (3,), float64, mm
    radius : float, mm
        SD of the Gaussian window (> 0).
    """

    def __init__(self, kernel: Kernel, center, radius: float):
        if not isinstance(kernel, Kernel) or not kernel.is_scalar:
            raise InputError(
                f"parameter `kernel` must be a scalar kernel (s(x, y) I, e.g. GaussianKernel), got {kernel!r}"
            )
        self.kernel = kernel
        self.center = _center(center)
        self.radius = check_positive(radius, "radius")

    def window(self, x) -> np.ndarray:
        """``w(x)`` (n,) for points (n, 3) mm."""
        d = (_points(x, "x") - self.center) / self.radius
        return np.exp(-0.5 * np.einsum("ij,ij->i", d, d))

    def scalar(self, x, y) -> np.ndarray:
        return self.window(x)[:, None] * self.kernel.scalar(x, y) * self.window(y)[None, :]

    def scalar_diagonal(self, x) -> np.ndarray:
        return self.window(x) ** 2 * self.kernel.scalar_diagonal(x)

    def __repr__(self) -> str:
        return f"WindowedKernel({self.kernel!r}, center={np.round(self.center, 3).tolist()}, radius={self.radius:g})"


def _center(center) -> np.ndarray:
    return as_array(center, "center", shape=(3,))


class ScalingKernel(FeatureKernel):
    """Isotropic scaling about ``center``: ``u(x) = s (x - c)``, ``s ~ N(0, sd²)``.

    Parameters
    ----------
    sd : float
        Standard deviation of the relative size change (0.06 = 6 %).
    center : ndarray of shape (3,), float64, mm
        The fixed point of the scaling (the bone's centroid).
    """

    def __init__(self, sd: float, center):
        self.sd = check_positive(sd, "sd", strict=False)
        self.center = _center(center)

    def features(self, x) -> np.ndarray:
        return (self.sd * (_points(x, "x") - self.center))[:, :, None]

    def __repr__(self) -> str:
        return f"ScalingKernel(sd={self.sd:g}, center={self.center.tolist()})"


class AffineKernel(FeatureKernel):
    """Random linear maps about ``center``: ``u(x) = R A Rᵀ (x - c)``.

    ``A_ij ~ N(0, S_ij²)`` independently, in the frame whose axes are the
    columns of ``axes`` (``R``). A diagonal ``S`` gives stretches along those
    axes only (no shear, no rotation).

    Parameters
    ----------
    sd : float, ndarray of shape (3,) or (3, 3)
        Standard deviations ``S`` (relative: 0.04 = 4 %). A scalar fills all
        nine entries; a (3,) vector the diagonal only.
    center : ndarray of shape (3,), float64, mm
    axes : ndarray of shape (3, 3), optional
        Orthonormal frame as columns (identity by default).
    """

    def __init__(self, sd, center, *, axes=None):
        s = np.asarray(sd, dtype=float)
        if s.ndim == 0:
            S = np.full((3, 3), float(s))
        elif s.shape == (3,):
            S = np.diag(s)
        else:
            S = as_array(s, "sd", shape=(3, 3))
        if not np.all(np.isfinite(S)) or np.any(S < 0):
            raise InputError(f"parameter `sd` must be finite and >= 0, got {S.tolist()}")
        self.sd = S
        self.center = _center(center)
        R = np.eye(3) if axes is None else as_array(axes, "axes", shape=(3, 3))
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-8):
            raise InputError("parameter `axes` must be orthonormal columns (a rotation matrix)")
        self.axes = R
        self._pairs = [(i, j) for i in range(3) for j in range(3) if S[i, j] > 0]

    def features(self, x) -> np.ndarray:
        local = (_points(x, "x") - self.center) @ self.axes  # coordinates in the frame
        cols = [self.sd[i, j] * local[:, j, None] * self.axes[:, i] for i, j in self._pairs]
        return np.stack(cols, axis=-1) if cols else np.zeros((len(local), 3, 0))

    def __repr__(self) -> str:
        return f"AffineKernel(sd={self.sd.tolist()}, center={self.center.tolist()})"


class SumKernel(Kernel):
    """``k1 + k2 + ...``: the covariance of a sum of independent fields."""

    def __init__(self, kernels):
        flat: list[Kernel] = []
        for k in kernels:
            if not isinstance(k, Kernel):
                raise InputError(f"a kernel sum takes kernels, got {type(k).__name__}")
            flat.extend(k.terms())
        self.kernels = flat
        self.is_scalar = all(k.is_scalar for k in flat)

    def terms(self) -> list[Kernel]:
        return list(self.kernels)

    def block(self, x, y) -> np.ndarray:
        return sum(k.block(x, y) for k in self.kernels)

    def scalar(self, x, y) -> np.ndarray:
        gauss = [k for k in self.kernels if isinstance(k, GaussianKernel)]
        out = (
            sum(k.scalar(x, y) for k in self.kernels if not isinstance(k, GaussianKernel))
            if len(gauss) < len(self.kernels)
            else 0.0
        )
        if gauss:  # one distance matrix for every Gaussian term
            from scipy.spatial.distance import cdist

            dist = cdist(_points(x, "x"), _points(y, "y"))
            for k in gauss:
                out = out + k.from_distances(dist)
        return out

    def scalar_diagonal(self, x) -> np.ndarray:
        return sum(k.scalar_diagonal(x) for k in self.kernels)

    def diagonal(self, x) -> np.ndarray:
        return sum(k.diagonal(x) for k in self.kernels)

    def features(self, x):
        fs = [k.features(x) for k in self.kernels]
        return None if any(f is None for f in fs) else np.concatenate(fs, axis=-1)

    def __repr__(self) -> str:
        return " + ".join(repr(k) for k in self.kernels)


class ProductKernel(Kernel):
    """``k1 * k2``: the element-wise product of the 3x3 blocks."""

    def __init__(self, a: Kernel, b: Kernel):
        self.a, self.b = a, b
        self.is_scalar = a.is_scalar and b.is_scalar

    def block(self, x, y) -> np.ndarray:
        return self.a.block(x, y) * self.b.block(x, y)

    def scalar(self, x, y) -> np.ndarray:
        return self.a.scalar(x, y) * self.b.scalar(x, y)

    def scalar_diagonal(self, x) -> np.ndarray:
        return self.a.scalar_diagonal(x) * self.b.scalar_diagonal(x)

    def diagonal(self, x) -> np.ndarray:
        return self.a.diagonal(x) * self.b.diagonal(x)

    def __repr__(self) -> str:
        return f"({self.a!r}) * ({self.b!r})"


class ScaledKernel(Kernel):
    """``c * k`` for a number ``c >= 0``."""

    def __init__(self, kernel: Kernel, factor: float):
        self.kernel = kernel
        self.factor = check_positive(factor, "factor", strict=False)
        self.is_scalar = kernel.is_scalar

    def terms(self) -> list[Kernel]:
        inner = self.kernel.terms()
        return [self] if len(inner) == 1 else [ScaledKernel(k, self.factor) for k in inner]

    def block(self, x, y) -> np.ndarray:
        return self.factor * self.kernel.block(x, y)

    def scalar(self, x, y) -> np.ndarray:
        return self.factor * self.kernel.scalar(x, y)

    def scalar_diagonal(self, x) -> np.ndarray:
        return self.factor * self.kernel.scalar_diagonal(x)

    def diagonal(self, x) -> np.ndarray:
        return self.factor * self.kernel.diagonal(x)

    def features(self, x):
        f = self.kernel.features(x)
        return None if f is None else np.sqrt(self.factor) * f

    def __repr__(self) -> str:
        return f"{self.factor:g} * ({self.kernel!r})"
