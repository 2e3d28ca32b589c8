"""Voxelization by ray parity: exact for boxes, converging for spheres, tolerant of holes, checked for memory first."""

import numpy as np
import pytest
from _scene_helpers import box_mesh, sphere_mesh

from probscap.core.mesh.mesh import Mesh
from probscap.core.scene.voxelize import grid_for_box, occupancy_to_hu, voxelize_meshes
from probscap.errors import InputError

BOX = np.array([[-12.0, -7.0, -9.0], [12.0, 7.0, 9.0]])


def test_grid_tiles_the_box():
    origin, shape, sp = grid_for_box([[0, 0, 0], [207, 89, 135]], 1.0)
    assert shape == (207, 89, 135) and np.allclose(origin, 0.5) and np.allclose(sp, 1.0)
    with pytest.raises(InputError, match="max > min"):
        grid_for_box([[0, 0, 0], [0, 1, 1]], 1.0)


def test_box_voxel_count_is_exact():
    """Box faces between voxel centres: the count is the product of the centres inside per axis."""
    lo, hi = np.array([-10.3, -5.2, -7.9]), np.array([10.2, 5.1, 7.6])
    vol = voxelize_meshes([box_mesh(lo, hi)], spacing=0.5, box=BOX)
    origin, shape, sp = grid_for_box(BOX, 0.5)
    per_axis = [
        np.count_nonzero(
            (origin[a] + np.arange(shape[a]) * sp[a] > lo[a]) & (origin[a] + np.arange(shape[a]) * sp[a] < hi[a])
        )
        for a in range(3)
    ]
    assert vol.data.sum() == np.prod(per_axis)
    assert set(np.unique(vol.data)) == {0.0, 1.0} and vol.unit == "fraction"


def test_sphere_volume_converges_with_supersampling():
    mesh = sphere_mesh((0.3, 0.2, 0.1), 20.0, subdivisions=5)
    exact = mesh.volume()
    errs = [abs(voxelize_meshes([mesh], spacing=1.0, supersample=s).data.sum() - exact) / exact for s in (1, 3)]
    assert errs[1] < errs[0] and errs[1] < 2e-3


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("side", [1, -1])
def test_a_missing_face_is_tolerated(axis, side):
    mesh = box_mesh(BOX[0] + 2.25, BOX[1] - 1.75)
    closed = voxelize_meshes([mesh], spacing=0.5, box=BOX)
    keep = ~(side * mesh.face_normals()[:, axis] > 0.9)
    open_box = Mesh(mesh.vertices, mesh.faces[keep])
    assert not open_box.is_watertight()
    assert np.array_equal(voxelize_meshes([open_box], spacing=0.5, box=BOX).data, closed.data)


def test_values_and_hu():
    a = box_mesh((-5, -5, -5), (5, 5, 5))
    b = box_mesh((0, -5, -5), (10, 5, 5))
    vol = voxelize_meshes([a, b], spacing=1.0, box=[[-6, -6, -6], [11, 6, 6]], values=[0.02, 0.05])
    assert vol.unit == "1/mm" and np.isclose(vol.data.max(), 0.07)  # overlap adds
    hu = occupancy_to_hu(voxelize_meshes([a], spacing=1.0), inside_hu=1500.0)
    assert hu.unit == "HU" and set(np.unique(hu.data)) == {-1000.0, 1500.0}


def test_a_grid_too_large_fails_before_any_work():
    with pytest.raises(InputError, match="coarser voxel spacing"):
        voxelize_meshes([box_mesh((0, 0, 0), (100, 100, 100))], spacing=0.1, memory_limit_bytes=2**26)
