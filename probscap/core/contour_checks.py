"""Checks of a detected silhouette: one piece, inside the image, of the area and shape the model projects to.

A detector that traces the wrong thing (the clavicle and the humeral head
instead of the blade), finds the bone in pieces, or sees it cut by the
image border returns contours all the same; these checks say so at
detection time, with the numbers, so that a user is not left to find out
from a reconstruction tens of millimetres off.

- **fragmented**: the mask has more than one piece of at least
  ``min_piece_fraction`` of its area (a scapula's projection is one piece in
  every view: blade, spine, acromion and coracoid overlap or touch);
- **cropped**: the mask reaches the outermost row or column of the image,
  so part of the bone may lie outside it and the outline there is the
  image border, not the bone's;
- **area**: the mask's area differs from the expected projected area (the
  model's mean shape in that view, :class:`ExpectedSilhouette`) by more than
  the ratio ``area_ratio`` allows;
- **shape**: the outer outline's shape differs from the expected outline
  by more than ``max_shape_distance``, measured by the log-scaled Hu moment
  invariants (M.-K. Hu, "Visual pattern recognition by moment invariants",
  IRE Trans. Inf. Theory 8(2), 1962): invariant to translation, rotation
  and scale, so the unknown pose and magnification do not count,
  ``d = sum_i |m_i(A) - m_i(B)|`` with ``m_i = -log10 max(|h_i|, f_i)`` over
  the first four invariants (the higher ones are dominated by pixel noise;
  the floors ``f_i`` keep invariants that vanish by symmetry from counting
  pixel noise).

The defaults were set from in-model samples of the default scapula model
against its mean shape (docs/contours.md, "Checks"), each sample also turned
by up to 15 degrees and scaled by up to 10 % in the image: at 1 SD the area
ratio lay in 0.66-1.31 and the shape distance below 0.56 (AP and LAT); at
3 SD (extreme shapes) in 0.40-2.06 and below 1.7 (AP) and 3.0 (LAT). Other
bones' silhouettes lie at 1.9-6.7 from the scapula's (the spine and the
clavicle in LAT are the nearest), a disc at 3.9-7.3.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from probscap.errors import InputError
from probscap.params import Params, option

__all__ = ["CheckParams", "ExpectedSilhouette", "SilhouetteCheck", "check_silhouette", "shape_distance"]


@dataclass(frozen=True)
class CheckParams(Params):
    """Thresholds of :func:`check_silhouette`."""

    min_piece_fraction: float = option(
        0.02,
        help="a second piece of the mask counts (fragmented) from this fraction of the mask's area",
        check=lambda v: None if 0 < v < 1 else "must lie in (0, 1)",
    )
    area_ratio: float = option(
        2.0,
        help="accepted ratio of detected to expected area, either way (needs an expected silhouette)",
        check=lambda v: None if v > 1 else "must be > 1",
    )
    max_shape_distance: float = option(
        1.5,
        help="largest Hu-moment distance of the outline from the expected one (needs an expected silhouette)",
        check=lambda v: None if v > 0 else "must be > 0",
    )


#: Floors of |h_1| ... |h_4|: a symmetric shape has h_3 = h_4 = 0 (h_2 = 0 for a disc), whose logarithm would
#: make pixel noise count; below these the invariants are treated as zero (a scapula's lie at 0.2, 6e-3-6e-2,
#: 1.5e-3-4e-2 and 2e-5-9e-3).
_HU_FLOOR = np.array([1e-3, 1e-4, 1e-4, 1e-5])


def _hu_signature(mask: np.ndarray) -> np.ndarray:
    import cv2

    m = cv2.moments(np.ascontiguousarray(mask, dtype=np.uint8), binaryImage=True)
    h = cv2.HuMoments(m).ravel()[:4]
    return -np.log10(np.maximum(np.abs(h), _HU_FLOOR))


def shape_distance(mask_a: np.ndarray, mask_b: np.ndarray) -> float:
    """Hu-moment distance (dimensionless, 0 for similar shapes) of two masks (rows, cols) bool; see the module text."""
    a, b = np.asarray(mask_a, dtype=bool), np.asarray(mask_b, dtype=bool)
    if not a.any() or not b.any():
        return float("inf")
    return float(np.sum(np.abs(_hu_signature(a) - _hu_signature(b))))


@dataclass(frozen=True, eq=False)
class ExpectedSilhouette:
    """What the bone is expected to look like in one view.

    Parameters
    ----------
    mask : ndarray of shape (rows, cols), bool
        The expected projection (e.g. the model's mean shape in the view);
        only its area and shape are used, not its position.
    """

    mask: np.ndarray

    def __post_init__(self):
        m = np.asarray(self.mask)
        if m.ndim != 2 or m.dtype != bool or not m.any():
            raise InputError(
                f"ExpectedSilhouette.mask must be a non-empty 2-dimensional bool array, got {m.dtype} of "
                f"shape {m.shape}"
            )
        object.__setattr__(self, "mask", m)

    @property
    def area_px(self) -> float:
        """Expected area, px²."""
        return float(np.count_nonzero(self.mask))

    @classmethod
    def from_mesh(cls, mesh, view) -> ExpectedSilhouette:
        """The projection of a closed ``mesh`` (mm) in ``view`` (e.g. the model's mean shape in its anatomical pose)."""
        from probscap.core.geometry.silhouette import silhouette_contours

        return cls(silhouette_contours(mesh, view).mask)


@dataclass(frozen=True)
class SilhouetteCheck:
    """The numbers of :func:`check_silhouette` and the problems they show (empty when none).

    Attributes
    ----------
    area_px : float
        Mask area, px².
    pieces : int
        Pieces of at least ``min_piece_fraction`` of the area (8-connected).
    largest_fraction : float
        Share of the mask's area in its largest piece.
    border_px : int
        Mask pixels in the image's outermost rows and columns.
    expected_area_px, area_ratio, shape_distance : float or None
        Against the expected silhouette, when one was given.
    problems : tuple of str
        One sentence per failed check, with its numbers.
    """

    area_px: float
    pieces: int
    largest_fraction: float
    border_px: int
    expected_area_px: float | None = None
    area_ratio: float | None = None
    shape_distance: float | None = None
    problems: tuple = field(default_factory=tuple)

    @property
    def cropped(self) -> bool:
        return self.border_px > 0

    def to_dict(self) -> dict:
        return {
            "area_px": self.area_px,
            "pieces": self.pieces,
            "largest_fraction": self.largest_fraction,
            "border_px": self.border_px,
            "expected_area_px": self.expected_area_px,
            "area_ratio": self.area_ratio,
            "shape_distance": self.shape_distance,
            "problems": list(self.problems),
        }


def check_silhouette(
    mask, *, expected: ExpectedSilhouette | None = None, params: CheckParams | None = None
) -> SilhouetteCheck:
    """Check a detected mask (see the module text).

    Parameters
    ----------
    mask : ndarray of shape (rows, cols), bool
        The pixels a detector judged to be bone (``Contours.mask``); not empty.
    expected : ExpectedSilhouette, optional
        Enables the area and shape checks.
    params : CheckParams, optional

    Returns
    -------
    SilhouetteCheck
    """
    from scipy import ndimage

    p = params or CheckParams()
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2 or not m.any():
        raise InputError(f"parameter `mask` must be a non-empty 2-dimensional bool array, got shape {m.shape}")
    area = float(np.count_nonzero(m))
    labels, n = ndimage.label(m, structure=np.ones((3, 3), dtype=bool))
    sizes = np.bincount(labels.ravel(), minlength=n + 1)[1:].astype(np.float64)
    big = sizes[sizes >= p.min_piece_fraction * area]
    largest = float(sizes.max() / area)
    border = int(
        np.count_nonzero(m[0]) + np.count_nonzero(m[-1]) + np.count_nonzero(m[1:-1, 0]) + np.count_nonzero(m[1:-1, -1])
    )
    problems = []
    if len(big) > 1:
        problems.append(
            f"the mask is fragmented: {len(big)} pieces of at least {100 * p.min_piece_fraction:g} % of its "
            f"{area:.0f} px², "
            f"the largest holding {100 * largest:.0f} %"
        )
    if border:
        problems.append(
            f"the mask touches the image border along {border} px: the bone is cropped (part of it may lie outside "
            f"the image, "
            "and the outline there is the border's); widen the image or move the bone into it"
        )
    exp_area = ratio = dist = None
    if expected is not None:
        exp_area = expected.area_px
        ratio = area / exp_area
        if not (1.0 / p.area_ratio <= ratio <= p.area_ratio):
            problems.append(
                f"the mask's area {area:.0f} px² is {ratio:.2f} times the expected {exp_area:.0f} px² "
                f"(accepted: {1 / p.area_ratio:.2f}-{p.area_ratio:.2f})"
            )
        keep = labels == (1 + int(np.argmax(sizes)))
        dist = shape_distance(ndimage.binary_fill_holes(keep), ndimage.binary_fill_holes(expected.mask))
        if dist > p.max_shape_distance:
            problems.append(
                f"the outline's shape differs from the expected projection (Hu-moment distance {dist:.2f}, accepted "
                f"up to {p.max_shape_distance:g})"
            )
    return SilhouetteCheck(area, int(max(len(big), 1)), largest, border, exp_area, ratio, dist, tuple(problems))
