"""A chest phantom for realistic radiographs without a CT: body, lungs, heart, both shoulders, layered bone.

Built around the myo-sim skeleton in anatomical position
(:mod:`probscap.core.scene.anatomy`) and the imaged (right) scapula, one
*member* of a *family* per sample:

- **body**: an elliptic cylinder of soft tissue around the rib cage (its
  box grown by a margin left-right and front-back), reaching 60 mm above
  the rib cage, united with a capsule of soft tissue around each arm
  (the deltoid and the upper arm); the bones, lungs inside take the
  tissue's place (their chords are subtracted, as for ``soft_tissue``);
- **lungs**: the convex hull of the rib cage, shrunk by ``lung_inset_mm``,
  less the mediastinum (a slab around the midline), the heart (an
  ellipsoid low, anterior and left), the spine and everything below a
  domed diaphragm; lung tissue of ``lung_hu``;
- **bones**: rib cage, thoracic spine, right clavicle and humerus, and the
  other shoulder (the left clavicle, humerus and scapula: the right ones
  mirrored about the spine's midline), all of the layered bone model
  (:mod:`probscap.core.scene.bone`) with the member's cortical thickness,
  trabecular HU and density scale(s);
- **arms** abducted by their own angles: each humerus (and its capsule of
  tissue) turned about the glenohumeral centre in the coronal plane (the
  scapula is not turned with it);
- **field of view**: optionally a CT's circular field of view (a cylinder
  along z about the body axis): what lies outside it (arms, tissue) is
  cut off, as in a DRR of a CT reconstructed on a small field;
- **collimation**: optionally, the image outside a rectangle (random,
  clear of the target) attenuated by the collimator's transmission
  (:func:`probscap.core.scene.effects.collimate`, applied by the scene).

Two families are defined (:data:`FAMILIES`): ``"train"`` and
``"heldout"``, whose ranges do not overlap in body margins, arm tissue,
lung inset and tissue, heart size, diaphragm height, arm abduction,
cortical thickness and trabecular HU, and whose bones differ in density
independently (``"train"`` scales all bones together): a detector trained
on one is tested on bodies, lungs, bone densities and arm poses it never saw.
Every draw comes from the generator handed in (per sample, seeded).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from probscap.core.mesh.mesh import Mesh
from probscap.errors import InputError, MissingDependencyError

__all__ = ["FAMILIES", "ChestMember", "draw_member", "chest_parts", "ChestPart"]

#: Parameter ranges (uniform, inclusive) of each family; probabilities for the switches.
FAMILIES: dict[str, dict] = {
    "train": {
        "body_margin_lr_mm": (10.0, 35.0),
        "body_margin_ap_mm": (15.0, 40.0),
        "arm_radius_mm": (38.0, 50.0),
        "lung_inset_mm": (6.0, 13.0),
        "diaphragm_mm": (110.0, 145.0),
        "lung_hu": (-880.0, -820.0),
        "heart_scale": (0.9, 1.1),
        "abduction_deg": (0.0, 40.0),
        "density": (0.6, 1.2),
        "density_per_bone": False,
        "cortical_mm": (0.8, 1.2),
        "trabecular_hu": (180.0, 320.0),
        "other_shoulder": 0.8,
        "fov": 0.5,
        "fov_diameter_mm": (430.0, 500.0),
        "collimation": 0.5,
    },
    "heldout": {
        "body_margin_lr_mm": (36.0, 55.0),
        "body_margin_ap_mm": (42.0, 60.0),
        "arm_radius_mm": (51.0, 58.0),
        "lung_inset_mm": (14.0, 19.0),
        "diaphragm_mm": (150.0, 170.0),
        "lung_hu": (-930.0, -885.0),
        "heart_scale": (1.15, 1.3),
        "abduction_deg": (45.0, 75.0),
        "density": (0.5, 1.3),
        "density_per_bone": True,
        "cortical_mm": (0.6, 0.75),
        "trabecular_hu": (130.0, 175.0),
        "other_shoulder": 1.0,
        "fov": 1.0,
        "fov_diameter_mm": (380.0, 425.0),
        "collimation": 1.0,
    },
}

BONES = ("scapula", "thorax", "spine", "clavicle", "humerus")


@dataclass(frozen=True)
class ChestMember:
    """One drawn phantom (see the module text; lengths in mm, angles in degrees)."""

    family: str
    body_margin_mm: tuple[float, float]
    arm_radius_mm: float
    lung_inset_mm: float
    diaphragm_mm: float
    lung_hu: float
    heart_scale: float
    abduction_deg: tuple[float, float]
    density: dict = field(default_factory=dict)
    cortical_mm: float = 1.0
    trabecular_hu: float = 250.0
    other_shoulder: bool = True
    fov_diameter_mm: float | None = None
    collimation: bool = False

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return asdict(self)

    def bone(self, part: str):
        """The :class:`~probscap.core.scene.bone.LayeredBone` of bone ``part``."""
        from probscap.core.scene.bone import LayeredBone

        return LayeredBone.from_hu(
            trabecular_hu=self.trabecular_hu, thickness_mm=self.cortical_mm, density_scale=self.density.get(part, 1.0)
        )


def draw_member(family: str, rng) -> ChestMember:
    """A member of ``family`` (``"train"`` or ``"heldout"``) drawn from ``rng`` (numpy Generator or seed)."""
    from probscap._util.validation import as_rng

    if family not in FAMILIES:
        raise InputError(f"unknown phantom family {family!r}; known: {', '.join(FAMILIES)}")
    f = FAMILIES[family]
    g = as_rng(rng)

    def u(key):
        lo, hi = f[key]
        return float(g.uniform(lo, hi))

    margins = (u("body_margin_lr_mm"), u("body_margin_ap_mm"))
    arm = u("arm_radius_mm")
    inset, dia, lung, heart = u("lung_inset_mm"), u("diaphragm_mm"), u("lung_hu"), u("heart_scale")
    abd = (u("abduction_deg"), u("abduction_deg"))
    if f["density_per_bone"]:
        density = {b: u("density") for b in BONES}
    else:
        k = u("density")
        density = dict.fromkeys(BONES, k)
    cort, trab = u("cortical_mm"), u("trabecular_hu")
    other = bool(g.random() < f["other_shoulder"])
    fov = u("fov_diameter_mm") if g.random() < f["fov"] else None
    coll = bool(g.random() < f["collimation"])
    return ChestMember(family, margins, arm, inset, dia, lung, heart, abd, density, cort, trab, other, fov, coll)


@dataclass(frozen=True, eq=False)
class ChestPart:
    """One structure of a phantom: name, closed mesh (mm), kind (``"body"``, ``"lung"`` or a bone of :data:`BONES`)."""

    name: str
    mesh: Mesh
    kind: str


# ---------------------------------------------------------------- manifold helpers
def _m3d():
    try:
        import manifold3d as m3d
    except ImportError as exc:  # pragma: no cover - a dependency
        raise MissingDependencyError(
            "the phantom needs manifold3d; install it with: pip install 'manifold3d>=2.3'"
        ) from exc
    return m3d


def _to_manifold(mesh: Mesh):
    m3d = _m3d()
    m = m3d.Manifold(m3d.Mesh(vert_properties=mesh.vertices.astype(np.float32), tri_verts=mesh.faces.astype(np.uint32)))
    if m.status() != m3d.Error.NoError:
        raise InputError(f"a phantom mesh is not a closed manifold ({m.status()})")
    return m


def _from_manifold(m) -> Mesh:
    out = m.to_mesh()
    return Mesh(np.asarray(out.vert_properties, dtype=np.float64)[:, :3], np.asarray(out.tri_verts, dtype=np.int64))


def _ellipsoid(center, semi_axes, segments: int = 48):
    m3d = _m3d()
    s = m3d.Manifold.sphere(1.0, segments)
    return s.scale(tuple(float(a) for a in semi_axes)).translate(tuple(float(c) for c in center))


def _elliptic_cylinder(center_xy, semi_axes, z0, z1, segments: int = 128):
    m3d = _m3d()
    c = m3d.Manifold.cylinder(float(z1 - z0), 1.0, -1.0, segments)
    return c.scale((float(semi_axes[0]), float(semi_axes[1]), 1.0)).translate(
        (float(center_xy[0]), float(center_xy[1]), float(z0))
    )


def _box(lo, hi):
    m3d = _m3d()
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return m3d.Manifold.cube(tuple(hi - lo)).translate(tuple(lo))


def _capsule(a, b, radius, segments: int = 32):
    """A capsule (cylinder with round ends) from point ``a`` to point ``b``."""
    m3d = _m3d()
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    body = m3d.Manifold.cylinder(length, float(radius), -1.0, segments)
    caps = m3d.Manifold.sphere(float(radius), segments) + m3d.Manifold.sphere(float(radius), segments).translate(
        (0.0, 0.0, length)
    )
    cap = body + caps
    R = _rotation_from_z(axis / length)
    M = np.zeros((3, 4))
    M[:, :3] = R
    M[:, 3] = a
    return cap.transform(M)


def _rotation_from_z(d: np.ndarray) -> np.ndarray:
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, d)
    s, c = np.linalg.norm(v), float(z @ d)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / s
    ang = np.arctan2(s, c)
    return np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * (K @ K)


def _rot_y(deg: float) -> np.ndarray:
    t = np.radians(deg)
    return np.array([[np.cos(t), 0.0, np.sin(t)], [0.0, 1.0, 0.0], [-np.sin(t), 0.0, np.cos(t)]])


def _about(mesh: Mesh, R: np.ndarray, centre: np.ndarray) -> Mesh:
    return mesh.copy(vertices=(mesh.vertices - centre) @ R.T + centre)


def _mirror_x(mesh: Mesh, x_mid: float) -> Mesh:
    v = mesh.vertices.copy()
    v[:, 0] = 2.0 * x_mid - v[:, 0]
    return Mesh(v, mesh.faces[:, ::-1].copy())  # a mirror turns the faces inside out: reverse their winding


# ---------------------------------------------------------------- the skeleton and its landmarks
@functools.lru_cache(maxsize=2)
def _skeleton(transform_key: bytes | None):
    from probscap.core.scene.anatomy import anatomy_meshes
    from probscap.core.shape.reference import reference_metadata, reference_scapula

    T = None if transform_key is None else np.frombuffer(transform_key, dtype=np.float64).reshape(4, 4)
    parts = {p.name: p.mesh for p in anatomy_meshes(("thorax", "spine", "clavicle", "humerus"), transform=T)}
    gh = np.asarray(reference_metadata()["frame"]["glenohumeral_centre_world_mm"], dtype=float)
    spine = parts["spine"].bounds()
    x_mid = float(0.5 * (spine[0][0] + spine[1][0]))
    hull = _from_manifold(_m3d().Manifold.hull_points(parts["thorax"].vertices.astype(np.float32)))
    return parts, gh, x_mid, hull, reference_scapula()


def _humerus_end(humerus: Mesh) -> np.ndarray:
    """The distal end of the hanging humerus (the mean of its lowest 10 mm), for the arm's capsule."""
    v = humerus.vertices
    low = v[v[:, 2] < v[:, 2].min() + 10.0]
    return low.mean(axis=0)


def chest_parts(member: ChestMember, *, target_bounds=None, transform=None) -> list[ChestPart]:
    """The structures of one phantom member, placed around the reference scapula (mm, world).

    Parameters
    ----------
    member : ChestMember
    target_bounds : ndarray of shape (2, 3), mm, optional
        Box of the imaged scapula: a field of view that would cut it is widened to hold it.
    transform : ndarray of shape (4, 4), optional
        Myo-sim root (mm) to world (default: the one shipped with the reference scapula).

    Returns
    -------
    list of ChestPart
        ``body`` (soft tissue), ``lung_r``, ``lung_l``, the bones (kinds as
        :data:`BONES`; the left ones named ``*_l``).
    """
    key = None if transform is None else np.ascontiguousarray(transform, dtype=np.float64).tobytes()
    parts, gh, x_mid, hull, ref = _skeleton(key)
    ribs = parts["thorax"]
    lo, hi = ribs.bounds()
    cy = 0.5 * (lo[1] + hi[1])
    # ------------------------------------------------ bones (the arms turned about the glenohumeral centres)
    gh_l = gh.copy()
    gh_l[0] = 2 * x_mid - gh[0]
    hum_r = _about(parts["humerus"], _rot_y(member.abduction_deg[0]), gh)
    bones = [
        ChestPart("thorax", ribs, "thorax"),
        ChestPart("spine", parts["spine"], "spine"),
        ChestPart("clavicle", parts["clavicle"], "clavicle"),
        ChestPart("humerus", hum_r, "humerus"),
    ]
    if member.other_shoulder:
        hum_l = _about(_mirror_x(parts["humerus"], x_mid), _rot_y(-member.abduction_deg[1]), gh_l)
        bones += [
            ChestPart("clavicle_l", _mirror_x(parts["clavicle"], x_mid), "clavicle"),
            ChestPart("humerus_l", hum_l, "humerus"),
            ChestPart("scapula_l", _mirror_x(ref, x_mid), "scapula"),
        ]
    # ------------------------------------------------ soft tissue: torso and arms
    a = 0.5 * (hi[0] - lo[0]) + member.body_margin_mm[0]
    b = 0.5 * (hi[1] - lo[1]) + member.body_margin_mm[1]
    body = _elliptic_cylinder((x_mid, cy), (a, b), lo[2] - member.body_margin_mm[1], hi[2] + 60.0)
    end_r = _humerus_end(parts["humerus"])
    end_l = end_r.copy()
    end_l[0] = 2 * x_mid - end_r[0]
    for centre, end, R in (
        (gh, end_r, _rot_y(member.abduction_deg[0])),
        (gh_l, end_l, _rot_y(-member.abduction_deg[1])),
    ):
        body = body + _capsule(centre, (end - centre) @ R.T + centre, member.arm_radius_mm)
    # ------------------------------------------------ lungs: the rib cage's hull, shrunk, less mediastinum, heart,
    # spine, abdomen
    c = hull.vertices.mean(axis=0)
    ext = hull.vertices.max(axis=0) - hull.vertices.min(axis=0)
    shrink = np.clip(1.0 - 2.0 * member.lung_inset_mm / ext, 0.5, 1.0)
    cavity = _to_manifold(hull.copy(vertices=(hull.vertices - c) * shrink + c))
    spine_box = parts["spine"].bounds()
    sc = 0.5 * (spine_box[0] + spine_box[1])
    spine_cut = _elliptic_cylinder(sc[:2], (40.0, 45.0), lo[2] - 100.0, hi[2] + 100.0, 48)
    z_dia = lo[2] + member.diaphragm_mm
    heart_c = (x_mid + 25.0, lo[1] + 0.35 * (hi[1] - lo[1]), z_dia + 5.0)
    heart = _ellipsoid(heart_c, np.array([62.0, 48.0, 58.0]) * member.heart_scale)
    mediastinum = _box((x_mid - 28.0, lo[1] - 50.0, lo[2] - 100.0), (x_mid + 28.0, hi[1] + 50.0, hi[2] + 100.0))
    lungs = []
    for name, side_lo, side_hi, xc in (
        ("lung_r", lo[0] - 100.0, x_mid, 0.5 * (lo[0] + x_mid)),
        ("lung_l", x_mid, hi[0] + 100.0, 0.5 * (hi[0] + x_mid)),
    ):
        # the diaphragm bulges 40 mm into the lung's base
        dome = _ellipsoid((xc, cy, z_dia - 40.0), (90.0, 110.0, 80.0))
        below = _box((side_lo, lo[1] - 100.0, lo[2] - 200.0), (side_hi, hi[1] + 100.0, z_dia - 40.0))
        side = _box((side_lo, lo[1] - 100.0, lo[2] - 200.0), (side_hi, hi[1] + 100.0, hi[2] + 200.0))
        lung = (cavity ^ side) - mediastinum - heart - spine_cut - dome - below
        if not lung.is_empty():
            lungs.append(ChestPart(name, _from_manifold(lung), "lung"))
    # ------------------------------------------------ a CT's field of view: cut what lies outside
    out = [ChestPart("body", _from_manifold(body), "body")] + lungs + bones
    if member.fov_diameter_mm is not None:
        radius = 0.5 * member.fov_diameter_mm
        if target_bounds is not None:
            tb = np.asarray(target_bounds, float)
            corners = np.array([[x, y] for x in tb[:, 0] for y in tb[:, 1]])
            radius = max(radius, float(np.max(np.hypot(corners[:, 0] - x_mid, corners[:, 1] - cy))) + 5.0)
        fov = _elliptic_cylinder((x_mid, cy), (radius, radius), lo[2] - 500.0, hi[2] + 500.0, 192)
        cut = []
        for p in out:
            pl, ph = p.mesh.bounds()
            corners = np.array([[x, y] for x in (pl[0], ph[0]) for y in (pl[1], ph[1])])
            if np.max(np.hypot(corners[:, 0] - x_mid, corners[:, 1] - cy)) <= radius:
                cut.append(p)
                continue
            m = _to_manifold(p.mesh) ^ fov
            if not m.is_empty():
                cut.append(ChestPart(p.name, _from_manifold(m), p.kind))
        out = cut
    return out
