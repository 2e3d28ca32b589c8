"""Landmarks and Scalismo's landmark JSON.

The file is a JSON array of objects ``{"id": "A", "coordinates": [x, y, z]}``
with optional ``"description"`` and ``"uncertainty": {"stddevs": [...],
"pcvectors": [[...], ...]}`` (standard deviations along principal axes),
exactly as ``scalismo.io.LandmarkIO`` reads and writes it. 2D landmarks use
the same form with two coordinates ((u, v) pixels).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from probscap._util.validation import as_array
from probscap.errors import InputError

__all__ = ["Landmark", "SCAPULA_LANDMARKS", "read_landmarks", "write_landmarks", "landmarks_to_array"]

#: The six landmarks of the dissertation, id -> anatomical name.
SCAPULA_LANDMARKS: dict[str, str] = {
    "A": "inferior angle",
    "B": "infraglenoid rim",
    "C": "coracoid process (tip)",
    "D": "acromion (tip)",
    "E": "superior angle",
    "F": "base (root) of the scapular spine",
}


@dataclass(frozen=True)
class Landmark:
    """A named point with an optional Gaussian uncertainty (Scalismo's ``Landmark``).

    Parameters
    ----------
    id : str
    point : ndarray of shape (D,), float64
        mm in 3D (LPS), (u, v) pixels in 2D.
    description : str, optional
    uncertainty_sd : ndarray of shape (D,), optional
        Standard deviations along ``uncertainty_axes``, same unit as ``point``.
    uncertainty_axes : ndarray of shape (D, D), optional
        Principal axes as rows (identity when only sds are given).
    """

    id: str
    point: np.ndarray
    description: str | None = None
    uncertainty_sd: np.ndarray | None = None
    uncertainty_axes: np.ndarray | None = None

    def __post_init__(self):
        p = as_array(self.point, f"point of landmark {self.id!r}", ndim=1)
        object.__setattr__(self, "point", p)
        if self.uncertainty_sd is not None:
            sd = as_array(self.uncertainty_sd, f"uncertainty_sd of landmark {self.id!r}", shape=(len(p),))
            axes = (
                np.eye(len(p))
                if self.uncertainty_axes is None
                else as_array(self.uncertainty_axes, "uncertainty_axes", shape=(len(p), len(p)))
            )
            object.__setattr__(self, "uncertainty_sd", sd)
            object.__setattr__(self, "uncertainty_axes", axes)

    def covariance(self) -> np.ndarray | None:
        """The (D, D) covariance, or ``None`` when no uncertainty is known."""
        if self.uncertainty_sd is None:
            return None
        A = self.uncertainty_axes
        return A.T @ np.diag(self.uncertainty_sd**2) @ A


def read_landmarks(path: str | os.PathLike, *, dim: int | None = None, ids=None) -> list[Landmark]:
    """Read a Scalismo landmark JSON file.

    Parameters
    ----------
    path : path
    dim : int, optional
        Required number of coordinates (3 for 3D, 2 for image landmarks).
    ids : iterable of str, optional
        Allowed ids; any other id raises :class:`InputError` naming it.

    Returns
    -------
    list of Landmark, in file order.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise InputError(f"{path}: no such landmark file") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a JSON landmark file: {exc}") from exc
    if not isinstance(data, list):
        raise InputError(f"{path}: a Scalismo landmark file is a JSON array of {{'id', 'coordinates'}} objects")
    allowed = None if ids is None else set(ids)
    out, seen = [], set()
    for k, item in enumerate(data):
        if not isinstance(item, dict) or "id" not in item or "coordinates" not in item:
            raise InputError(f"{path}: entry {k} needs 'id' and 'coordinates'")
        lid = str(item["id"])
        if allowed is not None and lid not in allowed:
            raise InputError(f"{path}: unknown landmark id {lid!r}; known ids: {', '.join(sorted(allowed))}")
        if lid in seen:
            raise InputError(f"{path}: landmark {lid!r} appears twice")
        seen.add(lid)
        try:
            coords = as_array(item["coordinates"], f"coordinates of landmark {lid!r}", ndim=1)
        except InputError as exc:
            raise InputError(f"{path}: {exc}") from exc
        if dim is not None and len(coords) != dim:
            raise InputError(f"{path}: landmark {lid!r} has {len(coords)} coordinates, expected {dim}")
        sd = axes = None
        unc = item.get("uncertainty")
        if unc is not None:
            try:
                sd = np.asarray(unc["stddevs"], dtype=float)
                axes = np.asarray(unc["pcvectors"], dtype=float)
            except (KeyError, TypeError, ValueError) as exc:
                raise InputError(
                    f"{path}: landmark {lid!r} has a malformed 'uncertainty' (needs 'stddevs' and 'pcvectors')"
                ) from exc
        try:
            out.append(Landmark(lid, coords, item.get("description"), sd, axes))
        except InputError as exc:
            raise InputError(f"{path}: {exc}") from exc
    return out


def write_landmarks(path: str | os.PathLike, landmarks) -> Path:
    """Write landmarks as Scalismo JSON atomically.

    Parameters
    ----------
    landmarks : list of Landmark, or dict of id -> ndarray of shape (D,)
    """
    from probscap._util.atomic import write_json

    if isinstance(landmarks, dict):
        landmarks = [Landmark(k, v) for k, v in landmarks.items()]
    items = []
    for lm in landmarks:
        d = {"id": lm.id, "coordinates": [float(x) for x in lm.point]}
        if lm.description:
            d["description"] = lm.description
        if lm.uncertainty_sd is not None:
            d["uncertainty"] = {"stddevs": lm.uncertainty_sd.tolist(), "pcvectors": lm.uncertainty_axes.tolist()}
        items.append(d)
    return write_json(path, items)


def landmarks_to_array(landmarks, ids) -> np.ndarray:
    """Coordinates (K, D) of ``ids`` in that order from a list of Landmark (or id -> point dict)."""
    table = landmarks if isinstance(landmarks, dict) else {lm.id: lm.point for lm in landmarks}
    missing = [i for i in ids if i not in table]
    if missing:
        raise InputError(f"landmark(s) {missing} are missing; present: {sorted(table)}")
    return np.stack([np.asarray(table[i], dtype=float) for i in ids])
