"""One function per scene effect. A scene calls only the functions of the effects it lists.

Images here are float64 ``(rows, cols)`` arrays. Line integrals are
dimensionless (attenuation x length); intensities are relative to the
unattenuated beam (``I / I0``, 1 where nothing is in the way). The scene
works in line integrals and goes to intensities only when an effect acts on
them (``polyenergetic``, ``scatter``, ``blur``, ``noise``); its output image
is always ``-ln(I / I0)``, bright where attenuation is high.

Models and their sources:

- ``anatomy``: :mod:`probscap.core.scene.anatomy` (myo-sim meshes through
  the MuJoCo body chain).
- ``soft_tissue``: an elliptic cylinder of water-equivalent tissue along the
  superior axis around the skeleton of the ``anatomy`` effect (rib cage,
  spine, clavicle and humerus, grown by a margin), its chord lengths
  computed exactly; the bones inside it replace tissue (their chord
  lengths are subtracted).
- ``polyenergetic``: Beer-Lambert per energy bin of a Kramers spectrum with
  aluminium filtration (:func:`probscap.core.scene.materials.kvp_spectrum`),
  ``I / I0 = sum_E w_E exp(-sum_b (mu/rho)_b(E) B_b)`` over the basis
  materials' density line integrals ``B_b`` (g/cm^3 x mm); the mean
  attenuation falls along thick paths (beam hardening).
- ``scatter``: the convolution model of B. Ohnesorge, T. Flohr and K.
  Klingenbeck-Regn ("Efficient object scatter correction algorithm for third
  and fourth generation CT scanners", Eur. Radiol. 9, 563-569, 1999):
  scatter ``S = fraction * G_sigma * (I_p * (-ln I_p))`` added to the
  primary ``I_p`` (each point scatters in proportion to what it attenuates
  and what reaches it).
- ``blur``: a Gaussian detector point-spread function on the intensity.
- ``noise``: Poisson quantum noise at ``photons_per_pixel`` for an
  unattenuated pixel plus Gaussian electronic noise (in photon counts),
  counts floored at half a photon so ``-ln`` stays finite.
- ``binary``: the dissertation's silhouettes, 1 where the attenuation line
  integral exceeds ``threshold``, else 0 (its high-kVp DRRs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from probscap.core.geometry.view import View
from probscap.errors import InputError

__all__ = [
    "EllipticBody",
    "anatomy",
    "soft_tissue_body",
    "soft_tissue_chords",
    "monoenergetic",
    "polyenergetic",
    "scatter",
    "blur",
    "noise",
    "binary",
    "collimation_window",
    "collimate",
    "to_intensity",
    "to_line_integral",
]


# ---------------------------------------------------------------- anatomy
def anatomy(params, *, transform=None) -> list:
    """The ``anatomy`` effect's structures: a list of :class:`~probscap.core.scene.anatomy.AnatomyPart` (closed
    meshes, mm)."""
    from probscap.core.scene.anatomy import anatomy_meshes

    return anatomy_meshes(tuple(params.parts), transform=transform)


# ---------------------------------------------------------------- soft tissue
@dataclass(frozen=True)
class EllipticBody:
    """An elliptic cylinder along z: ``((x - cx)/a)^2 + ((y - cy)/b)^2 <= 1``, ``z0 <= z <= z1`` (mm)."""

    center: tuple[float, float]
    semi_axes: tuple[float, float]
    z_range: tuple[float, float]


def soft_tissue_body(params, *, rib_cage_bounds=None) -> EllipticBody:
    """The body of the ``soft_tissue`` effect from its parameters, around the skeleton where they are not given.

    Parameters
    ----------
    params : SoftTissueParams
    rib_cage_bounds : ndarray of shape (2, 3), mm, optional
        Box of the skeleton (rib cage, spine, clavicle, humerus); needed for
        every shape parameter left unset. The ellipse's semi-axes are half
        the box's extent plus ``margin_mm``, so it holds the box's corners
        only roughly: the arm's lateral edge lies at the ellipse's widest point.
    """
    missing = [k for k in ("semi_axes_mm", "center_mm", "z_range_mm") if getattr(params, k) is None]
    if missing and rib_cage_bounds is None:
        raise InputError(f"the soft_tissue body needs {', '.join(missing)} (or the myo-sim skeleton to fit them to)")
    m = float(params.margin_mm)
    if rib_cage_bounds is not None:
        lo, hi = np.asarray(rib_cage_bounds, dtype=float)
        c = 0.5 * (lo + hi)
        half = 0.5 * (hi - lo)
    center = tuple(params.center_mm) if params.center_mm is not None else (float(c[0]), float(c[1]))
    axes = tuple(params.semi_axes_mm) if params.semi_axes_mm is not None else (float(half[0] + m), float(half[1] + m))
    zr = tuple(params.z_range_mm) if params.z_range_mm is not None else (float(lo[2] - m), float(hi[2] + m))
    return EllipticBody(center, axes, zr)


def soft_tissue_chords(view: View, body: EllipticBody) -> np.ndarray:
    """Exact chord lengths (rows, cols) mm of every pixel ray through ``body``."""
    o, d = view.rays()
    a, b = body.semi_axes
    cx, cy = body.center
    x, y = (o[:, 0] - cx) / a, (o[:, 1] - cy) / b
    dx, dy = d[:, 0] / a, d[:, 1] / b
    A = dx * dx + dy * dy
    B = 2.0 * (x * dx + y * dy)
    C = x * x + y * y - 1.0
    disc = B * B - 4.0 * A * C
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.clip(disc, 0.0, None))
        t0 = np.where(A > 0, (-B - sq) / (2 * A), np.where(C <= 0, -np.inf, np.inf))
        t1 = np.where(A > 0, (-B + sq) / (2 * A), np.where(C <= 0, np.inf, -np.inf))
        t0 = np.where((A > 0) & (disc < 0), np.inf, t0)
        z0, z1 = body.z_range
        tz0 = (z0 - o[:, 2]) / d[:, 2]
        tz1 = (z1 - o[:, 2]) / d[:, 2]
    flat = d[:, 2] == 0
    inside_z = (o[:, 2] >= z0) & (o[:, 2] <= z1)
    lo_z = np.where(flat, np.where(inside_z, -np.inf, np.inf), np.minimum(tz0, tz1))
    hi_z = np.where(flat, np.where(inside_z, np.inf, -np.inf), np.maximum(tz0, tz1))
    start = np.maximum(t0, lo_z)
    end = np.minimum(t1, hi_z)
    if view.kind == "perspective":
        start = np.maximum(start, 0.0)
    return np.clip(end - start, 0.0, None).reshape(view.image_shape)


# ---------------------------------------------------------------- attenuation
def monoenergetic(paths: dict, energy_kev: float) -> np.ndarray:
    """Line integral ``sum_b (mu/rho)_b(E) / 10 * B_b`` of basis density line integrals ``paths`` (basis -> (rows,
    cols), g/cm^3 x mm)."""
    from probscap.core.scene.materials import mass_attenuation

    total = None
    for basis, B in paths.items():
        term = float(mass_attenuation(basis, energy_kev)) / 10.0 * B
        total = term if total is None else total + term
    return total


def polyenergetic(paths: dict, params) -> np.ndarray:
    """Relative intensity ``I / I0`` (rows, cols) behind basis density line integrals ``paths`` for the kVp spectrum
    of ``params``."""
    from probscap.core.scene.materials import kvp_spectrum, mass_attenuation

    spec = kvp_spectrum(
        params.kvp, filtration_mm_al=params.filtration_mm_al, bin_kev=params.bin_kev, detector=params.detector
    )
    shape = next(iter(paths.values())).shape
    coeff = {b: mass_attenuation(b, spec.energies_kev) / 10.0 for b in paths}
    out = np.zeros(shape)
    for k, w in enumerate(spec.weights):
        p = np.zeros(shape)
        for b, B in paths.items():
            p += coeff[b][k] * B
        out += w * np.exp(-p)
    return out


def to_intensity(line_integral: np.ndarray) -> np.ndarray:
    """``I / I0 = exp(-p)`` of a monoenergetic line integral."""
    return np.exp(-line_integral)


def to_line_integral(intensity: np.ndarray) -> np.ndarray:
    """``p = -ln(I / I0)``."""
    return -np.log(intensity)


# ---------------------------------------------------------------- detector
def scatter(intensity: np.ndarray, params, *, pixel_spacing: float) -> np.ndarray:
    """Primary plus the Ohnesorge scatter estimate, relative to ``I0``."""
    from scipy.ndimage import gaussian_filter

    I = np.clip(intensity, 1e-300, None)
    source = I * (-np.log(I))
    S = params.fraction * gaussian_filter(source, params.sigma_mm / pixel_spacing, mode="nearest")
    return intensity + S


def blur(intensity: np.ndarray, params, *, pixel_spacing: float) -> np.ndarray:
    """The intensity seen through a Gaussian detector PSF of SD ``params.sigma_mm`` (mm at the detector)."""
    from scipy.ndimage import gaussian_filter

    return gaussian_filter(intensity, params.sigma_mm / pixel_spacing, mode="nearest")


def noise(intensity: np.ndarray, params, rng) -> np.ndarray:
    """Quantum (Poisson) plus electronic (Gaussian) noise; relative intensity with at least half a photon per pixel."""
    from probscap._util.validation import as_rng

    rng = as_rng(rng)
    n0 = float(params.photons_per_pixel)
    counts = rng.poisson(np.clip(intensity, 0.0, None) * n0).astype(np.float64)
    if params.electronic_sd > 0:
        counts = counts + rng.normal(0.0, params.electronic_sd, size=counts.shape)
    return np.maximum(counts, 0.5) / n0


def collimation_window(
    shape, keep, rng, *, margin_px: float, transmission=(0.03, 0.3)
) -> tuple[int, int, int, int, float]:
    """A random collimator window (row0, row1, col0, col1, transmission) clear of the pixels ``keep``.

    Each of the four blades is in the image with probability 1/2, at a
    uniform position between the image border and ``margin_px`` outside the
    bounding box of ``keep`` (rows, cols) bool (the whole image when none is kept).
    """
    from probscap._util.validation import as_rng

    g = as_rng(rng)
    rows, cols = (int(x) for x in shape)
    r = np.nonzero(np.asarray(keep).any(axis=1))[0]
    c = np.nonzero(np.asarray(keep).any(axis=0))[0]
    lo_r, hi_r = (r[0], r[-1]) if len(r) else (rows // 2, rows // 2)
    lo_c, hi_c = (c[0], c[-1]) if len(c) else (cols // 2, cols // 2)
    m = int(np.ceil(margin_px))

    def blade(lo, hi):
        return int(g.integers(lo, hi + 1)) if g.random() < 0.5 and hi > lo else None

    r0 = blade(0, max(0, lo_r - m))
    r1 = blade(min(rows, hi_r + 1 + m), rows)
    c0 = blade(0, max(0, lo_c - m))
    c1 = blade(min(cols, hi_c + 1 + m), cols)
    t = float(g.uniform(*transmission))
    return (r0 or 0, rows if r1 is None else r1, c0 or 0, cols if c1 is None else c1, t)


def collimate(intensity: np.ndarray, window) -> np.ndarray:
    """The intensity with everything outside the window (row0, row1, col0, col1, transmission) times the
    transmission."""
    r0, r1, c0, c1, t = window
    out = np.asarray(intensity, dtype=np.float64) * t
    out[r0:r1, c0:c1] = intensity[r0:r1, c0:c1]
    return out


def binary(line_integral: np.ndarray, params) -> np.ndarray:
    """Silhouette image: 1.0 where the line integral exceeds ``params.threshold``, else 0.0."""
    return (line_integral > params.threshold).astype(np.float64)
