"""``epipolar``: automatic contour matching between the views, with no manual input.

A point on the silhouette in one view is generally *not* on the silhouette
in the other (the contour generators of two views are different curves on
the bone), so contour points cannot simply be paired along epipolar lines
the way the dissertation picked its 8 points by hand. Two kinds of
observation do hold:

(a) Frontier points (:mod:`._frontier`). Where an epipolar plane touches
    the surface, both rays graze it at the same point ``X``: the epipolar
    line is tangent to both silhouettes, at the two images of ``X``. The
    tangencies are the local extrema of the epipolar level along each
    contour; a maximum in one view and a maximum at the same level in the
    other (or two minima) are paired, triangulated with the pixel noise
    (large along the contour, where a tangency is poorly localised), and
    attached to the model vertex nearest ``X`` whose normal is the plane's
    normal; the slip between that vertex and the true frontier point adds
    ``slip_mm²`` in the tangent plane.
(b) Model-guided silhouette constraints (:mod:`._rim`). The rim vertices of
    the current model on its outer silhouette in each view are matched to
    the detected contour along their 2D normals, with outlier rejection.
    Each match says "this vertex lies on the ray of the matched pixel": a
    precision ``Jᵀ S⁻¹ J`` with a zero eigenvalue along that ray
    (:mod:`._rays`), so it constrains only the two coordinates across the
    ray. ``S`` has ``contour_sd_mm`` along the contour normal and the larger
    ``tangent_sd_mm`` along the contour (a silhouette says little about
    sliding along itself), both inflated by ``correlation_mm / spacing``
    when matches are denser than the contour noise is independent.
    Reverse matches (``reverse``, off by default) cover the contour they miss: where the
    model's silhouette lies farther than ``search_mm`` from a stretch of
    contour, no rim vertex finds it, so that stretch is sampled every
    ``correlation_mm`` and each sample is matched back to the nearest outer
    rim vertex of agreeing normal (within ``reverse_search_mm``), with the
    same noise, so the fit is pulled toward all of the contour.

Every size is in mm at the object and converted per view by its pixel
size at the isocentre (:meth:`~probscap.core.geometry.view.View.mm_per_pixel`),
so the same bone is matched the same way at any pixel size.

The matches depend on the model, so the pipeline iterates projection,
matching and conditioning (``iterative = True``) with the pose re-estimated
in between, until the mean stops moving.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from probscap.core.geometry.view import check_views
from probscap.core.mesh import Mesh
from probscap.core.observations import Observations
from probscap.errors import InputError, ProbscapError
from probscap.params import Params, option
from probscap.plugins.correspondence.base import Correspondence, check_contours

if TYPE_CHECKING:
    from probscap.core.contours import Contours
    from probscap.core.geometry.view import View
    from probscap.core.shape.gp import LowRankGP

__all__ = ["EpipolarCorrespondence", "EpipolarParams"]


def _positive(v: float) -> str | None:
    return None if v > 0 else "must be > 0"


def _non_negative(v: float) -> str | None:
    return None if v >= 0 else "must be >= 0"


@dataclass(frozen=True)
class EpipolarParams(Params):
    """Parameters of the ``epipolar`` correspondence."""

    frontier: bool = option(True, help="use frontier points (epipolar tangencies paired between views, triangulated)")
    rim: bool = option(
        True,
        help="use model-guided silhouette matches (rim vertices matched along their 2D normals, "
        "ray-degenerate precisions)",
    )
    max_points: int | None = option(
        None,
        help="at most this many silhouette matches over all views: per view, the "
        "match nearest each of as many anchors evenly spaced along the detected contour (spread, and stable between "
        "rounds); all when absent",
        check=lambda v: None if v is None or v >= 2 else "must be >= 2 (or absent for all)",
    )
    contour_sd_mm: float = option(
        1.0,
        check=_positive,
        help="SD of a silhouette match across the contour, mm at the object (converted per view by its pixel size at "
        "the isocentre): mostly how far a rim vertex of the mesh lies from the true contour generator and how "
        "well "
        "the model can follow the outline, which are the bone's, not the detector's sub-pixel edge error",
    )
    tangent_sd_mm: float = option(
        4.0,
        check=_positive,
        help="SD of a silhouette match along the contour, mm at the object: which rim vertex "
        "meets which contour point is uncertain along the bone's outline",
    )
    correlation_mm: float = option(
        3.0,
        check=_non_negative,
        help="contour errors are independent over this arc length, mm at the object (the "
        "outline's own scale); denser matches get their noise inflated accordingly",
    )
    search_mm: float = option(
        12.0,
        check=_positive,
        help="farthest a detected contour may lie from a model rim point along its normal, mm at "
        "the object: how far the current model may be from the bone",
    )
    max_angle_deg: float = option(
        50.0,
        help="largest angle between the model's and the contour's normals for a match, degrees",
        check=lambda v: None if 0 < v <= 90 else "must lie in (0, 90]",
    )
    reverse: bool = option(
        False,
        help="also match the detected contour back to the model: contour stretches no rim match reaches (where the "
        "model's silhouette misses the contour by more than search_mm, or with a disagreeing normal) are sampled "
        "every correlation_mm and each sample is matched to the nearest outer rim vertex of agreeing normal, so the "
        "fit is pulled toward the whole contour (symmetric ICP); off by default: it did not change the accuracy "
        "out of the model, and from a wrong pose it makes the silhouettes fit, which hides the wrong pose",
    )
    reverse_gap_mm: float = option(
        3.0,
        check=_positive,
        help="reverse matches: a contour sample farther than this from every rim match's landing point is "
        "unexplained, mm at the object",
    )
    reverse_search_mm: float = option(
        25.0,
        check=_positive,
        help="reverse matches: farthest an unexplained contour sample may lie from its rim vertex, mm at the object",
    )
    outlier_k: float = option(
        3.0, help="reject matches whose offset is more than k robust SDs (1.4826 MAD) from the median", check=_positive
    )
    min_matches: int = option(
        8,
        help="fewest silhouette matches per view before the correspondence gives up (too few to fix pose and shape)",
        check=lambda v: None if v >= 1 else "must be >= 1",
    )
    prominence_mm: float = option(
        2.0,
        check=_positive,
        help="frontier points: smallest prominence of an epipolar extremum along a contour, "
        "mm "
        "at the object (the levels are heights of epipolar planes at the bone)",
    )
    pairing_mm: float = option(
        2.0,
        check=_positive,
        help="frontier points: largest difference of the epipolar levels of a pair, mm at the object",
    )
    window_mm: float = option(
        8.0,
        check=_positive,
        help="frontier points: arc length of the polynomial (cubic) fit that locates a tangency, "
        "mm at the object (the scale of the outline's curvature)",
    )
    max_along_sd_mm: float = option(
        15.0, check=_positive, help="frontier points: cap on the along-contour SD of a flat tangency, mm at the object"
    )
    slip_mm: float = option(
        1.5,
        help="frontier points: SD of the offset between the frontier point and its model "
        "vertex in the tangent plane, mm",
        check=_non_negative,
    )
    max_frontier_distance_mm: float = option(
        15.0,
        help="frontier points: farthest a triangulated frontier point may lie from a compatible model vertex, mm",
        check=_positive,
    )


class EpipolarCorrespondence(Correspondence):
    """Automatic contour matching: frontier points and model-guided silhouette constraints."""

    name = "epipolar"
    description = (
        "automatic contour matching: frontier points (epipolar tangencies) and model rim matches with "
        "ray-degenerate precisions"
    )
    url = "docs/reconstruction.md#epipolar"
    requires = ("cv2", "scipy")
    install = "opencv-contrib-python-headless scipy"
    Params = EpipolarParams

    def __init__(self, params: EpipolarParams | Mapping[str, Any] | None = None, /, **kwargs: Any) -> None:
        super().__init__(params, **kwargs)
        if not (self.params.frontier or self.params.rim):
            raise InputError(
                "epipolar: both `frontier` and `rim` are off, so it would observe nothing; turn one of them on"
            )

    @property
    def iterative(self) -> bool:
        return True

    def observe(
        self,
        contours: Mapping[str, Contours],
        views: Mapping[str, View],
        model: LowRankGP,
        *,
        landmarks2d: Mapping | None = None,
        landmarks3d: Mapping | None = None,
        pose: np.ndarray | None = None,
        state: dict | None = None,
    ) -> Observations:
        views = check_views(views)
        check_contours(contours, views, plugin="epipolar")
        if model.reference.n_faces == 0:
            raise InputError(
                "epipolar: the model is a point cloud without faces; silhouette matching needs a surface model"
            )
        mesh = Mesh(np.asarray(model.mean), model.reference.faces)
        center = mesh.vertices.mean(axis=0)
        names = list(views)
        parts, prov = [], {"plugin": self.name, "frontier": {}, "rim": {}}
        if self.params.frontier and len(names) >= 2:
            for i in range(len(names)):
                for j in range(i + 1, len(names)):
                    obs, info = self._frontier(
                        mesh, center, views[names[i]], views[names[j]], contours[names[i]], contours[names[j]], names
                    )
                    parts.append(obs)
                    prov["frontier"][f"{names[i]}-{names[j]}"] = info
        if self.params.rim:
            quota = None
            if self.params.max_points is not None:
                quota = max(1, int(np.ceil(self.params.max_points / len(names))))
            for name in names:
                memory = state.setdefault(f"rim:{name}", {}) if state is not None else {}
                obs, info = self._rim(mesh, views[name], contours[name], quota, names, memory)
                parts.append(obs)
                prov["rim"][name] = info
        obs = Observations.concatenate(parts, provenance=prov)
        if obs.is_empty:
            raise InputError(
                "epipolar: no frontier point and no silhouette match was found in any view; check the "
                "contours and the initial pose"
            )
        return obs

    # ------------------------------------------------------------------ (a) frontier points
    def _frontier(
        self,
        mesh: Mesh,
        center: np.ndarray,
        v1: View,
        v2: View,
        c1: Contours,
        c2: Contours,
        names: list[str],
    ) -> tuple[Observations, dict]:
        from probscap.core.geometry.triangulation import triangulate
        from probscap.plugins.correspondence._frontier import pair_tangencies, tangencies
        from probscap.plugins.correspondence._pencil import EpipolarPencil
        from probscap.plugins.correspondence._rays import pixel_covariance

        p = self.params
        pencil = EpipolarPencil(v1, v2, center)
        mm = [v.mm_per_pixel() for v in (v1, v2)]  # the views' pixel sizes at the isocentre
        sd_px = [p.contour_sd_mm / m for m in mm]
        found = []
        for w, c in enumerate((c1, c2)):
            found.append(
                tangencies(
                    c.polylines,
                    c.normals,
                    lambda uv, w=w: pencil.level_of_pixels(w, uv),
                    prominence_mm=p.prominence_mm,
                    window_px=p.window_mm / mm[w],
                    level_sd_mm=p.contour_sd_mm,
                    normal_sd_px=sd_px[w],
                    max_sd_px=p.max_along_sd_mm / mm[w],
                )
            )
        X = mesh.vertices
        n = mesh.vertex_normals()
        g = pencil.gradient(X)
        ng = np.einsum("ij,ij->i", n, g)
        cos_ok = np.cos(np.radians(30.0))
        compatible = {1: np.flatnonzero(ng > cos_ok), -1: np.flatnonzero(ng < -cos_ok)}
        cache: dict = {}

        def triangulated(i: int, j: int) -> tuple[np.ndarray, np.ndarray, int, float] | None:
            if (i, j) not in cache:
                t1, t2 = found[0][i], found[1][j]
                S = np.stack(
                    [
                        pixel_covariance(t1.normal[None], sd_px[0], t1.sd_along),
                        pixel_covariance(t2.normal[None], sd_px[1], t2.sd_along),
                    ]
                )
                try:
                    tri = triangulate([v1, v2], [t1.position[None], t2.position[None]], refine=True, pixel_covariance=S)
                # parallel rays, or behind a source: a pair that cannot be triangulated is no pair
                except ProbscapError:
                    cache[(i, j)] = None
                    return None
                pt = tri.points[0]
                cand = compatible[t1.kind]
                if len(cand) == 0:
                    cache[(i, j)] = None
                    return None
                d = np.linalg.norm(X[cand] - pt, axis=1)
                k = int(np.argmin(d))
                cache[(i, j)] = (pt, tri.covariance[0], int(cand[k]), float(d[k]))
            return cache[(i, j)]

        tol = p.pairing_mm

        def score(i: int, j: int) -> float | None:
            t = triangulated(i, j)
            if t is None or t[3] > p.max_frontier_distance_mm:
                return None
            return abs(found[0][i].level - found[1][j].level) / tol + t[3] / p.max_frontier_distance_mm

        pairs = pair_tangencies(found[0], found[1], tolerance_mm=tol, score=score)
        ids, targets, covs, labels = [], [], [], []
        pix = {name: [] for name in names}
        for i, j, _ in pairs:
            pt, cov, vid, _d = triangulated(i, j)
            gd = pencil.gradient(pt[None])[0]
            slip = p.slip_mm**2 * (np.eye(3) - np.outer(gd, gd))
            ids.append(vid)
            targets.append(pt)
            covs.append(cov + slip)
            kind = "max" if found[0][i].kind > 0 else "min"
            labels.append(f"{v1.name}-{v2.name}:frontier-{kind}")
            for name in names:
                pix[name].append(
                    found[0][i].position
                    if name == v1.name
                    else found[1][j].position
                    if name == v2.name
                    else np.full(2, np.nan)
                )
        K = len(ids)
        info = {"tangencies": [len(found[0]), len(found[1])], "pairs": K}
        if K == 0:
            return Observations.empty(), info
        obs = Observations.from_covariance(
            ids,
            np.stack(targets),
            np.stack(covs),
            kinds=("frontier",) * K,
            labels=tuple(labels),
            pixels={name: np.stack(v) for name, v in pix.items()},
        )
        return obs, info

    # ------------------------------------------------------------------ (b) silhouette constraints
    def _rim(
        self, mesh: Mesh, view: View, contours: Contours, quota: int | None, names: list[str], memory: dict
    ) -> tuple[Observations, dict]:
        from probscap.core.geometry.silhouette import outer_rim, supersample_for
        from probscap.plugins.correspondence._rays import closest_on_rays, pixel_covariance, ray_precision
        from probscap.plugins.correspondence._rim import match_along_normals, robust_inliers, spread_subset

        p = self.params
        mm = view.mm_per_pixel()  # at the isocentre
        search_px, sd_px, tangent_px = p.search_mm / mm, p.contour_sd_mm / mm, p.tangent_sd_mm / mm
        # outer: 1.5 px outside the vertex is not covered by the mesh rasterised at <= 0.5 mm (2x at 1 mm pixels); the
        # offset is the raster's tolerance, so px: 1.5 mm at 1 mm pixels rejected more true outer vertices at 0.11 mm
        ids, uv, n2 = outer_rim(mesh, view, supersample=supersample_for(view))
        ids_all = ids
        matched, offset, _ = match_along_normals(
            uv, n2, contours.polylines, search_px=search_px, max_angle_deg=p.max_angle_deg
        )
        inl = robust_inliers(offset, k=p.outlier_k, floor=sd_px)
        info = {
            "rim_vertices": int(len(ids)),
            "matched": int(np.count_nonzero(np.isfinite(offset))),
            "inliers": int(inl.sum()),
        }
        if inl.sum():
            info["offset_px"] = {
                "median": float(np.median(offset[inl])),
                "rms": float(np.sqrt(np.mean(offset[inl] ** 2))),
            }
        reverse = None
        if p.reverse and inl.any():
            reverse = self._reverse(uv, n2, matched[inl], contours, mm)
            info["reverse"] = int(len(reverse[0]))
        if quota is not None and inl.sum() > quota:
            keep = np.flatnonzero(inl)
            # the vertices chosen last round, if still matched
            sticky = np.flatnonzero(np.isin(ids[keep], memory.get("ids", ())))
            chosen = keep[spread_subset(matched[keep], contours.polylines, quota, keep=sticky)]
            inl = np.zeros(len(ids), dtype=bool)
            inl[chosen] = True
            memory["ids"] = ids[chosen]
            info["kept"] = int(inl.sum())
        need = p.min_matches if quota is None else min(p.min_matches, max(3, quota // 2))
        if inl.sum() < need:
            raise InputError(
                f"epipolar: only {int(inl.sum())} of the model's {len(ids)} outer rim points in view {view.name!r} "
                f"match the detected contour "
                f"within {p.search_mm:g} mm ({search_px:.3g} px; at least {need} are needed to fix the pose and "
                f"shape): the model is "
                "too far from the contour or the contour is wrong; give landmarks for the initial pose, raise "
                "[correspondence] "
                "search_mm, or check the contour detection of that view"
            )
        if reverse is not None and quota is not None and inl.sum() + len(reverse[0]) > quota:
            # max_points bounds all the view's matches: as many reverse ones as the quota leaves, spread along them
            room = max(0, quota - int(inl.sum()))
            pick = np.unique(np.linspace(0, len(reverse[0]) - 1, room).round().astype(np.int64)) if room else []
            reverse = tuple(a[pick] for a in reverse)
            info["reverse"] = int(len(reverse[0]))
        q, nrm = matched[inl], n2[inl]
        spacing = contour_spacing(q)
        inflate = max(1.0, p.correlation_mm / mm / spacing) if spacing > 0 else 1.0
        info["noise_inflation"] = float(inflate)
        S = pixel_covariance(nrm, sd_px * np.sqrt(inflate), tangent_px * np.sqrt(inflate))
        labels = (f"{view.name}:rim",) * int(inl.sum())
        ids = ids[inl]
        if reverse is not None and len(reverse[0]):
            # the contour samples are correlation_mm apart: their noise is not inflated
            r_rows, r_q, r_n = reverse
            S = np.concatenate([S, pixel_covariance(r_n, sd_px, tangent_px)])
            ids, q = np.concatenate([ids, ids_all[r_rows]]), np.concatenate([q, r_q])
            labels += (f"{view.name}:reverse",) * len(r_rows)
        K = len(ids)
        targets = closest_on_rays(view, q, mesh.vertices[ids])
        prec = ray_precision(view, targets, S)
        pixels = {name: (q if name == view.name else np.full((K, 2), np.nan)) for name in names}
        obs = Observations.from_precision(ids, targets, prec, kinds=("rim",) * K, labels=labels, pixels=pixels)
        return obs, info

    def _reverse(
        self, uv: np.ndarray, n2: np.ndarray, landed: np.ndarray, contours: Contours, mm: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reverse matches of the contour no forward match explains: rim rows (M,), contour points (M, 2) px and
        their normals (M, 2).

        ``uv``, ``n2``: the projected outer rim vertices and their 2D normals; ``landed``: where the forward inliers
        met the contour (px); ``mm``: the view's pixel size at the isocentre.
        """
        from probscap.plugins.correspondence._rim import match_reverse, unexplained_contour

        p = self.params
        pts, nrm = unexplained_contour(
            contours.polylines, landed, spacing_px=p.correlation_mm / mm, gap_px=p.reverse_gap_mm / mm
        )
        rows, _ = match_reverse(pts, nrm, uv, n2, search_px=p.reverse_search_mm / mm, max_angle_deg=p.max_angle_deg)
        ok = rows >= 0
        return rows[ok], pts[ok], nrm[ok]


def contour_spacing(points: np.ndarray) -> float:
    """Median distance (px) from each of the points (K, 2) to its nearest neighbour."""
    if len(points) < 2:
        return 0.0
    from scipy.spatial import cKDTree

    d, _ = cKDTree(points).query(points, k=2)
    return float(np.median(d[:, 1]))
