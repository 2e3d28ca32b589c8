"""Shape models from data: generalised Procrustes + PCA, and PCA models augmented by a kernel.

``pca_model(meshes)`` aligns meshes in correspondence (same vertex count,
same faces) by generalised Procrustes analysis, then takes the principal
components of the aligned vertex positions: the sample covariance
``(1/(n-1)) Σ (x_i - x̄)(x_i - x̄)ᵀ`` (dissertation eq. 3.2) as ``B diag(λ) Bᵀ``
from an SVD of the centred data. ``augment(model, kernel)`` adds a kernel's
covariance (evaluated on the model's reference) to a model's and
re-orthonormalises, so data-poor directions get some prior variance.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from probscap._util.validation import as_array, check_in, check_probability
from probscap.core.mesh import Mesh
from probscap.errors import InputError

__all__ = ["pca_model", "augment"]


def _load_shapes(meshes) -> tuple[np.ndarray, np.ndarray | None]:
    from probscap.core.mesh import read_mesh

    items = list(meshes)
    if len(items) < 2:
        raise InputError(f"a PCA model needs at least 2 meshes in correspondence, got {len(items)}")
    shapes, faces, first = [], None, None
    for k, item in enumerate(items):
        label = f"mesh {k}"
        if isinstance(item, (str, os.PathLike)):
            label = str(Path(item))
            item = read_mesh(item)
        if isinstance(item, Mesh):
            pts, f = item.vertices, item.faces
        else:
            try:
                pts, f = as_array(item, f"meshes[{k}]", shape=(None, 3)), None
            except InputError as exc:
                raise InputError(f"{label}: {exc}") from exc
        if first is None:
            first = (label, len(pts))
            faces = f
        elif len(pts) != first[1]:
            raise InputError(
                f"{label}: has {len(pts)} vertices but {first[0]} has {first[1]}; the meshes must be in correspondence"
            )
        elif f is not None and faces is not None and (f.shape != faces.shape or np.any(f != faces)):
            raise InputError(
                f"{label}: its faces differ from those of {first[0]}; meshes in correspondence share one triangulation"
            )
        if faces is None and f is not None:
            faces = f
        shapes.append(pts)
    return np.stack(shapes), faces


def _choose_rank(ev: np.ndarray, total: float, rank, retained_variance) -> int:
    if rank is not None:
        if isinstance(rank, bool) or not isinstance(rank, (int, np.integer)) or rank < 1:
            raise InputError(f"parameter `rank` must be a positive integer, got {rank!r}")
        if rank > len(ev):
            raise InputError(
                f"parameter `rank` = {rank} is above the {len(ev)} components with non-zero variance; "
                f"ask for at most {len(ev)}"
            )
    r = len(ev) if rank is None else int(rank)
    if retained_variance is not None:
        target = check_probability(retained_variance, "retained_variance")
        cum = np.cumsum(ev) / total
        r = min(r, int(np.searchsorted(cum, target * (1 - 1e-12)) + 1))
    return r


def pca_model(
    meshes,
    *,
    align: str | None = "similarity",
    rank: int | None = None,
    retained_variance: float | None = None,
    landmark_ids: dict | None = None,
    noise_variance: float = 0.0,
):
    """A PCA shape model from meshes in correspondence.

    Parameters
    ----------
    meshes : sequence of Mesh, mesh file paths or ndarray of shape (N, 3)
        At least two shapes with the same number of vertices (and, for
        meshes, the same faces).
    align : {"similarity", "rigid", None}
        Generalised Procrustes alignment to remove pose (and size with
        ``"similarity"``) before PCA; ``None`` uses the shapes as given.
    rank, retained_variance : optional
        Keep this many components / the fewest holding this fraction of the
        total sample variance (all non-zero components by default).
    landmark_ids : dict of str to int, optional
    noise_variance : float, mm²

    Returns
    -------
    LowRankGP
        Its reference is the mean shape (with the meshes' faces).
    """
    from probscap.core.shape.alignment import generalized_procrustes
    from probscap.core.shape.gp import LowRankGP
    from probscap.core.shape.lowrank import EIGEN_RTOL

    check_in(align, "align", ("similarity", "rigid", None))
    X, faces = _load_shapes(meshes)
    n, N = X.shape[:2]
    if align is None:
        aligned, mean = X, X.mean(axis=0)
    else:
        aligned, _, _ = generalized_procrustes(X, scale=(align == "similarity"))
        # centre at the sample mean x̄ of the aligned shapes (eq. 3.2): with scaling, the GPA target (of the shapes'
        # average size) is slightly larger than x̄, and centring on it would add a spurious size component
        mean = aligned.mean(axis=0)
    D = (aligned - mean).reshape(n, 3 * N) / np.sqrt(n - 1)
    from scipy.linalg import svd

    _, s, Vt = svd(D, full_matrices=False, lapack_driver="gesdd", check_finite=False)
    ev = s**2
    total = float(ev.sum())
    if not total > 1e-20 * float(np.sum((mean - mean.mean(axis=0)) ** 2)):
        raise InputError("the shapes are identical (after alignment): there is no variation to model")
    keep = ev > EIGEN_RTOL * ev[0]
    ev, basis = ev[keep], Vt[keep].T
    r = _choose_rank(ev, total, rank, retained_variance)
    ref = Mesh(mean, np.zeros((0, 3), np.int64) if faces is None else faces)
    info = {
        "builder": "probscap generalised Procrustes + PCA",
        "alignment": str(align),
        "n_shapes": str(n),
        "retained_variance": f"{ev[:r].sum() / total:.6f}",
    }
    return LowRankGP(
        ref,
        mean,
        np.ascontiguousarray(basis[:, :r]),
        ev[:r],
        noise_variance=noise_variance,
        landmark_ids=landmark_ids,
        info=info,
        _check=False,
    )


def augment(
    model,
    kernel,
    *,
    rank: int | None = None,
    retained_variance: float | None = None,
    method: str = "nystrom",
    n_inducing: int = 1000,
    rng=0,
):
    """``model`` plus the covariance of ``kernel`` on its reference vertices, re-orthonormalised.

    The kernel is approximated with ``low_rank`` (same ``rank`` /
    ``retained_variance``, ``method``, ``n_inducing``); the sum is then
    decomposed exactly and truncated to ``rank`` (or to the fewest
    components holding ``retained_variance`` of the summed variance;
    ``model.rank`` + the kernel's components when neither is given).
    """
    from probscap.core.shape.lowrank import add_factor, low_rank

    kernel_rank = rank if (rank is not None or retained_variance is not None) else model.rank
    Bk, evk, report = low_rank(
        kernel,
        model.reference.vertices,
        rank=kernel_rank,
        retained_variance=retained_variance,
        method=method,
        n_inducing=n_inducing,
        rng=rng,
    )
    B, ev = add_factor(model.basis, model.eigenvalues, Bk * np.sqrt(evk))
    total = model.total_variance() + report.total_variance
    nonzero = int(np.sum(ev > 0))
    r = _choose_rank(ev[:nonzero], total, rank, retained_variance)
    info = dict(model.info)
    info.update({"augmented_with": repr(kernel), "augment_rank": str(r)})
    out = model._derive(basis=np.ascontiguousarray(B[:, :r]), eigenvalues=ev[:r].copy(), info=info)
    return out
