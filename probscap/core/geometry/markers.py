"""Calibration phantoms and matching their beads to the blobs found in an image.

A :class:`Phantom` is a calibration object: radio-opaque beads (id, centre
in mm, radius) in its own frame, which becomes the world frame of the views
it calibrates. :func:`match_markers` finds which detected blob is which
bead, without knowing how the phantom was turned, with some beads hidden
(behind one another, off the detector) and with false blobs, and calibrates
the view from the matched pairs by the DLT:

1. **pose search**: the phantom is turned through a grid of rotations (a
   full turn about the superior axis, a few degrees of tilt about the other
   two) and set at a grid of depths along the guessed view's central ray;
   each pose projects the beads with the guessed view, and every (bead,
   blob) pair votes for the image shift that would put the bead on the blob.
   A pose whose beads land on many blobs after one common shift collects
   many votes in one cell (a Hough transform over the shift);
2. **refinement**: for the best-voted poses, beads and blobs are paired one
   to one within a gate (Hungarian assignment), the view is calibrated by the
   DLT from the pairs, pairs whose residual is far beyond the others' are
   dropped, the beads are reprojected with the new view and paired again,
   until the pairing no longer changes, with a gate that shrinks to a few
   times the residual spread (a wrong pose loses its pairs as it closes),
   and a pairing whose RMS stays above ``max_rms_px`` is no match;
3. **choice**: the pairing with the most beads wins (then the smaller RMS).
   A phantom with symmetries (the 8 corners of a box) has several pairings
   that fit equally well; the one reached from the pose nearest the guessed
   orientation is kept (the phantom is taken to be set up with its axes along
   the patient's), and the number of equally good alternatives is reported.

Everything here is numpy and scipy; detecting the blobs in an image is
:func:`probscap.workflows.calibrate.detect_beads`.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from probscap._util.validation import as_array, check_positive
from probscap.core.geometry.calibration import CalibrationResult, dlt_calibrate
from probscap.core.geometry.view import View, rotation_about_superior
from probscap.errors import DegenerateGeometryError, InputError

__all__ = ["Phantom", "load_phantom", "SHIPPED_PHANTOMS", "MarkerMatch", "match_markers", "pose_grid"]

#: Phantoms shipped in probscap/data (name -> file).
SHIPPED_PHANTOMS = {"box": "phantom_box.json", "cylinder": "phantom_cylinder.json"}


@dataclass(frozen=True, eq=False)
class Phantom:
    """Radio-opaque beads of a calibration object, in its own frame.

    Parameters
    ----------
    ids : sequence of str
        One per bead, distinct.
    points : ndarray of shape (M, 3), float64, mm
        Bead centres.
    radii : ndarray of shape (M,), float64, mm
        Bead radii.
    name, description : str
    """

    ids: tuple
    points: np.ndarray
    radii: np.ndarray
    name: str = "phantom"
    description: str = ""

    def __post_init__(self) -> None:
        ids = tuple(str(i) for i in self.ids)
        pts = as_array(self.points, "points", shape=(None, 3), copy=True)
        radii = as_array(np.broadcast_to(np.asarray(self.radii, dtype=float), (len(pts),)), "radii", copy=True)
        if len(ids) != len(pts):
            raise InputError(f"phantom {self.name!r}: {len(ids)} bead ids for {len(pts)} bead centres")
        if len(set(ids)) != len(ids):
            raise InputError(
                f"phantom {self.name!r}: bead ids must be distinct, got "
                f"{[i for i in ids if ids.count(i) > 1][:3]} twice"
            )
        if len(pts) < 6:
            raise InputError(
                f"phantom {self.name!r} has {len(pts)} beads; calibrating a view by the DLT needs at least 6"
            )
        if np.any(radii <= 0):
            raise InputError(f"phantom {self.name!r}: bead radii must be > 0 mm")
        pts.setflags(write=False)
        radii.setflags(write=False)
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "radii", radii)

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def center(self) -> np.ndarray:
        """Centroid (3,) of the bead centres, mm."""
        return self.points.mean(axis=0)

    @property
    def extent(self) -> float:
        """Largest distance (mm) of a bead centre from the centroid."""
        return float(np.linalg.norm(self.points - self.center, axis=1).max())

    def transformed(self, T: npt.ArrayLike) -> Phantom:
        """The phantom moved by a rigid 4x4 transform (mm)."""
        T = as_array(T, "T", shape=(4, 4))
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise InputError("a phantom can only be moved rigidly: T[:3, :3] must be a rotation")
        return Phantom(self.ids, self.points @ R.T + T[:3, 3], self.radii, self.name, self.description)

    @classmethod
    def from_dict(cls, d: dict, *, source: str | None = None) -> Phantom:
        """From ``{"name", "description", "bead_radius_mm", "beads": [{"id", "x", "y", "z", "radius_mm"?}, ...]}``
        (mm)."""
        where = f"{source}: " if source else ""
        if not isinstance(d, dict) or not isinstance(d.get("beads"), list):
            raise InputError(f"{where}a phantom file needs a list 'beads' of {{'id', 'x', 'y', 'z'}} (mm)")
        if d.get("units", "mm") != "mm":
            raise InputError(f"{where}phantom units must be 'mm', got {d.get('units')!r}")
        default_r = d.get("bead_radius_mm")
        ids, pts, radii = [], [], []
        for k, b in enumerate(d["beads"]):
            try:
                ids.append(str(b["id"]))
                pts.append([float(b["x"]), float(b["y"]), float(b["z"])])
            except (KeyError, TypeError, ValueError) as exc:
                raise InputError(
                    f"{where}bead {k} must have an 'id' and numbers 'x', 'y', 'z' (mm): {exc!r} in {b!r}"
                ) from exc
            r = b.get("radius_mm", default_r) if isinstance(b, dict) else None
            if r is None:
                raise InputError(
                    f"{where}bead {ids[-1]!r} has no radius: give it 'radius_mm', or the file 'bead_radius_mm' (mm)"
                )
            try:
                radii.append(float(r))
            except (TypeError, ValueError) as exc:
                raise InputError(f"{where}bead {ids[-1]!r}: radius {r!r} is not a number (mm)") from exc
        try:
            return cls(
                tuple(ids), np.array(pts), np.array(radii), str(d.get("name", "phantom")), str(d.get("description", ""))
            )
        except InputError as exc:
            raise InputError(f"{where}{exc}") from exc

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "description": self.description,
            "units": "mm",
            "beads": [
                {"id": i, "x": float(p[0]), "y": float(p[1]), "z": float(p[2]), "radius_mm": float(r)}
                for i, p, r in zip(self.ids, self.points, self.radii)
            ],
        }


def load_phantom(name_or_path: str | os.PathLike, *, base_dir: str | os.PathLike | None = None) -> Phantom:
    """A shipped phantom by name (``"box"``: the dissertation's calibration box; ``"cylinder"``) or a phantom JSON
    file."""
    key = str(name_or_path)
    if key in SHIPPED_PHANTOMS:
        from importlib.resources import files

        path = Path(str(files("probscap") / "data" / SHIPPED_PHANTOMS[key]))
    else:
        path = Path(key)
        if base_dir is not None and not path.is_absolute():
            path = Path(base_dir) / path
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise InputError(
            f"{path}: no such phantom file; give a phantom JSON file or one of {', '.join(SHIPPED_PHANTOMS)}"
        ) from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a JSON phantom file: {exc}") from exc
    return Phantom.from_dict(data, source=str(path))


@dataclass(frozen=True, eq=False)
class MarkerMatch:
    """Beads of a phantom matched to blobs in one view, and the view calibrated from them.

    Attributes
    ----------
    calibration : CalibrationResult
        The DLT fit on the matched pairs (its ``view`` is in the phantom's frame).
    bead_index : ndarray of shape (K,), int
        The phantom bead of each match.
    blob_index : ndarray of shape (K,), int
        The blob of each match (row of ``blobs``).
    blobs : ndarray of shape (N, 2), float64, (u, v) px
        Every blob given.
    ambiguous : int
        How many other pairings fit with as many beads and an RMS within
        1.5 times this one's (a symmetric phantom); 0 when the match is unique.
    pose_rotation_deg : float
        Angle of the pose hypothesis it was reached from, relative to the
        guessed orientation, degrees.
    """

    calibration: CalibrationResult
    bead_index: np.ndarray
    blob_index: np.ndarray
    blobs: np.ndarray
    phantom: Phantom
    ambiguous: int = 0
    pose_rotation_deg: float = 0.0
    meta: dict = field(default_factory=dict)

    @property
    def view(self) -> View:
        return self.calibration.view

    @property
    def n_matched(self) -> int:
        return len(self.bead_index)

    @property
    def hidden(self) -> list[str]:
        """Ids of the beads not matched (hidden, merged, off the detector)."""
        seen = set(self.bead_index.tolist())
        return [b for k, b in enumerate(self.phantom.ids) if k not in seen]

    @property
    def unmatched_blobs(self) -> np.ndarray:
        """Rows of ``blobs`` no bead was matched to (false blobs), int."""
        return np.setdiff1d(np.arange(len(self.blobs)), self.blob_index)

    @property
    def residuals(self) -> np.ndarray:
        """Reprojected minus detected pixels (K, 2) of the matches, px."""
        return self.calibration.residuals

    def to_dict(self) -> dict:
        ids = [self.phantom.ids[k] for k in self.bead_index]
        return {
            "phantom": self.phantom.name,
            "n_beads": len(self.phantom),
            "n_blobs": len(self.blobs),
            "n_matched": self.n_matched,
            "hidden_beads": self.hidden,
            "false_blobs": len(self.unmatched_blobs),
            "rms_px": self.calibration.rms,
            "max_error_px": self.calibration.max_error,
            "condition_number": self.calibration.condition_number,
            "kind": self.calibration.kind,
            "ambiguous": self.ambiguous,
            "pose_rotation_deg": self.pose_rotation_deg,
            "residuals_px": {i: r.tolist() for i, r in zip(ids, self.residuals)},
            "detected_px": {i: self.blobs[j].tolist() for i, j in zip(ids, self.blob_index)},
        }


def pose_grid(*, yaw_range_deg: float = 180.0, tilt_range_deg: float = 5.0, step_deg: float = 5.0) -> np.ndarray:
    """Rotations (H, 3, 3) of the pose search: yaw about +z over ±yaw_range, tilts about x and y over ±tilt_range.

    Sorted by their angle from the identity, so the guessed orientation
    comes first.
    """
    step = check_positive(step_deg, "step_deg")
    yaw_range = check_positive(yaw_range_deg, "yaw_range_deg", strict=False)
    tilt_range = check_positive(tilt_range_deg, "tilt_range_deg", strict=False)
    n_yaw = int(math.floor(min(yaw_range, 180.0) / step + 1e-9))
    yaws = np.arange(-n_yaw, n_yaw + 1) * step
    if yaw_range >= 180.0:
        yaws = np.arange(-180.0 + step, 180.0 + 1e-9, step) if 360.0 % step == 0 else np.arange(-180.0, 180.0, step)
    n_tilt = int(math.floor(tilt_range / step + 1e-9))
    tilts = np.arange(-n_tilt, n_tilt + 1) * step
    out = []
    for a in yaws:
        Rz = rotation_about_superior(a)
        for bx in tilts:
            for by in tilts:
                out.append(Rz @ _rot_x(bx) @ _rot_y(by))
    R = np.array(out)
    angle = np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)))
    return R[np.argsort(angle, kind="stable")]


def _rot_x(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _central_point(view: View) -> np.ndarray:
    """The point of the guessed view's central ray where the phantom is placed first: its isocentre, else the ray's
    point nearest the origin."""
    rows, cols = view.image_shape
    o, d = view.rays(np.array([[(cols - 1) / 2.0, (rows - 1) / 2.0]]))
    o, d = o[0], d[0]
    if view.kind == "perspective" and view.source_to_isocenter is not None:
        return o + view.source_to_isocenter * d
    return o - (o @ d) * d


def _vote(q: np.ndarray, blobs: np.ndarray, cell: float, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """Hough votes over the image shift: for each pose (H, M, 2) the most votes a shift window of ``cell`` px gets, and
    its centre (H, 2).

    Every (bead, blob) difference within ``reach`` px votes in a grid of
    half-cells; the votes of each 2 x 2 block of half-cells (one cell, at
    every half-cell offset) are summed, so a cluster of votes split by a
    cell border is not lost.
    """
    H, M, _ = q.shape
    fine = cell / 2.0
    n = int(math.ceil(2.0 * reach / fine)) + 1
    diff = (blobs[None, None, :, :].astype(np.float32) - q[:, :, None, :].astype(np.float32)).reshape(H, -1, 2)
    idx = np.floor((diff + np.float32(reach)) * np.float32(1.0 / fine)).astype(np.int64)
    ok = ((idx >= 0) & (idx < n)).all(axis=2)
    flat = np.where(ok, idx[..., 0] * n + idx[..., 1], n * n) + (np.arange(H) * (n * n + 1))[:, None]
    A = np.bincount(flat.ravel(), minlength=H * (n * n + 1)).reshape(H, n * n + 1)[:, : n * n].reshape(H, n, n)
    S = A[:, :-1, :-1] + A[:, 1:, :-1] + A[:, :-1, 1:] + A[:, 1:, 1:]
    best = S.reshape(H, -1).argmax(axis=1)
    count = S.reshape(H, -1)[np.arange(H), best]
    iu, iv = np.divmod(best, n - 1)
    shift = np.stack([(iu + 1) * fine - reach, (iv + 1) * fine - reach], axis=1)
    return count.astype(np.int64), shift


def _assign(pred: np.ndarray, blobs: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one pairs (bead, blob) closer than ``gate`` px, minimising the total distance."""
    from scipy.optimize import linear_sum_assignment

    d = np.linalg.norm(pred[:, None, :] - blobs[None, :, :], axis=2)
    big = 1e6 * (1.0 + gate)
    cost = np.where(d < gate, d, big)
    r, c = linear_sum_assignment(cost)
    keep = cost[r, c] < big
    return r[keep], c[keep]


def _fit(
    phantom: Phantom, blobs: np.ndarray, bi: np.ndarray, ki: np.ndarray, guess: View, kind: str, min_markers: int
) -> CalibrationResult | None:
    """DLT on the pairs, refitted once without pairs beyond 4 robust SDs; None when degenerate."""
    import warnings

    from probscap.errors import IllConditionedWarning

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", IllConditionedWarning)
            kw = dict(kind=kind, image_shape=guess.image_shape, name=guess.name, pixel_spacing=guess.pixel_spacing)
            result = dlt_calibrate(phantom.points[bi], blobs[ki], **kw)
            err = np.linalg.norm(result.residuals, axis=1)
            keep = err <= 4.0 * 1.4826 * np.median(err) + 1e-9
            if not np.all(keep) and np.count_nonzero(keep) >= min_markers:
                result = dlt_calibrate(phantom.points[bi[keep]], blobs[ki[keep]], **kw)
        return result
    except DegenerateGeometryError:
        return None


def _refine(
    phantom: Phantom,
    blobs: np.ndarray,
    pred: np.ndarray,
    gate: float,
    guess: View,
    *,
    kind: str,
    min_markers: int,
    final_gate: float,
    max_iter: int = 40,
) -> tuple[CalibrationResult, np.ndarray, np.ndarray] | None:
    """Pair, calibrate, reproject, with a gate that shrinks to ``final_gate`` px (or 4 residual SDs), until the pairing
    settles.

    Returns (result, beads, blobs) or None when fewer than ``min_markers``
    pairs survive: a wrong pose loses its pairs as the gate closes.
    """
    previous = None
    for _ in range(max_iter):
        bi, ki = _assign(pred, blobs, gate)
        if len(bi) < min_markers:
            return None
        result = _fit(phantom, blobs, bi, ki, guess, kind, min_markers)
        if result is None:
            return None
        pred = result.view.project(phantom.points)
        sd = 1.4826 * float(np.median(np.linalg.norm(result.residuals, axis=1)))
        target = max(final_gate, 4.0 * sd)
        key = (tuple(bi), tuple(ki))
        if gate <= target and key == previous:
            break
        previous = key
        gate = max(target, min(0.7 * gate, 4.0 * sd + final_gate))
    bi, ki = _assign(pred, blobs, gate)
    if len(bi) < min_markers:
        return None
    result = _fit(phantom, blobs, bi, ki, guess, kind, min_markers)
    return None if result is None else (result, bi, ki)


def match_markers(
    blobs: npt.ArrayLike,
    phantom: Phantom,
    guess: View,
    *,
    yaw_range_deg: float = 180.0,
    tilt_range_deg: float = 5.0,
    step_deg: float = 5.0,
    depth_range_mm: float = 200.0,
    kind: str = "auto",
    min_markers: int | None = None,
    candidates: int = 24,
    refine: bool = True,
    final_gate_px: float = 2.0,
    max_rms_px: float = 2.0,
) -> MarkerMatch:
    """Match detected blobs to a phantom's beads and calibrate the view from them (see the module notes).

    Parameters
    ----------
    blobs : array_like of shape (N, 2), (u, v) px
        Centres of the blobs found in the image (beads, and perhaps false ones).
    phantom : Phantom
    guess : View
        The view as roughly known (nominal DICOM geometry, or ``View.from_angle``):
        its orientation, magnification and pixel size seed the pose search;
        the phantom is first placed on its central ray.
    yaw_range_deg, tilt_range_deg, step_deg : float
        The rotations searched: about the superior axis over ±yaw_range
        (180: a full turn), about the other two axes over ±tilt_range, in
        steps of step_deg (degrees).
    depth_range_mm : float
        Depths along the central ray searched, ± mm from the first placement
        (this also absorbs an error of the guessed magnification or pixel size).
    kind : {"auto", "parallel", "perspective"}
        Camera model of the DLT (:func:`dlt_calibrate`).
    min_markers : int, optional
        Fewest matched beads accepted (default: 6, and at least half the beads).
    candidates : int
        Best-voted poses refined.
    refine : bool
        Polish the final perspective DLT by Levenberg-Marquardt.
    final_gate_px : float
        Farthest a blob may lie from its reprojected bead at the end (px),
        or 4 robust SDs of the residuals when that is more.
    max_rms_px : float
        A pairing whose reprojection RMS exceeds this (px) is no match: with
        many false blobs a wrong pose can pair many beads loosely.

    Returns
    -------
    MarkerMatch

    Raises
    ------
    DegenerateGeometryError
        When no pose pairs ``min_markers`` beads with blobs (the message says
        how many were found and what to check).
    """
    uv = as_array(blobs, "blobs", shape=(None, 2))
    n_min = int(min_markers) if min_markers is not None else max(6, (len(phantom) + 1) // 2)
    if len(uv) < n_min:
        raise DegenerateGeometryError(
            f"view {guess.name!r}: {len(uv)} blob(s) found, but matching phantom {phantom.name!r} ({len(phantom)} "
            f"beads) needs at "
            f"least {n_min}; check the bead radius, the detection threshold and that the phantom is in the image"
        )
    rotations = pose_grid(yaw_range_deg=yaw_range_deg, tilt_range_deg=tilt_range_deg, step_deg=step_deg)
    centred = phantom.points - phantom.center
    anchor = _central_point(guess)
    beam = guess.direction
    # pixel scale at the anchor: how far a 1 mm move across the beam goes on the detector
    across = np.cross(beam, [0.0, 0.0, 1.0]) if abs(beam[2]) < 0.9 else np.cross(beam, [1.0, 0.0, 0.0])
    across /= np.linalg.norm(across)
    px_per_mm = float(np.linalg.norm(np.diff(guess.project(np.stack([anchor, anchor + across])), axis=0)))
    radius_px = phantom.extent * px_per_mm
    cell = max(4.0, radius_px * math.radians(step_deg) * 0.75)
    if guess.kind == "perspective" and depth_range_mm > 0:
        distance = float(guess.depth(anchor[None])[0])
        depth_step = max(2.0 * cell * distance / max(radius_px, 1e-9), 1.0)
        n = int(math.ceil(depth_range_mm / depth_step))
        depths = np.linspace(-depth_range_mm, depth_range_mm, 2 * n + 1) if n > 0 else np.zeros(1)
        depths = depths[np.argsort(np.abs(depths), kind="stable")]
        depths = depths[distance + depths > phantom.extent + 1.0]
    else:
        depths = np.zeros(1)
    poses = [(R, d) for d in depths for R in rotations]
    votes = np.empty(len(poses), dtype=np.int64)
    shifts = np.empty((len(poses), 2))
    preds = []
    reach = float(max(guess.image_shape)) + cell
    n_cells = (int(math.ceil(4.0 * reach / cell)) + 1) ** 2
    chunk = max(1, min(200_000 // max(1, len(phantom) * len(uv)), 4_000_000 // n_cells))
    for s in range(0, len(poses), chunk):
        part = poses[s : s + chunk]
        X = np.stack([centred @ R.T + anchor + d * beam for R, d in part])  # (h, M, 3)
        try:
            q = guess.project(X.reshape(-1, 3)).reshape(len(part), len(phantom), 2)
        except DegenerateGeometryError:
            q = np.stack([_project_or_nan(guess, x) for x in X])
        preds.append(q)
        v, sh = _vote(np.nan_to_num(q, nan=1e9), uv, cell, reach)
        votes[s : s + len(part)] = v
        shifts[s : s + len(part)] = sh
    preds = np.concatenate(preds)
    order = np.lexsort((np.arange(len(poses)), -votes))[: int(candidates)]
    found = []
    for h in order:
        if votes[h] < n_min:
            break
        out = _refine(
            phantom, uv, preds[h] + shifts[h], 2.0 * cell, guess, kind=kind, min_markers=n_min, final_gate=final_gate_px
        )
        if out is None or out[0].rms > max_rms_px:
            continue
        R = poses[h][0]
        angle = math.degrees(math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))
        found.append((out, angle, h))
    if not found:
        raise DegenerateGeometryError(
            f"view {guess.name!r}: no pose of phantom {phantom.name!r} puts {n_min} of its {len(phantom)} beads on "
            f"the {len(uv)} "
            f"blob(s) found (best vote {int(votes.max()) if len(votes) else 0}); check that the phantom file is the "
            f"one imaged, "
            "the guessed geometry (pixel size, distances, view angle) and the bead detection picture"
        )
    best_n = max(len(f[0][1]) for f in found)
    top = [f for f in found if len(f[0][1]) == best_n]
    best_rms = min(f[0][0].rms for f in top)
    good = [f for f in top if f[0][0].rms <= 1.5 * best_rms + 1e-9]
    good.sort(key=lambda f: (round(f[1], 6), f[0][0].rms))  # nearest the guessed orientation first
    (_, bi, ki), angle, _ = good[0]
    labellings = {tuple(sorted(zip(f[0][1].tolist(), f[0][2].tolist()))) for f in good}
    order_b = np.argsort(bi, kind="stable")
    bi, ki = bi[order_b], ki[order_b]
    result = dlt_calibrate(
        phantom.points[bi],
        uv[ki],
        kind=kind,
        refine=refine,
        image_shape=guess.image_shape,
        name=guess.name,
        pixel_spacing=guess.pixel_spacing,
    )
    return MarkerMatch(
        result,
        bi,
        ki,
        uv,
        phantom,
        ambiguous=len(labellings) - 1,
        pose_rotation_deg=angle,
        meta={"poses_searched": len(poses), "cell_px": cell, "votes": int(votes[good[0][2]])},
    )


def _project_or_nan(view: View, X: np.ndarray) -> np.ndarray:
    """Pixels (M, 2) of points, NaN for those behind the source."""
    h = X @ view.P[:, :3].T + view.P[:, 3]
    out = np.full((len(X), 2), np.nan)
    ok = h[:, 2] > 0 if view.kind == "perspective" else np.ones(len(X), dtype=bool)
    out[ok] = h[ok, :2] / h[ok, 2:3]
    return out
