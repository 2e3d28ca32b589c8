"""From an edge map to ordered sub-pixel silhouette contours (shared by ``canny`` and ``sobel``).

Every size is given in mm at the object and converted by the view's pixel
size at its isocentre (:meth:`~probscap.core.geometry.view.View.mm_per_pixel`;
without a view, 1 px = 1 mm), so a detector finds the same outline at any
pixel size. The steps:

1. Pyramid: the image is reduced by an integer factor to pixels of about
   ``coarse_mm`` at the object (area average; none when its pixels are
   that size or larger), and steps 2 to 4 run on it.
2. Normalisation to [0, 1], Gaussian smoothing (``sigma_mm``) and the
   gradient (3x3 Sobel, divided by 8 so it is the derivative per pixel).
3. The edge map (the detector's own rule: Canny hysteresis or a Sobel
   magnitude threshold), with automatic thresholds from image statistics
   unless given (:func:`auto_thresholds`).
4. Gaps up to ``close_mm`` bridged, regions enclosed by edges filled, small
   regions (< ``min_area_mm2``) and regions whose intensity does not differ
   from their surroundings by ``min_contrast`` noise standard deviations
   dropped; each region's outer boundary (marching squares). The image
   border counts as an edge where the object lies on it
   (:func:`border_edges`), so a bone cut by the border is filled, not lost
   (its interior holes were all that was left of it); the detector's checks
   then warn that it is cropped.
5. At full resolution, every vertex (resampled to ``spacing_mm``) moved along
   its normal, within ``search_mm``, to the maximum of the gradient magnitude
   (parabolic sub-sample peak), which is computed only around the contours.
   Vertices on the image border stay where they are: no edge of the bone is
   there to move to.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from probscap.core.contours import Contours, normalize_image
from probscap.core.geometry import polyline as _polyline
from probscap.params import Params, option
from probscap.plugins.contours.base import ContourDetector

__all__ = [
    "EdgeParams",
    "EdgeDetector",
    "PixelSizes",
    "pixel_sizes",
    "gradients",
    "auto_thresholds",
    "noise_sd",
    "contours_from_edges",
    "prepare",
    "refine_full_resolution",
    "border_edges",
]


def _positive(v):
    return None if v > 0 else "must be > 0"


def _non_negative(v):
    return None if v >= 0 else "must be >= 0"


def _optional_positive(v):
    return None if v is None or v > 0 else "must be > 0 (or left out for the automatic threshold)"


_AT_OBJECT = "mm at the object (converted by the view's pixel size at its isocentre; px without a view)"


@dataclass(frozen=True)
class EdgeParams(Params):
    """Parameters shared by the edge-based detectors: sizes in mm at the object, so they hold at any pixel size."""

    sigma_mm: float = option(
        1.0,
        help=f"Gaussian smoothing before the gradient, {_AT_OBJECT}: the blur the edge sees "
        "is a property of the bone's outline, not of the detector",
        check=_non_negative,
    )
    low_threshold_per_mm: float | None = option(
        None,
        help="lower edge threshold: gradient magnitude of the [0, 1]-normalised image per mm at the object "
        "(automatic when absent)",
        check=_optional_positive,
    )
    high_threshold_per_mm: float | None = option(
        None, help="upper edge threshold, same unit (automatic when absent)", check=_optional_positive
    )
    close_mm: float = option(
        1.0,
        help=f"bridge gaps in the edge map up to this before filling, {_AT_OBJECT} (rounded to whole pixels; 0: none)",
        check=_non_negative,
    )
    min_area_mm2: float = option(
        30.0,
        help="drop regions enclosing less, mm² at the object (the smallest bone part worth an outline)",
        check=_non_negative,
    )
    min_contrast: float = option(
        4.0, help="keep a region only if inside and outside differ by this many noise SDs", check=_non_negative
    )
    search_mm: float = option(
        2.0,
        help=f"sub-pixel refinement: search the gradient maximum this far along each normal, {_AT_OBJECT} (0 = off)",
        check=_non_negative,
    )
    spacing_mm: float = option(
        1.0,
        help=f"vertex spacing of the returned polylines, {_AT_OBJECT}: the same number of vertices at any pixel size",
        check=_positive,
    )
    coarse_mm: float = option(
        0.5,
        help="pyramid: find the edges and regions on the image reduced by a whole factor "
        "to pixels of about this size at the object (area average), then refine every vertex at "
        "full resolution; 0: full resolution throughout (slow on large images)",
        check=_non_negative,
    )


def gradients(image: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smoothed image and its derivatives per pixel.

    Parameters
    ----------
    image : ndarray of shape (rows, cols), float64
    sigma : float, px (0 = no smoothing)

    Returns
    -------
    smooth, d_u, d_v : ndarray of shape (rows, cols), float64
        The smoothed image and its derivatives along u (columns) and v (rows).
    """
    import cv2

    img = np.ascontiguousarray(image, dtype=np.float64)
    smooth = cv2.GaussianBlur(img, (0, 0), sigmaX=sigma, borderType=cv2.BORDER_REPLICATE) if sigma > 0 else img
    du = cv2.Sobel(smooth, cv2.CV_64F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE) / 8.0
    dv = cv2.Sobel(smooth, cv2.CV_64F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE) / 8.0
    return smooth, du, dv


def noise_sd(image: np.ndarray) -> float:
    """Robust estimate of white-noise standard deviation, same unit as ``image``.

    The median absolute deviation of horizontal neighbour differences,
    scaled to a normal SD (1.4826) and divided by sqrt(2): edges and slow
    shading occupy few differences and barely move the median.
    """
    d = np.diff(image, axis=1).ravel()
    if d.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0))


def _otsu(values: np.ndarray, bins: int = 256) -> float:
    hist, edges = np.histogram(values, bins=bins, range=(0.0, 1.0))
    hist = hist.astype(np.float64)
    centres = 0.5 * (edges[1:] + edges[:-1])
    w0 = np.cumsum(hist)
    w1 = w0[-1] - w0
    m0 = np.cumsum(hist * centres)
    mt = m0[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mt * w0 / w0[-1] - m0) ** 2 / (w0 * w1)
    between[~np.isfinite(between)] = -1.0
    return float(centres[int(np.argmax(between))])


def auto_thresholds(smooth: np.ndarray, magnitude: np.ndarray, sigma: float, fraction: float) -> tuple[float, float]:
    """Edge thresholds (low, high) from image statistics.

    The Otsu split of the normalised, smoothed image gives the contrast C
    between object and background; a step of height C smoothed by a
    Gaussian of width s = sqrt(sigma² + 0.5²) px has peak gradient
    C / (s sqrt(2 pi)). The upper threshold is ``fraction`` of that peak
    (canny 0.1: hysteresis follows faint edges from strong ones; sobel 0.25:
    without non-maximum suppression a low threshold lets noise into the
    edge band), but never below three times the median gradient magnitude
    (the noise and texture floor); the lower one is 40 % of the upper.

    Parameters
    ----------
    smooth : ndarray of shape (rows, cols), float64 in [0, 1]
    magnitude : ndarray of shape (rows, cols), float64, per px
    sigma : float, px
    fraction : float
        Upper threshold as a fraction of the peak gradient of the contrast step.

    Returns
    -------
    (low, high) : tuple of float, gradient magnitude per px
    """
    t = _otsu(smooth)
    below, above = smooth[smooth <= t], smooth[smooth > t]
    contrast = float(above.mean() - below.mean()) if below.size and above.size else 0.0
    s = float(np.hypot(sigma, 0.5))
    peak = contrast / (s * np.sqrt(2.0 * np.pi))
    high = max(fraction * peak, 3.0 * float(np.median(magnitude)), 1e-6)
    return 0.4 * high, high


def _refine(poly: np.ndarray, magnitude: np.ndarray, search: float) -> np.ndarray:
    """Move each vertex along its normal to the sub-sample maximum of ``magnitude`` within ±search px."""
    from scipy import ndimage

    normals = _polyline.outward_normals(poly)
    step = 0.25
    t = np.arange(-search, search + step / 2, step)
    pts = poly[:, None, :] + t[None, :, None] * normals[:, None, :]
    coords = np.stack([pts[..., 1].ravel(), pts[..., 0].ravel()])  # (row, col)
    prof = ndimage.map_coordinates(magnitude, coords, order=1, mode="nearest").reshape(len(poly), len(t))
    j = np.argmax(prof, axis=1)
    inner = (j > 0) & (j < len(t) - 1)
    rows = np.arange(len(poly))
    jm, jp = np.clip(j - 1, 0, len(t) - 1), np.clip(j + 1, 0, len(t) - 1)
    a, b, c = prof[rows, jm], prof[rows, j], prof[rows, jp]
    denom = a - 2 * b + c
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(inner & (denom < 0), 0.5 * (a - c) / denom, 0.0)
    offset = t[j] + np.clip(frac, -0.5, 0.5) * step
    # a maximum at the end of the window is no edge inside it: keep the vertex where it was
    offset = np.where(inner, offset, 0.0)
    return poly + offset[:, None] * normals


def border_edges(image: np.ndarray, edges: np.ndarray, *, reach: int = 2) -> np.ndarray:
    """Pixels along the image border that close an object the border cuts (the border as an edge there).

    The object is the side of the Otsu split of ``image`` that holds the
    smaller share of the border (a background surrounds a bone, also when the
    border cuts it). A run of pixels on that side within ``reach + 1`` px of
    the border becomes edge where an edge of ``edges`` comes within ``reach``
    px of it: it closes a region the border cuts open. Runs no edge reaches
    (shading that meets the border) are left alone.

    Parameters
    ----------
    image : ndarray of shape (rows, cols), float64 in [0, 1]
    edges : ndarray of shape (rows, cols), bool
    reach : int, px

    Returns
    -------
    ndarray of shape (rows, cols), bool
    """
    from scipy import ndimage

    outer = np.zeros(image.shape, dtype=bool)
    outer[0, :] = outer[-1, :] = outer[:, 0] = outer[:, -1] = True
    # edges stop a pixel or two short of the border (smoothing, thinning): a band that wide meets them
    w = int(reach) + 1
    ring = np.ones(image.shape, dtype=bool)
    ring[w:-w, w:-w] = False
    bright = image > _otsu(image)
    out = np.zeros(image.shape, dtype=bool)
    if not bright.any() or bright.all() or not edges.any():
        return out
    side = ring & (bright if np.mean(bright[outer]) <= 0.5 else ~bright)
    runs, n = ndimage.label(side, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return out
    near = ndimage.binary_dilation(edges & ~ring, structure=np.ones((3, 3), dtype=bool), iterations=int(reach))
    touched = np.unique(runs[near & side])
    keep = np.zeros(n + 1, dtype=bool)
    keep[touched[touched > 0]] = True
    return keep[runs]


def _region_contrast_ok(region: np.ndarray, image: np.ndarray, sigma_noise: float, min_contrast: float) -> bool:
    from scipy import ndimage

    ring = ndimage.binary_dilation(region, iterations=3) & ~ndimage.binary_dilation(region, iterations=1)
    core = ndimage.binary_erosion(region, iterations=2)
    if not core.any():
        core = region
    if not ring.any():
        return False
    diff = abs(float(np.median(image[core])) - float(np.median(image[ring])))
    return diff > max(min_contrast * sigma_noise, 1e-3)


@dataclass(frozen=True)
class PixelSizes:
    """The size parameters of :class:`EdgeParams` in the pixels of one image (see :func:`pixel_sizes`)."""

    sigma: float
    close: int
    min_area: float
    search: float
    spacing: float
    low_threshold: float | None
    high_threshold: float | None


def pixel_sizes(params: EdgeParams, mm_per_px: float) -> PixelSizes:
    """``params`` in pixels of ``mm_per_px`` mm at the object (thresholds per px: per mm times mm per px)."""

    def per_px(t):
        return None if t is None else t * mm_per_px

    return PixelSizes(
        params.sigma_mm / mm_per_px,
        int(round(params.close_mm / mm_per_px)),
        params.min_area_mm2 / mm_per_px**2,
        params.search_mm / mm_per_px,
        params.spacing_mm / mm_per_px,
        per_px(params.low_threshold_per_mm),
        per_px(params.high_threshold_per_mm),
    )


def contours_from_edges(
    image: np.ndarray,
    edges: np.ndarray,
    magnitude: np.ndarray,
    px: PixelSizes,
    *,
    method: str,
    min_contrast: float,
    refine: bool = True,
) -> Contours:
    """Steps 4 and 5 of the module docstring on one image: filled edge regions to (refined) contours.

    Parameters
    ----------
    image : ndarray of shape (rows, cols), float64 in [0, 1]
        The normalised image (for the contrast test).
    edges : ndarray of shape (rows, cols), bool
        The edge map.
    magnitude : ndarray of shape (rows, cols), float64
        Gradient magnitude (for the sub-pixel refinement).
    px : PixelSizes
        The parameters in this image's pixels.
    method : str
        Name of the detector.
    min_contrast : float
        Noise SDs by which a region's inside must differ from its outside.
    refine : bool
        Refine the vertices here (False: the caller refines them at full resolution).
    """
    from scipy import ndimage

    shape = image.shape
    edges = edges | border_edges(image, edges, reach=max(int(px.close), 1))
    grown = ndimage.binary_dilation(edges, iterations=px.close) if px.close else edges
    filled = ndimage.binary_fill_holes(grown)
    if px.close:
        filled = ndimage.binary_erosion(filled, iterations=px.close, border_value=1)
    labels, n = ndimage.label(filled, structure=np.ones((3, 3), dtype=bool))
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    sigma_noise = noise_sd(image)
    polys = []
    margin = 5
    for k, box in enumerate(ndimage.find_objects(labels), start=1):
        if box is None or sizes[k] < px.min_area:
            continue
        # work in the region's bounding box (plus a margin): same result, far less work for small regions
        r0, c0 = max(box[0].start - margin, 0), max(box[1].start - margin, 0)
        crop = (slice(r0, min(box[0].stop + margin, shape[0])), slice(c0, min(box[1].stop + margin, shape[1])))
        region = labels[crop] == k
        if not _region_contrast_ok(region, image[crop], sigma_noise, min_contrast):
            continue
        found = Contours.from_mask(region, sigma=0.8)
        for p in found.polylines:
            p = p + (c0, r0)
            if refine and px.search > 0:
                p = _polyline.resample_closed(p, px.spacing)
                p = np.where(_on_border(p, shape)[:, None], p, _refine(p, magnitude, px.search))
            polys.append(p)
    if not polys:
        return Contours.empty(shape, method=method)
    return Contours.from_polylines(polys, shape, spacing=px.spacing, min_area=px.min_area, method=method)


def prepare(image: np.ndarray, px: PixelSizes, *, fraction: float):
    """Normalised image, smoothed image, its derivatives, gradient magnitude and (low, high) thresholds."""
    norm = normalize_image(image, low=0.0, high=100.0)
    smooth, du, dv = gradients(norm, px.sigma)
    magnitude = np.hypot(du, dv)
    low, high = auto_thresholds(smooth, magnitude, px.sigma, fraction)
    if px.high_threshold is not None:
        high = px.high_threshold
    if px.low_threshold is not None:
        low = px.low_threshold
    low = min(low, high)
    return norm, smooth, du, dv, magnitude, low, high


def _on_border(p: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Which vertices (K,) of polyline ``p`` (K, 2) (u, v) px lie within a pixel of the border of an image of
    ``shape``.
    """
    return (p[:, 0] < 1.0) | (p[:, 1] < 1.0) | (p[:, 0] > shape[1] - 2.0) | (p[:, 1] > shape[0] - 2.0)


def refine_full_resolution(
    coarse: Contours, image: np.ndarray, factor: int, px: PixelSizes, *, method: str
) -> Contours:
    """The contours found on the image binned by ``factor`` (:func:`~probscap.core.geometry.pyramid.bin_image`),
    refined on ``image``.

    Each coarse polyline is mapped to full-resolution pixels, resampled to
    ``px.spacing`` and every vertex moved to the gradient maximum along its
    normal within ``px.search`` (:func:`_refine`), the gradient (smoothed by
    ``px.sigma``) computed only in the polyline's bounding box grown by the
    search and the smoothing's support. ``px`` is in full-resolution pixels.
    """
    polys = []
    rows, cols = image.shape
    pad = int(np.ceil(px.search + 4.0 * px.sigma + 2.0 * factor + 3.0))
    for p in coarse.polylines:
        p = factor * p + 0.5 * (factor - 1)
        if px.search > 0:
            p = _polyline.resample_closed(p, px.spacing)
            c0, r0 = (max(int(np.floor(p[:, k].min())) - pad, 0) for k in (0, 1))
            c1, r1 = min(int(np.ceil(p[:, 0].max())) + pad + 1, cols), min(int(np.ceil(p[:, 1].max())) + pad + 1, rows)
            _, du, dv = gradients(image[r0:r1, c0:c1], px.sigma)  # the scale of the image does not move a maximum
            moved = _refine(p - (c0, r0), np.hypot(du, dv), px.search) + (c0, r0)
            p = np.where(_on_border(p, image.shape)[:, None], p, moved)
        polys.append(p)
    if not polys:
        return Contours.empty(image.shape, method=method)
    return Contours.from_polylines(polys, image.shape, spacing=px.spacing, min_area=px.min_area, method=method)


class EdgeDetector(ContourDetector):
    """Base of the OpenCV edge detectors: subclasses make the edge map in :meth:`_edges`."""

    requires = ("cv2", "skimage")
    install = "opencv-contrib-python-headless scikit-image"
    Params = EdgeParams
    #: Upper automatic threshold as a fraction of the contrast step's peak gradient (see :func:`auto_thresholds`).
    auto_fraction: float = 0.1

    def _edges(self, du: np.ndarray, dv: np.ndarray, magnitude: np.ndarray, low: float, high: float) -> np.ndarray:
        raise NotImplementedError

    def _detect(self, image: np.ndarray, view) -> Contours:
        from probscap.core.geometry.pyramid import bin_image, binning_factor
        from probscap.plugins.contours.base import object_pixel_mm

        p = self.params
        mm = object_pixel_mm(view)
        f = binning_factor(mm, p.coarse_mm)
        level = bin_image(image, f)
        px = pixel_sizes(p, mm * f)
        norm, _, du, dv, magnitude, low, high = prepare(level, px, fraction=self.auto_fraction)
        found = contours_from_edges(
            norm,
            self._edges(du, dv, magnitude, low, high),
            magnitude,
            px,
            method=self.name,
            min_contrast=p.min_contrast,
            refine=f == 1,
        )
        if f == 1:
            return found
        return refine_full_resolution(found, image, f, pixel_sizes(p, mm), method=self.name)
