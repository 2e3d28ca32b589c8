"""Global pose search: the rotation, translation and scale of a mesh whose silhouettes best cover the detected ones.

The search needs no landmarks and no start: it scores candidate poses of
the model's mean mesh by the overlap (intersection over union, IoU) of its
projected silhouettes with the detected silhouette masks, view by view, on
a coarse raster, and keeps the best.

1. **Candidates.** Rotations about the mesh's centroid ``c`` spread evenly
   over all of SO(3) (a super-Fibonacci spiral of unit quaternions, Alexa
   2022), or over the ball of rotations within ``max_rotation_deg`` of the
   model's own pose, plus the model's own pose itself; optionally each also
   for the mesh mirrored left/right (for a model of one side).
2. **Translation and scale** follow from each rotation in closed form: the
   translation ``t`` puts the area centroid of the projected silhouette on
   the detected one (least squares over the views, through each view's 2x3
   projection Jacobian at ``c``), the scale ``s`` makes its area the
   detected area (geometric mean of ``sqrt(area ratio)`` over the views).
3. **Score.** A candidate's silhouette is rasterised by splatting an even
   subsample of points on the mesh's surface (one per voxel of the cell
   size) into cells of ``cell_mm`` at the object; its score is the mean over
   the views of the IoU with the detected mask on the same cells (both as
   "the cell holds a point"). All candidates are scored together (numpy,
   vectorised).
4. **Refinement.** The best ``n_refine`` distinct candidates (at least
   ``separation_deg`` apart) are refined by a pattern search over
   rotations (26 directions, the step halved from half the grid spacing down
   to ``min_step_deg``) on cells half as large, with translation and scale
   re-solved at every step.
5. **Verdict.** The best refined pose wins; the *runner-up* is the best
   refined pose at least ``separation_deg`` from it (or mirrored when it is
   not). When the runner-up's misfit ``1 - IoU`` is within
   ``ambiguity`` of the winner's the pose is *ambiguous*: the silhouettes
   cannot tell the two apart (a symmetric bone, or a view pair that hides
   the difference).

The pose maps model to world: ``x -> s R (x - c) + c + t`` (mm). Only
numpy and scipy are used; the mesh and masks are what the caller hands in.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from probscap.errors import DegenerateGeometryError, InputError

if TYPE_CHECKING:
    from probscap.core.geometry.view import View
    from probscap.core.mesh.mesh import Mesh

__all__ = ["PoseSearchResult", "search_pose", "rotation_candidates", "mirror_matrix"]

#: Points splatted per cell: one per cubic voxel of this fraction of the cell size.
VOXEL = 1.0
#: psi of the super-Fibonacci spiral: the real root of psi^4 = psi + 4 (Alexa 2022).
_PSI = 1.533751168755204288118041


@dataclass(frozen=True, eq=False)
class PoseSearchResult:
    """What :func:`search_pose` found.

    Attributes
    ----------
    pose : ndarray of shape (4, 4), float64
        Model -> world, ``x -> s R (x - c) + c + t`` (mm), ``c`` the mesh's centroid (vertex mean); a pose of
        the mirrored mesh (``mirror_matrix(c) @ x``, :meth:`LowRankGP.mirrored`) when ``mirrored``.
    score : float
        Mean IoU over the views of the pose's silhouettes with the detected ones, in [0, 1].
    runner_up_score : float
        The same for the best pose at least ``separation_deg`` from ``pose`` (or of the other mirror
        state); NaN when there is none (a prior range narrower than the separation).
    runner_up_pose : ndarray of shape (4, 4) or None
    runner_up_mirrored : bool
        Whether ``runner_up_pose`` is a pose of the mirrored mesh.
    separation_deg : float
        Rotation angle between ``pose`` and ``runner_up_pose``, degrees (NaN without a runner-up).
    rotation_deg : float
        Rotation angle of ``pose`` from the model's own orientation, degrees.
    scale : float
        The scale ``s`` of ``pose`` (1 when the search kept the scale fixed).
    mirrored : bool
        Whether ``pose`` is a pose of the mirrored mesh (:func:`mirror_matrix`).
    ambiguous : bool
        The runner-up fits the silhouettes (nearly) as well: ``(1 - runner_up_score) <= (1 - score) + ambiguity``.
    view_scores : dict of str to float
        IoU per view of ``pose``.
    candidates : int
        Poses scored (coarse candidates plus refinement steps).
    seconds : float
        Wall time of the search, s.
    cpu_seconds : float
        Processor time of the search (this process, all threads), s: the cost on a busy machine.
    """

    pose: np.ndarray
    score: float
    runner_up_score: float
    runner_up_pose: np.ndarray | None
    runner_up_mirrored: bool
    separation_deg: float
    rotation_deg: float
    scale: float
    mirrored: bool
    ambiguous: bool
    view_scores: dict = field(default_factory=dict)
    candidates: int = 0
    seconds: float = 0.0
    cpu_seconds: float = 0.0

    def to_dict(self) -> dict:
        """A JSON-able summary (the report's ``diagnostics["pose_search"]``)."""
        return {
            "pose": self.pose.tolist(),
            "score": float(self.score),
            "runner_up_score": float(self.runner_up_score) if np.isfinite(self.runner_up_score) else None,
            "runner_up_pose": None if self.runner_up_pose is None else self.runner_up_pose.tolist(),
            "runner_up_mirrored": bool(self.runner_up_mirrored),
            "separation_deg": float(self.separation_deg) if np.isfinite(self.separation_deg) else None,
            "rotation_deg": float(self.rotation_deg),
            "scale": float(self.scale),
            "mirrored": bool(self.mirrored),
            "ambiguous": bool(self.ambiguous),
            "view_scores": {k: float(v) for k, v in self.view_scores.items()},
            "candidates": int(self.candidates),
            "seconds": float(self.seconds),
            "cpu_seconds": float(self.cpu_seconds),
        }


# ---------------------------------------------------------------------- candidates
def rotation_candidates(n: int, *, max_rotation_deg: float = 180.0, min_candidates: int = 64) -> np.ndarray:
    """Rotations (K, 3, 3) spread evenly over SO(3), or over those within ``max_rotation_deg`` of the identity.

    A super-Fibonacci spiral of ``2 n`` unit quaternions covers the 3-sphere
    evenly; those with a non-negative real part are ``n`` rotations
    (``q`` and ``-q`` are one rotation), their nearest neighbours about
    ``(π² / n)^(1/3)`` rad apart. With ``max_rotation_deg < 180`` the
    spiral is made dense enough that the ball of rotations within that
    angle (a fraction ``(θ - sin θ) / π`` of SO(3)) holds the same density,
    and at least ``min_candidates``.

    Parameters
    ----------
    n : int
        Rotations over the whole of SO(3) (the density), >= 1.
    max_rotation_deg : float
        Largest rotation angle kept, degrees, in (0, 180].
    min_candidates : int
        Fewest rotations returned in a restricted range.

    Returns
    -------
    ndarray of shape (K, 3, 3), float64
        The identity is not among them (add it when it matters).
    """
    from scipy.spatial.transform import Rotation

    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise InputError(f"parameter `n` must be a positive integer, got {n!r}")
    if not 0.0 < float(max_rotation_deg) <= 180.0:
        raise InputError(f"parameter `max_rotation_deg` must lie in (0, 180] degrees, got {max_rotation_deg!r}")
    th = np.radians(float(max_rotation_deg))
    fraction = (th - np.sin(th)) / np.pi
    want = n if fraction >= 1.0 - 1e-12 else max(int(np.ceil(n * fraction)), int(min_candidates))
    total = int(min(np.ceil(2 * want / fraction), 4_000_000))
    s = np.arange(total) + 0.5
    r, R = np.sqrt(s / total), np.sqrt(1.0 - s / total)
    alpha, beta = 2.0 * np.pi * s / np.sqrt(2.0), 2.0 * np.pi * s / _PSI
    q = np.stack([r * np.sin(alpha), r * np.cos(alpha), R * np.sin(beta), R * np.cos(beta)], axis=1)  # (x, y, z, w)
    keep = q[:, 3] >= np.cos(th / 2.0) if fraction < 1.0 - 1e-12 else q[:, 3] >= 0.0
    return Rotation.from_quat(q[keep]).as_matrix()


def mirror_matrix(center: npt.ArrayLike) -> np.ndarray:
    """The 4x4 reflection ``x -> x - 2 ((x - c) · e_x) e_x`` through the plane at ``center`` (3,) mm normal to x.

    x is left-right (LPS), so this turns a bone of one side into one of the other.
    """
    c = np.asarray(center, dtype=np.float64).reshape(3)
    M = np.eye(4)
    M[0, 0] = -1.0
    M[0, 3] = 2.0 * c[0]
    return M


def _path(Ra: np.ndarray, Rb: np.ndarray, *, step_deg: float) -> np.ndarray:
    """Rotations (K, 3, 3) strictly between ``Ra`` and ``Rb`` (3, 3) on the geodesic, at most ``step_deg`` apart."""
    from probscap.core.inference.parameters import rotation_matrices, rotation_vectors

    w = rotation_vectors((Rb @ Ra.T)[None])[0]
    k = max(int(np.ceil(np.degrees(np.linalg.norm(w)) / step_deg)), 2)
    t = np.arange(1, k) / k
    return rotation_matrices(t[:, None] * w) @ Ra


def _angles_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Rotation angles (degrees) between rotations ``Ra`` (K, 3, 3) and one ``Rb`` (3, 3)."""
    tr = np.einsum("kij,ij->k", Ra, Rb)
    return np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))


# ---------------------------------------------------------------------- scoring
class _Raster:
    """One view at one cell size: the detected silhouette on the cells, and how a candidate's points land on them."""

    def __init__(self, view: View, mask: np.ndarray, cell_px: float, J: np.ndarray) -> None:
        rows, cols = view.image_shape
        self.view = view
        self.cell = float(cell_px)
        self.H, self.W = int(np.ceil(rows / self.cell)), int(np.ceil(cols / self.cell))
        r, c = np.nonzero(mask)
        det = np.zeros(self.H * self.W, dtype=bool)
        det[self._flat(c.astype(float), r.astype(float))] = True
        self.det = det.reshape(self.H, self.W)
        self.det_area = float(self.det.sum())
        self.det_centroid = np.array([c.mean(), r.mean()])  # (u, v) px, of the full-resolution mask
        self.J = J  # (2, 3) px/mm at the mesh centroid

    def _flat(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        col = np.clip(np.floor((u + 0.5) / self.cell), 0, self.W - 1).astype(np.int64)
        row = np.clip(np.floor((v + 0.5) / self.cell), 0, self.H - 1).astype(np.int64)
        return row * self.W + col

    def occupancy(self, RS: np.ndarray, offset: np.ndarray, points_t: np.ndarray) -> np.ndarray:
        """Cells (C, H, W) bool holding a projected point of ``RS[c] @ p + offset[c]`` for points ``p`` (3, M) mm.

        ``RS`` (C, 3, 3) is the scaled rotation of each candidate, ``offset`` (C, 3) mm its centroid's
        position. Computed in float32 (cell indices of a few hundred at most).
        """
        # rows of P in cell units, shifted so that floor() gives the cell: (u + 0.5) / cell
        P = np.diag([1.0 / self.cell, 1.0 / self.cell, 1.0]) @ self.view.P
        P[:2] += 0.5 / self.cell * P[2]
        parallel = self.view.kind == "parallel"
        rows = 2 if parallel else 3
        Q = (P[:rows, :3] @ RS).astype(np.float32)  # (C, rows, 3)
        h = Q @ points_t.astype(np.float32)  # (C, rows, M)
        h += (offset @ P[:rows, :3].T + P[:rows, 3]).astype(np.float32)[:, :, None]
        if not parallel:
            with np.errstate(divide="ignore", invalid="ignore"):
                h[:, :2] /= h[:, 2:3]
            np.nan_to_num(h, copy=False, nan=-1.0)
        col = np.clip(h[:, 0], 0.0, self.W - 0.5).astype(np.int32)
        row = np.clip(h[:, 1], 0.0, self.H - 0.5).astype(np.int32)
        C = len(RS)
        row *= self.W
        row += col
        row += (np.arange(C, dtype=np.int32) * (self.H * self.W))[:, None]
        occ = np.zeros(C * self.H * self.W, dtype=bool)
        occ[row.reshape(-1)] = True
        return occ.reshape(C, self.H, self.W)

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Pixel (u, v) of the cell centres along the columns (W,) and rows (H,)."""
        return (np.arange(self.W) + 0.5) * self.cell - 0.5, (np.arange(self.H) + 0.5) * self.cell - 0.5


class _Scorer:
    """Scores poses ``(R, mirrored)`` of the mesh points at one cell size, translation and scale solved per pose."""

    def __init__(
        self,
        points: np.ndarray,
        center: np.ndarray,
        views: list[View],
        masks: list[np.ndarray],
        cell_mm: float,
        *,
        scale: bool,
    ) -> None:
        from probscap.core.geometry.triangulation import projection_jacobians

        self.points = points - center  # (M, 3) about the centroid
        self.center = center
        self.scale = scale
        _, J, _ = projection_jacobians(views, center[None])
        self.rasters = []
        for view, mask, Jv in zip(views, masks, J[:, 0]):
            px_per_mm = float(np.sqrt(np.abs(np.linalg.det(Jv @ Jv.T))) ** 0.5)
            self.rasters.append(_Raster(view, mask, cell_mm * px_per_mm, Jv))
        A = np.concatenate([r.J for r in self.rasters])  # (2V, 3)
        sv = np.linalg.svd(A, compute_uv=False)
        if not sv[-1] > 1e-6 * sv[0]:
            raise DegenerateGeometryError(
                "the views look along one direction, so the pose search cannot place the bone along it: "
                "use two views at different angles (AP and LAT, or an oblique pair)"
            )
        self.A_pinv = np.linalg.pinv(A)
        b = np.concatenate([r.det_centroid - r.view.project(center[None])[0] for r in self.rasters])
        self.t0 = self.A_pinv @ b  # the centroid's projection on the detected centroids
        self.base = np.stack([r.view.project((center + self.t0)[None])[0] for r in self.rasters])  # (V, 2) px

    def evaluate(self, R: np.ndarray, mirrored: np.ndarray, chunk: int = 192) -> tuple[np.ndarray, ...]:
        """IoU (C, V), scale (C,) and translation (C, 3) mm of rotations ``R`` (C, 3, 3) of the (mirrored) mesh."""
        C = len(R)
        V = len(self.rasters)
        iou, s_out, t_out = np.zeros((C, V)), np.ones(C), np.zeros((C, 3))
        for lo in range(0, C, chunk):
            sl = slice(lo, min(lo + chunk, C))
            iou[sl], s_out[sl], t_out[sl] = self._evaluate(R[sl], mirrored[sl])
        return iou, s_out, t_out

    def _evaluate(self, R: np.ndarray, mirrored: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        C = len(R)
        R = np.where(mirrored[:, None, None], R * np.array([-1.0, 1.0, 1.0]), R)  # mirrored: reflect x first
        pts = self.points.T
        # pass 1: at t0, scale 1 -> area and area centroid of each view's silhouette
        off0 = np.broadcast_to(self.center + self.t0, (C, 3))
        areas, offsets = [], []
        for r, base in zip(self.rasters, self.base):
            occ = r.occupancy(R, off0, pts)
            a = np.count_nonzero(occ, axis=(1, 2)).astype(float)
            cu, cv = r.centres()
            with np.errstate(invalid="ignore", divide="ignore"):
                mu = np.count_nonzero(occ, axis=1) @ cu / a
                mv = np.count_nonzero(occ, axis=2) @ cv / a
            areas.append(a)
            offsets.append(np.stack([mu, mv], axis=1) - base)  # (C, 2) px from the centroid's projection
        areas = np.stack(areas, axis=1)  # (C, V)
        det = np.array([r.det_area for r in self.rasters])
        if self.scale:
            s = np.exp(0.5 * np.mean(np.log(det / np.maximum(areas, 1.0)), axis=1))
        else:
            s = np.ones(C)
        # pass 2: scaled, translated so the area centroids meet the detected ones
        rhs = np.concatenate(
            [
                (r.det_centroid - base) - s[:, None] * np.nan_to_num(off)
                for r, base, off in zip(self.rasters, self.base, offsets)
            ],
            axis=1,
        )
        t = self.t0 + rhs @ self.A_pinv.T  # (C, 3)
        RS = R * s[:, None, None]
        iou = np.zeros((C, len(self.rasters)))
        for k, r in enumerate(self.rasters):
            occ = r.occupancy(RS, self.center + t, pts)
            inter = np.count_nonzero(occ & r.det, axis=(1, 2))
            union = np.count_nonzero(occ | r.det, axis=(1, 2))
            iou[:, k] = inter / np.maximum(union, 1)
        return iou, s, t

    def matrix(self, R: np.ndarray, s: float, t: np.ndarray) -> np.ndarray:
        """The 4x4 transform ``x -> s R (x - c) + c + t`` of one pose (of the mirrored mesh, for a mirrored pose)."""
        T = np.eye(4)
        T[:3, :3] = s * R
        T[:3, 3] = self.center + t - s * R @ self.center
        return T


def _surface_points(mesh: Mesh, spacing_mm: float) -> np.ndarray:
    """Points (K, 3) mm on the surface of ``mesh`` no farther apart than about ``spacing_mm``.

    The vertices, and on every face with an edge longer than the spacing a
    barycentric grid of ``ceil(longest edge / spacing)`` steps per edge (a
    mesh with long thin faces has most of its surface far from a vertex).
    """
    X = np.asarray(mesh.vertices, dtype=np.float64)
    tri = X[np.asarray(mesh.faces)]
    edge = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    steps = np.clip(np.ceil(edge / spacing_mm), 1, 64).astype(np.int64)
    out = [X]
    for k in np.unique(steps[steps > 1]):
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        keep = (i + j) <= k
        w = np.stack([i[keep], j[keep], k - i[keep] - j[keep]], axis=1) / k  # (W, 3) barycentric
        out.append(np.einsum("wa,fad->fwd", w, tri[steps == k]).reshape(-1, 3))
    return np.concatenate(out)


def _voxel_subsample(points: np.ndarray, voxel_mm: float) -> np.ndarray:
    """One point (the first) per cubic voxel of ``voxel_mm``: an even subsample (K, 3)."""
    keys = np.floor((points - points.min(axis=0)) / voxel_mm).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


# ---------------------------------------------------------------------- the search
def search_pose(
    mesh: Mesh,
    views: Mapping,
    masks: Mapping,
    *,
    n_rotations: int = 1500,
    max_rotation_deg: float = 180.0,
    scale: bool = True,
    mirror: bool = False,
    n_refine: int = 6,
    separation_deg: float = 30.0,
    min_step_deg: float = 1.0,
    ambiguity: float = 0.02,
    cell_mm: float | None = None,
) -> PoseSearchResult:
    """The pose of ``mesh`` whose silhouettes best match the detected ``masks``, searched over all orientations.

    Parameters
    ----------
    mesh : Mesh
        The model's mean in the model frame (vertices (N, 3) mm).
    views : dict of str to View
        Calibrated views (parallel or perspective), by name.
    masks : dict of str to ndarray of shape (rows, cols), bool
        The detected silhouette in each view (the views without one are skipped; two are needed).
    n_rotations : int
        Coarse candidates over all of SO(3) (their density when ``max_rotation_deg < 180``).
    max_rotation_deg : float
        Only rotations within this angle of the model's own orientation, degrees (180: all).
    scale : bool
        Fit the scale per candidate (from the silhouette areas); else 1.
    mirror : bool
        Also try the mesh mirrored left/right (:func:`mirror_matrix`), for a model of one side.
    n_refine : int
        Distinct coarse candidates refined.
    separation_deg : float
        Poses at least this far apart (rotation angle) count as distinct, degrees.
    min_step_deg : float
        Smallest rotation step of the refinement, degrees.
    ambiguity : float
        The pose is ambiguous when the runner-up's ``1 - IoU`` exceeds the winner's by at most this.
    cell_mm : float, optional
        Coarse cell size at the object, mm (default: a tenth of the mesh's RMS radius about its centroid);
        the refinement uses half of it.

    Returns
    -------
    PoseSearchResult

    Raises
    ------
    InputError
        Fewer than two views with a non-empty mask, or a mask whose shape is not its view's.
    DegenerateGeometryError
        The views share their viewing direction (the depth along it is not seen).
    """
    t_start, c_start = time.perf_counter(), time.process_time()
    for name, value in (("n_rotations", n_rotations), ("n_refine", n_refine)):
        if not (isinstance(value, (int, np.integer)) and value >= 1):
            raise InputError(f"parameter `{name}` must be a positive integer, got {value!r}")
    for name, value in (("separation_deg", separation_deg), ("min_step_deg", min_step_deg)):
        if not float(value) > 0:
            raise InputError(f"parameter `{name}` must be > 0 degrees, got {value!r}")
    names = [n for n in views if n in masks and np.asarray(masks[n]).any()]
    if len(names) < 2:
        raise InputError(
            f"the pose search needs the silhouette in two views; found one in {len(names)} "
            f"({', '.join(names) or 'none'}): "
            "check the contour detection, or give 3 landmarks"
        )
    vs = [views[n] for n in names]
    ms = []
    for n, v in zip(names, vs):
        m = np.asarray(masks[n], dtype=bool)
        if m.shape != tuple(v.image_shape):
            raise InputError(
                f"the mask of view {n!r} has shape {m.shape} but the view's image_shape is {tuple(v.image_shape)}"
            )
        ms.append(m)
    X = np.asarray(mesh.vertices, dtype=np.float64)
    center = X.mean(axis=0)
    rms = float(np.sqrt(np.mean(np.sum((X - center) ** 2, axis=1))))
    if not rms > 0:
        raise InputError("the mesh has no extent (all vertices coincide); the pose search needs a real shape")
    cell = float(cell_mm) if cell_mm is not None else 0.1 * rms
    if not cell > 0:
        raise InputError(f"parameter `cell_mm` must be > 0 mm, got {cell_mm!r}")
    pts = _surface_points(mesh, VOXEL * 0.5 * cell)
    coarse = _Scorer(_voxel_subsample(pts, VOXEL * cell), center, vs, ms, cell, scale=scale)
    fine = _Scorer(_voxel_subsample(pts, VOXEL * 0.5 * cell), center, vs, ms, 0.5 * cell, scale=scale)

    # 1. coarse candidates
    R = np.concatenate([np.eye(3)[None], rotation_candidates(int(n_rotations), max_rotation_deg=max_rotation_deg)])
    mir = np.zeros(len(R), dtype=bool)
    if mirror:
        R, mir = np.concatenate([R, R]), np.concatenate([mir, ~mir])
    iou, _, _ = coarse.evaluate(R, mir)
    scores = iou.mean(axis=1)
    n_scored = len(R)
    spacing = float(np.degrees((np.pi**2 / n_rotations) ** (1.0 / 3.0)))

    # 2. the best distinct candidates
    order = np.argsort(-scores, kind="stable")
    chosen: list[int] = []
    for i in order:
        if all(mir[i] != mir[j] or _angles_deg(R[j][None], R[i])[0] >= separation_deg for j in chosen):
            chosen.append(int(i))
            if len(chosen) >= n_refine:
                break
    Rh, mh = R[chosen].copy(), mir[chosen].copy()

    # 3. pattern search over rotations at the fine cells
    from probscap.core.inference.parameters import rotation_matrices

    dirs = np.array(
        [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)], dtype=float
    )
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    iou_h, s_h, t_h = fine.evaluate(Rh, mh)
    score_h = iou_h.mean(axis=1)
    n_scored += len(Rh)
    step = np.full(len(Rh), max(0.5 * min(spacing, float(max_rotation_deg)), min_step_deg))
    for _ in range(40):
        active = np.flatnonzero(step >= min_step_deg)
        if not len(active):
            break
        omega = (np.radians(step[active])[:, None, None] * dirs[None]).reshape(-1, 3)
        dR = rotation_matrices(omega).reshape(len(active), len(dirs), 3, 3)
        cand = np.einsum("adij,ajk->adik", dR, Rh[active]).reshape(-1, 3, 3)
        cm = np.repeat(mh[active], len(dirs))
        if max_rotation_deg < 180.0:
            ok = _angles_deg(cand, np.eye(3)) <= max_rotation_deg
        else:
            ok = np.ones(len(cand), dtype=bool)
        ci, cs, ct = fine.evaluate(cand, cm)
        n_scored += len(cand)
        cscore = np.where(ok, ci.mean(axis=1), -np.inf).reshape(len(active), len(dirs))
        best = np.argmax(cscore, axis=1)
        for a, h in enumerate(active):
            b = best[a]
            if cscore[a, b] > score_h[h] + 1e-12:
                k = a * len(dirs) + b
                Rh[h], score_h[h], iou_h[h], s_h[h], t_h[h] = cand[k], cscore[a, b], ci[k], cs[k], ct[k]
            else:
                step[h] *= 0.5

    # 4. the winner, and the runner-up: the best refined pose that is another optimum, i.e. of the other mirror state
    #    or separated from the winner by a dip of more than `ambiguity` along the rotation path between the two (poses
    #    on one broad ridge, such as spins of an elongated bone about its long axis, are one optimum poorly determined)
    w = int(np.argmax(score_h))
    pose = fine.matrix(Rh[w], float(s_h[w]), t_h[w])
    others = [
        h
        for h in np.argsort(-score_h, kind="stable")
        if h != w and (mh[h] != mh[w] or _angles_deg(Rh[h][None], Rh[w])[0] >= separation_deg)
    ]
    r = None
    for h in others:
        if mh[h] != mh[w]:
            r = h
            break
        path = _path(Rh[w], Rh[h], step_deg=0.5 * separation_deg)
        pi, _, _ = fine.evaluate(path, np.full(len(path), mh[w]))
        n_scored += len(path)
        if pi.mean(axis=1).min() < min(score_h[w], score_h[h]) - ambiguity:
            r = h
            break
    if r is not None:
        runner, runner_pose = float(score_h[r]), fine.matrix(Rh[r], float(s_h[r]), t_h[r])
        sep = float(_angles_deg(Rh[r][None], Rh[w])[0])
        ambiguous = (1.0 - runner) <= (1.0 - float(score_h[w])) + ambiguity
    else:
        runner, runner_pose, sep, ambiguous = float("nan"), None, float("nan"), False
    return PoseSearchResult(
        pose=pose,
        score=float(score_h[w]),
        runner_up_score=runner,
        runner_up_pose=runner_pose,
        runner_up_mirrored=bool(r is not None and mh[r]),
        separation_deg=sep,
        rotation_deg=float(_angles_deg(Rh[w][None], np.eye(3))[0]),
        scale=float(s_h[w]),
        mirrored=bool(mh[w]),
        ambiguous=bool(ambiguous),
        view_scores={n: float(v) for n, v in zip(names, iou_h[w])},
        candidates=int(n_scored),
        seconds=time.perf_counter() - t_start,
        cpu_seconds=time.process_time() - c_start,
    )
