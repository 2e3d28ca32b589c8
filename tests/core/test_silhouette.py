"""Silhouettes of meshes: rim vertices, the projected mask, the outer rim and its normals."""

import _reconstruction_cases as rc
import numpy as np
import pytest

from probscap.core.geometry.silhouette import outer_rim, rim_vertices, silhouette_contours, silhouette_mask, topology


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_rim_vertices_of_an_ellipsoid_lie_on_its_contour_generator(kind):
    mesh = rc.tilted_ellipsoid()
    view = rc.views(kind)["AP"]
    ids = rim_vertices(mesh, view)
    n = mesh.vertex_normals()[ids]
    d = view.direction if kind == "parallel" else mesh.vertices[ids] - view.source
    d = np.broadcast_to(d, n.shape) / np.linalg.norm(np.broadcast_to(d, n.shape), axis=1, keepdims=True)
    # grazing: normal nearly perpendicular to the ray (the mesh's facets are ~12 degrees apart)
    assert np.abs(np.einsum("ij,ij->i", n, d)).max() < np.sin(np.radians(25))
    assert len(ids) > 30


def test_topology_pairs_every_edge_of_a_closed_mesh_with_two_faces():
    mesh = rc.tilted_ellipsoid()
    topo = topology(mesh.faces)
    assert len(topo.edges) == len(mesh.edges())
    assert topology(mesh.faces.copy()) is topo  # cached by content


def test_the_mask_and_outer_rim_of_a_convex_shape():
    mesh = rc.tilted_ellipsoid()
    for view in rc.views().values():
        mask, s = silhouette_mask(mesh, view, supersample=2)
        exact = rc.analytic_contours({view.name: view}, rc.ellipsoid_matrix())[view.name]
        # pixel centres of the supersampled mask inside the exact ellipse outline (away from the boundary)
        rr, cc = np.nonzero(mask)
        uv = np.stack([(cc + 0.5) / s - 0.5, (rr + 0.5) / s - 0.5], axis=1)
        assert np.mean(exact.mask[np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)]) > 0.97
        ids, uv, n2 = outer_rim(mesh, view)
        # every rim vertex of a convex body is on its outer silhouette; normals point away from the centre
        assert len(ids) == len(rim_vertices(mesh, view))
        centre = view.project(np.zeros((1, 3)))[0]
        assert np.all(np.einsum("ij,ij->i", uv - centre, n2) > 0)
        assert np.allclose(np.linalg.norm(n2, axis=1), 1.0)
        # the polygonal mesh lies inside the ellipsoid, within its facets' sagitta (< 1.5 mm at these edge lengths)
        assert exact.distance_to(uv).max() < 1.5


def test_silhouette_contours_follow_the_projected_outline():
    mesh = rc.tilted_ellipsoid()
    view = rc.views()["LAT"]
    c = silhouette_contours(mesh, view)
    exact = rc.analytic_contours({"LAT": view}, rc.ellipsoid_matrix())["LAT"]
    assert len(c.polylines) == 1
    assert exact.distance_to(c.outer).max() < 1.5
    assert c.mask.shape == view.image_shape
