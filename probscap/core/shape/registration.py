"""Putting a reference mesh in correspondence with segmented bones: similarity pre-alignment and GP registration.

Gaussian-process registration as in Scalismo (Lüthi et al. 2018, "Gaussian
Process Morphable Models"): a low-rank GP of deformations of the reference
(a kernel from :mod:`probscap.core.shape.kernels`, approximated by
:mod:`probscap.core.shape.lowrank`) is conditioned on closest-point
observations and replaced by its posterior mean, repeatedly, as in an
iterative closest point loop. Coarse to fine: each level has its own kernel
(long length scales first), rank, number of iterations and observation
noise, and starts from the previous level's result.

One iteration at level ``l`` with fit ``X`` (N, 3) mm and level start ``X_l``:

1. observations, reference to target: for farthest-point-spread vertices
   ``i`` the closest point ``y_i`` of the target (scipy ``cKDTree`` on dense
   area-uniform surface samples); and target to reference (``symmetric``):
   for spread target samples ``y`` the closest vertex ``i`` of the fit (this
   pulls the fit into processes that stick out of it);
2. outlier rejection: pairs farther apart than ``max_distance`` and pairs
   whose normals differ by more than ``max_normal_angle`` (the other side of
   a thin blade, a fold) are dropped;
3. ``X = X_l + W ᾱ`` with ``ᾱ`` the exact posterior mean of the GP given
   ``X_l[i] + W_i α = y_i + ε``, ``ε ~ N(0, σ_l² I)``
   (:func:`probscap.core.shape.posterior.condition`).

The result has the reference's vertices and faces (so landmarks carry over
by vertex id) and the target's shape.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from probscap._util.validation import as_array, as_rng, check_positive
from probscap.core.mesh import Mesh
from probscap.errors import DegenerateGeometryError, InputError

__all__ = [
    "RegistrationLevel",
    "PreAlignment",
    "RegistrationResult",
    "default_levels",
    "registration_models",
    "rms_radius",
    "surface_samples",
    "handedness",
    "prealign",
    "register",
    "MIRROR",
]

#: Reflection x -> -x (LPS: patient-left to patient-right), as a 4x4 matrix; applied about a bone's centroid.
MIRROR = np.diag([-1.0, 1.0, 1.0, 1.0])


@dataclass(frozen=True)
class RegistrationLevel:
    """One coarse-to-fine level of :func:`register`.

    Attributes
    ----------
    kernel : Kernel
        Prior of the deformations at this level, on the reference (mm²).
    rank : int
        Components of its low-rank approximation.
    iterations : int
        Most closest-point iterations.
    noise_sd : float, mm
        Standard deviation of the closest-point observations.
    """

    kernel: object
    rank: int
    iterations: int
    noise_sd: float

    def __post_init__(self):
        if isinstance(self.rank, bool) or not isinstance(self.rank, (int, np.integer)) or self.rank < 1:
            raise InputError(f"parameter `rank` of a registration level must be a positive integer, got {self.rank!r}")
        if (
            isinstance(self.iterations, bool)
            or not isinstance(self.iterations, (int, np.integer))
            or self.iterations < 1
        ):
            raise InputError(
                f"parameter `iterations` of a registration level must be a positive integer, got {self.iterations!r}"
            )
        check_positive(self.noise_sd, "noise_sd")


def rms_radius(points) -> float:
    """Root-mean-square distance (mm) of points (K, 3) mm from their centroid: the centroid size over √K."""
    P = as_array(points, "points", shape=(None, 3))
    return float(np.sqrt(np.mean(np.sum((P - P.mean(axis=0)) ** 2, axis=1))))


def default_levels(reference: Mesh) -> tuple[RegistrationLevel, ...]:
    """Three levels scaled to the reference's size ``r0`` (RMS radius of its vertices; 50.7 mm for the scapula).

    ===== ============================================================ ==== ===== =========
    level kernel (length scale, SD per coordinate; in units of ``r0``) rank iter. noise SD
    ===== ============================================================ ==== ===== =========
    1     Gaussian (1.2, 0.15) + (0.6, 0.08) + stretches SD 5 %         60   15    0.04 r0
    2     Gaussian (0.35, 0.05) + (0.18, 0.03)                          200  12    0.02 r0
    3     Gaussian (0.1, 0.02) + (0.06, 0.01)                           400  15    0.006 r0
    ===== ============================================================ ==== ===== =========

    For the scapula: 61 and 30 mm, then 18 and 9 mm, then 5 and 3 mm
    length scales; noise 2, 1 and 0.3 mm. Ranks are capped at a quarter of
    the reference's vertices (small test meshes).
    """
    from probscap.core.shape.kernels import AffineKernel, multiscale_gaussian

    r0 = rms_radius(reference.vertices)
    c = reference.vertices.mean(axis=0)
    cap = max(10, reference.n_vertices // 4)  # small test meshes need (and support) fewer components
    return tuple(
        RegistrationLevel(lv.kernel, min(lv.rank, cap), lv.iterations, lv.noise_sd)
        for lv in (
            RegistrationLevel(
                multiscale_gaussian([(1.2 * r0, 0.15 * r0), (0.6 * r0, 0.08 * r0)]) + AffineKernel(np.full(3, 0.05), c),
                60,
                15,
                0.04 * r0,
            ),
            RegistrationLevel(
                multiscale_gaussian([(0.35 * r0, 0.05 * r0), (0.18 * r0, 0.03 * r0)]), 200, 12, 0.02 * r0
            ),
            RegistrationLevel(
                multiscale_gaussian([(0.1 * r0, 0.02 * r0), (0.06 * r0, 0.01 * r0)]), 400, 15, 0.006 * r0
            ),
        )
    )


def registration_models(reference: Mesh, levels, *, n_inducing: int = 1000, rng=0) -> list:
    """The low-rank GP of each level on ``reference`` (build once, register many bones with it).

    Returns
    -------
    list of LowRankGP
        Mean at the reference vertices; rank ``min(level.rank, supported)``.
    """
    from probscap.core.shape.gp import LowRankGP

    out = []
    m = min(int(n_inducing), reference.n_vertices)
    for lv in levels:
        model = LowRankGP.from_kernel(reference, lv.kernel, rank=min(int(lv.rank), 3 * m), n_inducing=m, rng=rng)
        out.append(model)
    return out


def surface_samples(mesh: Mesh, n: int, *, rng=0) -> tuple[np.ndarray, np.ndarray]:
    """The vertices and ``n`` area-uniform samples of a mesh, with unit normals.

    Returns
    -------
    points : ndarray of shape (N + n, 3), float64, mm
    normals : ndarray of shape (N + n, 3), float64
        Vertex normals for the vertices, face normals for the samples.
    """
    from probscap.core.mesh.metrics import sample_surface

    pts, faces = sample_surface(mesh, int(n), rng=rng, return_faces=True)
    return np.vstack([mesh.vertices, pts]), np.vstack([mesh.vertex_normals(), mesh.face_normals()[faces]])


def _chamfer(a: np.ndarray, b: np.ndarray, tree_a=None, tree_b=None) -> float:
    """Symmetric mean closest-point distance (mm) between two dense point sets."""
    from scipy.spatial import cKDTree

    ta = cKDTree(a) if tree_a is None else tree_a
    tb = cKDTree(b) if tree_b is None else tree_b
    return 0.5 * (float(tb.query(a)[0].mean()) + float(ta.query(b)[0].mean()))


@dataclass(frozen=True)
class PreAlignment:
    """The similarity taking a bone onto the reference, found by :func:`prealign`.

    Attributes
    ----------
    transform : ndarray of shape (4, 4)
        Bone coordinates (mm) -> reference frame, including the mirror when ``mirrored``.
    mirrored : bool
        The bone was reflected (x -> -x about its centroid) before the fit.
    distance : float, mm
        Symmetric mean distance after the fit (area samples of each surface to the other surface, averaged; in
        the reference's frame), as given or mirrored, whichever was used.
    distance_as_given, distance_mirrored : float, mm
        The same for the bone as given and for its mirror image (``nan`` when not tried).
    size_ratio : float
        RMS radius of the bone's surface over the reference's.
    mirror_matrix : ndarray of shape (4, 4)
        The reflection applied first (about the bone's centroid; the identity when not ``mirrored``):
        ``mirror_matrix @ inv(transform)`` takes the reference frame back to the mirrored bone's frame.
    """

    transform: np.ndarray
    mirrored: bool
    distance: float
    distance_as_given: float
    distance_mirrored: float
    size_ratio: float
    mirror_matrix: np.ndarray = field(default_factory=lambda: np.eye(4))


def handedness(points) -> tuple[int, float]:
    """The handedness (+1 or -1) of a shape's skewness-signed principal frame, and how clear it is.

    Each principal axis of the points (of their covariance) is given the
    sign of the points' third moment along it (the side of the longer tail);
    the determinant of the three signed axes is +1 or -1, and a mirror image
    has the opposite sign. The confidence is the smallest absolute skewness
    of the three (about 0 for a shape symmetric along some axis, where the
    sign means nothing; 0.19 for the reference scapula).

    Parameters
    ----------
    points : ndarray of shape (K, 3), float64, mm
        Area-uniform samples of the surface (vertices are biased by the tessellation).

    Returns
    -------
    sign : int
    confidence : float
    """
    P = as_array(points, "points", shape=(None, 3))
    X = P - P.mean(axis=0)
    _, V = np.linalg.eigh(np.cov(X.T))
    proj = X @ V
    skew = np.mean(proj**3, axis=0) / np.maximum(np.mean(proj**2, axis=0), 1e-300) ** 1.5
    return (1 if np.linalg.det(V * np.sign(skew)) > 0 else -1), float(np.abs(skew).min())


def prealign(
    reference: Mesh,
    target: Mesh,
    *,
    scale: bool = True,
    mirror: str = "check",
    chirality_ratio: float = 0.8,
    min_skewness: float = 0.05,
    max_size_ratio: float = 2.0,
    n_samples: int = 4000,
    rng=0,
    name: str = "the bone",
) -> PreAlignment:
    """Similarity (or rigid) alignment of a bone onto the reference, with a chirality check.

    Both surfaces are sampled by area; the bone is aligned by :func:`icp`
    from eight principal-axes orientations, the best fit kept and refined
    with exact closest points on both surfaces (trimmed to the closest
    90 %, both directions). Side:
    a bone whose skewness-signed principal frame (:func:`handedness`) has
    the other handedness than the reference's is of the other side; when
    either frame is unclear (smallest skewness below ``min_skewness``) the
    mirror image is fitted too, and the bone is of the other side when its
    mirror image fits clearly better (distance below ``chirality_ratio``
    times that of the bone as given).

    Parameters
    ----------
    reference, target : Mesh
        mm.
    scale : bool
        Fit an isotropic scale too (recommended: the registration's kernels
        are sized for the reference).
    mirror : {"check", "auto", "always", "never"}
        ``"check"``: raise :class:`InputError` for a bone of the other side
        (offering to mirror it); ``"auto"``: mirror such bones; ``"always"``:
        mirror every bone; ``"never"``: no check, no mirroring.
    chirality_ratio, min_skewness : float
        See above.
    max_size_ratio : float
        Refuse bones whose RMS radius differs from the reference's by more
        than this factor (a wrong unit, a different bone).
    n_samples : int
        Surface samples per mesh.
    rng : Generator, int or None
    name : str
        How errors name the bone (its file).

    Raises
    ------
    InputError
        A wildly different size, or a bone of the other side with ``mirror="check"``.
    """
    from scipy.spatial import cKDTree

    from probscap.core.mesh.metrics import sample_surface
    from probscap.core.shape.alignment import icp, principal_axes_candidates

    if mirror not in ("check", "auto", "always", "never"):
        raise InputError(f"parameter `mirror` must be one of ['check', 'auto', 'always', 'never'], got {mirror!r}")
    gen = as_rng(rng)
    ref_pts = sample_surface(reference, n_samples, rng=gen)
    tgt_pts = sample_surface(target, n_samples, rng=gen)
    r_ref, r_tgt = rms_radius(ref_pts), rms_radius(tgt_pts)
    ratio = r_tgt / r_ref
    if not 1.0 / max_size_ratio <= ratio <= max_size_ratio:
        hint = ""
        for unit, f in (("m", 1000.0), ("cm", 10.0)):
            if 1.0 / max_size_ratio <= ratio * f <= max_size_ratio:
                hint = f" (it looks like it is in {unit}: give units='{unit}' / --units {unit})"
                break
        raise InputError(
            f"{name}: its size (RMS radius {r_tgt:.3g}) is {ratio:.3g} times the reference's ({r_ref:.3g} mm){hint}; "
            f"bones must be within a factor {max_size_ratio:g} of the reference's size: check the unit and that it is "
            "the same bone"
        )
    ref_few = ref_pts[:: max(1, len(ref_pts) // 1000)]
    tree_few = cKDTree(ref_few)
    c_tgt = tgt_pts.mean(axis=0)
    M = MIRROR.copy()
    M[:3, 3] = c_tgt - MIRROR[:3, :3] @ c_tgt  # about the bone's centroid

    def fit(points):
        best = None
        few = points[:: max(1, len(points) // 1000)]  # the search from eight starts on a fifth of the samples
        for init in principal_axes_candidates(points, ref_pts):
            T, _ = icp(few, ref_few, scale=scale, init=init, max_iter=30, target_tree=tree_few)
            d = _chamfer(few @ T[:3, :3].T + T[:3, 3], ref_few, tree_b=tree_few)
            if best is None or d < best[1]:
                best = (T, d)
        return refine(best[0], points is mirrored_pts)

    def refine(T, mirrored: bool):
        """ICP with exact closest points on both surfaces (no sampling noise), from the best sampled fit."""
        from probscap.core.mesh.metrics import point_to_surface_distance
        from probscap.core.shape.alignment import apply_transform, rigid_align, similarity_matrix

        bone = target.transformed(M) if mirrored else target
        src = mirrored_pts if mirrored else tgt_pts
        keep = int(0.9 * len(src))
        for _ in range(30):
            moved = apply_transform(T, src)
            d1, c1, _ = point_to_surface_distance(moved, reference, return_closest=True)
            d2, c2, _ = point_to_surface_distance(apply_transform(np.linalg.inv(T), ref_pts), bone, return_closest=True)
            k1, k2 = np.argsort(d1)[:keep], np.argsort(d2)[:keep]
            R, t, sc = rigid_align(
                np.vstack([moved[k1], apply_transform(T, c2[k2])]), np.vstack([c1[k1], ref_pts[k2]]), scale=scale
            )
            step = similarity_matrix(R, t, sc)
            T = step @ T
            if np.abs(step - np.eye(4)).max() < 1e-7:
                break
        moved = apply_transform(T, src)
        d1 = point_to_surface_distance(moved, reference)
        d2 = point_to_surface_distance(apply_transform(np.linalg.inv(T), ref_pts), bone) * np.cbrt(
            np.linalg.det(T[:3, :3])
        )
        return T, float(0.5 * (d1.mean() + d2.mean()))

    nan = float("nan")
    mirrored_pts = tgt_pts @ M[:3, :3].T + M[:3, 3]
    if mirror == "never":
        T0, d0 = fit(tgt_pts)
        return PreAlignment(T0, False, d0, d0, nan, ratio)
    if mirror == "always":
        T1, d1 = fit(mirrored_pts)
        return PreAlignment(T1 @ M, True, d1, nan, d1, ratio, M)
    s_ref, c_ref = handedness(ref_pts)
    s_tgt, c_t = handedness(tgt_pts)
    if min(c_ref, c_t) >= min_skewness:
        other_side = s_ref != s_tgt
        if other_side:
            T1, d1 = fit(mirrored_pts)
            d0 = nan
        else:
            T0, d0 = fit(tgt_pts)
            d1 = nan
        how = (
            "its principal frame, signed by skewness, has the other handedness "
            f"(smallest skewness {min(c_ref, c_t):.2f})"
        )
    else:
        (T0, d0), (T1, d1) = fit(tgt_pts), fit(mirrored_pts)
        other_side = d1 < chirality_ratio * d0
        how = f"its mirror image fits the reference with a mean distance of {d1:.2f} mm against {d0:.2f} mm as given"
    if other_side and mirror == "check":
        raise InputError(
            f"{name}: it looks like a bone of the other side than the reference: {how}; "
            "mirror it (mirror='auto' or 'always'; --mirror auto or --mirror always)"
        )
    if other_side:
        return PreAlignment(T1 @ M, True, d1, d0, d1, ratio, M)
    return PreAlignment(T0, False, d0, d0, d1, ratio)


@dataclass(frozen=True)
class RegistrationResult:
    """What :func:`register` returns.

    Attributes
    ----------
    mesh : Mesh
        The registered reference: the reference's faces, the target's shape (mm).
    mean_distance : float, mm
        Symmetric average surface distance: every vertex of the result and of
        the target to the other surface, averaged.
    max_distance : float, mm
        The largest of those distances (the Hausdorff distance on vertices).
    iterations : int
        Iterations run over all levels.
    rejected_fraction : float
        Share of the closest-point pairs rejected as outliers in the last iteration.
    history : tuple of float
        ``mean_distance`` of the result's vertices to the target after each iteration (one-sided, mm).
    """

    mesh: Mesh
    mean_distance: float
    max_distance: float
    iterations: int
    rejected_fraction: float
    history: tuple = field(default_factory=tuple)


def register(
    reference: Mesh,
    target: Mesh,
    *,
    levels=None,
    models=None,
    n_observations: int = 2000,
    n_target_samples: int | None = None,
    max_distance: float | None = None,
    max_normal_angle: float = 60.0,
    symmetric: bool = True,
    tol: float = 1e-4,
    n_inducing: int = 1000,
    rng=0,
) -> RegistrationResult:
    """Register ``reference`` to ``target`` non-rigidly (Gaussian-process registration, coarse to fine).

    The target should already be aligned with the reference (:func:`prealign`).

    Parameters
    ----------
    reference : Mesh
        The mesh to deform (its vertices and faces are kept), mm.
    target : Mesh
        The bone's surface (any vertex layout), mm.
    levels : sequence of RegistrationLevel, optional
        Coarse to fine; :func:`default_levels` by default.
    models : sequence of LowRankGP, optional
        The levels' models from :func:`registration_models` (built here when omitted).
    n_observations : int
        Closest-point observations per direction per iteration.
    n_target_samples : int, optional
        Area-uniform samples of the target besides its vertices (5 per reference vertex by default).
    max_distance : float, mm, optional
        Pairs farther apart are outliers (0.3 times the reference's RMS radius by default, 15 mm for the scapula).
    max_normal_angle : float, degrees
        Pairs whose normals differ by more are outliers.
    symmetric : bool
        Also use target-to-reference observations.
    tol : float
        A level stops when no vertex moves by more than ``tol`` times the RMS radius.
    n_inducing : int
        Nyström inducing points when the models are built here.
    rng : Generator, int or None
        Target samples (and the models' inducing points when built here).

    Returns
    -------
    RegistrationResult
    """
    from scipy.spatial import cKDTree

    from probscap.core.mesh.metrics import point_to_surface_distance
    from probscap.core.shape.lowrank import farthest_point_sampling
    from probscap.core.shape.posterior import condition

    if not isinstance(reference, Mesh) or not isinstance(target, Mesh):
        raise InputError("parameters `reference` and `target` must be probscap Meshes")
    if reference.n_faces == 0 or target.n_faces == 0:
        raise InputError("registration needs triangle meshes: `reference` and `target` must have faces")
    levels = default_levels(reference) if levels is None else tuple(levels)
    if not levels:
        raise InputError("parameter `levels` is empty; give at least one RegistrationLevel")
    gen = as_rng(rng)
    models = registration_models(reference, levels, n_inducing=n_inducing, rng=0) if models is None else list(models)
    if len(models) != len(levels):
        raise InputError(f"got {len(models)} models for {len(levels)} levels; give one model per level")
    N = reference.n_vertices
    for m in models:
        if m.n_vertices != N:
            raise InputError(
                f"a registration model has {m.n_vertices} vertices but the reference has {N}; build it on the reference"
            )
    r0 = rms_radius(reference.vertices)
    if not r0 > 0:
        raise DegenerateGeometryError("the reference's vertices coincide; give a real surface")
    maxd = 0.3 * r0 if max_distance is None else check_positive(max_distance, "max_distance")
    cos_max = float(np.cos(np.radians(float(max_normal_angle))))
    n_samp = 5 * N if n_target_samples is None else int(n_target_samples)
    tgt_pts, tgt_nrm = surface_samples(target, max(n_samp, 1), rng=gen)
    tree_t = cKDTree(tgt_pts)
    k_obs = min(int(n_observations), N)
    obs = farthest_point_sampling(reference.vertices, k_obs, start=0)
    sub = (
        farthest_point_sampling(tgt_pts, min(int(n_observations), len(tgt_pts)), start=0)
        if symmetric
        else np.zeros(0, np.int64)
    )
    sub_pts, sub_nrm = tgt_pts[sub], tgt_nrm[sub]

    X = reference.vertices.copy()
    history = []
    total_iter = 0
    rejected = 0.0
    for lv, model in zip(levels, models):
        start = X.copy()
        Wv = model.scaled_basis.reshape(N, 3, model.rank)
        var = float(lv.noise_sd) ** 2
        for _ in range(int(lv.iterations)):
            total_iter += 1
            normals = Mesh(X, reference.faces).vertex_normals()
            d, j = tree_t.query(X[obs])
            ok = (d <= maxd) & (np.einsum("ij,ij->i", normals[obs], tgt_nrm[j]) >= cos_max)
            n_pairs, n_ok = len(obs), int(ok.sum())
            W_obs, res_obs = [Wv[obs[ok]]], [tgt_pts[j[ok]] - start[obs[ok]]]
            if symmetric:  # closest points on the fit's surface: barycentric combinations of its triangles' corners
                cur = Mesh(X, reference.faces)
                d2, closest, tri = point_to_surface_distance(sub_pts, cur, return_closest=True)
                ok2 = (d2 <= maxd) & (np.einsum("ij,ij->i", cur.face_normals()[tri], sub_nrm) >= cos_max)
                corners = reference.faces[tri[ok2]]  # (K2, 3)
                bary = _barycentric(closest[ok2], X[corners])  # (K2, 3)
                W_obs.append(np.einsum("kc,kcar->kar", bary, Wv[corners]))
                res_obs.append(sub_pts[ok2] - np.einsum("kc,kca->ka", bary, start[corners]))
                n_pairs += len(sub_pts)
                n_ok += int(ok2.sum())
            W_all, r_all = np.concatenate(W_obs), np.concatenate(res_obs)
            rejected = 1.0 - n_ok / max(n_pairs, 1)
            if len(r_all) < 3:
                raise DegenerateGeometryError(
                    f"registration found only {len(r_all)} closest-point pairs within {maxd:.3g} mm with normals "
                    f"within {max_normal_angle:g} degrees; align the bone with the reference first (prealign) or "
                    "raise `max_distance`"
                )
            K = len(r_all)
            axes = np.broadcast_to(np.eye(3), (K, 3, 3))
            cond = condition(W_all, r_all, axes, np.full((K, 3), var))
            new = start + (model.scaled_basis @ cond.mean).reshape(N, 3)
            change = float(np.abs(new - X).max())
            X = new
            history.append(float(tree_t.query(X)[0].mean()))
            if change < tol * r0:
                break
    result = Mesh(X, reference.faces)
    d_v = point_to_surface_distance(X, target)
    d_t = point_to_surface_distance(target.vertices, result)
    mean_d = float((d_v.sum() + d_t.sum()) / (len(d_v) + len(d_t)))
    return RegistrationResult(
        result, mean_d, float(max(d_v.max(), d_t.max())), total_iter, float(rejected), tuple(history)
    )


def _barycentric(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (K, 3) of points (K, 3) lying on triangles (K, 3, 3) mm (clipped to the triangle)."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    v0, v1, v2 = b - a, c - a, points - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    ok = den > 1e-24 * np.maximum(d00 * d11, 1e-300)
    safe = np.where(ok, den, 1.0)
    v = np.where(ok, (d11 * d20 - d01 * d21) / safe, 1.0 / 3.0)
    w = np.where(ok, (d00 * d21 - d01 * d20) / safe, 1.0 / 3.0)
    out = np.clip(np.stack([1.0 - v - w, v, w], axis=1), 0.0, 1.0)
    return out / out.sum(axis=1, keepdims=True)
