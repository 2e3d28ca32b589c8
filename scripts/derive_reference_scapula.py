#!/usr/bin/env python
"""Derive probscap's reference scapula from the scapula.stl of myo-sim.

    python scripts/derive_reference_scapula.py            # about 4 minutes on 2 cores
    python scripts/derive_reference_scapula.py --help

It reads ``myo_sim/models/meshes/scapula.stl`` (the right scapula of the
MyoSuite arm, Apache-2.0, metres) from the installed myo-sim package,
places it in probscap's world frame (LPS mm, origin at the centre of the
reference's bounding box) through the MuJoCo body chain of the myo-sim
torso and right arm at zero joint angles, repairs it into a closed
2-manifold and picks the six landmarks of the dissertation as vertex ids.

The shipped STL is a triangle soup with slit-like gaps, non-manifold edges,
duplicate faces, a coracoid glued on as an open patch and a blade thinner
than 1 mm in places. The repair:

1. weld identical corners, drop duplicate faces whose windings cancel;
2. classify a fine grid (``--voxel`` mm) as inside or outside by the
   generalised winding number (fast winding numbers, Barill et al. 2018,
   from gpytoolbox; voxels within 0.05 of the 0.5 threshold are recomputed
   exactly with the solid-angle sum of Van Oosterom & Strackee);
3. close only around the defects: within ``--defect-radius`` mm of boundary
   edges, non-manifold edges, thin faces (inner thickness below
   ``2 * --min-half-thickness``) and ambiguous voxels (winding number in
   (0.25, 0.75)), the inside set is taken with the lower threshold
   ``--defect-winding`` and morphologically closed with a ball of
   ``--closing-radius`` mm; enclosed cavities are filled;
4. a signed distance (the exact distance to the soup, signed by that
   classification) is raised to ``--min-half-thickness - d_thin`` around the
   thin faces, so that no sheet is thinner than twice that;
5. marching cubes (scikit-image), the largest component, Taubin smoothing
   (Open3D) and Botsch-Kobbelt isotropic remeshing to ``--edge`` mm
   (gpytoolbox), projected onto the smoothed surface (no quadric decimation:
   Open3D's, fast-simplification's and libigl's all left non-manifold edges
   or self-intersections at the thin blade);
6. checks: watertight, manifold, one component, genus 0, outward, no
   self-intersections, aspect ratio (``probscap.core.mesh.check_mesh``); the
   distance to the original surface both ways.

Stages cache their results under ``--work`` (keyed by the parameters), so
a rerun after an interruption resumes. Outputs, all written atomically:
``probscap/data/scapula_reference.ply`` (binary PLY, mm, world frame),
``scapula_landmarks.json`` (Scalismo landmark JSON), ``scapula_reference.json``
(metadata, transforms and repair quality) and the pictures
``docs/images/reference_scapula_*.png``.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.metadata
import json
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from probscap._util.atomic import atomic_path, write_json
from probscap.core.landmarks import SCAPULA_LANDMARKS, Landmark, write_landmarks
from probscap.core.mesh import Mesh, check_mesh, read_mesh, write_mesh
from probscap.core.mesh.metrics import point_to_surface_distance, sample_surface
from probscap.core.mesh.quality import boundary_edges, duplicate_faces, non_manifold_edges, orientation_defects
from probscap.errors import ConvergenceError, DegenerateGeometryError, InputError, MissingDependencyError

ROOT = Path(__file__).resolve().parents[1]
STL = "models/meshes/scapula.stl"
TORSO_CHAIN = "models/torso/assets/myotorso_chain.xml"
ARM_CHAIN = "models/arm/assets/myoarm_r_chain.xml"
#: The torso chain's bodies hang from this body (``myo_sim.build.compose``: TORSO_ROOT_BODY).
ROOT_BODY = "Torso"
#: The site of the torso chain where the right-arm fragment is attached (MjSpec.attach).
ARM_ATTACH_SITE = "arm_attach_r"
SCAPULA_BODY = "scapula_r"
#: Child body of scapula_r whose origin is the glenohumeral joint centre.
GLENOHUMERAL_BODY = "scapphant_r"
#: Rotation from the MuJoCo root frame to probscap's LPS world. The myo-sim
#: world is x = patient left, y = posterior, z = superior already (the sacrum's
#: euler (pi/2, -pi/2, 0) turns the OpenSim y-up frames of the bones into it);
#: :func:`check_anatomy` verifies this on the bone itself.
R_WORLD_FROM_ROOT = np.eye(3)

DEFAULTS = dict(
    voxel=0.25,
    min_half_thickness=0.4,
    defect_radius=2.0,
    closing_radius=1.0,
    defect_winding=0.3,
    taubin_iterations=10,
    edge=2.2,
    remesh_iterations=15,
    distance_samples=200_000,
    seed=0,
)


def log(msg: str) -> None:
    print(f"[derive] {msg}", flush=True)


# ============================================================== myo-sim source and the body chain
def myosim_root() -> tuple[Path, str]:
    """The installed myo_sim package folder and its version."""
    try:
        import myo_sim
    except ImportError as exc:
        raise MissingDependencyError(
            "myo-sim is not installed; install it with `pip install 'myo-sim>=0.2.3,<0.3'`"
        ) from exc
    return Path(myo_sim.__file__).resolve().parent, importlib.metadata.version("myo-sim")


def _quat_matrix(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _axis_rotation(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def element_pose(el: ET.Element) -> np.ndarray:
    """4x4 pose (metres) of an MJCF body or site in its parent body.

    Supports ``pos`` with ``quat`` (w, x, y, z) or ``euler`` (radians, the
    compiler default sequence ``xyz``: intrinsic, R = Rx Ry Rz), the only
    forms the myo-sim chain uses; anything else raises :class:`InputError`.
    """
    for unsupported in ("axisangle", "xyaxes", "zaxis"):
        if el.get(unsupported) is not None:
            raise InputError(
                f"MJCF element {el.get('name')!r} uses `{unsupported}`, which this script does not "
                f"compose; extend element_pose"
            )
    T = np.eye(4)
    T[:3, 3] = [float(v) for v in el.get("pos", "0 0 0").split()]
    if el.get("quat") is not None:
        T[:3, :3] = _quat_matrix([float(v) for v in el.get("quat").split()])
    elif el.get("euler") is not None:
        a = [float(v) for v in el.get("euler").split()]
        T[:3, :3] = _axis_rotation(0, a[0]) @ _axis_rotation(1, a[1]) @ _axis_rotation(2, a[2])
    return T


def _path_to(root: ET.Element, name: str, tag: str) -> list[ET.Element] | None:
    for child in root:
        if child.tag == tag and child.get("name") == name:
            return [child]
        if child.tag == "body":
            sub = _path_to(child, name, tag)
            if sub is not None:
                return [child, *sub]
    return None


def body_chain(pkg: Path) -> dict:
    """Compose the scapula body's pose into the myo-sim root frame at zero joint angles.

    The composed myo-sim models (``myo_sim.build.compose``) put the torso
    chain under a root body ``Torso`` (renamed "Full Body", at ROOT_POS =
    (0, 0, 1) m in the world of most registered models) and attach the
    right-arm fragment's worldbody at the torso site ``arm_attach_r``.
    Joints at zero (MuJoCo's qpos0; no joint of the chain has a ``ref``)
    leave every body at its XML pose.

    Returns
    -------
    dict with ``T_root_from_scapula`` (4x4, metres), ``T_root_from_glenohumeral``
    (4x4, metres) and ``chain`` (the elements composed, in order).
    """
    torso = ET.parse(pkg / TORSO_CHAIN).getroot()
    arm = ET.parse(pkg / ARM_CHAIN).getroot()
    to_site = _path_to(torso, ARM_ATTACH_SITE, "site")
    to_scap = _path_to(arm, SCAPULA_BODY, "body")
    if to_site is None or to_scap is None:
        raise InputError(
            f"myo-sim XMLs no longer hold site {ARM_ATTACH_SITE!r} or body {SCAPULA_BODY!r}; update this "
            f"script for myo-sim's new layout"
        )
    for el in to_site + to_scap:
        if el.tag == "body" and any(j.get("ref") not in (None, "0") for j in el.findall("joint")):
            raise InputError(
                f"body {el.get('name')!r} has a joint with a non-zero `ref`; zero joint angles no longer "
                f"mean the XML pose"
            )
    gh = [c for c in to_scap[-1] if c.tag == "body" and c.get("name") == GLENOHUMERAL_BODY]
    if not gh:
        raise InputError(f"body {SCAPULA_BODY!r} has no child {GLENOHUMERAL_BODY!r}")
    T = np.eye(4)
    chain = [
        {
            "element": "body",
            "name": ROOT_BODY,
            "file": "(root body added by myo_sim.build.compose)",
            "pos": [0.0, 0.0, 0.0],
        }
    ]
    for el, file in [(e, TORSO_CHAIN) for e in to_site] + [(e, ARM_CHAIN) for e in to_scap]:
        T = T @ element_pose(el)
        if el is to_scap[0]:
            chain.append(
                {
                    "element": "body",
                    "name": "myoarm_r_root",
                    "pos": [0.0, 0.0, 0.0],
                    "file": "(root body of the right-arm fragment, added by myo_sim.build.compose and attached "
                    "at the site)",
                }
            )
        entry = {
            "element": el.tag,
            "name": el.get("name"),
            "file": file,
            "pos": [float(v) for v in el.get("pos", "0 0 0").split()],
        }
        for key in ("euler", "quat"):
            if el.get(key) is not None:
                entry[key] = [float(v) for v in el.get(key).split()]
        chain.append(entry)
    return {"T_root_from_scapula": T, "T_root_from_glenohumeral": T @ element_pose(gh[0]), "chain": chain}


# ============================================================== the soup
def load_soup(stl: Path, T_root_from_scapula: np.ndarray) -> tuple[Mesh, dict]:
    """The STL welded, moved to the root frame in mm, with duplicate faces resolved.

    Faces repeating the same three vertices are grouped; a group keeps one
    face with the net winding, or none when the windings cancel (a zero-
    volume fin, which the winding number does not see either).
    """
    raw = read_mesh(stl)  # welds identical corners
    v = (raw.vertices @ T_root_from_scapula[:3, :3].T + T_root_from_scapula[:3, 3]) * 1000.0
    f = raw.faces
    key = np.sort(f, axis=1)
    parity = np.where(
        ((f[:, 0] == key[:, 0]) & (f[:, 1] == key[:, 1]))
        | ((f[:, 1] == key[:, 0]) & (f[:, 2] == key[:, 1]))
        | ((f[:, 2] == key[:, 0]) & (f[:, 0] == key[:, 1])),
        1,
        -1,
    )
    groups, inverse = np.unique(key, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    net = np.bincount(inverse, weights=parity, minlength=len(groups)).astype(int)
    keep = np.zeros(len(f), bool)
    first = np.full(len(groups), -1)
    for i in range(len(f)):
        g = inverse[i]
        if first[g] < 0 and net[g] != 0 and parity[i] == np.sign(net[g]):
            first[g] = i
            keep[i] = True
    raw_mesh = Mesh(v, f)
    stats = {
        "stl_triangles": int(len(f)),
        "stl_corners": int(3 * len(f)),
        "welded_vertices": int(raw.n_vertices),
        "duplicate_faces": int(len(duplicate_faces(raw_mesh))),
        "cancelling_duplicate_groups": int(np.sum((np.bincount(inverse) > 1) & (net == 0))),
        "boundary_edges": int(len(boundary_edges(raw_mesh))),
        "non_manifold_edges": int(len(non_manifold_edges(raw_mesh))),
        "inconsistently_wound_edges": int(len(orientation_defects(raw_mesh))),
    }
    return Mesh(v, f[keep]), stats


# ============================================================== winding numbers and distances
def exact_winding_number(points: np.ndarray, tri: np.ndarray, *, chunk: int = 256) -> np.ndarray:
    """Generalised winding number (K,) of points (K, 3) w.r.t. triangles (F, 3, 3): sum of solid angles / 4 pi."""
    a, b, c = (np.ascontiguousarray(tri[:, k].T) for k in range(3))
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s : s + chunk]
        ax, ay, az = (a[i] - p[:, i, None] for i in range(3))
        bx, by, bz = (b[i] - p[:, i, None] for i in range(3))
        cx, cy, cz = (c[i] - p[:, i, None] for i in range(3))
        la = np.sqrt(ax * ax + ay * ay + az * az)
        lb = np.sqrt(bx * bx + by * by + bz * bz)
        lc = np.sqrt(cx * cx + cy * cy + cz * cz)
        det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
        den = (
            la * lb * lc
            + (ax * bx + ay * by + az * bz) * lc
            + (bx * cx + by * cy + bz * cz) * la
            + (cx * ax + cy * ay + cz * az) * lb
        )
        out[s : s + chunk] = np.arctan2(det, den).sum(axis=1)
    return out / (2.0 * np.pi)


class Grid:
    """A regular grid: ``lo`` (3,) mm, spacing ``h`` mm, shape ``n`` (3,)."""

    def __init__(self, lo, h, n):
        self.lo, self.h, self.n = np.asarray(lo, float), float(h), tuple(int(k) for k in n)

    def points(self, idx: np.ndarray) -> np.ndarray:
        return self.lo + idx * self.h


def winding_grid(soup: Mesh, grid: Grid) -> np.ndarray:
    """Winding number at every grid point, float32 of shape ``grid.n``."""
    try:
        import gpytoolbox as gpy
    except ImportError as exc:
        raise MissingDependencyError(
            "the repair needs gpytoolbox; install it with `pip install 'gpytoolbox>=0.3.8,<0.4'`"
        ) from exc
    v, f = np.array(soup.vertices), np.array(soup.faces, dtype=np.int32)  # writeable copies for the bindings
    bvh = gpy.fast_winding_number_precompute(v, f)
    n = grid.n
    W = np.empty(n, np.float32)
    ys, zs = (grid.lo[k] + grid.h * np.arange(n[k]) for k in (1, 2))
    yz = np.stack(np.meshgrid(ys, zs, indexing="ij"), -1).reshape(-1, 2)
    for i in range(n[0]):
        q = np.column_stack([np.full(len(yz), grid.lo[0] + grid.h * i), yz])
        W[i] = gpy.fast_winding_number(q, v, f, fwn_bvh=bvh).reshape(n[1], n[2])
    close = np.argwhere(np.abs(W - 0.5) < 0.05)
    if len(close):
        W[tuple(close.T)] = exact_winding_number(grid.points(close), soup.triangles)
    log(f"  {len(close)} voxels near the 0.5 threshold recomputed exactly")
    return W


def _scene(mesh: Mesh, origin: np.ndarray):
    import open3d as o3d

    s = o3d.t.geometry.RaycastingScene()
    s.add_triangles(
        np.ascontiguousarray(mesh.vertices - origin, np.float32), np.ascontiguousarray(mesh.faces, np.uint32)
    )
    return s


def _distance(scene, points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    import open3d as o3d

    out = np.empty(len(points))
    for s in range(0, len(points), 2_000_000):
        q = np.ascontiguousarray(points[s : s + 2_000_000] - origin, np.float32)
        out[s : s + 2_000_000] = scene.compute_distance(o3d.core.Tensor(q)).numpy()
    return out


def banded_distance(mesh: Mesh, grid: Grid, band: float, origin: np.ndarray, *, coarse: int = 4) -> np.ndarray:
    """Unsigned distance to ``mesh`` at grid points closer than ``band`` mm, ``band`` elsewhere (float32).

    The distance is evaluated on every ``coarse``-th grid point first; a fine
    point is evaluated only when its nearest coarse point lies within
    ``band`` plus the largest fine-to-coarse offset (distance is 1-Lipschitz).
    """
    scene = _scene(mesh, origin)
    n = np.array(grid.n)
    nc = (n - 1) // coarse + 1
    cidx = np.argwhere(np.ones(nc, bool))
    dc = _distance(scene, grid.lo + cidx * coarse * grid.h, origin).reshape(tuple(nc))
    reach = band + coarse * grid.h * np.sqrt(3) / 2 + 1e-9
    need = _upsample(dc < reach, n, coarse)
    idx = np.argwhere(need)
    d = np.full(grid.n, band, np.float32)
    d[tuple(idx.T)] = np.minimum(_distance(scene, grid.points(idx), origin), band)
    return d


def _upsample(coarse_mask: np.ndarray, n, k: int) -> np.ndarray:
    idx = [np.minimum(np.round(np.arange(n[i]) / k).astype(int), coarse_mask.shape[i] - 1) for i in range(3)]
    return coarse_mask[np.ix_(*idx)]


def face_thickness(soup: Mesh, origin: np.ndarray) -> np.ndarray:
    """Inner thickness (F,) mm of each face: the shortest inward ray hit from 4 points of the face."""
    import open3d as o3d

    scene = _scene(soup, origin)
    tri = soup.triangles - origin
    nrm = soup.face_normals()
    th = np.full(soup.n_faces, np.inf)
    for bary in ([1 / 3, 1 / 3, 1 / 3], [2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3]):
        p = np.einsum("k,fkd->fd", np.array(bary), tri)
        rays = np.ascontiguousarray(np.column_stack([p - 1e-4 * nrm, -nrm]), np.float32)
        th = np.minimum(th, scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy())
    return th


# ============================================================== the repair
def repair_field(soup: Mesh, grid: Grid, W: np.ndarray, p: dict) -> tuple[np.ndarray, dict]:
    """The implicit field (positive inside, float32 of shape ``grid.n``) whose zero set is the repaired surface."""
    import scipy.ndimage as ndi

    h = grid.h
    n = np.array(grid.n)
    origin = grid.lo + (n - 1) * h / 2
    tau = p["min_half_thickness"]
    thick = face_thickness(soup, origin)
    thin = thick < 2 * tau
    groups = np.sort(soup.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, inv, cnt = np.unique(groups, axis=0, return_inverse=True, return_counts=True)
    bad_edge_face = (cnt != 2)[inv.reshape(-1)].reshape(-1, 3).any(axis=1)
    site_faces = bad_edge_face | thin
    # defect sites on a coarse grid (k voxels per cell), dilated by the defect radius
    k = 4
    nc = (n - 1) // k + 1
    sites = np.zeros(tuple(nc), bool)
    for t in soup.triangles[site_faces]:
        m = int(np.ceil(np.linalg.norm(t - t[[1, 2, 0]], axis=1).max() / h)) + 1
        a, b = np.meshgrid(np.linspace(0, 1, m), np.linspace(0, 1, m))
        keep = a + b <= 1
        pts = t[0] + a[keep, None] * (t[1] - t[0]) + b[keep, None] * (t[2] - t[0])
        sites[tuple(np.clip(np.round((pts - grid.lo) / (k * h)).astype(int), 0, nc - 1).T)] = True
    ambiguous = (W > 0.25) & (W < 0.75)
    sites[tuple((np.argwhere(ambiguous) // k).T)] = True
    zone = _upsample(ndi.binary_dilation(sites, iterations=int(np.ceil(p["defect_radius"] / (k * h)))), n, k)

    band = max(4 * h, 2 * tau)
    d = banded_distance(soup, grid, band, origin)
    inside = W > 0.5
    # close only around the defects, one zone component at a time
    labels, n_zones = ndi.label(zone)
    r = int(np.ceil(p["closing_radius"] / h))
    ball = (
        np.sum(np.stack(np.meshgrid(*[np.arange(-r, r + 1)] * 3, indexing="ij")) ** 2, axis=0)
        <= (p["closing_radius"] / h) ** 2
    )
    added = np.zeros_like(inside)
    for j, sl in enumerate(ndi.find_objects(labels)):
        box = tuple(slice(max(s.start - r - 2, 0), min(s.stop + r + 2, n[i])) for i, s in enumerate(sl))
        own = labels[box] == j + 1
        blk = inside[box] | ((W[box] > p["defect_winding"]) & own)
        pad = r + 2
        closed = ndi.binary_closing(np.pad(blk, pad), structure=ball)[pad:-pad, pad:-pad, pad:-pad]
        added[box] |= closed & ~inside[box] & own
    classified = W > 0.5
    filled = ndi.binary_fill_holes(inside | added)
    cavities = int(np.count_nonzero(filled & ~(inside | added)))
    lab, n_pieces = ndi.label(filled)
    sizes = np.bincount(lab.reshape(-1))
    sizes[0] = 0
    inside = lab == np.argmax(sizes)
    del lab, filled
    phi = np.where(inside, d, -d).astype(np.float32)
    # where the closing, the filling or the choice of the largest piece changed a voxel's side,
    # its distance to the soup says nothing about the new surface: put it half a voxel inside/outside
    flipped = inside != classified
    phi[flipped & inside] = np.maximum(phi[flipped & inside], h / 2)
    phi[flipped & ~inside] = np.minimum(phi[flipped & ~inside], -h / 2)
    del classified, flipped
    # thicken the thin sheets: union with a tube of radius tau around the thin faces
    if thin.any():
        d_thin = banded_distance(Mesh(soup.vertices, soup.faces[thin]), grid, tau + 2 * h, origin)
        near = d_thin < tau + 2 * h
        phi[near] = np.maximum(phi[near], tau - d_thin[near])
    stats = {
        "thin_faces": int(thin.sum()),
        "defect_site_faces": int(site_faces.sum()),
        "ambiguous_voxels": int(ambiguous.sum()),
        "defect_zone_voxels": int(zone.sum()),
        "defect_zones": int(n_zones),
        "voxels_added_by_closing": int(added.sum()),
        "cavity_voxels_filled": cavities,
        "inside_pieces_before_keeping_largest": int(n_pieces),
        "face_thickness_mm_percentiles_0_1_5_50": [
            float(x) for x in np.percentile(thick[np.isfinite(thick)], [0, 1, 5, 50])
        ],
    }
    return phi, stats


def _largest_component(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    n = len(v)
    adj = sp.coo_matrix((np.ones(3 * len(f)), (f.reshape(-1), f[:, [1, 2, 0]].reshape(-1))), shape=(n, n))
    _, lab = connected_components(adj, directed=False)
    keep = lab == np.argmax(np.bincount(lab))
    f = f[keep[f[:, 0]]]
    used = np.unique(f)
    remap = np.full(n, -1)
    remap[used] = np.arange(len(used))
    return v[used], remap[f]


def surface_from_field(phi: np.ndarray, grid: Grid, p: dict) -> Mesh:
    """Marching cubes, largest component, Taubin smoothing and isotropic remeshing."""
    import gpytoolbox as gpy
    import open3d as o3d
    from skimage.measure import marching_cubes

    v, f, _, _ = marching_cubes(phi, 0.0, spacing=(grid.h,) * 3, allow_degenerate=False)
    # work about the grid's centre (small coordinates for the float32 and the iterative steps below)
    origin = (np.array(grid.n) - 1) * grid.h / 2
    v = v.astype(np.float64) - origin
    f = f.astype(np.int64)
    v, f = _largest_component(v, f)
    if Mesh(v, f).volume() < 0:
        f = f[:, ::-1].copy()
    log(f"  marching cubes: {len(v)} vertices, {len(f)} faces")
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32)))
    m = m.filter_smooth_taubin(number_of_iterations=p["taubin_iterations"])
    v = np.asarray(m.vertices)
    # Botsch-Kobbelt remeshing straight from the smoothed marching-cubes surface (about a minute): quadric
    # decimation first (Open3D, fast-simplification, libigl's qslim) leaves non-manifold edges or
    # self-intersections where the blade is thin
    v3, f3 = gpy.remesh_botsch(
        np.array(v), np.ascontiguousarray(f), i=p["remesh_iterations"], h=p["edge"], project=True
    )
    v3, f3 = _largest_component(np.asarray(v3, np.float64), np.asarray(f3, np.int64))
    log(f"  remeshed: {len(v3)} vertices, {len(f3)} faces")
    return Mesh(v3 + origin + grid.lo, f3)


def mesh_report(mesh: Mesh) -> dict:
    """Topology and edge statistics; raises when the mesh is not a closed, outward, genus-0 manifold."""
    report = check_mesh(mesh)
    if not report.passed:
        raise ConvergenceError(
            "the repaired mesh fails check_mesh: " + "; ".join(report.reasons) + "; change the repair parameters"
        )
    edges = mesh.edges()
    lengths = np.linalg.norm(mesh.vertices[edges[:, 0]] - mesh.vertices[edges[:, 1]], axis=1)
    euler = mesh.n_vertices - len(edges) + mesh.n_faces
    if euler != 2 or not mesh.is_watertight():
        raise ConvergenceError(
            f"the repaired mesh has Euler characteristic {euler} (genus {(2 - euler) // 2}); raise "
            f"--closing-radius or --min-half-thickness"
        )
    return {
        "n_vertices": mesh.n_vertices,
        "n_faces": mesh.n_faces,
        "euler_characteristic": int(euler),
        "genus": 0,
        "watertight": True,
        "components": 1,
        "self_intersections": 0,
        "area_mm2": mesh.area(),
        "volume_mm3": mesh.volume(),
        "edge_length_mm": {
            "mean": float(lengths.mean()),
            "sd": float(lengths.std()),
            "cv": float(lengths.std() / lengths.mean()),
            "min": float(lengths.min()),
            "p5": float(np.percentile(lengths, 5)),
            "p95": float(np.percentile(lengths, 95)),
            "max": float(lengths.max()),
        },
        "aspect_ratio_radius_ratio": report.to_dict()["aspect_ratio"],
    }


def _stats(d: np.ndarray) -> dict:
    return {
        "mean": float(d.mean()),
        "p50": float(np.median(d)),
        "p95": float(np.percentile(d, 95)),
        "p99": float(np.percentile(d, 99)),
        "max": float(d.max()),
        "within_0.5mm": float(np.mean(d <= 0.5)),
        "n": int(len(d)),
    }


def repair_distances(repaired: Mesh, soup: Mesh, n: int, rng: int) -> dict:
    """Distances (mm) between the repaired and the original surface, both ways, on area-uniform samples."""
    gen = np.random.default_rng(rng)
    to_orig = point_to_surface_distance(sample_surface(repaired, n, rng=gen), soup)
    to_rep = point_to_surface_distance(sample_surface(soup, n, rng=gen), repaired)
    verts = point_to_surface_distance(soup.vertices, repaired)
    return {
        "repaired_to_original": _stats(to_orig),
        "original_to_repaired": _stats(to_rep),
        "original_vertices_to_repaired": _stats(verts),
    }


# ============================================================== landmarks
def blade_frame(v: np.ndarray) -> dict:
    """Plane of the blade (fit to the lowest 35 % of the vertices) and its in-plane axes.

    ``normal`` points posteriorly (+y), ``superior`` is +z projected into the
    plane, ``medial`` completes them and points to +x (medial for a right
    scapula in LPS).
    """
    low = v[v[:, 2] < np.percentile(v[:, 2], 35)]
    c = low.mean(axis=0)
    _, _, vt = np.linalg.svd(low - c)
    n = vt[2] if vt[2, 1] > 0 else -vt[2]
    sup = np.array([0.0, 0.0, 1.0]) - n[2] * n
    sup /= np.linalg.norm(sup)
    med = np.cross(n, sup)
    med = med if med[0] > 0 else -med
    return {"centre": c, "normal": n, "superior": sup, "medial": med}


def pick_landmarks(mesh: Mesh, glenohumeral: np.ndarray) -> tuple[dict, dict]:
    """Landmark vertex ids by the rules of :data:`LANDMARK_RULES` (world frame, right scapula)."""
    v = mesh.vertices
    nrm = mesh.vertex_normals()
    x, y, z = v.T
    frame = blade_frame(v)
    rel = v - frame["centre"]
    h, s, m = rel @ frame["normal"], rel @ frame["superior"], rel @ frame["medial"]
    ids = {"A": int(np.argmin(z)), "E": int(np.argmax(z)), "C": int(np.argmin(y))}
    # glenoid fossa: the surface facing the glenohumeral centre, nearest to it, facing laterally
    r = v - glenohumeral
    dist = np.linalg.norm(r, axis=1)
    facing = -np.einsum("ij,ij->i", nrm, r) / dist
    glenoid = (dist < dist.min() + 10.0) & (facing > 0.8) & (nrm[:, 0] < -0.5)
    if glenoid.sum() < 20:
        raise DegenerateGeometryError(
            f"only {int(glenoid.sum())} vertices face the glenohumeral centre; the glenoid was not found"
        )
    gi = np.flatnonzero(glenoid)
    ids["B"] = int(gi[np.argmin(z[gi])])
    above = np.flatnonzero(z > z[gi].max() + 5.0)
    ids["D"] = int(above[np.argmin(x[above])])
    # medial border: the most medial vertex of each 2 mm band of the blade's superior axis
    bands = np.floor(s / 2.0).astype(int)
    border = np.array([np.flatnonzero(bands == b)[np.argmax(m[bands == b])] for b in np.unique(bands)])
    # spine crest: the most posterior vertex of each 3 mm band of the medial axis, above the glenoid
    s_g = (glenohumeral - frame["centre"]) @ frame["superior"]
    m_g = (glenohumeral - frame["centre"]) @ frame["medial"]
    up = np.flatnonzero(s > s_g)
    cb = np.floor(m[up] / 3.0).astype(int)
    crest = np.array([up[cb == b][np.argmax(h[up[cb == b]])] for b in np.unique(cb)])
    m_border = m[border].max()
    spine = crest[(h[crest] >= 0.5 * h[crest].max()) & (m[crest] > m_g + 25.0) & (m[crest] < m_border)]
    if len(spine) < 5:
        raise DegenerateGeometryError(
            f"only {len(spine)} points of the spine crest found; the spine rule needs a visible spine"
        )
    slope, intercept = np.polyfit(m[spine], s[spine], 1)
    upper = border[s[border] > np.median(s)]
    ids["F"] = int(upper[np.argmin(np.abs(s[upper] - (intercept + slope * m[upper])))])
    diag = {
        "blade_frame": {k: np.round(val, 6).tolist() for k, val in frame.items()},
        "glenoid_vertices": int(glenoid.sum()),
        "glenoid_centroid": v[glenoid].mean(axis=0).tolist(),
        "spine_crest_points": int(len(spine)),
        "spine_line_superior_mm_vs_medial_mm": [float(slope), float(intercept)],
        "medial_border_vertices": int(len(border)),
    }
    return {k: ids[k] for k in "ABCDEF"}, diag


LANDMARK_RULES = {
    "A": "inferior angle: the most inferior vertex (smallest z).",
    "B": "infraglenoid rim: the most inferior vertex of the glenoid fossa, the fossa being the vertices within 10 mm "
    "of the nearest "
    "approach to the glenohumeral centre (body scapphant_r) whose normals face that centre (cosine > 0.8) and point "
    "laterally (n_x < -0.5).",
    "C": "coracoid tip: the most anterior vertex (smallest y).",
    "D": "acromion tip: the most lateral vertex (smallest x) more than 5 mm above the top of the glenoid fossa.",
    "E": "superior angle: the most superior vertex (largest z).",
    "F": "root of the spine: the medial-border vertex (the most medial vertex of each 2 mm band along the blade's "
    "superior axis, upper half) "
    "nearest to the spine-crest line, a straight line fit (in the blade plane) to the most posterior vertex of each 3 "
    "mm band along the "
    "blade's medial axis above the glenohumeral centre, keeping crest points at least half the crest's height and 25 "
    "mm medial of that "
    "centre (the acromion left out).",
}


def check_anatomy(mesh: Mesh, ids: dict, glenohumeral: np.ndarray) -> dict:
    """Verify the world frame on the bone: glenoid lateral (-x), acromion superior, coracoid and costal surface
    anterior (-y)."""
    v = mesh.vertices
    p = {k: v[i] for k, i in ids.items()}
    frame = blade_frame(v)
    checks = {
        "glenohumeral centre lateral (x smaller) of the centroid by > 20 mm": glenohumeral[0] < v[:, 0].mean() - 20.0,
        "B and D lateral of A, E and F": max(p["B"][0], p["D"][0]) < min(p["A"][0], p["E"][0], p["F"][0]),
        "E above F above A": p["E"][2] > p["F"][2] > p["A"][2],
        "D above B": p["D"][2] > p["B"][2],
        "coracoid tip C anterior (y smaller) of B, F and the centroid": p["C"][1]
        < min(p["B"][1], p["F"][1], v[:, 1].mean()),
        "spine side posterior: blade normal towards the spine has y > 0": frame["normal"][1] > 0
        and ((p["F"] - frame["centre"]) @ frame["normal"]) > -5.0,
    }
    failed = [k for k, ok in checks.items() if not ok]
    if failed:
        raise DegenerateGeometryError("the world frame or the landmarks fail anatomical checks: " + "; ".join(failed))
    return {k: bool(ok) for k, ok in checks.items()}


# ============================================================== pictures
VIEWS = {  # name: (direction the camera looks along, image-up direction), world frame
    "anterior": ((0, 1, 0), (0, 0, 1)),
    "posterior": ((0, -1, 0), (0, 0, 1)),
    "lateral": ((1, 0, 0), (0, 0, 1)),
    "medial": ((-1, 0, 0), (0, 0, 1)),
    "superior": ((0, 0, -1), (0, -1, 0)),
    "inferior": ((0, 0, 1), (0, -1, 0)),
}
AXIS_NAMES = {
    (1, 0, 0): "+x medial (L)",
    (-1, 0, 0): "-x lateral (R)",
    (0, 1, 0): "+y posterior",
    (0, -1, 0): "-y anterior",
    (0, 0, 1): "+z superior",
    (0, 0, -1): "-z inferior",
}


class Camera:
    """Orthographic ray casting of a mesh (Open3D), ``res`` px square covering ``size`` mm."""

    def __init__(self, view, up, *, size=170.0, res=600, centre=(0.0, 0.0, 0.0)):
        self.view = np.asarray(view, float)
        self.up = np.asarray(up, float)
        self.right = np.cross(self.view, self.up)
        self.size, self.res, self.centre = size, res, np.asarray(centre, float)

    def cast(self, mesh: Mesh) -> dict:
        import open3d as o3d

        s = (np.arange(self.res) + 0.5) / self.res * self.size - self.size / 2
        u, w = np.meshgrid(s, -s)
        org = self.centre + u[..., None] * self.right + w[..., None] * self.up - self.view * self.size
        rays = np.concatenate([org, np.broadcast_to(self.view, org.shape)], axis=-1).astype(np.float32)
        scene = _scene(mesh, np.zeros(3))
        a = scene.cast_rays(o3d.core.Tensor(rays))
        t = a["t_hit"].numpy()
        n = a["primitive_normals"].numpy()
        hit = np.isfinite(t)
        return {
            "t": t,
            "hit": hit,
            "face": np.where(hit, a["primitive_ids"].numpy().astype(np.int64), -1),
            "shade": np.where(hit, 0.3 + 0.7 * np.abs(n @ self.view), 1.0),
        }

    def project(self, p: np.ndarray) -> tuple[float, float, float]:
        d = np.asarray(p) - self.centre
        col = (d @ self.right + self.size / 2) / self.size * self.res - 0.5
        row = (self.size / 2 - d @ self.up) / self.size * self.res - 0.5
        return col, row, d @ self.view + self.size


def _axes_note(ax, cam: Camera) -> None:
    right = AXIS_NAMES[tuple(int(k) for k in cam.right)]
    up = AXIS_NAMES[tuple(int(k) for k in cam.up)]
    ax.annotate("", xy=(0.20, 0.04), xytext=(0.04, 0.04), xycoords="axes fraction", arrowprops=dict(arrowstyle="->"))
    ax.annotate("", xy=(0.04, 0.20), xytext=(0.04, 0.04), xycoords="axes fraction", arrowprops=dict(arrowstyle="->"))
    ax.text(0.21, 0.04, right, transform=ax.transAxes, va="center", fontsize=9)
    ax.text(0.04, 0.21, up, transform=ax.transAxes, ha="center", fontsize=9)


def render_views(mesh: Mesh, ids: dict, glenohumeral: np.ndarray, out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    offsets = {"A": (8, 10), "B": (8, 12), "C": (8, -8), "D": (8, -10), "E": (8, -8), "F": (8, -8)}
    for name, (view, up) in VIEWS.items():
        cam = Camera(view, up)
        r = cam.cast(mesh)
        img = np.stack([r["shade"] * 0.95, r["shade"] * 0.9, r["shade"] * 0.82], axis=-1)
        img[~r["hit"]] = 1.0
        fig, ax = plt.subplots(figsize=(6.4, 6.4), dpi=100)
        ax.imshow(img, interpolation="bilinear")
        for key, vid in ids.items():
            col, row, depth = cam.project(mesh.vertices[vid])
            ri, ci = int(round(row)), int(round(col))
            win = r["t"][max(ri - 2, 0) : ri + 3, max(ci - 2, 0) : ci + 3]
            # mm: a silhouette vertex counts as seen
            visible = depth <= np.min(np.where(np.isfinite(win), win, np.inf)) + 2.5
            colour = "#c00000" if visible else "#2060c0"
            ax.plot(col, row, "o", ms=8, mfc=colour if visible else "none", mec=colour, mew=2)
            dx, dy = offsets[key]
            ax.annotate(
                f"{key}" + ("" if visible else " (behind)"),
                (col, row),
                xytext=(dx, dy),
                textcoords="offset points",
                color=colour,
                fontsize=12,
                fontweight="bold",
            )
        col, row, _ = cam.project(glenohumeral)
        ax.plot(col, row, "+", color="#208020", ms=12, mew=2)
        ax.set_title(f"reference scapula (right), {name} view", fontsize=11)
        ax.set_xticks([])
        ax.set_yticks([])
        _axes_note(ax, cam)
        fig.text(
            0.5,
            0.02,
            "red: landmark in view, blue ring: behind the bone, green +: glenohumeral centre",
            ha="center",
            fontsize=8,
        )
        path = out_dir / f"reference_scapula_{name}.png"
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=100, bbox_inches="tight")
        plt.close(fig)
        paths.append(path)
    return paths


def render_repair(soup: Mesh, mesh: Mesh, soup_stats: dict, out_dir: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d_vert = point_to_surface_distance(mesh.vertices, soup)
    d_face = d_vert[mesh.faces].mean(axis=1)
    cmap = plt.get_cmap("YlOrRd")
    vmax = 1.0
    edges, counts = np.unique(
        np.sort(soup.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0, return_counts=True
    )
    fig, axes = plt.subplots(2, 3, figsize=(15, 10.5), dpi=80, gridspec_kw={"wspace": 0.05, "hspace": 0.12})
    for j, name in enumerate(("anterior", "posterior", "lateral")):
        cam = Camera(*VIEWS[name])
        r = cam.cast(soup)
        img = np.stack([r["shade"]] * 3, axis=-1) * [0.95, 0.9, 0.82]
        img[~r["hit"]] = 1.0
        ax = axes[0, j]
        ax.imshow(img, interpolation="bilinear")
        for e, colour in ((edges[counts == 1], "#d00000"), (edges[counts > 2], "#0040ff")):
            for a, b in e:
                (c1, r1, _), (c2, r2, _) = cam.project(soup.vertices[a]), cam.project(soup.vertices[b])
                ax.plot([c1, c2], [r1, r2], color=colour, lw=2.5)
        ax.set_title(
            f"myo-sim scapula.stl, {name}" + ("\nred: open edges, blue: non-manifold edges" if j == 0 else ""),
            fontsize=10,
        )
        r = cam.cast(mesh)
        col = cmap(np.clip(d_face / vmax, 0, 1))[:, :3]
        img = np.ones(r["t"].shape + (3,))
        img[r["hit"]] = col[r["face"][r["hit"]]] * r["shade"][r["hit"]][:, None]
        axes[1, j].imshow(img, interpolation="bilinear")
        axes[1, j].set_title(
            f"repaired, {name}" + ("\ncolour: distance of each vertex to scapula.stl" if j == 0 else ""), fontsize=10
        )
        for ax in axes[:, j]:
            ax.set_xticks([])
            ax.set_yticks([])
            _axes_note(ax, cam)
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, vmax))
    fig.colorbar(
        sm, ax=axes.ravel().tolist(), shrink=0.5, pad=0.02, label=f"distance to scapula.stl, mm (clipped at {vmax:g})"
    )
    fig.suptitle(
        f"{soup_stats['stl_triangles']} STL triangles, {soup_stats['welded_vertices']} welded vertices, "
        f"{soup_stats['boundary_edges']} open and {soup_stats['non_manifold_edges']} non-manifold edges  ->  "
        f"closed genus-0 manifold of {mesh.n_vertices} vertices",
        fontsize=11,
    )
    path = out_dir / "reference_scapula_repair.png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, bbox_inches="tight")
    plt.close(fig)
    return path


# ============================================================== driver
def _cached(work: Path, name: str, key: str, compute):
    path = work / f"{name}-{key}.npz"
    if path.is_file():
        log(f"{name}: cached ({path.name})")
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    t0 = time.perf_counter()
    out = compute()
    out["seconds"] = np.array(time.perf_counter() - t0)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **out)
    log(f"{name}: {float(out['seconds']):.1f} s")
    return out


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _versions() -> dict:
    out = {"python": sys.version.split()[0]}
    for dist in ("numpy", "scipy", "scikit-image", "open3d", "gpytoolbox", "trimesh", "myo-sim"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = None
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--out", type=Path, default=ROOT / "probscap" / "data", help="folder for the mesh, landmark and metadata files"
    )
    ap.add_argument("--images", type=Path, default=ROOT / "docs" / "images", help="folder for the pictures")
    ap.add_argument(
        "--work", type=Path, default=ROOT / "build" / "reference_scapula", help="cache of the stages (resumable)"
    )
    ap.add_argument(
        "--voxel", type=float, default=DEFAULTS["voxel"], help="grid spacing of the winding-number classification, mm"
    )
    ap.add_argument(
        "--min-half-thickness",
        type=float,
        default=DEFAULTS["min_half_thickness"],
        help="sheets thinner than twice this (mm) are thickened to twice this",
    )
    ap.add_argument(
        "--defect-radius", type=float, default=DEFAULTS["defect_radius"], help="reach of the defect zones, mm"
    )
    ap.add_argument(
        "--closing-radius", type=float, default=DEFAULTS["closing_radius"], help="ball of the morphological closing, mm"
    )
    ap.add_argument(
        "--defect-winding",
        type=float,
        default=DEFAULTS["defect_winding"],
        help="inside threshold of the winding number in defect zones",
    )
    ap.add_argument("--taubin-iterations", type=int, default=DEFAULTS["taubin_iterations"])
    ap.add_argument(
        "--edge", type=float, default=DEFAULTS["edge"], help="target edge length of the isotropic remeshing, mm"
    )
    ap.add_argument("--remesh-iterations", type=int, default=DEFAULTS["remesh_iterations"])
    ap.add_argument(
        "--distance-samples",
        type=int,
        default=DEFAULTS["distance_samples"],
        help="surface samples for the distance report",
    )
    ap.add_argument(
        "--seed", type=int, default=DEFAULTS["seed"], help="seed of the surface samples of the distance report"
    )
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    p = {k: getattr(args, k) for k in DEFAULTS}
    t_start = time.perf_counter()
    pkg, version = myosim_root()
    stl = pkg / STL
    if not stl.is_file():
        raise InputError(f"{stl}: not found in the installed myo-sim {version}")
    sha = _sha256(stl)
    chain = body_chain(pkg)
    soup, soup_stats = load_soup(stl, chain["T_root_from_scapula"])
    gh_root_mm = chain["T_root_from_glenohumeral"][:3, 3] * 1000.0
    log(f"myo-sim {version}, {stl.name} sha256 {sha[:12]}..., soup {soup_stats}")

    h = p["voxel"]
    lo = soup.vertices.min(axis=0) - 4 * h
    n = np.ceil((soup.vertices.max(axis=0) + 4 * h - lo) / h).astype(int) + 1
    grid = Grid(lo, h, n)
    args.work.mkdir(parents=True, exist_ok=True)
    key_w = hashlib.sha256(f"{sha}{h}{chain['T_root_from_scapula'].tobytes().hex()}".encode()).hexdigest()[:12]
    log(f"grid {grid.n} = {np.prod(n) / 1e6:.0f} M voxels of {h} mm")
    winding = _cached(args.work, "winding", key_w, lambda: {"W": winding_grid(soup, grid)})
    t_wind = float(winding["seconds"])
    key_r = hashlib.sha256(f"{key_w}{sorted(p.items())}".encode()).hexdigest()[:12]

    def repair():
        phi, stats = repair_field(soup, grid, winding["W"], p)
        log(f"  field: {stats}")
        mesh = surface_from_field(phi, grid, p)
        return {"v": mesh.vertices, "f": mesh.faces, "stats": np.array(json.dumps(stats))}

    rep = _cached(args.work, "repair", key_r, repair)
    t_rep = float(rep["seconds"])
    winding.clear()  # the grid's memory
    repair_stats = json.loads(str(rep["stats"]))
    root_mesh = Mesh(rep["v"], rep["f"])

    # the world frame: rotate (identity, verified below) and centre the bounding box
    centre = R_WORLD_FROM_ROOT @ root_mesh.bounds().mean(axis=0)
    T_world_from_root = np.eye(4)
    T_world_from_root[:3, :3] = R_WORLD_FROM_ROOT
    T_world_from_root[:3, 3] = -centre
    # the PLY stores float32 coordinates: round now, so the landmarks and statistics describe the shipped file exactly
    mesh = Mesh(
        root_mesh.transformed(T_world_from_root).vertices.astype(np.float32).astype(np.float64), root_mesh.faces
    )
    soup_w = soup.transformed(T_world_from_root)
    gh = T_world_from_root[:3, :3] @ gh_root_mm + T_world_from_root[:3, 3]

    t_checks = time.perf_counter()
    log("checking the mesh")
    quality = mesh_report(mesh)
    if not 4000 <= mesh.n_vertices <= 10000:
        raise ConvergenceError(f"{mesh.n_vertices} vertices, outside 4000-10000; change --edge (now {p['edge']} mm)")
    log(
        f"  {quality['n_vertices']} vertices, edge {quality['edge_length_mm']['mean']:.3f} mm, cv "
        f"{quality['edge_length_mm']['cv']:.3f}"
    )
    distances = repair_distances(mesh, soup_w, p["distance_samples"], p["seed"])
    log(f"  repaired->original {distances['repaired_to_original']}")
    log(f"  original->repaired {distances['original_to_repaired']}")
    ids, diag = pick_landmarks(mesh, gh)
    anatomy = check_anatomy(mesh, ids, gh)
    log(f"landmarks {ids}")

    T_world_from_scapula = T_world_from_root.copy()
    T_world_from_scapula[:3, :3] = T_world_from_root[:3, :3] @ chain["T_root_from_scapula"][:3, :3]
    T_world_from_scapula[:3, 3] = (
        T_world_from_root[:3, :3] @ (chain["T_root_from_scapula"][:3, 3] * 1000.0) + T_world_from_root[:3, 3]
    )

    out = args.out
    ply = write_mesh(mesh, out / "scapula_reference.ply")
    lms = [
        Landmark(k, mesh.vertices[i], f"{SCAPULA_LANDMARKS[k]} (vertex {i} of scapula_reference.ply)")
        for k, i in ids.items()
    ]
    write_landmarks(out / "scapula_landmarks.json", lms)
    log("rendering pictures")
    images = render_views(mesh, ids, gh, args.images)
    images.append(render_repair(soup_w, mesh, soup_stats, args.images))
    meta = {
        "description": "probscap reference scapula (right): the myo-sim scapula.stl repaired into a closed genus-0 "
        "2-manifold, "
        "in probscap's world frame (LPS mm: x patient-left, y posterior, z superior; origin at the centre of this "
        "mesh's bounding box)",
        "files": {"mesh": ply.name, "landmarks": "scapula_landmarks.json"},
        "landmark_ids": ids,
        "landmark_names": {k: SCAPULA_LANDMARKS[k] for k in ids},
        "landmark_rules": LANDMARK_RULES,
        "landmark_diagnostics": diag,
        "anatomical_checks": anatomy,
        "source": {
            "package": "myo-sim",
            "version": version,
            "file": "myo_sim/" + STL,
            "sha256": sha,
            "license": "Apache-2.0 (the derived mesh is a derivative work of it)",
            "units": "m",
            "defects": soup_stats,
        },
        "frame": {
            "world": "probscap LPS, mm",
            "myosim_root": f"frame of the root body {ROOT_BODY!r} of the myo-sim torso chain (named 'Full Body' in "
            f"models composed by "
            "myo_sim.build.compose, which place it at ROOT_POS = (0, 0, 1) m in their world); its axes are x left, y "
            "posterior, z up",
            "T_world_from_myosim_root": T_world_from_root,
            "T_world_from_myosim_root_usage": "p_world_mm = T[:3, :3] @ (1000 * p_root_m) + T[:3, 3]; i.e. scale the "
            "myo-sim root-frame "
            "coordinates (metres) to mm, then apply this rigid 4x4 transform",
            "scale_myosim_to_mm": 1000.0,
            "T_myosim_root_from_scapula_body_m": chain["T_root_from_scapula"],
            "T_world_from_scapula_stl": T_world_from_scapula,
            "T_world_from_scapula_stl_usage": "p_world_mm = T[:3, :3] @ (1000 * p_stl_m) + T[:3, 3] for the vertices "
            "of scapula.stl",
            "joint_angles": "all zero (MuJoCo qpos0); no joint of the chain has a ref",
            "body_chain": chain["chain"],
            "glenohumeral_centre_world_mm": gh,
            "glenohumeral_centre_source": f"origin of body {GLENOHUMERAL_BODY!r}, child of {SCAPULA_BODY!r}",
            "rotation_root_to_world": "identity: myo-sim's world already has x = patient left, y = posterior, z = "
            "superior "
            "(checked on the bone: see anatomical_checks)",
        },
        "mesh": quality,
        "repair": {
            "method": "winding-number inside/outside on a grid, closing only around the defects, thin sheets "
            "thickened, marching cubes, "
            "Taubin smoothing, Botsch-Kobbelt isotropic remeshing",
            "parameters": p,
            "grid": {"lower_corner_root_mm": grid.lo, "shape": list(grid.n), "voxel_mm": h},
            "field": repair_stats,
            "distance_mm": distances,
            "distance_note": "repaired_to_original: area-uniform samples of the repaired surface to the STL surface; "
            "original_to_repaired: "
            "samples of the STL surface to the repaired one. The STL has surface inside the bone (the glued-on "
            "coracoid patch runs "
            "into the process), which the closed surface cannot follow; those samples give the large maxima of "
            "original_to_repaired.",
            "seconds": {
                "winding_numbers": t_wind,
                "rest_of_repair": t_rep,
                "checks_landmarks_pictures": time.perf_counter() - t_checks,
                "note": "measured on the run that filled the stage cache (2 shared cores); a cached rerun "
                "takes seconds",
            },
        },
        "script": "scripts/derive_reference_scapula.py",
        "command": "python scripts/derive_reference_scapula.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "software": _versions(),
        "images": [str(Path("docs/images") / q.name) for q in images],
    }
    write_json(out / "scapula_reference.json", meta)
    log(
        f"wrote {ply}, {out / 'scapula_landmarks.json'}, {out / 'scapula_reference.json'} and {len(images)} pictures "
        f"in {time.perf_counter() - t_start:.0f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
