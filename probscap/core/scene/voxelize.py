"""Meshes to voxel volumes in a common bounding box, and occupancy to Hounsfield units.

Voxelization is by ray parity along the grid axes (the "ray stabbing" of
F. S. Nooruddin and G. Turk, "Simplification and repair of polygonal models
using volumetric techniques", IEEE TVCG 9(2), 2003): every column of voxel
centres along an axis is a ray; its crossings with the triangles are found
by a 2D point-in-triangle test in the plane across that axis, each crossing
adds +1 (entering: the face looks back along the ray) or -1 (leaving), and a
voxel centre is inside where the running sum is positive. The point-in-
triangle test evaluates every edge function in one canonical order of the
edge's end points and breaks ties with a top-left rule, so a column through
a shared edge or vertex is counted exactly once; a voxel centre exactly on
the surface is inside where the outward normal points to negative
coordinates, along every axis alike, so the votes below agree there too.

This tolerates small defects: a column that passes through a hole has
crossings that do not sum to zero, and its vote along that axis is dropped.
Each voxel takes the majority of the votes along x, y and z that remain
(the plain mean of all three where none remains). Closed meshes give the
same answer along every axis.

``supersample = s`` voxelizes on a grid ``s`` times finer along each axis
and averages ``s**3`` sub-voxels: the volume then holds the fraction of each
voxel inside the mesh (partial volume), which makes line integrals through
it converge to those of the mesh as the spacing shrinks.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from probscap._util.validation import as_array, check_positive
from probscap.core.mesh.mesh import Mesh
from probscap.core.scene.volume import Volume, check_volume_memory
from probscap.errors import InputError

__all__ = ["grid_for_box", "voxelize_mesh", "voxelize_meshes", "occupancy_to_hu", "common_box"]

# for the parity axis a, the two axes across it in right-handed cyclic order
_ACROSS = {0: (1, 2), 1: (2, 0), 2: (0, 1)}


def common_box(meshes: Sequence[Mesh], *, margin: float = 0.0) -> np.ndarray:
    """The axis-aligned box (2, 3) mm around all ``meshes``, grown by ``margin`` mm on every side."""
    if not meshes:
        raise InputError("parameter `meshes` is empty; give at least one mesh")
    lo = np.min([m.vertices.min(axis=0) for m in meshes], axis=0) - margin
    hi = np.max([m.vertices.max(axis=0) for m in meshes], axis=0) + margin
    return np.stack([lo, hi])


def grid_for_box(box, spacing) -> tuple[np.ndarray, tuple[int, int, int], np.ndarray]:
    """Voxels that tile ``box``: the centre of voxel (0, 0, 0), the shape and the spacing.

    Parameters
    ----------
    box : array_like of shape (2, 3), mm
        Minimum and maximum corner.
    spacing : float or array_like of shape (3,), mm

    Returns
    -------
    origin : ndarray of shape (3,), mm
    shape : tuple of 3 int
        ``ceil(extent / spacing)`` voxels per axis (at least 1).
    spacing : ndarray of shape (3,), mm
    """
    box = as_array(box, "box", shape=(2, 3))
    if np.any(box[1] <= box[0]):
        raise InputError(
            f"parameter `box` must have max > min on every axis, got min {box[0].tolist()} and max {box[1].tolist()}"
        )
    sp = np.broadcast_to(np.asarray(spacing, dtype=float), (3,)).copy()
    for s in sp:
        check_positive(s, "spacing")
    extent = box[1] - box[0]
    shape = tuple(int(max(1, np.ceil(e / s - 1e-9))) for e, s in zip(extent, sp))
    origin = box[0] + 0.5 * sp
    return origin, shape, sp


def _axis_parity(tri: np.ndarray, shape: tuple[int, int, int], axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Inside test of every voxel centre by parity along ``axis``.

    ``tri`` holds triangle corners (F, 3, 3) in voxel index units (voxel
    centres at integers). Returns ``inside`` (bool, ``shape``) and
    ``consistent`` (bool, the shape without ``axis``: the column's crossings
    sum to zero).
    """
    b, c = _ACROSS[axis]
    nb, nc, na = shape[b], shape[c], shape[axis]
    P = tri[:, :, [b, c]]  # (F, 3, 2)
    depth = tri[:, :, axis]  # (F, 3)
    e1 = P[:, 1] - P[:, 0]
    e2 = P[:, 2] - P[:, 0]
    area2 = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    keep = area2 != 0
    P, depth, area2 = P[keep], depth[keep], area2[keep]
    sigma = np.sign(area2)
    lo = np.ceil(P.min(axis=1)).astype(np.int64)
    hi = np.floor(P.max(axis=1)).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [nb - 1, nc - 1])
    cnt_b = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    cnt_c = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    counts = cnt_b * cnt_c
    winding = np.zeros((nb, nc, na + 1), dtype=np.int32)
    total = int(counts.sum())
    if total:
        tid = np.repeat(np.arange(len(P)), counts)
        local = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
        ib = lo[tid, 0] + local // cnt_c[tid]
        ic = lo[tid, 1] + local % cnt_c[tid]
        p = np.stack([ib, ic], axis=1).astype(np.float64)
        T = P[tid]
        s = sigma[tid]
        inside = np.ones(total, dtype=bool)
        lam = np.empty((total, 3))
        for k in range(3):
            A, B = T[:, k], T[:, (k + 1) % 3]
            # canonical order of the end points, so a shared edge gets exactly negated values
            swap = (A[:, 0] > B[:, 0]) | ((A[:, 0] == B[:, 0]) & (A[:, 1] > B[:, 1]))
            p0 = np.where(swap[:, None], B, A)
            p1 = np.where(swap[:, None], A, B)
            kappa = np.where(swap, -1.0, 1.0)
            d = p1 - p0
            E = kappa * (d[:, 0] * (p[:, 1] - p0[:, 1]) - d[:, 1] * (p[:, 0] - p0[:, 0]))
            Es = s * E
            # ties: a point on an edge belongs to the triangle whose outward edge normal points to
            # -b (or, for an edge along b, to -c) -- the same rule as along the axis, where a voxel
            # centre exactly on an entering face is inside and on a leaving face outside
            ccw = s[:, None] * (B - A)  # edge direction when the triangle runs counter-clockwise
            owns = (ccw[:, 1] < 0) | ((ccw[:, 1] == 0) & (ccw[:, 0] > 0))
            inside &= (Es > 0) | ((Es == 0) & owns)
            lam[:, (k + 2) % 3] = E  # edge k is opposite corner k+2
        sel = np.nonzero(inside)[0]
        if len(sel):
            w = lam[sel] / area2[tid[sel]][:, None]
            dz = depth[tid[sel]]
            # relative to corner 0, so a face across the axis gets its depth exactly
            z = dz[:, 0] + w[:, 1] * (dz[:, 1] - dz[:, 0]) + w[:, 2] * (dz[:, 2] - dz[:, 0])
            kz = np.clip(np.ceil(z), 0, na).astype(np.int64)
            # normal along +axis (sigma > 0): the ray leaves through this face
            np.add.at(winding, (ib[sel], ic[sel], kz), -sigma[tid[sel]].astype(np.int32))
    run = np.cumsum(winding, axis=2)
    consistent = run[:, :, -1] == 0
    inside_bc = run[:, :, :na] > 0
    # back to (x, y, z) order: inside_bc has axes (b, c, axis)
    order = np.argsort([b, c, axis])
    inside_xyz = np.transpose(inside_bc, order)
    cons_order = np.argsort([b, c])
    consistent_xy = np.transpose(consistent, cons_order)
    return inside_xyz, consistent_xy


def _vote(tri_idx: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    votes = np.zeros(shape, dtype=np.int8)
    valid = np.zeros(shape, dtype=np.int8)
    plain = np.zeros(shape, dtype=np.int8)
    for axis in range(3):
        inside, consistent = _axis_parity(tri_idx, shape, axis)
        cons = np.expand_dims(consistent, axis)
        votes += inside & cons
        valid += np.broadcast_to(cons, shape).astype(np.int8)
        plain += inside
    return np.where(valid > 0, 2 * votes > valid, 2 * plain > 3)


def voxelize_mesh(mesh: Mesh, *, origin, shape, spacing, supersample: int = 1) -> np.ndarray:
    """Fraction (I, J, K) float32 of every voxel inside ``mesh``.

    Parameters
    ----------
    mesh : Mesh
        Preferably closed; small holes are tolerated (see the module text).
    origin : array_like of shape (3,), mm
        Centre of voxel (0, 0, 0).
    shape : tuple of 3 int
    spacing : array_like of shape (3,), mm
    supersample : int
        Sub-voxels per axis (1: a binary volume).
    """
    s = int(supersample)
    if s < 1:
        raise InputError(f"parameter `supersample` must be an integer >= 1, got {supersample!r}")
    sp = np.asarray(spacing, dtype=float)
    fine_shape = tuple(int(n) * s for n in shape)
    # peak per fine voxel: the int32 winding counts and their running sum, the boolean votes and masks
    check_volume_memory(fine_shape, itemsize=14, what="voxelization grid")
    fine_sp = sp / s
    fine_origin = np.asarray(origin, dtype=float) - 0.5 * sp + 0.5 * fine_sp
    tri = (mesh.triangles - fine_origin) / fine_sp
    inside = _vote(tri, fine_shape)
    if s == 1:
        return inside.astype(np.float32)
    I, J, K = shape
    blocks = inside.reshape(I, s, J, s, K, s).sum(axis=(1, 3, 5), dtype=np.int32)
    return (blocks / float(s**3)).astype(np.float32)


def voxelize_meshes(
    meshes: Sequence[Mesh],
    *,
    spacing=1.0,
    box=None,
    values: Sequence[float] | None = None,
    supersample: int = 1,
    margin: float | None = None,
    memory_limit_bytes: int | None = None,
) -> Volume:
    """Voxelize meshes into one volume on a common grid.

    Parameters
    ----------
    meshes : sequence of Mesh
    spacing : float or array_like of shape (3,), mm
        Voxel size (1 mm by default, as the dissertation's volumes).
    box : array_like of shape (2, 3), mm, optional
        The common bounding box (e.g. the dissertation's 207 x 89 x 135 mm
        box); by default the meshes' box grown by ``margin``.
    values : sequence of float, optional
        Value inside each mesh (e.g. attenuation in 1/mm); overlapping meshes
        add. Without values the volume holds the occupancy fraction.
    supersample : int
        Sub-voxels per axis for partial-volume fractions (1: binary).
    margin : float, mm
        Grown onto the default box (one voxel spacing when absent).
    memory_limit_bytes : int, optional
        Refuse, before any work, a grid needing more (default: half the free memory).

    Returns
    -------
    Volume
        Unit ``"fraction"`` without ``values``, else ``"1/mm"``.
    """
    meshes = list(meshes)
    if not meshes:
        raise InputError("parameter `meshes` is empty; give at least one mesh")
    sp = np.broadcast_to(np.asarray(spacing, dtype=float), (3,))
    if box is None:
        box = common_box(meshes, margin=float(sp.max()) if margin is None else float(margin))
    origin, shape, sp = grid_for_box(box, sp)
    check_volume_memory(shape, itemsize=4, copies=2, limit_bytes=memory_limit_bytes, what="volume")
    if values is not None and len(values) != len(meshes):
        raise InputError(f"parameter `values` must have one value per mesh ({len(meshes)}), got {len(values)}")
    data = np.zeros(shape, dtype=np.float32)
    for k, mesh in enumerate(meshes):
        occ = voxelize_mesh(mesh, origin=origin, shape=shape, spacing=sp, supersample=supersample)
        data += occ if values is None else np.float32(values[k]) * occ
    return Volume(data, sp, origin, unit="fraction" if values is None else "1/mm")


def occupancy_to_hu(volume: Volume, *, inside_hu: float = 1000.0, outside_hu: float = -1000.0) -> Volume:
    """Hounsfield volume from an occupancy volume: ``outside + fraction * (inside - outside)``.

    The dissertation's ``binaryToHU``: air (-1000 HU) outside, bone inside.
    """
    frac = np.clip(volume.data, 0.0, 1.0)
    hu = np.float32(outside_hu) + frac * np.float32(inside_hu - outside_hu)
    return volume.with_data(hu.astype(np.float32), unit="HU")
