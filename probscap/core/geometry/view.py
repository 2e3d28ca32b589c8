"""A view: one X-ray projection as a 3x4 matrix plus what it images.

Conventions (docs/conventions.md): 3D points are LPS millimetres (x left,
y posterior, z superior); image points are (u, v) = (column, row) pixels
with pixel centres at integer indices. ``P`` maps homogeneous millimetres
to homogeneous pixels. AP is 0 degrees and LAT 90 degrees about the superior
axis: at angle ``theta`` the beam travels along ``R_z(theta) @ (0, 1, 0)``
(anterior to posterior at 0), the image u axis is ``R_z(theta) @ (1, 0, 0)``
(patient's left to the right of an AP image) and the v axis is inferior, so
(u, v, beam) is a right-handed camera frame as in OpenCV.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from probscap._util.validation import as_array, check_positive
from probscap.errors import DegenerateGeometryError, InputError

__all__ = ["View", "rotation_about_superior"]

Kind = Literal["parallel", "perspective"]


def rotation_about_superior(angle_deg: float) -> np.ndarray:
    """Rotation matrix (3, 3) by ``angle_deg`` degrees about +z (superior), right-handed."""
    a = math.radians(float(angle_deg))
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


#: Largest entry of a view's P (a parallel P scaled to P[2, 3] = 1): beyond it, products overflow or lose the pixel.
MAX_P_ENTRY = 1e12


@dataclass(frozen=True, eq=False)
class View:
    """One projection.

    Parameters
    ----------
    P : ndarray of shape (3, 4), float64
        Pixels from homogeneous millimetres. Parallel views have last row
        ``(0, 0, 0, s)`` (stored divided by ``s``); perspective views a
        full-rank left 3x3 block, with the sign that gives points in front
        of the source a positive ``w = P[2] @ (X, 1)`` (``P`` and ``-P``
        are the same projection but face opposite ways; the sign is kept
        as given).
    kind : {"parallel", "perspective"}
    image_shape : tuple of int
        ``(rows, cols)`` of the detector, pixels.
    name : str
        ``"AP"``, ``"LAT"`` or any label.
    pixel_spacing : float
        Detector pixel size, mm per pixel (at the detector for perspective views).
    source_to_detector : float or None
        Source-to-detector distance (mm) of a perspective view.
    source_to_isocenter : float or None
        Source-to-isocentre distance (mm) of a perspective view.
    """

    P: np.ndarray
    kind: Kind = "parallel"
    image_shape: tuple[int, int] = (256, 256)
    name: str = "view"
    pixel_spacing: float = 1.0
    source_to_detector: float | None = None
    source_to_isocenter: float | None = None
    meta: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        P = as_array(self.P, "P", shape=(3, 4), copy=True)
        if self.kind not in ("parallel", "perspective"):
            raise InputError(f"parameter `kind` must be 'parallel' or 'perspective', got {self.kind!r}")
        if self.kind == "parallel":
            if not np.allclose(P[2, :3], 0.0, atol=1e-12 * max(1.0, np.abs(P).max())) or P[2, 3] == 0:
                raise InputError(
                    "a parallel view's P must have last row (0, 0, 0, s) with s != 0; use "
                    "kind='perspective' for this matrix"
                )
            P = P / P[2, 3]
            P[2, :3] = 0.0
            if np.linalg.matrix_rank(P[:2, :3]) < 2:
                raise DegenerateGeometryError(
                    "the rows of P[:2, :3] are parallel: this parallel view collapses the image to a line"
                )
        else:
            if not np.linalg.cond(P[:, :3]) < 1e15:
                raise DegenerateGeometryError(
                    "P[:, :3] is singular: not a perspective camera; use kind='parallel' for an affine projection"
                )
            # The sign of P is kept as given: points in front of the source have
            # w = P[2] @ (X, 1) > 0 (from_pose and dlt_calibrate make it so). A
            # det(P[:, :3]) rule would reject mirrored detectors and near-affine fits.
        big = float(np.abs(P).max())
        if big > MAX_P_ENTRY:
            raise DegenerateGeometryError(
                f"P has entries up to {big:.3g}, beyond {MAX_P_ENTRY:g}: products of such numbers overflow or lose "
                "every digit of the pixel; a real detector's P holds pixels per mm and pixels (a perspective P may be "
                "scaled by any factor, e.g. so that P[2, 3] = 1): check the matrix"
            )
        P.setflags(write=False)
        object.__setattr__(self, "P", P)
        shape = tuple(int(x) for x in self.image_shape)
        if len(shape) != 2 or min(shape) < 1:
            raise InputError(
                f"parameter `image_shape` must be (rows, cols) of positive integers, got {self.image_shape!r}"
            )
        object.__setattr__(self, "image_shape", shape)
        object.__setattr__(self, "pixel_spacing", check_positive(self.pixel_spacing, "pixel_spacing"))

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_angle(
        cls,
        angle_deg: float,
        *,
        kind: Kind = "parallel",
        image_shape: tuple[int, int] = (256, 256),
        pixel_spacing: float = 1.0,
        isocenter: npt.ArrayLike = (0.0, 0.0, 0.0),
        source_to_isocenter: float = 1000.0,
        source_to_detector: float = 1200.0,
        name: str | None = None,
    ) -> View:
        """A view rotated ``angle_deg`` degrees about the superior axis (AP = 0, LAT = 90).

        Parameters
        ----------
        angle_deg : float
            Rotation about +z, degrees.
        kind : {"parallel", "perspective"}
        image_shape : (rows, cols)
            Detector size in pixels.
        pixel_spacing : float
            mm per pixel at the detector.
        isocenter : array_like of shape (3,), mm
            World point imaged at the detector centre ``((cols-1)/2, (rows-1)/2)``.
        source_to_isocenter, source_to_detector : float, mm
            Perspective geometry (ignored for parallel views).
        name : str, optional
            Defaults to ``"AP"`` at 0, ``"LAT"`` at 90, else ``"view{angle}"``.
        """
        R = rotation_about_superior(angle_deg)
        axes = np.stack([R @ [1.0, 0, 0], np.array([0, 0, -1.0]), R @ [0, 1.0, 0]])
        if name is None:
            name = {0.0: "AP", 90.0: "LAT"}.get(float(angle_deg) % 360.0, f"view{float(angle_deg):g}")
        return cls.from_pose(
            axes,
            kind=kind,
            image_shape=image_shape,
            pixel_spacing=pixel_spacing,
            isocenter=isocenter,
            source_to_isocenter=source_to_isocenter,
            source_to_detector=source_to_detector,
            name=name,
            meta={"angle_deg": float(angle_deg)},
        )

    @classmethod
    def from_pose(
        cls,
        rotation: npt.ArrayLike,
        *,
        kind: Kind = "parallel",
        image_shape: tuple[int, int] = (256, 256),
        pixel_spacing: float = 1.0,
        isocenter: npt.ArrayLike = (0.0, 0.0, 0.0),
        source_to_isocenter: float = 1000.0,
        source_to_detector: float = 1200.0,
        name: str = "view",
        meta: dict | None = None,
    ) -> View:
        """A view from a full camera orientation.

        Parameters
        ----------
        rotation : ndarray of shape (3, 3)
            Rows are the image u axis, the image v axis and the beam direction
            in world coordinates (orthonormal, right-handed).
        Other parameters as :meth:`from_angle`.
        """
        R = as_array(rotation, "rotation", shape=(3, 3))
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise InputError("parameter `rotation` must be a right-handed orthonormal matrix (rows u, v, beam)")
        c = as_array(isocenter, "isocenter", shape=(3,))
        s = check_positive(pixel_spacing, "pixel_spacing")
        rows, cols = (int(x) for x in image_shape)
        cu, cv = (cols - 1) / 2.0, (rows - 1) / 2.0
        if kind == "parallel":
            P = np.zeros((3, 4))
            P[0, :3] = R[0] / s
            P[1, :3] = R[1] / s
            P[0, 3] = cu - R[0] @ c / s
            P[1, 3] = cv - R[1] @ c / s
            P[2, 3] = 1.0
            return cls(P, "parallel", (rows, cols), name, s, meta=dict(meta or {}))
        if kind != "perspective":
            raise InputError(f"parameter `kind` must be 'parallel' or 'perspective', got {kind!r}")
        sid = check_positive(source_to_isocenter, "source_to_isocenter")
        sdd = check_positive(source_to_detector, "source_to_detector")
        if sdd <= sid:
            raise DegenerateGeometryError(
                f"source_to_detector ({sdd} mm) must exceed source_to_isocenter ({sid} mm): the detector would sit "
                f"between source and patient"
            )
        source = c - sid * R[2]
        f = sdd / s
        K = np.array([[f, 0, cu], [0, f, cv], [0, 0, 1.0]])
        P = K @ np.hstack([R, (-R @ source)[:, None]])
        return cls(P, "perspective", (rows, cols), name, s, sdd, sid, meta=dict(meta or {}))

    # ------------------------------------------------------------------ geometry
    @property
    def rows(self) -> int:
        return self.image_shape[0]

    @property
    def cols(self) -> int:
        return self.image_shape[1]

    @property
    def direction(self) -> np.ndarray:
        """Unit beam direction (3,) of a parallel view (``u x v`` of the image axes), or along the principal ray of a
        perspective one (towards ``w > 0``)."""
        M = self.P[:, :3]
        d = np.cross(M[0], M[1]) if self.kind == "parallel" else M[2]
        return d / np.linalg.norm(d)

    @property
    def source(self) -> np.ndarray | None:
        """Source position (3,) mm of a perspective view (the camera centre); ``None`` if parallel."""
        if self.kind == "parallel":
            return None
        return -np.linalg.solve(self.P[:, :3], self.P[:, 3])

    @property
    def isocenter(self) -> np.ndarray:
        """The object point (3,) mm at which sizes in mm are read as pixels (:meth:`mm_per_pixel`).

        On the ray through the detector centre ``((cols-1)/2, (rows-1)/2)``:
        at ``source_to_isocenter`` from the source when the view knows it
        (:meth:`from_angle`, :meth:`from_pose`: exactly the isocentre they
        were given), else the ray's point nearest the world origin (a DLT
        calibration frame sits around the object; for a parallel view the
        pixel size is the same everywhere).
        """
        centre = np.array([[(self.cols - 1) / 2.0, (self.rows - 1) / 2.0]])
        o, d = self.rays(centre)
        o, d = o[0], d[0]
        if self.kind == "perspective" and self.source_to_isocenter is not None:
            return o + self.source_to_isocenter * d
        return o - (o @ d) * d

    def mm_per_pixel(self, point: npt.ArrayLike | None = None) -> float:
        """Size (mm) at ``point`` of one pixel: the inverse RMS singular value of the projection's Jacobian there.

        Parameters
        ----------
        point : array_like of shape (3,), mm, optional
            Where the size is taken; the :attr:`isocenter` by default. For a
            perspective view it is the detector pixel divided by the
            magnification of that point (0.25 mm at 1,100 / 800 is 0.18 mm).

        Returns
        -------
        float, mm per pixel
        """
        X = self.isocenter if point is None else as_array(point, "point", shape=(3,))
        M, p4 = self.P[:, :3], self.P[:, 3]
        h = M @ X + p4
        if self.kind == "perspective" and not h[2] > 0:
            raise DegenerateGeometryError(
                f"the point {X.tolist()} mm lies at or behind the source of view "
                f"{self.name!r}; "
                "pixel sizes are taken in front of it"
            )
        J = (M[:2] - np.outer(h[:2] / h[2], M[2])) / h[2]
        s = np.linalg.svd(J, compute_uv=False)
        return float(1.0 / np.sqrt(np.mean(s**2)))

    def binned(self, factor: int) -> View:
        """The view of the image reduced by ``factor`` (each coarse pixel the mean of ``factor`` x ``factor`` pixels).

        Coarse pixel ``(u', v')`` is centred at fine ``(u, v) = (f u' + (f - 1) / 2, f v' + (f - 1) / 2)``;
        the image shape is ``ceil(rows / f), ceil(cols / f)`` (:func:`probscap.core.geometry.pyramid.bin_image`).
        """
        f = int(factor)
        if f < 1 or f != factor:
            raise InputError(f"parameter `factor` must be a positive integer, got {factor!r}")
        if f == 1:
            return self
        c = 0.5 / f - 0.5
        A = np.array([[1.0 / f, 0.0, c], [0.0, 1.0 / f, c], [0.0, 0.0, 1.0]])
        shape = (-(-self.rows // f), -(-self.cols // f))
        return View(
            A @ self.P,
            self.kind,
            shape,
            self.name,
            self.pixel_spacing * f,
            self.source_to_detector,
            self.source_to_isocenter,
            dict(self.meta),
        )

    def project(self, points: npt.ArrayLike) -> np.ndarray:
        """Project 3D points to pixels.

        Parameters
        ----------
        points : ndarray of shape (K, 3), mm

        Returns
        -------
        ndarray of shape (K, 2), float64, (u, v) pixels
        """
        X = as_array(points, "points", shape=(None, 3))
        h = X @ self.P[:, :3].T + self.P[:, 3]
        w = h[:, 2:3]
        if self.kind == "perspective" and np.any(w <= 0):
            raise DegenerateGeometryError(
                f"{int(np.count_nonzero(w <= 0))} point(s) lie at or behind the source of view {self.name!r}; move "
                f"them in front of it"
            )
        return h[:, :2] / w

    def depth(self, points: npt.ArrayLike) -> np.ndarray:
        """Distance (K,) mm along the beam: from the source (perspective) or along ``direction`` (parallel)."""
        X = as_array(points, "points", shape=(None, 3))
        if self.kind == "parallel":
            return X @ self.direction
        M = self.P[:, :3]
        return (X @ M[2] + self.P[2, 3]) / np.linalg.norm(M[2])

    def rays(self, pixels: npt.ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Ray origins and unit directions through pixels.

        Parameters
        ----------
        pixels : ndarray of shape (K, 2), optional
            (u, v) pixel coordinates; all pixel centres in row-major order
            (``rows * cols`` rays) when omitted.

        Returns
        -------
        origins : ndarray of shape (K, 3), mm
            The source (perspective) or the point of the ray nearest the world
            origin (parallel).
        directions : ndarray of shape (K, 3)
            Unit vectors from source towards detector.
        """
        if pixels is None:
            v, u = np.mgrid[0 : self.rows, 0 : self.cols]
            pixels = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
        uv = as_array(pixels, "pixels", shape=(None, 2))
        M, p4 = self.P[:, :3], self.P[:, 3]
        if self.kind == "parallel":
            d = self.direction
            A = M[:2]
            # minimum-norm solution of A X = uv - p4: lies in the row space, orthogonal to d
            rhs = (uv - p4[:2]).T
            X = (A.T @ np.linalg.solve(A @ A.T, rhs)).T
            return X, np.broadcast_to(d, X.shape).copy()
        src = self.source
        hom = np.hstack([uv, np.ones((len(uv), 1))])
        dirs = np.linalg.solve(M, hom.T).T
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        return np.broadcast_to(src, dirs.shape).copy(), dirs

    def contains(self, pixels: npt.ArrayLike, *, margin: float = 0.0) -> np.ndarray:
        """Whether (u, v) pixels (K, 2) lie on the detector, within ``margin`` pixels."""
        uv = as_array(pixels, "pixels", shape=(None, 2))
        return (
            (uv[:, 0] >= -0.5 - margin)
            & (uv[:, 0] <= self.cols - 0.5 + margin)
            & (uv[:, 1] >= -0.5 - margin)
            & (uv[:, 1] <= self.rows - 0.5 + margin)
        )

    # ------------------------------------------------------------------ DLT parameters
    def dlt_parameters(self) -> np.ndarray:
        """The 11 DLT parameters L1..L11 of the dissertation's equation (3.4).

        ``P`` scaled so that ``P[2, 3] = 1``, row-major, the last entry
        dropped: ``u = (L1 X + L2 Y + L3 Z + L4) / (L9 X + L10 Y + L11 Z + 1)``
        and ``v = (L5 X + ... + L8) / (...)``. A parallel view has
        ``L9 = L10 = L11 = 0``.

        Returns
        -------
        ndarray of shape (11,), float64
        """
        if abs(self.P[2, 3]) < 1e-12 * np.abs(self.P).max():
            raise DegenerateGeometryError(
                f"view {self.name!r}: P[2, 3] is zero: the world origin lies in the source plane, "
                "so the 11-parameter form does not exist; move the world origin into the imaged volume"
            )
        return (self.P / self.P[2, 3]).ravel()[:11].copy()

    @classmethod
    def from_dlt_parameters(
        cls,
        L: npt.ArrayLike,
        *,
        kind: Kind | None = None,
        image_shape: tuple[int, int] = (256, 256),
        name: str = "view",
        pixel_spacing: float = 1.0,
        origin_in_front: bool = True,
    ) -> View:
        """A view from the 11 DLT parameters.

        Parameters
        ----------
        L : array_like of shape (11,)
            L1..L11 as returned by :meth:`dlt_parameters`.
        kind : {"parallel", "perspective"}, optional
            Defaults to parallel when ``L9 = L10 = L11 = 0`` (to 1e-12 of the
            largest of L1..L8) and perspective otherwise.
        origin_in_front : bool, default True
            The 11-parameter form loses the sign of ``P``: it assumes the world
            origin lies in front of the source (true for a calibration frame
            around the origin). Pass False when the origin is behind it.
        """
        L = as_array(L, "L", shape=(11,))
        P = np.append(L, 1.0).reshape(3, 4)
        if kind is None:
            kind = "parallel" if np.all(np.abs(P[2, :3]) <= 1e-12 * np.abs(L[:8]).max()) else "perspective"
        if not origin_in_front:
            P = -P
        return cls(P, kind, image_shape, name, pixel_spacing)

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict:
        d = {
            "name": self.name,
            "kind": self.kind,
            "P": self.P.tolist(),
            "image_shape": list(self.image_shape),
            "pixel_spacing": self.pixel_spacing,
        }
        if self.source_to_detector is not None:
            d["source_to_detector"] = self.source_to_detector
        if self.source_to_isocenter is not None:
            d["source_to_isocenter"] = self.source_to_isocenter
        if self.meta:
            d["meta"] = self.meta
        return d

    @classmethod
    def from_dict(cls, d: dict, *, source: str | None = None, index: int | None = None) -> View:
        where = f"{source}: " if source else ""
        which = f"view {index + 1}" if index is not None else "the view"
        if not isinstance(d, dict) or "P" not in d:
            raise InputError(f"{where}a view needs a calibration: a 3x4 projection matrix under key 'P'")
        known = {
            "name",
            "kind",
            "P",
            "image_shape",
            "pixel_spacing",
            "source_to_detector",
            "source_to_isocenter",
            "meta",
        }
        unknown = sorted(set(d) - known)
        if unknown:
            raise InputError(f"{where}unknown view key(s) {unknown}; allowed: {sorted(known)}")
        if not isinstance(d.get("name"), str) or not d.get("name"):
            raise InputError(
                f"{where}{which} has no 'name' (got {d.get('name')!r}); name every view "
                "(e.g. \"AP\", \"LAT\"): the images and landmarks are given per view name"
            )
        if "image_shape" not in d:
            raise InputError(
                f"{where}view {d['name']!r} has no 'image_shape'; give the detector's [rows, cols] "
                "in pixels (the shape of that view's image)"
            )
        try:
            return cls(
                np.asarray(d["P"], dtype=float),
                d.get("kind", "parallel"),
                tuple(d["image_shape"]),
                d["name"],
                d.get("pixel_spacing", 1.0),
                d.get("source_to_detector"),
                d.get("source_to_isocenter"),
                dict(d.get("meta", {})),
            )
        except (InputError, DegenerateGeometryError) as exc:
            raise type(exc)(f"{where}view {d.get('name', '?')!r}: {exc}") from exc
        except (TypeError, ValueError) as exc:
            raise InputError(f"{where}view {d.get('name', '?')!r} is malformed: {exc}") from exc

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, View):
            return NotImplemented
        return (
            self.kind == other.kind
            and self.image_shape == other.image_shape
            and self.name == other.name
            and self.pixel_spacing == other.pixel_spacing
            and np.array_equal(self.P, other.P)
        )

    __hash__ = None


def save_views(path: str | os.PathLike, views: Sequence[View]) -> Path:
    """Write views to a JSON file ``{"views": [...]}`` atomically."""
    from probscap._util.atomic import write_json

    return write_json(path, {"views": [v.to_dict() for v in views]})


def load_views(path: str | os.PathLike) -> list[View]:
    """Read a views JSON file written by :func:`save_views` (or a single view's dict)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder; give the views JSON file (e.g. {path / 'views.json'})")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise InputError(f"{path}: no such views file") from exc
    except OSError as exc:
        raise InputError(f"{path}: cannot read the views file ({exc.strerror or exc})") from exc
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError, and numbers past Python's digit limit
        raise InputError(f"{path}: not a JSON views file: {exc}") from exc
    items = (
        data.get("views") if isinstance(data, dict) and "views" in data else [data] if isinstance(data, dict) else data
    )
    if not isinstance(items, list) or not items:
        raise InputError(f"{path}: expected {{'views': [...]}} with at least one view")
    return [View.from_dict(d, source=str(path), index=i) for i, d in enumerate(items)]


def as_view(value: View | npt.ArrayLike, name: str = "view") -> View:
    """Return ``value`` as a :class:`View`: a View as it is, a (3, 4) matrix as a view of its kind.

    A matrix whose last row is ``(0, 0, 0, s)`` becomes a parallel view,
    any other a perspective one.
    """
    if isinstance(value, View):
        return value
    P = as_array(value, name, shape=(3, 4))
    affine = np.all(np.abs(P[2, :3]) <= 1e-12 * max(1.0, np.abs(P).max()))
    return View(P, "parallel" if affine else "perspective", name=name)


__all__ += ["save_views", "load_views", "as_view"]


def check_views(views: Mapping[str, View] | Iterable[View]) -> dict[str, View]:
    """Views as a name -> View dict (from a dict or a sequence), validated: View objects with distinct names."""
    from collections.abc import Mapping

    if isinstance(views, Mapping):
        items = dict(views)
    else:
        try:
            seq = list(views)
            items = {v.name: v for v in seq}
        except (TypeError, AttributeError) as exc:
            raise InputError("parameter `views` must be a dict of view name -> View or a list of View objects") from exc
        if len(items) != len(seq):
            names = [v.name for v in seq]
            twice = sorted({n for n in names if names.count(n) > 1})
            raise InputError(f"the views must have distinct names; {', '.join(map(repr, twice))} is used twice")
    for name, v in items.items():
        if not isinstance(v, View):
            raise InputError(f"view {name!r} must be a probscap View (with its calibration P), got {type(v).__name__}")
    return items
