"""The structures around the scapula, from myo-sim, placed in anatomical position.

The ``anatomy`` effect superimposes what makes real radiographs of the
scapula hard: the rib cage, the thoracic spine, the clavicle and the
humerus. Their meshes ship with the ``myo-sim`` package (MuJoCo models of
MyoSuite), each in its own body's local frame and in metres, so they are
composed here through the kinematic tree of the MuJoCo XML files that ship
with them, exactly as ``myo_sim.build.compose`` attaches them, at zero
joint angles:

- ``torso/assets/myotorso_chain.xml``: ``sacrum`` -> ... -> ``torso``
  (which carries the rib cage ``thorax.stl`` and the vertebrae
  ``thoracic1_s.stl`` ... ``thoracic12_s.stl``) -> ``Arm_attachment`` ->
  ``chest_r`` -> ``cervical_spine`` with the site ``arm_attach_r``;
- ``arm/assets/myoarm_r_chain.xml``, attached at that site:
  ``clavicle_r`` -> ``clavphant_r`` -> ``scapula_r`` -> ... ->
  ``humerus_r``. Its bodies carry positions only, so at zero joint angles
  the arm has no rotation relative to the torso.

Every body's pose is its parent's pose times its own ``pos`` and
orientation (``quat``, ``euler`` with MuJoCo's default intrinsic ``xyz``
sequence, ``axisangle``, ``xyaxes`` or ``zaxis``; angles in radians as the
files' compilers say); a mesh geom's vertices are the file's vertices
(times the asset's ``scale``) in the geom frame. The result is in the frame
of the torso model's root body (MuJoCo's world frame minus the root
position; its axes are x left, y posterior, z superior, like LPS),
multiplied by 1000 to mm, and then moved into the probscap world by the
4x4 transform ``T_world_from_myosim_root`` (mm) that ships with the
reference scapula (``probscap/data/scapula_reference.json``, key
``frame.T_world_from_myosim_root``; the reference scapula is myo-sim's own
right scapula placed through the same chain, so the structures land in
anatomical position around it).

``hat_ribs_scap.stl`` is not used: it contains both scapulae, which would
double the imaged one. Several meshes are not closed (the rib cage carries
zero-thickness cartilage ribbons, the humerus and clavicle stray faces and
small holes); :func:`anatomy_meshes` repairs them with
:func:`probscap.core.scene.repair.close_holes` (the ribbons enclose no
volume and are dropped, holes are filled with fans, stray faces dropped),
and then merges each structure's overlapping pieces (the rib cage's
cartilage pieces reach into the ribs: 17 cm^3 counted twice otherwise) into
one solid by a boolean union (manifold3d), so the ``mesh`` renderer's
summed chords and the voxel renderers see the same solids.
"""

from __future__ import annotations

import functools
import json
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from probscap.core.mesh.mesh import Mesh
from probscap.errors import InputError, MissingDependencyError

__all__ = [
    "PARTS",
    "DEFAULT_PARTS",
    "myosim_models_dir",
    "body_poses",
    "geom_meshes",
    "anatomy_meshes",
    "world_from_myosim_root",
    "AnatomyPart",
]

#: Part name -> (body, geom names) of the composed torso + right arm.
PARTS: dict[str, tuple[str, tuple[str, ...]]] = {
    "thorax": ("torso", ("torso_geom_13",)),
    "spine": ("torso", tuple(f"torso_geom_{k}" for k in range(1, 13))),
    "clavicle": ("clavicle_r", ("clavicle_r",)),
    "humerus": ("humerus_r", ("humerus_r",)),
}

#: Parts the ``anatomy`` effect adds unless told otherwise.
DEFAULT_PARTS = ("thorax", "spine", "clavicle", "humerus")

_TORSO_CHAIN = "torso/assets/myotorso_chain.xml"
_TORSO_ASSETS = "torso/assets/myotorso_assets.xml"
_ARM_CHAIN = "arm/assets/myoarm_r_chain.xml"
_ARM_ASSETS = "arm/assets/myoarm_r_assets.xml"
_ARM_SITE = "arm_attach_r"


def myosim_models_dir() -> Path:
    """The ``models`` folder of the installed myo-sim package."""
    try:
        import importlib.util

        spec = importlib.util.find_spec("myo_sim")
    except (ImportError, ValueError):
        spec = None
    if spec is None or not spec.submodule_search_locations:
        raise MissingDependencyError(
            "the `anatomy` effect needs the myo-sim meshes; install them with: pip install 'myo-sim>=0.2.3,<0.3'"
        )
    root = Path(next(iter(spec.submodule_search_locations))) / "models"
    if not (root / _TORSO_CHAIN).is_file() or not (root / _ARM_CHAIN).is_file():
        raise MissingDependencyError(
            f"the installed myo-sim at {root} lacks {_TORSO_CHAIN} or {_ARM_CHAIN}; install myo-sim>=0.2.3,<0.3"
        )
    return root


# ---------------------------------------------------------------- MuJoCo frames
def _floats(text: str | None, n: int | None = None) -> np.ndarray | None:
    if text is None:
        return None
    vals = np.array([float(x) for x in text.split()])
    if n is not None and len(vals) != n:
        raise InputError(f"expected {n} numbers in a MuJoCo attribute, got {text!r}")
    return vals


def _quat_matrix(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _axis_angle(axis, angle) -> np.ndarray:
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    c, s = math.cos(angle), math.sin(angle)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def _euler(angles, seq: str = "xyz") -> np.ndarray:
    """MuJoCo euler: lower-case axes rotate with the frame (intrinsic), upper-case stay fixed."""
    R = np.eye(3)
    for ang, ax in zip(angles, seq):
        Ri = _axis_angle(np.eye(3)["xyz".index(ax.lower())], ang)
        R = R @ Ri if ax.islower() else Ri @ R
    return R


def _local_rotation(el: ET.Element, *, degrees: bool, eulerseq: str) -> np.ndarray:
    scale = math.pi / 180.0 if degrees else 1.0
    if el.get("quat") is not None:
        return _quat_matrix(_floats(el.get("quat"), 4))
    if el.get("euler") is not None:
        return _euler(_floats(el.get("euler"), 3) * scale, eulerseq)
    if el.get("axisangle") is not None:
        v = _floats(el.get("axisangle"), 4)
        return _axis_angle(v[:3], v[3] * scale)
    if el.get("xyaxes") is not None:
        v = _floats(el.get("xyaxes"), 6)
        x = v[:3] / np.linalg.norm(v[:3])
        y = v[3:] - (v[3:] @ x) * x
        y /= np.linalg.norm(y)
        return np.stack([x, y, np.cross(x, y)], axis=1)
    if el.get("zaxis") is not None:
        z = _floats(el.get("zaxis"), 3)
        z = z / np.linalg.norm(z)
        ref = np.array([0.0, 0.0, 1.0])
        axis = np.cross(ref, z)
        if np.linalg.norm(axis) < 1e-12:
            return np.eye(3) if z[2] > 0 else _axis_angle([1.0, 0, 0], math.pi)
        return _axis_angle(axis, math.acos(np.clip(ref @ z, -1, 1)))
    return np.eye(3)


def _local_transform(el: ET.Element, *, degrees: bool = False, eulerseq: str = "xyz") -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _local_rotation(el, degrees=degrees, eulerseq=eulerseq)
    pos = _floats(el.get("pos"), 3)
    if pos is not None:
        T[:3, 3] = pos
    return T


def _walk(el: ET.Element, parent: np.ndarray, poses: dict, sites: dict, geoms: dict, **kw) -> None:
    for child in el:
        if child.tag == "body":
            T = parent @ _local_transform(child, **kw)
            name = child.get("name")
            poses[name] = T
            _walk(child, T, poses, sites, geoms, **kw)
        elif child.tag == "site" and child.get("name"):
            sites[child.get("name")] = parent @ _local_transform(child, **kw)
        elif child.tag == "geom" and child.get("mesh"):
            name = child.get("name") or child.get("mesh")
            geoms[name] = (child.get("mesh"), parent @ _local_transform(child, **kw))


@functools.lru_cache(maxsize=2)
def _chain(models_dir: str) -> tuple[dict, dict, dict]:
    root = Path(models_dir)
    poses: dict = {}
    sites: dict = {}
    geoms: dict = {}
    torso = ET.parse(root / _TORSO_CHAIN).getroot()
    _walk(torso, np.eye(4), poses, sites, geoms)
    if _ARM_SITE not in sites:
        raise InputError(f"{root / _TORSO_CHAIN}: no site {_ARM_SITE!r} to attach the right arm at")
    arm = ET.parse(root / _ARM_CHAIN).getroot()
    _walk(arm, sites[_ARM_SITE], poses, sites, geoms)
    return poses, sites, geoms


def body_poses(models_dir=None) -> dict[str, np.ndarray]:
    """4x4 pose (metres) of every body of the composed torso + right arm, in the torso root frame, at zero joint
    angles."""
    return {k: v.copy() for k, v in _chain(str(models_dir or myosim_models_dir()))[0].items()}


@functools.lru_cache(maxsize=2)
def _mesh_assets(models_dir: str) -> dict[str, tuple[Path, np.ndarray]]:
    root = Path(models_dir)
    assets = {}
    for rel in (_TORSO_ASSETS, _ARM_ASSETS):
        for m in ET.parse(root / rel).getroot().iter("mesh"):
            if m.get("name") and m.get("file"):
                scale = _floats(m.get("scale"), 3)
                assets[m.get("name")] = (root / m.get("file"), np.ones(3) if scale is None else scale)
    return assets


@dataclass(frozen=True, eq=False)
class AnatomyPart:
    """One structure placed in the probscap world: its name, repaired mesh (mm) and what the repair did."""

    name: str
    mesh: Mesh
    repair: dict


def geom_meshes(geoms, *, models_dir=None) -> list[tuple[str, Mesh]]:
    """Meshes (metres, torso root frame) of the named mesh geoms, placed at zero joint angles."""
    from probscap.core.mesh.mesh import read_mesh

    root = str(models_dir or myosim_models_dir())
    _, _, placed = _chain(root)
    assets = _mesh_assets(root)
    out = []
    for g in geoms:
        if g not in placed:
            raise InputError(f"no mesh geom {g!r} in the myo-sim torso/arm chain; known: {', '.join(sorted(placed))}")
        mesh_name, T = placed[g]
        if mesh_name not in assets:
            raise InputError(f"geom {g!r} uses mesh {mesh_name!r}, which no myo-sim asset file defines")
        path, scale = assets[mesh_name]
        raw = read_mesh(path)
        out.append((g, raw.copy(vertices=(raw.vertices * scale) @ T[:3, :3].T + T[:3, 3])))
    return out


def world_from_myosim_root() -> np.ndarray:
    """``T_world_from_myosim_root`` (4x4, mm) shipped with the reference scapula."""
    from importlib import resources

    try:
        text = resources.files("probscap.data").joinpath("scapula_reference.json").read_text(encoding="utf-8")
    except (FileNotFoundError, ModuleNotFoundError) as exc:
        raise InputError(
            "probscap/data/scapula_reference.json (with T_world_from_myosim_root) is missing, so the anatomy cannot "
            "be placed; "
            "pass `transform` explicitly"
        ) from exc
    data = json.loads(text)
    frame = data.get("frame", {}) if isinstance(data.get("frame"), dict) else {}
    T = np.asarray(frame.get("T_world_from_myosim_root", data.get("T_world_from_myosim_root")), dtype=float)
    if T.shape != (4, 4):
        raise InputError("probscap/data/scapula_reference.json: `T_world_from_myosim_root` must be a 4x4 matrix")
    return T


@functools.lru_cache(maxsize=8)
def _parts_cached(parts: tuple[str, ...], transform_key: bytes, models_dir: str) -> tuple[AnatomyPart, ...]:
    from probscap.core.scene.repair import close_holes, union_components

    T = np.frombuffer(transform_key, dtype=np.float64).reshape(4, 4)
    mm = np.diag([1000.0, 1000.0, 1000.0, 1.0])
    out = []
    for part in parts:
        _, geoms = PARTS[part]
        pieces = geom_meshes(geoms, models_dir=models_dir)
        V, F, off = [], [], 0
        for _, m in pieces:
            V.append(m.vertices)
            F.append(m.faces + off)
            off += m.n_vertices
        mesh = Mesh(np.vstack(V), np.vstack(F)).transformed(T @ mm)
        fixed, report = close_holes(mesh)
        merged, info = union_components(fixed)
        out.append(AnatomyPart(part, merged, {**report.to_dict(), "union": info}))
    return tuple(out)


def anatomy_meshes(parts=DEFAULT_PARTS, *, transform=None, models_dir=None) -> list[AnatomyPart]:
    """The myo-sim structures around the scapula, closed and in the probscap world (mm).

    Parameters
    ----------
    parts : sequence of str
        Names from :data:`PARTS`.
    transform : ndarray of shape (4, 4), optional
        From the myo-sim root frame (mm) to the probscap world (mm); by
        default :func:`world_from_myosim_root`.
    models_dir : path, optional
        myo-sim's ``models`` folder (found automatically).

    Returns
    -------
    list of AnatomyPart
        Cached per process: the meshes are read and repaired once.
    """
    parts = tuple(parts)
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        raise InputError(f"unknown anatomy part(s) {unknown}; known parts: {', '.join(PARTS)}")
    T = world_from_myosim_root() if transform is None else np.asarray(transform, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"parameter `transform` must be a finite 4x4 matrix, got shape {T.shape}")
    return list(
        _parts_cached(
            parts, np.ascontiguousarray(T, dtype=np.float64).tobytes(), str(models_dir or myosim_models_dir())
        )
    )
