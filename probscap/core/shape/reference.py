"""The reference scapula that ships with probscap, its landmarks and how it was made.

The files in ``probscap/data`` were derived once from the ``scapula.stl`` of
myo-sim (Apache-2.0) by ``scripts/derive_reference_scapula.py``; see
``probscap/data/README.md`` and ``docs/reference_scapula.md``. The mesh is a
right scapula, a closed genus-0 2-manifold of about 7,000 vertices with
edges of about 2.2 mm, in probscap's world frame (LPS mm: x patient-left,
y posterior, z superior; origin at the centre of its bounding box).
"""

from __future__ import annotations

import copy
import functools
import json
from importlib import resources

from probscap.core.landmarks.io import Landmark, read_landmarks
from probscap.core.mesh.mesh import Mesh, read_mesh
from probscap.errors import InputError

__all__ = [
    "reference_scapula",
    "reference_landmark_ids",
    "reference_landmarks",
    "reference_metadata",
    "REFERENCE_FILES",
]

#: Role -> file name in ``probscap/data``.
REFERENCE_FILES = {
    "mesh": "scapula_reference.ply",
    "landmarks": "scapula_landmarks.json",
    "metadata": "scapula_reference.json",
}

_HOW_TO_FIX = "reinstall probscap, or regenerate the files with `python scripts/derive_reference_scapula.py`"


def _data_file(role: str):
    path = resources.files("probscap").joinpath("data", REFERENCE_FILES[role])
    if not path.is_file():
        raise InputError(
            f"probscap/data/{REFERENCE_FILES[role]}: the shipped reference scapula file is missing; {_HOW_TO_FIX}"
        )
    return path


@functools.lru_cache(maxsize=1)
def _mesh() -> Mesh:
    with resources.as_file(_data_file("mesh")) as path:
        try:
            return read_mesh(path)
        except InputError as exc:
            raise InputError(f"{exc}; {_HOW_TO_FIX}") from exc


@functools.lru_cache(maxsize=1)
def _metadata_text() -> str:
    return _data_file("metadata").read_text(encoding="utf-8")


@functools.lru_cache(maxsize=1)
def _landmarks() -> tuple[Landmark, ...]:
    with resources.as_file(_data_file("landmarks")) as path:
        return tuple(read_landmarks(path, dim=3))


def reference_scapula() -> Mesh:
    """The reference scapula (a right scapula) in the world frame.

    Returns
    -------
    Mesh
        Vertices (N, 3) float64 mm (LPS), faces (F, 3) int64 wound
        counter-clockwise seen from outside. A fresh :class:`Mesh` on each
        call; the file is read once.

    Raises
    ------
    InputError
        The shipped file is missing or unreadable.
    """
    return _mesh().copy()


def reference_metadata() -> dict:
    """Everything recorded about the reference: source, transforms, repair quality, landmark rules.

    The keys include ``landmark_ids``, ``source`` (myo-sim version, sha256
    of scapula.stl), ``frame`` (``T_world_from_myosim_root``,
    ``T_myosim_root_from_scapula_body_m``, ``T_world_from_scapula_stl``,
    the MuJoCo body chain) and ``repair`` (parameters and distances to the
    original surface, mm). A fresh dict on each call.
    """
    try:
        return json.loads(_metadata_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"probscap/data/{REFERENCE_FILES['metadata']}: not valid JSON ({exc}); {_HOW_TO_FIX}") from exc


def reference_landmark_ids() -> dict[str, int]:
    """Vertex id of each of the six landmarks (A inferior angle ... F root of the spine) on
    :func:`reference_scapula`."""
    ids = reference_metadata().get("landmark_ids")
    n = _mesh().n_vertices
    if not isinstance(ids, dict) or not all(isinstance(v, int) and 0 <= v < n for v in ids.values()):
        raise InputError(
            f"probscap/data/{REFERENCE_FILES['metadata']}: `landmark_ids` must map ids to vertex indices "
            f"below {n}; {_HOW_TO_FIX}"
        )
    return dict(ids)


def reference_landmarks() -> list[Landmark]:
    """The six landmarks as :class:`Landmark` (points in mm, LPS), read from the shipped Scalismo JSON."""
    return copy.deepcopy(list(_landmarks()))
