"""Pose maths of the reconstruction: the initial model -> world transform and the joint pose-shape step.

- :func:`initial_pose` / :func:`start_pose`: Kabsch (Umeyama with scale) of
  the model's landmarks onto given or triangulated ones, else the global pose
  search over rotations, translation and scale
  (:mod:`probscap.core.geometry.pose_search`), or the translation (and scale)
  that puts the centroid (and area) of the mean's projected silhouette on the
  detected one in every view; :func:`pose_mode` decides from the start's size
  whether the rounds fit a scale;
- :func:`pose_step`: one Gauss-Newton step of the rigid (similarity) pose
  jointly with the GP shape coefficients, the MAP pose increment;
- :func:`check_pose_information`: whether observations can fix a rigid
  motion at all (6 dof), with an error that says what to supply.

Poses are 4x4 homogeneous matrices, model frame -> world, mm.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from probscap.core.mesh import Mesh
from probscap.core.observations import Observations
from probscap.errors import DegenerateGeometryError, InputError

if TYPE_CHECKING:
    from probscap.core.contours import Contours
    from probscap.core.geometry.pose_search import PoseSearchResult
    from probscap.core.geometry.view import View
    from probscap.core.pipeline_settings import ReconstructSettings
    from probscap.core.shape.gp import LowRankGP

__all__ = [
    "initial_pose",
    "StartPose",
    "start_pose",
    "searched_pose",
    "posed_start",
    "pose_mode",
    "search_options",
    "landmark_points",
    "silhouette_pose",
    "kabsch_transform",
    "rigid_jacobian",
    "pose_step",
    "observation_weights",
    "check_pose_information",
    "solve_spd",
]


def kabsch_transform(source: npt.ArrayLike, target: npt.ArrayLike, *, scale: bool) -> np.ndarray:
    """The 4x4 rigid (similarity) transform taking points ``source`` (K, 3) onto ``target`` (K, 3), mm."""
    from probscap.core.shape.alignment import rigid_align, similarity_matrix

    R, t, s = rigid_align(source, target, scale=scale)
    return similarity_matrix(R, t, s)


def initial_pose(
    model: LowRankGP,
    views: Mapping[str, View],
    contours: Mapping[str, Contours],
    *,
    landmarks2d: Mapping | None = None,
    landmarks3d: Mapping | None = None,
    method: str = "auto",
    scale: bool = False,
    search: Mapping | None = None,
) -> tuple[np.ndarray, str]:
    """The initial model -> world transform (4, 4) and how it was found.

    ``landmarks``: Kabsch (Umeyama with ``scale``) of the model mean's
    landmarks onto landmarks given in 3D or triangulated from two or more
    views; needs 3 landmarks the model knows. ``search``: the global pose
    search over rotations, translation (and with ``scale`` the scale) whose
    silhouettes best overlap the detected ones
    (:func:`~probscap.core.geometry.pose_search.search_pose`, keyword
    arguments from ``search``; a mirrored winner is reported in ``how``, its
    pose is that of ``model.mirrored()``). ``silhouettes``: the translation
    (with ``scale``, also the scale about the model's centroid) that puts the
    centroid (area) of the mean's projected silhouette on the detected one,
    least squares over the views. ``auto``: landmarks when there are 3, else
    search. ``identity``: none.
    """
    start = start_pose(model, views, contours, landmarks2d, landmarks3d, method, search)
    return (start.scaled if scale else start.rigid), start.how


@dataclass(frozen=True)
class StartPose:
    """Where the rounds start: the rigid pose, the pose with the start's size, how they were found, the search."""

    rigid: np.ndarray
    scaled: np.ndarray
    how: str
    search: object = None  # PoseSearchResult when the pose search ran
    mirrored: bool = False  # the poses are of model.mirrored()
    sized: bool = True  # round 1 observes the mean at the start's size (not for landmarks: Kabsch as it was)


def start_pose(
    model: LowRankGP,
    views: Mapping[str, View],
    contours: Mapping[str, Contours],
    landmarks2d: Mapping | None,
    landmarks3d: Mapping | None,
    method: str,
    search: Mapping | None,
) -> StartPose:
    if method == "identity":
        return StartPose(np.eye(4), np.eye(4), "identity")
    pts = landmark_points(model, views, landmarks2d, landmarks3d)
    if method in ("auto", "landmarks") and len(pts) >= 3:
        ids = list(pts)
        src = model.mean[[model.landmark_ids[i] for i in ids]]
        dst = np.stack([pts[i] for i in ids])
        try:
            rigid, scaled = kabsch_transform(src, dst, scale=False), kabsch_transform(src, dst, scale=True)
            return StartPose(rigid, scaled, f"landmarks ({', '.join(ids)})", sized=False)
        except DegenerateGeometryError as exc:
            raise DegenerateGeometryError(
                f"the landmarks {ids} cannot fix the pose ({exc}); supply at least 3 non-collinear landmarks seen in "
                f"two views"
            ) from exc
    if method == "landmarks":
        raise DegenerateGeometryError(
            f"too few landmarks to fix the pose: {len(pts)} usable ({', '.join(pts) or 'none'}); supply at least 3 "
            f"landmarks "
            "the model knows, each seen in two views (or set [reconstruct] initial_pose = 'search')"
        )
    if method == "silhouettes":
        return StartPose(*silhouette_pose(model, views, contours), "silhouettes")
    return searched_pose(model, views, contours, search)


def landmark_points(
    model: LowRankGP, views: Mapping[str, View], landmarks2d: Mapping | None, landmarks3d: Mapping | None
) -> dict[str, np.ndarray]:
    from probscap.core.geometry.triangulation import triangulate

    known = model.landmark_ids
    out = {k: v for k, v in (landmarks3d or {}).items() if k in known}
    by_id: dict[str, list[str]] = {}
    for vname, lms in (landmarks2d or {}).items():
        for lid in lms:
            if lid in known and lid not in out:
                by_id.setdefault(lid, []).append(vname)
    groups: dict[tuple, list[str]] = {}
    for lid, vs in by_id.items():
        if len(vs) >= 2:
            groups.setdefault(tuple(vs), []).append(lid)
    for vs, lids in groups.items():
        uv = np.stack([np.stack([landmarks2d[v][i] for i in lids]) for v in vs])
        tri = triangulate([views[v] for v in vs], uv)
        out.update(zip(lids, tri.points))
    return out


def silhouette_pose(
    model: LowRankGP, views: Mapping[str, View], contours: Mapping[str, Contours]
) -> tuple[np.ndarray, np.ndarray]:
    from probscap.core.geometry.silhouette import silhouette_mask
    from probscap.core.geometry.triangulation import projection_jacobians

    mesh = Mesh(np.asarray(model.mean), model.reference.faces)
    c = mesh.vertices.mean(axis=0)
    rows, rhs, ratios = [], [], []
    for name, view in views.items():
        det = contours.get(name)
        if det is None or det.is_empty or not det.mask.any():
            continue
        mask, s = silhouette_mask(mesh, view, supersample=1)
        if not mask.any():
            raise InputError(
                f"the model's mean does not project into view {name!r} at the initial pose; check the "
                f"view's calibration (isocentre, angle)"
            )
        m_c, m_a = mask_centroid(mask), float(mask.sum())
        d_c, d_a = mask_centroid(det.mask), float(det.mask.sum())
        _, J, _ = projection_jacobians([view], c[None])
        rows.append(J[0, 0])
        rhs.append(d_c - m_c)
        ratios.append(d_a / m_a)
    if len(rows) < 2:
        raise InputError(
            "the initial pose needs the silhouette in two views or 3 landmarks; found a contour in "
            f"{len(rows)} view(s): supply landmarks, or check the contour detection"
        )
    A, b = np.vstack(rows), np.concatenate(rhs)
    t = np.linalg.lstsq(A, b, rcond=None)[0]
    T = np.eye(4)
    T[:3, 3] = t
    k = float(np.sqrt(np.exp(np.mean(np.log(ratios)))))
    S = np.eye(4)
    S[:3, :3] *= k
    S[:3, 3] = c - k * c + t
    return T, S


# ---------------------------------------------------------------------- start pose from anywhere, and its size
def searched_pose(
    model: LowRankGP, views: Mapping[str, View], contours: Mapping[str, Contours], search: Mapping | None
) -> StartPose:
    """The global pose search's pose (rigid, and with its scale), on the detected silhouette masks."""
    from probscap.core.geometry.pose_search import search_pose

    masks = {n: c.mask for n, c in contours.items() if c is not None and not c.is_empty}
    mesh = Mesh(np.asarray(model.mean), model.reference.faces)
    found = search_pose(mesh, views, masks, **dict(search or {}))
    return posed_start(model, found.pose, found, mirrored=found.mirrored)


def posed_start(
    model: LowRankGP, S: np.ndarray, found: PoseSearchResult, *, mirrored: bool, what: str = "pose search"
) -> StartPose:
    """The start at a searched pose ``S`` (4, 4, with scale): the same image of the mean's centroid at scale 1 too."""
    s = float(np.cbrt(np.linalg.det(S[:3, :3])))
    c = np.asarray(model.mean).mean(axis=0)  # the search's centre; the mirror plane passes through it
    T = np.eye(4)
    T[:3, :3] = S[:3, :3] / s
    T[:3, 3] = S[:3, :3] @ c + S[:3, 3] - T[:3, :3] @ c
    angle = np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
    how = f"{what} ({angle:.0f} deg from the model's orientation{', mirrored' if mirrored else ''})"
    return StartPose(T, S, how, found, mirrored)


def search_options(settings: ReconstructSettings) -> dict:
    """The ``[reconstruct]`` search settings as :func:`~probscap.core.geometry.pose_search.search_pose` arguments."""
    return {
        "n_rotations": settings.search_rotations,
        "max_rotation_deg": settings.search_max_rotation_deg,
        "mirror": settings.search_mirror,
        "ambiguity": settings.search_ambiguity,
    }


def pose_mode(model: LowRankGP, start: StartPose, settings: ReconstructSettings) -> tuple[str, dict]:
    """The pose the rounds estimate (``rigid``, ``similarity`` or ``fixed``) and why: the report's ``pose_mode``.

    ``auto`` compares the start's size ``s`` (silhouette areas or Umeyama on
    the landmarks, relative to the mean) with the model's own size SD
    ``σ`` (first order, :func:`~probscap.core.shape.scapula_model.size_sd`):
    ``|log s| > max_size_sd σ`` is a size the model does not explain, and the
    rounds fit a scale (similarity); otherwise they stay rigid and the model's
    size modes do it, starting from the mean at size ``s``.
    """
    from probscap.core.shape.scapula_model import size_sd

    s = float(np.cbrt(np.linalg.det(start.scaled[:3, :3])))
    sd = size_sd(model)
    z = float(np.log(s) / sd) if sd > 0 else (0.0 if s == 1.0 else float("inf"))
    info = {"start_scale": s, "model_size_sd": sd, "start_size_sd": z}
    if settings.pose != "auto":
        return settings.pose, {**info, "used": settings.pose, "why": "set by [reconstruct] pose"}
    if abs(z) > settings.max_size_sd:
        why = (
            f"the start is {s:.3f} times the mean's size, {z:+.1f} of the model's size SDs ({sd:.3g} relative): "
            f"more than max_size_sd = {settings.max_size_sd:g} explains, so the rounds fit a scale"
        )
        return "similarity", {**info, "used": "similarity", "why": why}
    why = (
        f"the start is {s:.3f} times the mean's size, {z:+.1f} of the model's size SDs ({sd:.3g} relative): "
        f"within max_size_sd = {settings.max_size_sd:g}, the model's size modes fit it from there"
    )
    return "rigid", {**info, "used": "rigid", "why": why}


def mask_centroid(mask: np.ndarray) -> np.ndarray:
    v, u = np.nonzero(mask)
    return np.array([u.mean(), v.mean()])


def rigid_jacobian(x: np.ndarray, c: np.ndarray, *, scale: bool = False) -> np.ndarray:
    """Derivative (K, 3, 6 or 7) of points ``x`` (K, 3) by (translation mm, rotation rad about ``c``[, log-scale])."""
    xc = x - c
    J = np.zeros((len(x), 3, 7 if scale else 6))
    J[:, :, :3] = np.eye(3)
    # d/dω of ω x (x - c) = -[x - c]_x
    J[:, 0, 4], J[:, 0, 5] = xc[:, 2], -xc[:, 1]
    J[:, 1, 3], J[:, 1, 5] = -xc[:, 2], xc[:, 0]
    J[:, 2, 3], J[:, 2, 4] = xc[:, 1], -xc[:, 0]
    if scale:
        J[:, :, 6] = xc
    return J


def observation_weights(obs: Observations) -> np.ndarray:
    """Inverse variances (K, 3) along the noise axes: 0 where unobserved, exact directions as 1e-6 mm²."""
    with np.errstate(divide="ignore"):
        return np.where(np.isinf(obs.variances), 0.0, 1.0 / np.maximum(obs.variances, 1e-6))


def check_pose_information(obs: Observations, where: str) -> None:
    """Raise :class:`DegenerateGeometryError` when the observations cannot fix a rigid motion (6 dof)."""
    J = rigid_jacobian(obs.targets, obs.targets.mean(axis=0))
    Jq = np.einsum("kai,kab->kib", obs.axes, J)
    Fisher = np.einsum("kia,ki,kib->ab", Jq, observation_weights(obs), Jq)
    ev = np.linalg.eigvalsh(Fisher)
    if not ev[0] > 1e-10 * max(ev[-1], 1e-300):
        raise DegenerateGeometryError(
            f"{where}: too few correspondences to fix the pose ({len(obs)} observation(s): {obs.count()}): "
            "they leave a rotation or translation undetermined; supply at least 3 non-collinear landmarks in two "
            "views, "
            "or use the epipolar correspondence on both views' contours"
        )


def pose_step(
    prior: LowRankGP, current_mean: np.ndarray, obs: Observations, *, scale: bool = False
) -> tuple[np.ndarray, float]:
    """One Gauss-Newton step of the pose, jointly with the shape: the world transform (4, 4) to apply and its size (mm).

    The observations are modelled as ``y_k = mean_k + W_k α + J_k δ + noise``
    with the prior's rows ``W_k`` (``α ~ N(0, I)``) and ``J_k`` the
    derivative of vertex ``k``'s current position by a small rigid motion
    ``δ = (translation mm, rotation rad)`` about the current centroid (and a
    log-scale with ``scale``), under a flat prior on ``δ``. Solving the
    joint linear problem gives the MAP pose increment with the shape
    accounted for: the part of what the observations ask that a rigid
    motion explains better than a deformation. (Shape models built without
    rigid modes cannot absorb any of it, so this is how they move.)

    Parameters
    ----------
    prior : LowRankGP
        The prior at the current pose (world frame).
    current_mean : ndarray of shape (N, 3), mm
        The current posterior mean (where the rigid Jacobian is taken).
    obs : Observations

    Returns
    -------
    T : ndarray of shape (4, 4)
        The increment, to compose on the left of the current pose.
    step : float, mm
        RMS displacement of the current mean by ``T``.
    """
    from scipy.linalg import expm

    ids = obs.point_ids
    r = prior.rank
    c = current_mean.mean(axis=0)
    J = rigid_jacobian(current_mean[ids], c, scale=scale)
    npose = J.shape[2]
    W = prior.scaled_basis.reshape(prior.n_vertices, 3, r)[ids]
    G = np.concatenate([J, W], axis=2)  # (K, 3, npose + r)
    z = obs.targets - np.asarray(prior.mean)[ids]
    w = observation_weights(obs)
    n = G.shape[2]
    Gq = (np.swapaxes(obs.axes, 1, 2) @ G).reshape(-1, n)  # rows along the noise axes: (3K, npose + r)
    zq = (np.swapaxes(obs.axes, 1, 2) @ z[:, :, None]).reshape(-1)
    wq = w.reshape(-1)
    A = (Gq * wq[:, None]).T @ Gq
    b = Gq.T @ (wq * zq)
    A[npose:, npose:] += np.eye(r)
    A[:npose, :npose] += 1e-9 * max(float(np.trace(A[:npose, :npose])), 1e-300) * np.eye(npose)
    theta = solve_spd(A, b)
    d = theta[:npose]
    if not np.all(np.isfinite(d)):
        return np.eye(4), 0.0
    Wx = np.array([[0.0, -d[5], d[4]], [d[5], 0.0, -d[3]], [-d[4], d[3], 0.0]])
    R = expm(Wx)
    s = float(np.exp(d[6])) if scale else 1.0
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = c + d[:3] - s * R @ c
    moved = current_mean @ T[:3, :3].T + T[:3, 3] - current_mean
    return T, float(np.sqrt(np.mean(np.sum(moved**2, axis=1))))


def solve_spd(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve ``A x = b`` for symmetric positive (semi-)definite A: Cholesky, a jitter ladder, then eigenvalues."""
    from scipy.linalg import cho_factor, cho_solve, eigh

    A = 0.5 * (A + A.T)
    scale = max(float(np.trace(A)) / len(A), 1e-300)
    for jitter in (0.0, 1e-12, 1e-10, 1e-8, 1e-6):
        try:
            return cho_solve(cho_factor(A + jitter * scale * np.eye(len(A)), check_finite=False), b, check_finite=False)
        except np.linalg.LinAlgError:
            continue
    vals, vecs = eigh(A)
    keep = vals > 1e-12 * vals.max()
    return vecs[:, keep] @ ((vecs[:, keep].T @ b) / vals[keep])
