"""What a contour detector hands on: :class:`Contours`, and the image checks every detector runs first.

A :class:`Contours` is the outer silhouette of the bone in one X-ray image:
closed sub-pixel polylines in (u, v) pixels (u = column, v = row, pixel
centres at integer indices) with outward unit normals, the binary mask of
the pixels judged to be bone, and the detector's error model (the SD and
correlation length of its contour about the true silhouette, px), which the
silhouette likelihood uses unless ``[inference]`` gives numbers.

Bad images (wrong shape or dtype, empty, constant, not finite) raise
:class:`~probscap.errors.InputError` from :func:`check_image`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from probscap.core.geometry import polyline as _polyline
from probscap.errors import InputError

__all__ = [
    "Contours",
    "check_image",
    "check_view_shape",
    "normalize_image",
    "MIN_SIDE",
    "DEFAULT_ERROR_SD_PX",
    "DEFAULT_ERROR_CORRELATION_PX",
]

#: Smallest image side a detector accepts, px.
MIN_SIDE = 8
#: The contour error model of contours that do not come from a detector with a measured one:
#: generous for sub-pixel edges of a clean silhouette (canny on binary images measures 0.20 px / 1.6 px).
DEFAULT_ERROR_SD_PX = 0.5
DEFAULT_ERROR_CORRELATION_PX = 3.0


@dataclass(frozen=True, eq=False)
class Contours:
    """Outer silhouette contours of one image.

    Parameters
    ----------
    polylines : tuple of ndarray of shape (M_i, 2), float64, (u, v) px
        Closed polylines (the last vertex joins the first, which is not
        repeated), positively oriented (positive shoelace area in (u, v)),
        sorted by enclosed area, largest first: ``polylines[0]`` is the
        outer silhouette of the bone.
    normals : tuple of ndarray of shape (M_i, 2), float64
        Outward unit normal at every vertex.
    mask : ndarray of shape (rows, cols), bool
        Pixels the detector judged to be bone.
    probability : ndarray of shape (rows, cols), float32, optional
        Per-pixel probability of bone, for detectors that have one.
    method : str
        Name of the detector that made them.
    error_sd_px : float, px
        RMS signed offset of these contours from the true silhouette (the
        detector's measured error; :data:`DEFAULT_ERROR_SD_PX` otherwise).
    error_correlation_px : float, px
        Arc length over which that error stays correlated.
    checks : dict, optional
        What the detector found when it checked the mask
        (:func:`probscap.core.contour_checks.check_silhouette`: pieces,
        border contact, area and shape against the expected projection, and
        the ``problems``); None when not checked.
    """

    polylines: tuple = ()
    normals: tuple = ()
    mask: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    probability: np.ndarray | None = None
    method: str = ""
    error_sd_px: float = DEFAULT_ERROR_SD_PX
    error_correlation_px: float = DEFAULT_ERROR_CORRELATION_PX
    checks: dict | None = None

    def __post_init__(self):
        if not (np.isfinite(self.error_sd_px) and self.error_sd_px > 0):
            raise InputError(f"Contours.error_sd_px must be a finite number > 0 (px), got {self.error_sd_px!r}")
        if not (np.isfinite(self.error_correlation_px) and self.error_correlation_px >= 0):
            raise InputError(
                f"Contours.error_correlation_px must be a finite number >= 0 (px), got {self.error_correlation_px!r}"
            )
        object.__setattr__(self, "error_sd_px", float(self.error_sd_px))
        object.__setattr__(self, "error_correlation_px", float(self.error_correlation_px))
        polys = tuple(np.array(p, dtype=np.float64).reshape(-1, 2) for p in self.polylines)
        normals = tuple(np.array(n, dtype=np.float64).reshape(-1, 2) for n in self.normals)
        if len(polys) != len(normals) or any(len(p) != len(n) for p, n in zip(polys, normals)):
            raise InputError("Contours needs one (M_i, 2) array of normals per polyline, with one normal per vertex")
        mask = np.asarray(self.mask)
        if mask.ndim != 2 or mask.dtype != bool:
            raise InputError(
                f"Contours.mask must be a 2-dimensional bool array, got {mask.dtype} of shape {mask.shape}"
            )
        for a in (*polys, *normals, mask):
            a.setflags(write=False)
        object.__setattr__(self, "polylines", polys)
        object.__setattr__(self, "normals", normals)
        object.__setattr__(self, "mask", mask)
        if self.probability is not None:
            prob = np.asarray(self.probability, dtype=np.float32)
            if prob.shape != mask.shape:
                raise InputError(f"Contours.probability has shape {prob.shape}, the mask {mask.shape}; they must match")
            object.__setattr__(self, "probability", prob)

    # ------------------------------------------------------------------ construction
    @classmethod
    def empty(cls, image_shape: tuple[int, int], *, method: str = "") -> Contours:
        """No contour and an all-False mask of ``image_shape`` (rows, cols)."""
        return cls((), (), np.zeros(tuple(int(s) for s in image_shape), dtype=bool), None, method)

    def with_error_model(self, sd_px: float, correlation_px: float) -> Contours:
        """The same contours carrying another error model (SD and correlation length, px)."""
        import dataclasses

        return dataclasses.replace(self, error_sd_px=sd_px, error_correlation_px=correlation_px)

    def binned(self, factor: int) -> Contours:
        """The same contours in the pixels of the image binned by ``factor`` (:meth:`View.binned
        <probscap.core.geometry.view.View.binned>`).

        Vertices map to ``(p - (f - 1) / 2) / f``, normals stay, the mask is
        the majority of each block, the probability its mean, and the error
        model (px) is divided by ``f``.
        """
        from probscap.core.geometry.pyramid import bin_image

        f = int(factor)
        if f == 1:
            return self
        polys = tuple((p - 0.5 * (f - 1)) / f for p in self.polylines)
        mask = bin_image(self.mask, f) >= 0.5
        prob = None if self.probability is None else bin_image(self.probability, f).astype(np.float32)
        return Contours(
            polys, self.normals, mask, prob, self.method, self.error_sd_px / f, self.error_correlation_px / f
        )

    @classmethod
    def from_polylines(
        cls,
        polylines,
        image_shape: tuple[int, int],
        *,
        mask: np.ndarray | None = None,
        probability: np.ndarray | None = None,
        spacing: float | None = None,
        min_area: float = 0.0,
        method: str = "",
    ) -> Contours:
        """Contours from closed polylines of any orientation.

        Parameters
        ----------
        polylines : sequence of ndarray of shape (M_i, 2), (u, v) px
            Closed outer boundaries (a repeated closing vertex is dropped).
        image_shape : (rows, cols)
        mask : ndarray of shape (rows, cols), bool, optional
            The detector's mask; by default the pixel centres inside the polylines.
        probability : ndarray of shape (rows, cols), optional
        spacing : float, optional
            Resample every polyline to vertices about ``spacing`` px apart.
        min_area : float
            Drop polylines enclosing less than this many px².
        method : str
        """
        polys = []
        for p in polylines:
            p = _polyline.clean_closed(np.asarray(p, dtype=np.float64).reshape(-1, 2))
            if len(p) < 3:
                continue
            p = _polyline.orient_positive(p)
            area = _polyline.signed_area(p)
            if area <= 0 or area < min_area:
                continue
            if spacing is not None:
                p = _polyline.resample_closed(p, spacing)
            polys.append((area, p))
        polys.sort(key=lambda ap: -ap[0])
        polys = [p for _, p in polys]
        normals = [_polyline.outward_normals(p) for p in polys]
        shape = tuple(int(s) for s in image_shape)
        if mask is None:
            mask = _polyline.fill_polygons(polys, shape)
        return cls(tuple(polys), tuple(normals), np.asarray(mask, dtype=bool), probability, method)

    @classmethod
    def from_mask(
        cls,
        mask,
        *,
        level: float = 0.5,
        sigma: float | None = None,
        min_area: float = 0.0,
        spacing: float | None = None,
        keep_probability: bool = False,
        binary: bool | None = None,
        method: str = "",
    ) -> Contours:
        """Sub-pixel outer contours of a binary mask or a probability map (marching squares).

        A binary mask is first smoothed with a Gaussian of ``sigma`` px, which
        places the 0.5 iso-line half-way between inside and outside pixel
        centres and removes the staircase; a probability map (any float
        input that is not just 0 and 1) is contoured as it is unless ``sigma``
        is given. Only outer boundaries are returned (holes are in the mask,
        not among the polylines). Regions touching the image border are
        closed along it.

        Parameters
        ----------
        mask : ndarray of shape (rows, cols), bool, integer or float
            Non-zero (binary) or probability in [0, 1].
        level : float
            Iso-value of the boundary (0.5).
        sigma : float, optional
            Gaussian smoothing in px before contouring; default 0.8 for a binary
            mask, 0 for a probability map.
        min_area : float
            Drop outer contours enclosing less than this many px².
        spacing : float, optional
            Resample the polylines to about this vertex spacing, px.
        keep_probability : bool
            Keep a float input as ``Contours.probability``.
        binary : bool, optional
            Treat the input as a binary mask (True) or a probability map
            (False); by default binary when it holds only zero and one other value.
        method : str

        Returns
        -------
        Contours
        """
        from scipy import ndimage
        from skimage import measure

        arr = np.asarray(mask)
        if arr.ndim != 2 or min(arr.shape) < 1:
            raise InputError(f"parameter `mask` must be a non-empty 2-dimensional array, got shape {arr.shape}")
        if arr.dtype.kind not in "biuf":
            raise InputError(f"parameter `mask` must be bool, integer or float, got {arr.dtype}")
        values = arr.astype(np.float64)
        if not np.all(np.isfinite(values)):
            raise InputError("parameter `mask` must be finite")
        if binary is None:
            binary = arr.dtype == bool or bool(np.all((values == 0) | (values == values.max())))
        if binary:
            peak = values.max()
            field_ = values / peak if peak > 0 else values
            sigma = 0.8 if sigma is None else sigma
            region = field_ > 0.5
        else:
            field_ = values
            sigma = 0.0 if sigma is None else sigma
            region = field_ >= level
        if sigma and sigma > 0:
            field_ = ndimage.gaussian_filter(field_, sigma, mode="nearest")
        if not region.any():
            return cls.empty(arr.shape, method=method)
        padded = np.pad(field_, 1, mode="constant", constant_values=min(0.0, float(field_.min())))
        raw = measure.find_contours(padded, level, fully_connected="high")
        polys = []
        for c in raw:
            if len(c) < 4 or not np.allclose(c[0], c[-1]):
                continue
            uv = c[:, ::-1] - 1.0  # (row, col) of the padded array -> (u, v) of the image
            # with positive_orientation='low' outer boundaries have positive area in (u, v), holes negative
            if _polyline.signed_area(uv) <= 0:
                continue
            polys.append(uv)
        prob = values if (keep_probability and not binary) else None
        return cls.from_polylines(
            polys, arr.shape, mask=region, probability=prob, spacing=spacing, min_area=min_area, method=method
        )

    # ------------------------------------------------------------------ queries
    @property
    def image_shape(self) -> tuple[int, int]:
        """(rows, cols) of the image the contours were found in."""
        return tuple(self.mask.shape)

    @property
    def is_empty(self) -> bool:
        """True when no contour was found."""
        return len(self.polylines) == 0

    @property
    def outer(self) -> np.ndarray:
        """The outer silhouette, ndarray of shape (M, 2), (u, v) px ((0, 2) when empty)."""
        return self.polylines[0] if self.polylines else np.zeros((0, 2))

    @property
    def points(self) -> np.ndarray:
        """All vertices of all polylines, ndarray of shape (sum M_i, 2), (u, v) px."""
        return np.vstack(self.polylines) if self.polylines else np.zeros((0, 2))

    @property
    def areas(self) -> np.ndarray:
        """Enclosed area of each polyline, ndarray of shape (n,), px²."""
        return np.array([_polyline.signed_area(p) for p in self.polylines])

    def __len__(self) -> int:
        return len(self.polylines)

    def distance_to(self, points) -> np.ndarray:
        """Distance from each point to the nearest contour segment.

        Parameters
        ----------
        points : ndarray of shape (K, 2), (u, v) px

        Returns
        -------
        ndarray of shape (K,), float64, px (inf for empty contours)
        """
        from probscap._util.validation import as_array

        pts = as_array(points, "points", shape=(None, 2))
        return _polyline.distances_to_polylines(pts, self.polylines)

    def closest_points(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Nearest contour point (K, 2) and distance (K,) px for each of ``points`` (K, 2) (u, v) px."""
        from probscap._util.validation import as_array

        pts = as_array(points, "points", shape=(None, 2))
        return _polyline.closest_points_on_polylines(pts, self.polylines)

    def __repr__(self) -> str:
        sizes = ", ".join(str(len(p)) for p in self.polylines)
        return f"Contours(method={self.method!r}, image_shape={self.image_shape}, polylines=[{sizes}] vertices)"


def check_image(image, *, name: str = "image", view=None, min_side: int = MIN_SIDE) -> np.ndarray:
    """Validate a grayscale X-ray image and return it as float64, or raise :class:`InputError`.

    Parameters
    ----------
    image : array_like of shape (rows, cols), bool, integer or floating
        One grayscale image (any intensity scale).
    name : str
        The parameter's name in messages.
    view : View, optional
        When given, the image must have ``view.image_shape``.
    min_side : int
        Smallest accepted number of rows and columns.

    Returns
    -------
    ndarray of shape (rows, cols), float64
    """
    if image is None:
        raise InputError(f"parameter `{name}` is None; pass a 2-dimensional grayscale image array")
    arr = np.asarray(image)
    if arr.dtype.kind not in "biuf":
        raise InputError(
            f"parameter `{name}` must be a grayscale image of bool, integer or floating dtype, got dtype {arr.dtype}; "
            "convert it with numpy.asarray(image, dtype=float)"
        )
    if arr.ndim != 2:
        hint = (
            " (a colour or multi-channel image: convert it to grayscale first, e.g. image.mean(axis=-1))"
            if arr.ndim == 3
            else ""
        )
        raise InputError(f"parameter `{name}` must be 2-dimensional (rows, cols), got shape {arr.shape}{hint}")
    if min(arr.shape) < min_side:
        raise InputError(f"parameter `{name}` must be at least {min_side}x{min_side} pixels, got shape {arr.shape}")
    check_view_shape(arr, view, name=name)
    out = arr.astype(np.float64)
    if not np.all(np.isfinite(out)):
        bad = int(np.count_nonzero(~np.isfinite(out)))
        raise InputError(f"parameter `{name}` must be finite, got {bad} NaN or infinite pixels")
    lo, hi = float(out.min()), float(out.max())
    if hi - lo <= 1e-12 * max(1.0, abs(hi), abs(lo)):
        raise InputError(
            f"parameter `{name}` is constant (every pixel is {lo:g}): there is nothing to detect; check "
            f"how it was rendered or loaded"
        )
    return out


def check_view_shape(image: np.ndarray, view, *, name: str = "image") -> None:
    """Raise :class:`InputError` unless ``image`` (rows, cols) has ``view.image_shape`` (no check when ``view`` is
    None)."""
    if view is not None and tuple(image.shape) != tuple(view.image_shape):
        raise InputError(
            f"parameter `{name}` has shape {tuple(image.shape)} but view {view.name!r} has image_shape "
            f"{tuple(view.image_shape)}; "
            "pass the image rendered for that view"
        )


def normalize_image(image: np.ndarray, *, low: float = 0.5, high: float = 99.5) -> np.ndarray:
    """Map an image to [0, 1] by its robust range (percentiles ``low`` and ``high``), clipped.

    Parameters
    ----------
    image : ndarray of shape (rows, cols), float64

    Returns
    -------
    ndarray of shape (rows, cols), float64 in [0, 1]
    """
    lo, hi = np.percentile(image, [low, high])
    if hi <= lo:
        lo, hi = float(image.min()), float(image.max())
    if hi <= lo:
        return np.zeros_like(image, dtype=np.float64)
    return np.clip((image - lo) / (hi - lo), 0.0, 1.0)
