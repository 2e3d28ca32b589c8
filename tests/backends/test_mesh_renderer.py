"""The mesh renderer: closed meshes only, edge hits counted once, rays starting inside, caching."""

import numpy as np
import pytest
from _scene_helpers import box_mesh, sphere_chords, sphere_mesh

from probscap.backends.mesh import MeshRenderer
from probscap.core.geometry.view import View
from probscap.core.mesh.mesh import Mesh
from probscap.errors import InputError


def test_an_open_mesh_is_refused_with_the_way_out():
    box = box_mesh((-5, -5, -5), (5, 5, 5))
    open_box = Mesh(box.vertices, box.faces[2:])
    with pytest.raises(InputError, match="not closed.*use a voxel renderer"):
        MeshRenderer().render(open_box, View.from_angle(0, image_shape=(8, 8)))


def test_rays_through_edges_and_vertices_count_once():
    """Pixel centres on the box's face diagonals and interior edges (integer coordinates)."""
    box = box_mesh((-4, -3, -2), (4, 3, 2))
    for angle in (0.0, 90.0, 45.0):
        view = View.from_angle(angle, image_shape=(13, 13), pixel_spacing=1.0)
        img = MeshRenderer().render(box, view)
        o, d = view.rays()
        lo, hi = np.array([-4.0, -3, -2]), np.array([4.0, 3, 2])
        with np.errstate(divide="ignore", invalid="ignore"):
            ta, tb = (lo - o) / d, (hi - o) / d
        t0 = np.where(d == 0, np.where((o >= lo) & (o <= hi), -np.inf, np.inf), np.minimum(ta, tb)).max(axis=1)
        t1 = np.where(d == 0, np.where((o >= lo) & (o <= hi), np.inf, -np.inf), np.maximum(ta, tb)).min(axis=1)
        exact = np.clip(t1 - t0, 0, None).reshape(13, 13)
        from scipy.ndimage import binary_erosion

        interior = binary_erosion(exact > 1e-3)  # rays in a face's plane (the outline) graze it: left out
        assert np.allclose(img[interior], exact[interior], atol=1e-4), angle


def test_a_source_inside_the_mesh_integrates_from_the_source():
    ball = sphere_mesh((0, 0, 0), 30.0, subdivisions=5)
    view = View.from_angle(
        0, kind="perspective", image_shape=(9, 9), pixel_spacing=20.0, source_to_isocenter=10.0, source_to_detector=40.0
    )
    img = MeshRenderer().render(ball, view)
    assert np.allclose(img, sphere_chords(view, (0, 0, 0), 30.0), rtol=2e-3)


def test_chords_per_mesh_and_the_scene_cache():
    a, b = sphere_mesh((-20, 0, 0), 10.0, 3), sphere_mesh((20, 0, 0), 15.0, 3)
    r = MeshRenderer()
    view = View.from_angle(0, image_shape=(32, 64), pixel_spacing=1.5)
    c = r.chords([a, b], view)
    assert (
        c.shape == (2, 32, 64)
        and c[0].max() == pytest.approx(20.0, rel=0.01)
        and c[1].max() == pytest.approx(30.0, rel=0.01)
    )
    first = r._cache.scene
    r.chords([a, b], View.from_angle(90, image_shape=(32, 64), pixel_spacing=1.5))
    assert r._cache.scene is first  # same meshes: the ray-casting scene is reused
    assert np.allclose(r.render([(a, 2.0), (b, 0.5)], view), 2.0 * c[0] + 0.5 * c[1])
    with pytest.raises(InputError, match="integrates closed meshes only"):
        from probscap.core.scene.volume import Volume

        r.render(Volume(np.zeros((2, 2, 2))), view)
