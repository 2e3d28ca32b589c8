"""Surface distances against analytic answers (spheres, boxes), scipy and trimesh."""

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.distance import directed_hausdorff

from probscap.core.mesh import Mesh
from probscap.core.mesh.metrics import (
    SurfaceMetrics,
    closest_points_on_triangles,
    corresponding_distances,
    point_to_surface_distance,
    sample_surface,
    surface_metrics,
    vertex_distances,
)
from probscap.errors import InputError

# Open3D picks the closest triangle in float32; distances are then exact in
# float64 on that triangle. For coordinates of ~10-20 mm the float32 choice
# can cost at most a few ulp(float32) ~ 1e-6 mm.
F32 = 5e-6


def sphere(radius, subdivisions=3, centre=(0.0, 0.0, 0.0)):
    tm = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return Mesh(np.asarray(tm.vertices) + centre, tm.faces)


def min_plane_distance(mesh):
    """Smallest distance from the origin to a face plane: the inradius of a convex polyhedron."""
    t = mesh.triangles
    return float(np.einsum("ij,ij->i", mesh.face_normals(), t[:, 0]).min())


def test_closest_points_match_a_dense_barycentric_grid():
    rng = np.random.default_rng(0)
    tri = rng.normal(size=(200, 3, 3))
    pts = rng.normal(size=(200, 3)) * 2
    exact = np.linalg.norm(closest_points_on_triangles(pts, tri) - pts, axis=1)
    u = np.linspace(0, 1, 151)
    U, V = np.meshgrid(u, u)
    keep = U + V <= 1
    U, V = U[keep], V[keep]
    grid = (
        tri[:, None, 0]
        + U[None, :, None] * (tri[:, None, 1] - tri[:, None, 0])
        + V[None, :, None] * (tri[:, None, 2] - tri[:, None, 0])
    )
    dense = np.linalg.norm(grid - pts[:, None], axis=2).min(axis=1)
    # the grid is a subset of the triangle: never closer; its spacing bounds the gap
    spacing = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1) / 150
    assert np.all(exact <= dense + 1e-12)
    assert np.all(dense - exact <= spacing)


def test_closest_points_on_degenerate_triangles_use_the_edges():
    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0.0, 0, 0], [0, 0, 0], [0, 3, 0]]])
    pts = np.array([[1.5, 1.0, 0.0], [1.0, 1.0, 0.0]])
    got = closest_points_on_triangles(pts, tri)
    assert np.allclose(got, [[1.5, 0, 0], [0, 1, 0]], atol=1e-15)


def test_point_to_surface_matches_trimesh_closest_point():
    rng = np.random.default_rng(1)
    m = sphere(10.0, 2)
    pts = rng.normal(size=(400, 3)) * 9
    d, closest, tri = point_to_surface_distance(pts, m, return_closest=True)
    _, d_ref, _ = trimesh.proximity.closest_point(m.to_trimesh(), pts)
    assert np.allclose(d, d_ref, atol=F32, rtol=0)
    assert np.allclose(np.linalg.norm(closest - pts, axis=1), d, atol=1e-12)
    assert tri.dtype == np.int64 and tri.min() >= 0 and tri.max() < m.n_faces


def test_point_to_box_surface_is_analytic():
    half = np.array([1.0, 2.0, 3.0])
    box = Mesh.from_trimesh(trimesh.creation.box(extents=2 * half))
    rng = np.random.default_rng(2)
    pts = rng.uniform(-6, 6, size=(2000, 3))
    outside = np.linalg.norm(np.maximum(np.abs(pts) - half, 0), axis=1)
    inside = (half - np.abs(pts)).min(axis=1)
    expected = np.where(np.all(np.abs(pts) <= half, axis=1), inside, outside)
    assert np.allclose(point_to_surface_distance(pts, box), expected, atol=F32, rtol=0)


def test_far_from_the_origin_precision_is_kept_by_centring():
    offset = np.array([5000.0, -3000.0, 8000.0])
    box = Mesh.from_trimesh(trimesh.creation.box(extents=[2, 2, 2])).transformed(
        np.r_[np.c_[np.eye(3), offset], [[0, 0, 0, 1]]]
    )
    pts = offset + np.array([[0.0, 0.0, 1.5], [0.2, 0.1, 0.0], [3.0, 0.0, 0.0]])
    assert np.allclose(point_to_surface_distance(pts, box), [0.5, 0.8, 2.0], atol=1e-5)


@pytest.mark.parametrize("sampling", ["vertices", "surface"])
def test_concentric_spheres_every_distance_is_the_radius_gap(sampling):
    r1, r2 = 10.0, 12.0
    a, b = sphere(r1, 4), sphere(r2, 4)
    # A's points lie within radius r1, B's on or outside B's faces (inradius h_b);
    # each distance lies between the gaps of the ideal spheres and of the polyhedra
    h_a, h_b = min_plane_distance(a), min_plane_distance(b)
    res = surface_metrics(a, b, sampling=sampling, n_samples=5000, rng=3)
    lo, hi = h_b - r1, r2 - h_a
    assert lo <= r2 - r1 <= hi and hi - lo < 0.03  # the tessellation error is small at 5120 faces
    for v in (
        res.hausdorff,
        res.average_hausdorff,
        res.average_surface_distance,
        res.mean_a_to_b,
        res.mean_b_to_a,
        res.hausdorff_95,
    ):
        assert lo - F32 <= v <= hi + F32
    assert res.sampling == sampling
    assert (res.n_a, res.n_b) == ((a.n_vertices, b.n_vertices) if sampling == "vertices" else (5000, 5000))


def test_hausdorff_agrees_with_scipy_on_a_dense_sampling():
    rng = np.random.default_rng(4)
    a = sphere(10.0, 2)
    b = Mesh.from_trimesh(trimesh.creation.box(extents=[14.0, 16.0, 18.0]))
    b = b.copy(vertices=b.vertices + rng.normal(size=3))
    res = surface_metrics(a, b)
    # dense points on b: a barycentric grid of spacing <= s; the exact
    # distance to the surface is below the distance to the grid by at most s
    n = 60
    u = np.linspace(0, 1, n + 1)
    U, V = np.meshgrid(u, u)
    keep = U + V <= 1
    t = b.triangles
    grid = (
        t[:, None, 0]
        + U[keep][None, :, None] * (t[:, None, 1] - t[:, None, 0])
        + V[keep][None, :, None] * (t[:, None, 2] - t[:, None, 0])
    ).reshape(-1, 3)
    s = np.linalg.norm(t - np.roll(t, 1, axis=1), axis=2).max() / n
    h_ab = directed_hausdorff(a.vertices, grid)[0]
    assert res.max_a_to_b <= h_ab + F32
    assert h_ab - res.max_a_to_b <= s
    d_kd, _ = cKDTree(grid).query(a.vertices)
    assert abs(res.mean_a_to_b - d_kd.mean()) <= s
    # surface distances never exceed nearest-vertex distances
    d_vv, _ = cKDTree(b.vertices).query(a.vertices)
    assert np.all(vertex_distances(a, b) <= d_vv + F32)


def test_summaries_of_given_distances_follow_the_definitions():
    m = SurfaceMetrics.from_distances([1.0, 2.0, 3.0], [4.0])
    assert m.hausdorff == 4.0
    assert m.average_hausdorff == 4.0  # Dubuisson-Jain: max(2, 4)
    assert m.average_surface_distance == pytest.approx(10.0 / 4.0)
    assert (m.mean_a_to_b, m.mean_b_to_a, m.max_a_to_b, m.max_b_to_a) == (2.0, 4.0, 3.0, 4.0)
    assert m.hausdorff_95 == pytest.approx(4.0)
    json.dumps(m.to_dict(), allow_nan=False)
    with pytest.raises(InputError, match="at least one point"):
        SurfaceMetrics.from_distances([], [1.0])


def test_identical_meshes_have_zero_distance_and_translation_shows_in_the_error_maps():
    a = sphere(10.0, 2)
    res = surface_metrics(a, a)
    assert res.hausdorff <= F32
    t = np.array([0.3, -0.4, 0.0])
    b = a.copy(vertices=a.vertices + t)
    assert np.allclose(corresponding_distances(a, b), 0.5, atol=1e-12)
    d = vertex_distances(a, b)
    assert d.shape == (a.n_vertices,) and d.max() <= 0.5 + F32


def test_corresponding_distances_need_one_topology():
    a, b = sphere(10.0, 1), sphere(10.0, 2)
    with pytest.raises(InputError, match="vertex_distances"):
        corresponding_distances(a, b)
    c = Mesh(a.vertices, a.faces[:, [0, 2, 1]])
    with pytest.raises(InputError, match="different faces"):
        corresponding_distances(a, c)
    assert np.allclose(corresponding_distances(a, c, check_faces=False), 0)


def test_surface_samples_lie_on_the_surface_and_follow_area():
    box = Mesh.from_trimesh(trimesh.creation.box(extents=[1.0, 1.0, 8.0]))
    pts = sample_surface(box, 20000, rng=5)
    assert np.allclose(point_to_surface_distance(pts, box), 0, atol=F32)
    # the four long sides hold 32 of the 34 area units: binomial bounds at 5 sd
    on_caps = np.isclose(np.abs(pts[:, 2]), 4.0)
    p = 2 / 34
    assert abs(on_caps.mean() - p) < 5 * np.sqrt(p * (1 - p) / 20000)
    assert np.array_equal(sample_surface(box, 10, rng=7), sample_surface(box, 10, rng=7))


def test_bad_arguments_say_what_to_change():
    a = sphere(10.0, 1)
    with pytest.raises(InputError, match="sampling"):
        surface_metrics(a, a, sampling="faces")
    with pytest.raises(InputError, match="n_samples"):
        surface_metrics(a, a, sampling="surface", n_samples=0)
    with pytest.raises(InputError, match="probscap Mesh"):
        surface_metrics(a, a.vertices)
    with pytest.raises(InputError, match="no faces"):
        point_to_surface_distance([[0, 0, 0]], Mesh(a.vertices, []))
    with pytest.raises(InputError, match="shape"):
        point_to_surface_distance([[0, 0]], a)
