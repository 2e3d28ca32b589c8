"""``landmarks``: 2D landmarks in the views -> triangulated 3D points with covariance -> observations.

Which landmarks is a parameter: ``ids = ["A", "C", "D"]`` are the three
visible on real radiographs (Mutsvangwa et al. 2017), ``A`` to ``F`` the
six of the dissertation. For each landmark:

- seen in two or more views: DLT triangulation
  (:func:`probscap.core.geometry.triangulate`, refined for perspective
  views) with the first-order covariance ``(Σ_i J_iᵀ S⁻¹ J_i)⁻¹`` of the
  pixel noise ``S = sd² I`` of each view (``sd_mm`` at the object in that view's pixels;
  how pixel error becomes 3D error);
- seen in one view only: a ray observation, its precision ``Jᵀ S⁻¹ J``
  zero along the ray;
- known in 3D (``landmarks3d``): used as it is, with the covariance the
  triangulation from every view would have had (so a reconstruction from
  exact 2D landmarks and one from the same landmarks in 3D agree).

Landmarks are ``given`` (by the caller: files, clicks, a data set) or
``detected``: each landmark of the current model is projected into every
view and moved to the nearest point of the detected contour when that lies
within ``snap_mm`` at the object (meaningful for landmarks on the silhouette, such as the
inferior angle A, the coracoid C and the acromion D); ``auto`` uses the
given ones when there are any.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from probscap.core.geometry.view import check_views
from probscap.core.landmarks.image import landmark_pixels
from probscap.core.landmarks.io import SCAPULA_LANDMARKS
from probscap.core.observations import Observations
from probscap.errors import InputError
from probscap.params import Params, option
from probscap.plugins.correspondence.base import Correspondence, check_contours

if TYPE_CHECKING:
    from probscap.core.contours import Contours
    from probscap.core.geometry.view import View
    from probscap.core.shape.gp import LowRankGP

__all__ = ["LandmarkCorrespondence", "LandmarkParams", "DEFAULT_IDS", "VISIBLE_IDS"]

#: The six landmarks of the dissertation.
DEFAULT_IDS = ("A", "B", "C", "D", "E", "F")
#: The three visible on real radiographs in both views.
VISIBLE_IDS = ("A", "C", "D")


def _ids_check(v: Sequence[str]) -> str | None:
    if not v:
        return "list at least one landmark id"
    if len(set(v)) != len(v):
        return "lists a landmark twice"
    return None


@dataclass(frozen=True)
class LandmarkParams(Params):
    """Parameters of the ``landmarks`` correspondence."""

    ids: tuple[str, ...] = option(
        DEFAULT_IDS,
        help=f"landmark ids to use "
        f"({', '.join(f'{k} {v}' for k, v in SCAPULA_LANDMARKS.items())}); A, C, D are the three visible on real "
        f"radiographs",
        check=_ids_check,
    )
    source: Literal["given", "detected", "auto"] = option(
        "auto",
        help="'given': 2D landmarks from the caller; "
        "'detected': the model's landmarks projected and moved to the nearest detected contour point; 'auto': given "
        "when supplied, else detected",
    )
    sd_mm: float = option(
        1.0,
        check=lambda v: None if v >= 0 else "must be >= 0",
        help="standard deviation of each landmark's u and v, mm at the object (converted per view by its pixel size at "
        "the isocentre; 0: exact): where an anatomical landmark lies on the bone is uncertain by about a mm, "
        "whatever the pixel",
    )
    snap_mm: float = option(
        8.0,
        check=lambda v: None if v > 0 else "must be > 0",
        help="'detected': farthest a contour point may lie from the projected landmark, mm at the "
        "object (how far the current model may be from the bone)",
    )
    refine: bool = option(
        True, help="minimise the reprojection error after the linear triangulation (changes perspective views only)"
    )


def _pixel_noise(sds: list[float]) -> dict:
    """The triangulation's pixel noise for per-view SDs (px): one ``pixel_sd`` when they agree, else covariances."""
    if all(sd == sds[0] for sd in sds):
        return {"pixel_sd": sds[0]}
    return {"pixel_covariance": np.stack([sd**2 * np.eye(2) for sd in sds])}


class LandmarkCorrespondence(Correspondence):
    """Landmarks in both views, given or snapped to the contour, triangulated with covariance."""

    name = "landmarks"
    description = (
        "2D landmarks (given, or the model's snapped to the contour) triangulated by DLT with covariance "
        "from the pixel noise"
    )
    url = "docs/reconstruction.md#landmarks"
    Params = LandmarkParams

    @property
    def iterative(self) -> bool:
        return self.params.source == "detected"

    @property
    def needs_contours(self) -> bool:
        return self.params.source == "detected"

    @property
    def needs_landmarks(self) -> bool:
        return self.params.source == "given"

    def _source(self, landmarks2d: Mapping | None, landmarks3d: Mapping | None) -> str:
        src = self.params.source
        if src == "auto":
            return "given" if (landmarks2d or landmarks3d) else "detected"
        return src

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
        ids = tuple(self.params.ids)
        known = model.landmark_ids
        missing = [i for i in ids if i not in known]
        if missing:
            raise InputError(
                f"landmarks: the model has no landmark(s) {missing}; its landmarks are {sorted(known) or '(none)'}: "
                "choose [correspondence] ids among them, or load the model with landmarks"
            )
        source = self._source(landmarks2d, landmarks3d)
        if source == "given":
            if not landmarks2d and not landmarks3d:
                raise InputError(
                    "landmarks: source = 'given' but no landmarks were supplied; give 2D landmarks per view "
                    "(probscap reconstruct --landmarks VIEW=FILE.json) or set [correspondence] source = 'detected'"
                )
            pix = landmark_pixels(landmarks2d, views, ids)
        else:
            check_contours(contours, views, plugin="landmarks (source = 'detected')")
            pix = self._detect(contours, views, model, ids)
        lm3d = {str(k): np.asarray(v, dtype=float).reshape(3) for k, v in dict(landmarks3d or {}).items() if k in ids}
        return self._observations(views, model, ids, pix, lm3d, source)

    # ------------------------------------------------------------------ detection
    def _detect(
        self, contours: Mapping[str, Contours], views: Mapping[str, View], model: LowRankGP, ids: Sequence[str]
    ) -> dict:
        out = {}
        vids = np.array([model.landmark_ids[i] for i in ids])
        X = model.mean[vids]
        for vname, view in views.items():
            uv = view.project(X)
            near, dist = contours[vname].closest_points(uv)
            snap = self.params.snap_mm / view.mm_per_pixel()
            out[vname] = {i: near[k] for k, i in enumerate(ids) if dist[k] <= snap}
        return out

    # ------------------------------------------------------------------ observations
    def _observations(
        self,
        views: Mapping[str, View],
        model: LowRankGP,
        ids: Sequence[str],
        pix: Mapping[str, Mapping[str, np.ndarray]],
        lm3d: Mapping[str, np.ndarray],
        source: str,
    ) -> Observations:
        from probscap.core.geometry.triangulation import point_covariance, triangulate
        from probscap.plugins.correspondence._rays import closest_on_rays, pixel_covariance, ray_precision

        sd_mm = float(self.params.sd_mm)
        names = list(views)
        sd_of = {v: sd_mm / views[v].mm_per_pixel() for v in names}  # px per view
        parts = []
        seen_in: dict[str, list[str]] = {}
        for lid in ids:
            seen_in[lid] = [v for v in names if lid in pix.get(v, {})]
        # known in 3D: the covariance triangulation from every view would give
        direct = [i for i in ids if i in lm3d]
        if direct:
            X = np.stack([lm3d[i] for i in direct])
            cov = (
                np.zeros((len(direct), 3, 3))
                if sd_mm == 0
                else point_covariance([views[v] for v in names], X, **_pixel_noise([sd_of[v] for v in names]))
            )
            parts.append(self._make(model, direct, X, cov, views, {}))
        # triangulated, grouped by the set of views each landmark is seen in
        groups: dict[tuple, list[str]] = {}
        for lid in ids:
            if lid in lm3d:
                continue
            if len(seen_in[lid]) >= 2:
                groups.setdefault(tuple(seen_in[lid]), []).append(lid)
        for vset, lids in groups.items():
            vs = [views[v] for v in vset]
            uv = np.stack([np.stack([pix[v][i] for i in lids]) for v in vset])
            noise = _pixel_noise([sd_of[v] for v in vset]) if sd_mm > 0 else {}
            tri = triangulate(vs, uv, refine=self.params.refine, **noise)
            cov = tri.covariance if sd_mm > 0 else np.zeros((len(lids), 3, 3))
            pixels = {v: uv[k] for k, v in enumerate(vset)}
            parts.append(self._make(model, lids, tri.points, cov, views, pixels))
        # seen in one view: a ray observation
        single = [i for i in ids if i not in lm3d and len(seen_in[i]) == 1]
        if single and sd_mm == 0:
            raise InputError(
                f"landmarks: {single} are seen in one view only, which fixes them only up to their ray; "
                "with sd_mm = 0 that has no finite precision: give sd_mm > 0 or the landmark in a second view"
            )
        for lid in single:
            vname = seen_in[lid][0]
            view = views[vname]
            vid = model.landmark_ids[lid]
            X = model.mean[vid][None]
            uv = pix[vname][lid][None]
            target = closest_on_rays(view, uv, X)
            prec = ray_precision(view, target, pixel_covariance(np.array([[1.0, 0.0]]), sd_of[vname], sd_of[vname]))
            parts.append(
                Observations.from_precision(
                    [vid],
                    target,
                    prec,
                    kinds=("landmark",),
                    labels=(lid,),
                    pixels={vname: uv},
                )
            )
        unseen = [i for i in ids if i not in lm3d and not seen_in[i]]
        obs = Observations.concatenate(parts, provenance={})
        prov = {
            "plugin": self.name,
            "source": source,
            "ids": list(ids),
            "used": list(obs.labels),
            "unseen": unseen,
            "single_view": single,
            "sd_mm": sd_mm,
            "sd_px": sd_of,
            "in_3d": direct,
        }
        return Observations(
            obs.point_ids, obs.targets, obs.axes, obs.variances, obs.kinds, obs.labels, obs.pixels, prov
        )

    def _make(
        self,
        model: LowRankGP,
        lids: Sequence[str],
        X: np.ndarray,
        cov: np.ndarray,
        views: Mapping[str, View],
        pixels: Mapping[str, np.ndarray],
    ) -> Observations:
        vids = [model.landmark_ids[i] for i in lids]
        K = len(lids)
        full = {v: pixels.get(v, np.full((K, 2), np.nan)) for v in views}
        return Observations.from_covariance(vids, X, cov, kinds=("landmark",) * K, labels=tuple(lids), pixels=full)
