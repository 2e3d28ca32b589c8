"""The standard measures of a statistical shape model: compactness, generalisation and specificity.

For a PCA model of ``n`` training shapes in correspondence (Davies 2002;
Styner et al. 2003), as functions of the number of modes ``M``:

- **compactness** ``C(M) = Σ_{m≤M} λ_m``: the variance (mm²) the first
  ``M`` modes hold, also as a fraction of the total; its sampling standard
  error is ``√(2/n) λ_m`` per mode. Smaller for the same fraction is more
  compact.
- **generalisation** ``G(M)``: leave-one-out. A model is built from the
  other ``n - 1`` shapes (the same alignment), the left-out shape is
  aligned to that model's mean (rigid or similarity, as the model), fitted
  by least squares with ``M`` modes and the error between the fit and the
  shape measured; ``G(M)`` is the mean over the ``n`` shapes (with its
  standard error). It says how well the model describes shapes it did not
  see, and falls as ``M`` grows.
- **specificity** ``S(M)``: random instances of the full model restricted
  to ``M`` modes (``α ~ N(0, I_M)``, the same draws for every ``M``), each
  compared with its nearest training shape; ``S(M)`` is the mean distance.
  It says whether the model makes only plausible shapes (small is good),
  and grows with ``M``.

Distances are either the symmetric average surface distance between the
meshes (``"surface"``: every vertex of each to the other surface, as
:func:`probscap.core.mesh.surface_metrics`) or the mean distance between
corresponding vertices (``"vertex"``: faster, no Open3D, an upper bound of
the surface one). Everything is in mm.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from probscap._util.validation import as_array, as_rng, check_in
from probscap.core.mesh import Mesh
from probscap.errors import InputError

__all__ = ["Compactness", "ModeCurve", "compactness", "generalisation", "specificity", "shape_distance", "DISTANCES"]

#: Names of the distances the measures accept.
DISTANCES = ("surface", "vertex")


def shape_distance(a: np.ndarray, b: np.ndarray, faces: np.ndarray, distance: str = "surface") -> float:
    """Distance (mm) between two shapes (N, 3) mm in correspondence with triangles ``faces`` (F, 3).

    ``"surface"``: symmetric average surface distance; ``"vertex"``: mean
    distance between corresponding vertices.
    """
    check_in(distance, "distance", DISTANCES)
    if distance == "vertex":
        return float(np.linalg.norm(a - b, axis=1).mean())
    from probscap.core.mesh.metrics import surface_metrics

    return surface_metrics(Mesh(a, faces), Mesh(b, faces)).average_surface_distance


@dataclass(frozen=True)
class Compactness:
    """Cumulative variance of the first M modes.

    Attributes
    ----------
    modes : ndarray of shape (K,), int
        1 .. K.
    variance : ndarray of shape (K,), mm²
        ``Σ_{m≤M} λ_m``.
    fraction : ndarray of shape (K,)
        The same over the total variance of the model.
    standard_error : ndarray of shape (K,), mm²
        ``√(2/n) √(Σ_{m≤M} λ_m²)`` (independent Gaussian eigenvalue errors); NaN without ``n``.
    """

    modes: np.ndarray
    variance: np.ndarray
    fraction: np.ndarray
    standard_error: np.ndarray

    def as_dict(self) -> dict:
        return {k: np.asarray(v).tolist() for k, v in asdict(self).items()}


@dataclass(frozen=True)
class ModeCurve:
    """A measure as a function of the number of modes.

    Attributes
    ----------
    modes : ndarray of shape (K,), int
    mean : ndarray of shape (K,), mm
    standard_error : ndarray of shape (K,), mm
        Of the mean: ``sd / √(count)``.
    values : ndarray of shape (count, K), mm
        Every shape's (generalisation) or every sample's (specificity) distance.
    distance : str
        ``"surface"`` or ``"vertex"``.
    """

    modes: np.ndarray
    mean: np.ndarray
    standard_error: np.ndarray
    values: np.ndarray
    distance: str

    def as_dict(self) -> dict:
        return {
            "modes": self.modes.tolist(),
            "mean": self.mean.tolist(),
            "standard_error": self.standard_error.tolist(),
            "values": self.values.tolist(),
            "distance": self.distance,
        }


def _curve(values: np.ndarray, modes: np.ndarray, distance: str) -> ModeCurve:
    n = len(values)
    sd = values.std(axis=0, ddof=1) if n > 1 else np.full(values.shape[1], np.nan)
    return ModeCurve(modes, values.mean(axis=0), sd / np.sqrt(n), values, distance)


def compactness(model, *, n_shapes: int | None = None) -> Compactness:
    """Compactness of a model (a :class:`LowRankGP` or its eigenvalues (r,), mm²) built from ``n_shapes`` shapes."""
    ev = as_array(getattr(model, "eigenvalues", model), "eigenvalues", ndim=1)
    if len(ev) == 0 or np.any(ev < 0):
        raise InputError("compactness needs at least one non-negative eigenvalue (variance, mm²)")
    cum = np.cumsum(ev)
    se = np.sqrt(2.0 / n_shapes) * np.sqrt(np.cumsum(ev**2)) if n_shapes else np.full(len(ev), np.nan)
    return Compactness(np.arange(1, len(ev) + 1), cum, cum / max(cum[-1], 1e-300), se)


def _shapes(shapes) -> np.ndarray:
    X = as_array(shapes, "shapes", shape=(None, None, 3))
    if len(X) < 3:
        raise InputError(f"the SSM measures need at least 3 shapes in correspondence, got {len(X)}")
    return X


def _modes(modes, most: int) -> np.ndarray:
    if modes is None:
        return np.arange(1, most + 1)
    m = np.asarray(list(modes), dtype=np.int64)
    if m.size == 0 or m.min() < 1 or m.max() > most:
        raise InputError(f"parameter `modes` must hold numbers of modes in [1, {most}], got {m.tolist()}")
    return m


def generalisation(
    shapes, faces, *, align: str | None = "similarity", modes=None, distance: str = "surface"
) -> ModeCurve:
    """Leave-one-out generalisation error of the PCA model of ``shapes``.

    Parameters
    ----------
    shapes : ndarray of shape (n, N, 3), float64, mm
        Training shapes in correspondence (any pose: each model aligns its own).
    faces : ndarray of shape (F, 3), int
        Their common triangles.
    align : {"similarity", "rigid", None}
        Alignment of the models (generalised Procrustes) and of the left-out shape to each model's mean.
    modes : sequence of int, optional
        Numbers of modes (1 .. n - 2 by default: a model of n - 1 shapes has n - 2 modes).
    distance : {"surface", "vertex"}

    Returns
    -------
    ModeCurve
        ``values`` (n, K): each left-out shape's error.
    """
    from probscap.core.shape.alignment import apply_transform, rigid_align, similarity_matrix
    from probscap.core.shape.pca import pca_model

    X = _shapes(shapes)
    check_in(distance, "distance", DISTANCES)
    check_in(align, "align", ("similarity", "rigid", None))
    F = np.asarray(faces, dtype=np.int64)
    n = len(X)
    most = n - 2
    if most < 1:
        raise InputError(f"leave-one-out generalisation needs at least 3 shapes, got {n}")
    m = _modes(modes, most)
    out = np.zeros((n, len(m)))
    for i in range(n):
        rest = np.delete(X, i, axis=0)
        model = pca_model(list(rest), align=align)
        y = X[i]
        if align is not None:
            R, t, s = rigid_align(y, model.mean, scale=(align == "similarity"))
            y = apply_transform(similarity_matrix(R, t, s), y)
        proj = model.basis.T @ (y - model.mean).reshape(-1)  # least squares in the orthonormal basis
        for k, M in enumerate(m):
            M_eff = min(int(M), model.rank)
            fit = model.mean + (model.basis[:, :M_eff] @ proj[:M_eff]).reshape(-1, 3)
            out[i, k] = shape_distance(fit, y, F, distance)
    return _curve(out, m, distance)


def specificity(
    shapes,
    faces,
    *,
    align: str | None = "similarity",
    modes=None,
    n_samples: int = 100,
    distance: str = "surface",
    n_candidates: int = 3,
    rng=0,
) -> ModeCurve:
    """Specificity of the PCA model of ``shapes``: mean distance of random instances to the nearest training shape.

    Parameters
    ----------
    shapes : ndarray of shape (n, N, 3), float64, mm
    faces : ndarray of shape (F, 3), int
    align : {"similarity", "rigid", None}
        The model's alignment; instances are compared with the training shapes as aligned by it.
    modes : sequence of int, optional
        1 .. n - 1 by default.
    n_samples : int
        Random instances (the same coefficient draws for every number of modes).
    distance : {"surface", "vertex"}
        The nearest training shape is measured with this distance.
    n_candidates : int
        With ``"surface"``: the surface distance is computed to the
        ``n_candidates`` training shapes nearest by vertex distance only
        (the cheap upper bound ranks them; a nearer one by surface
        distance among the others is possible but rare).
    rng : Generator, int or None

    Returns
    -------
    ModeCurve
        ``values`` (n_samples, K).
    """
    from probscap.core.shape.alignment import generalized_procrustes
    from probscap.core.shape.pca import pca_model

    X = _shapes(shapes)
    check_in(distance, "distance", DISTANCES)
    check_in(align, "align", ("similarity", "rigid", None))
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or n_samples < 2:
        raise InputError(f"parameter `n_samples` must be an integer >= 2, got {n_samples!r}")
    F = np.asarray(faces, dtype=np.int64)
    model = pca_model(list(X), align=align)
    aligned = X if align is None else generalized_procrustes(X, scale=(align == "similarity"))[0]
    m = _modes(modes, model.rank)
    alpha = as_rng(rng).standard_normal((int(n_samples), model.rank))
    W = model.scaled_basis
    out = np.zeros((int(n_samples), len(m)))
    for k, M in enumerate(m):
        inst = model.mean + (alpha[:, :M] @ W[:, :M].T).reshape(int(n_samples), -1, 3)
        for j, x in enumerate(inst):
            dv = np.linalg.norm(aligned - x, axis=2).mean(axis=1)
            if distance == "vertex":
                out[j, k] = dv.min()
            else:  # the surface distance is at most the vertex one: measure the few nearest by vertex distance
                near = np.argsort(dv)[:n_candidates]
                out[j, k] = min(shape_distance(x, aligned[a], F, distance) for a in near)
    return _curve(out, m, distance)
