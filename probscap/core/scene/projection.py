"""Exact sub-pixel projections of 3D points, the calibration frame, and fiducial landmarks in images.

The 2D landmarks of a data set are the exact projections of the 3D
landmarks through each view's matrix (:func:`project_points`), not
positions read off an image. The dissertation instead rendered each
landmark as a virtual fiducial marker of a unique value and found it in the
image again (its ``detectLandmarks``); :func:`fiducial_line_integrals` and
:func:`detect_fiducials` do the same, and the tests check the two against
each other.

Fiducials are spheres of radius ``r`` whose attenuation doubles from one
landmark to the next (``mu_k = base * 2**k``), so a marker's peak line
integral ``2 r mu_k`` names it even where markers of different landmarks
lie side by side; a grey-scale opening removes the anatomy under them
before they are found.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from probscap._util.validation import as_array, check_positive
from probscap.core.geometry.view import View
from probscap.errors import InputError

__all__ = [
    "project_points",
    "project_landmarks",
    "box_corners",
    "detector_footprint",
    "check_view_sees",
    "MIN_FIELD_MM",
    "shape_to_fit",
    "cropped_edges",
    "check_not_cropped",
    "fiducial_values",
    "sphere_line_integrals",
    "fiducial_line_integrals",
    "detect_fiducials",
    "FIDUCIAL_BASE_MU",
]

#: Attenuation of the first fiducial, 1/mm (later ones double); far above bone (~0.06/mm at 60 keV).
FIDUCIAL_BASE_MU = 5.0


def project_points(view: View, points) -> np.ndarray:
    """Exact (u, v) pixel positions (K, 2), float64, of world points (K, 3) mm in ``view``."""
    return view.project(as_array(points, "points", shape=(None, 3)))


def project_landmarks(view: View, landmarks: dict) -> dict:
    """Landmark id -> (u, v) (2,) pixels, from id -> world point (3,) mm."""
    if not landmarks:
        return {}
    ids = list(landmarks)
    uv = project_points(view, np.stack([np.asarray(landmarks[i], dtype=float) for i in ids]))
    return {i: uv[k] for k, i in enumerate(ids)}


def box_corners(box) -> np.ndarray:
    """The 8 corners (8, 3) mm of an axis-aligned box (2, 3); corner ``k`` takes max x if ``k & 1``, max y if ``k &
    2``, max z if ``k & 4``.

    The corners of the common bounding box are the virtual calibration
    frame of the dissertation (section 4.3.6).
    """
    b = as_array(box, "box", shape=(2, 3))
    return np.array(
        [
            [b[1, 0] if k & 1 else b[0, 0], b[1, 1] if k & 2 else b[0, 1], b[1, 2] if k & 4 else b[0, 2]]
            for k in range(8)
        ]
    )


def _projected_bounds(view: View, lo, hi) -> np.ndarray | None:
    """(u_min, u_max, v_min, v_max) of the projected box, or None when it reaches behind a perspective source."""
    corners = box_corners(np.stack([np.asarray(lo, float), np.asarray(hi, float)]))
    h = corners @ view.P[:, :3].T + view.P[:, 3]
    if view.kind == "perspective" and np.any(h[:, 2] <= 0):
        return None
    uv = h[:, :2] / h[:, 2:3]
    return np.array([uv[:, 0].min(), uv[:, 0].max(), uv[:, 1].min(), uv[:, 1].max()])


def detector_footprint(view: View, lo, hi, *, margin: int = 1) -> tuple[slice, slice]:
    """Rows and columns of ``view`` whose rays can meet the box ``[lo, hi]`` (mm); the whole detector if unsure."""
    rows, cols = view.image_shape
    b = _projected_bounds(view, lo, hi)
    if b is None:
        return slice(0, rows), slice(0, cols)
    u0 = int(np.clip(np.floor(b[0]) - margin, 0, cols))
    u1 = int(np.clip(np.ceil(b[1]) + margin + 1, 0, cols))
    v0 = int(np.clip(np.floor(b[2]) - margin, 0, rows))
    v1 = int(np.clip(np.ceil(b[3]) + margin + 1, 0, rows))
    return slice(v0, max(v0, v1)), slice(u0, max(u0, u1))


def check_view_sees(view: View, lo, hi, *, what: str) -> None:
    """Raise :class:`InputError` when the box ``[lo, hi]`` (mm) projects entirely off the detector of ``view``."""
    rows, cols = view.image_shape
    b = _projected_bounds(view, lo, hi)
    if b is None:
        return
    if b[1] < -0.5 or b[0] > cols - 0.5 or b[3] < -0.5 or b[2] > rows - 0.5:
        raise InputError(
            f"view {view.name!r} misses {what}: it projects to u {b[0]:.1f}..{b[1]:.1f}, v {b[2]:.1f}..{b[3]:.1f} px, "
            f"but the detector spans u -0.5..{cols - 0.5}, v -0.5..{rows - 0.5}; move the view's isocenter onto the "
            f"object "
            "or enlarge its image_shape or pixel_spacing"
        )


#: Smallest field of a view sized to its scene: the dissertation's 207 mm square (207 x 207 px at 1 mm).
MIN_FIELD_MM = 207.0


def shape_to_fit(view: View, box, *, min_field_mm: float = MIN_FIELD_MM, margin_px: int = 2) -> tuple[int, int]:
    """A detector (rows, cols) for ``view`` that holds the projection of ``box`` (2, 3) mm centred on its isocentre.

    The view's own ``image_shape`` is ignored (only its projection and
    pixel size count): each side is the box's projected extent on either
    side of the detector centre, doubled, plus ``margin_px``, and at least
    ``min_field_mm`` at the isocentre (:meth:`View.mm_per_pixel`), so the
    scapula's scene keeps the dissertation's 207 x 207 px at 1 mm and a
    larger bone gets a larger detector.
    """
    b = as_array(box, "box", shape=(2, 3))
    rows, cols = view.image_shape
    h = box_corners(b) @ view.P[:, :3].T + view.P[:, 3]
    if view.kind == "perspective" and np.any(h[:, 2] <= 0):
        raise InputError(
            f"the scene box reaches behind the source of view {view.name!r}; move the source farther away "
            "(source_to_isocenter) or give the view's image_shape"
        )
    uv = h[:, :2] / h[:, 2:3] - np.array([(cols - 1) / 2.0, (rows - 1) / 2.0])
    half = np.abs(uv).max(axis=0)  # (u, v) px from the detector centre
    least = int(np.ceil(min_field_mm / view.mm_per_pixel() - 1e-9))
    need_cols, need_rows = (int(np.ceil(2.0 * x - 1e-9)) + int(margin_px) for x in half)
    return max(least, need_rows), max(least, need_cols)


_EDGES = ("top (row 0)", "bottom (last row)", "left (column 0)", "right (last column)")


def cropped_edges(mask: np.ndarray) -> list[str]:
    """The image edges (top, bottom, left, right) that a silhouette mask (rows, cols) bool touches."""
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2 or m.size == 0:
        return []
    touch = (m[0].any(), m[-1].any(), m[:, 0].any(), m[:, -1].any())
    return [e for e, t in zip(_EDGES, touch) if t]


def check_not_cropped(masks: Mapping, *, what: str) -> None:
    """Raise :class:`InputError` when a view's silhouette mask of the bone touches the image border (the detector crops
    it).

    Parameters
    ----------
    masks : dict of str to ndarray of shape (rows, cols), bool
        View name -> the bone's rendered silhouette.
    what : str
        The bone, as the message names it (e.g. ``"the bone of model 'femur.h5'"``).
    """
    for name, mask in masks.items():
        edges = cropped_edges(mask)
        if edges:
            raise InputError(
                f"{what} is cropped by the detector of view {name!r} at its {' and '.join(edges)} "
                f"edge{'s' if len(edges) > 1 else ''}: its silhouette reaches the image border, so its contour would "
                "be cut there; leave that view's image_shape out of [[scene.views]] (then the view is sized to the "
                "model), or enlarge image_shape or pixel_spacing, or move its isocenter onto the bone"
            )


def fiducial_values(n: int, *, base_mu: float = FIDUCIAL_BASE_MU) -> np.ndarray:
    """Attenuation (n,) 1/mm of the fiducials of ``n`` landmarks: ``base * 2**k``."""
    return check_positive(base_mu, "base_mu") * 2.0 ** np.arange(int(n))


def sphere_line_integrals(view: View, centers, radius: float, values) -> np.ndarray:
    """Exact line integrals (rows, cols) of homogeneous spheres: ``sum_k values_k * 2 sqrt(r^2 - d_k^2)``.

    Parameters
    ----------
    view : View
    centers : ndarray of shape (K, 3), mm
    radius : float, mm
    values : ndarray of shape (K,), 1/mm (or 1 for chord lengths in mm)
    """
    C = as_array(centers, "centers", shape=(None, 3))
    vals = as_array(values, "values", shape=(len(C),))
    r = check_positive(radius, "radius")
    rows, cols = view.image_shape
    out = np.zeros(rows * cols)
    o, d = view.rays()
    for c, mu in zip(C, vals):
        w = c - o
        along = np.einsum("ij,ij->i", w, d)
        d2 = np.einsum("ij,ij->i", w, w) - along**2
        half = np.sqrt(np.clip(r * r - d2, 0.0, None))
        if view.kind == "perspective":
            # only the part in front of the source
            t0 = np.maximum(along - half, 0.0)
            t1 = np.maximum(along + half, 0.0)
            out += mu * (t1 - t0)
        else:
            out += mu * 2.0 * half
    return out.reshape(rows, cols)


def fiducial_line_integrals(
    view: View, landmarks: dict, *, radius_mm: float, base_mu: float = FIDUCIAL_BASE_MU
) -> np.ndarray:
    """The fiducial markers of ``landmarks`` (id -> (3,) mm, in id order) as a line-integral image (rows, cols)."""
    ids = list(landmarks)
    if not ids:
        return np.zeros(view.image_shape)
    C = np.stack([np.asarray(landmarks[i], dtype=float) for i in ids])
    return sphere_line_integrals(view, C, radius_mm, fiducial_values(len(ids), base_mu=base_mu))


def detect_fiducials(
    image, ids, *, radius_mm: float, pixel_spacing: float, base_mu: float = FIDUCIAL_BASE_MU, magnification: float = 1.0
) -> dict:
    """Find fiducial markers in a line-integral image (the dissertation's ``detectLandmarks``).

    Parameters
    ----------
    image : ndarray of shape (rows, cols), float
        Attenuation line integrals with the markers of ``ids`` rendered in.
    ids : sequence of str
        Landmark ids in the order their markers were rendered (marker k has
        attenuation ``base_mu * 2**k``).
    radius_mm : float
        Marker radius, mm.
    pixel_spacing : float
        Detector pixel size, mm.
    magnification : float
        Source-to-detector over source-to-object distance for a
        perspective view (1 for parallel views), to size markers in pixels.

    Returns
    -------
    dict
        id -> (u, v) (2,) sub-pixel position (intensity-weighted centroid
        above the local background) for every marker found unambiguously;
        markers hidden by another one of larger value, or merged with one,
        are left out.
    """
    from scipy import ndimage

    img = as_array(image, "image", ndim=2)
    ids = list(ids)
    r_px = (
        check_positive(radius_mm, "radius_mm") * float(magnification) / check_positive(pixel_spacing, "pixel_spacing")
    )
    size = int(2 * np.ceil(r_px) + 3)
    background = ndimage.grey_opening(img, size=(size, size))
    residual = img - background
    peaks = 2.0 * radius_mm * fiducial_values(len(ids), base_mu=base_mu)
    labels, n = ndimage.label(residual > 0.25 * peaks[0])
    found: dict = {}
    seen: dict = {}
    for lab in range(1, n + 1):
        sel = labels == lab
        top = residual[sel].max()
        k = int(np.round(np.log2(top / peaks[0])))
        if not 0 <= k < len(ids) or abs(np.log2(top / peaks[k])) > 0.45:
            continue
        vv, uu = np.nonzero(sel)
        w = residual[vv, uu]
        # the marker's own footprint: samples above a fraction of its peak, so a neighbour's tail stays out
        keep = w > 0.1 * top
        w, uu, vv = w[keep], uu[keep], vv[keep]
        seen[k] = seen.get(k, 0) + 1
        found[k] = np.array([np.sum(w * uu) / w.sum(), np.sum(w * vv) / w.sum()])
    return {ids[k]: uv for k, uv in found.items() if seen[k] == 1}
