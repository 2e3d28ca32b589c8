"""CT volumes with label maps: the target's exact silhouette, taking a bone out, and the label grid.

A CT in a scene is imaged as it is (its HU split into water and cortical
bone voxel by voxel, as for every HU volume). Its label map says which
voxels are the target bone; the silhouette of that bone along the same rays
as the image is the silhouette of the union of its voxels (each a box of the
CT's voxel size), made exactly by ray casting the surface of that union
(:func:`label_surface`: the faces between target and other voxels, a
closed surface), whichever renderer makes the image.

For hybrid training pairs (:func:`remove_label`) the target's voxels, and
one voxel around them where partial volume brightens the tissue, are
filled with the CT number of the soft tissue around the bone
(:func:`surrounding_hu`); a model bone is then imaged in its place
(:func:`probscap.core.scene.bone.layered_volume`).
"""

from __future__ import annotations

import numpy as np

from probscap.core.mesh.mesh import Mesh
from probscap.core.scene.volume import Volume
from probscap.errors import InputError

__all__ = ["label_mask", "label_surface", "labels_on_grid", "surrounding_hu", "remove_label"]

# corner offsets (in voxel-corner units) of the face of a voxel on its + side along each axis,
# ordered counter-clockwise seen from outside (+axis)
_FACE = {
    0: np.array([[1, 0, 0], [1, 1, 0], [1, 1, 1], [1, 0, 1]]),
    1: np.array([[0, 1, 0], [0, 1, 1], [1, 1, 1], [1, 1, 0]]),
    2: np.array([[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]]),
}


def label_mask(labels: Volume, label: int) -> np.ndarray:
    """Boolean (I, J, K) of the voxels holding ``label``; an error naming the labels present when none do."""
    m = np.rint(labels.data).astype(np.int64) == int(label)
    if not m.any():
        present = np.unique(np.rint(labels.data).astype(np.int64))
        shown = ", ".join(str(v) for v in present[:20]) + (" ..." if len(present) > 20 else "")
        raise InputError(
            f"no voxel of the label map holds label {label}; it holds {shown}; set target_label to one of them"
        )
    return m


def label_surface(labels: Volume, label: int) -> Mesh:
    """The closed surface (mm, world) of the union of the voxels holding ``label``, outward oriented.

    Every face between a voxel of the label and one that is not (or the
    outside of the grid) becomes two triangles, on the voxel's boundary (half
    a voxel from its centre). The surface is closed in the ray-casting sense
    (every edge used once each way), also where voxels touch only along an edge.
    """
    m = np.pad(label_mask(labels, label), 1)
    quads = []
    for axis in range(3):
        a = np.swapaxes(m, 0, axis)
        plus = a[1:-1] & ~a[2:]  # the + face of voxel i is exposed
        minus = a[1:-1] & ~a[:-2]
        for exposed, sign in ((plus, 1), (minus, -1)):
            cells = np.argwhere(exposed)
            if len(cells) == 0:
                continue
            cells[:, [0, axis]] = cells[:, [axis, 0]]  # back to (i, j, k) of the padded grid
            cells[:, axis] += 1
            face = _FACE[axis].copy()
            if sign < 0:
                face[:, axis] = 0
                face = face[::-1]  # seen from outside (-axis) the order reverses
            quads.append(cells[:, None, :] - 1 + face[None, :, :])  # corners in corner units of the unpadded grid
    corners = np.concatenate(quads).reshape(-1, 3)
    keys, inverse = np.unique(corners, axis=0, return_inverse=True)
    q = inverse.reshape(-1, 4)
    faces = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    # voxel corner (i, j, k) of voxel centre (i, j, k) lies at index (i - 0.5, j - 0.5, k - 0.5)
    verts = labels.index_to_world(keys.astype(np.float64) - 0.5)
    return Mesh(verts, faces)


def labels_on_grid(labels: Volume, ct: Volume, *, atol_mm: float = 1e-3) -> Volume:
    """The label map on the CT's grid: as it is when the grids agree, else resampled by nearest neighbour."""
    if labels.shape == ct.shape and np.allclose(labels.affine, ct.affine, atol=atol_mm):
        return labels
    from scipy.ndimage import map_coordinates

    ijk = np.indices(ct.shape).reshape(3, -1).T.astype(np.float64)
    src = labels.world_to_index(ct.index_to_world(ijk))
    vals = map_coordinates(labels.data, src.T, order=0, mode="constant", cval=0.0, prefilter=False)
    return ct.with_data(vals.reshape(ct.shape).astype(np.float32), unit=labels.unit)


def surrounding_hu(ct: Volume, mask: np.ndarray, *, distance_mm: float = 5.0, tissue_hu=(-200.0, 150.0)) -> float:
    """Median CT number of the soft tissue within ``distance_mm`` of ``mask`` (voxels in ``tissue_hu``, not in the
    mask)."""
    from scipy import ndimage

    dist = ndimage.distance_transform_edt(~mask, sampling=ct.spacing)
    ring = (dist > 0) & (dist <= distance_mm)
    vals = ct.data[ring]
    vals = vals[(vals >= tissue_hu[0]) & (vals <= tissue_hu[1])]
    if vals.size == 0:
        raise InputError(
            f"no soft tissue ({tissue_hu[0]:g} to {tissue_hu[1]:g} HU) lies within {distance_mm:g} mm of the target; "
            f"give fill_hu explicitly"
        )
    return float(np.median(vals))


def remove_label(
    ct: Volume, labels: Volume, label: int, *, fill_hu: float | None = None, grow_voxels: int = 1
) -> tuple[Volume, float]:
    """The CT with the voxels of ``label`` (grown by ``grow_voxels``, where partial volume brightens the tissue) set to
    ``fill_hu``.

    Returns the new CT and the CT number used (by default :func:`surrounding_hu` of the target).
    """
    from scipy import ndimage

    m = label_mask(labels, label)
    hu = surrounding_hu(ct, m) if fill_hu is None else float(fill_hu)
    grown = ndimage.binary_dilation(m, iterations=int(grow_voxels)) if grow_voxels > 0 else m
    data = ct.data.copy()
    data[grown] = np.float32(hu)
    return ct.with_data(data), hu
