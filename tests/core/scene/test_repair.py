"""Closedness for ray casting and the minimal repairs of open bone meshes."""

import numpy as np
from _scene_helpers import box_mesh, sphere_mesh

from probscap.core.mesh.mesh import Mesh
from probscap.core.scene.repair import close_holes, is_closed, ordered_boundary_loops


def test_is_closed_accepts_a_pinch_that_watertight_rejects():
    a = box_mesh((0, 0, 0), (1, 1, 1))
    b = box_mesh((1, 1, 0), (2, 2, 1))  # touches a along the edge x = y = 1
    v = np.vstack([a.vertices, b.vertices])
    f = np.vstack([a.faces, b.faces + a.n_vertices])
    # weld the shared edge's vertices
    _, inv = np.unique(np.round(v, 9), axis=0, return_inverse=True)
    uniq = np.unique(np.round(v, 9), axis=0)
    pinched = Mesh(uniq, inv.reshape(-1)[f])
    assert is_closed(pinched) and not pinched.is_watertight()
    assert not is_closed(Mesh(a.vertices, a.faces[1:]))


def test_a_hole_is_filled_and_the_volume_kept():
    box = box_mesh((-5, -4, -3), (5, 4, 3))
    keep = ~(box.face_normals()[:, 2] > 0.9)  # take the top off
    fixed, report = close_holes(Mesh(box.vertices, box.faces[keep]))
    assert report.closed and report.holes_filled == 1 and is_closed(fixed)
    assert np.isclose(fixed.volume(), box.volume())
    assert np.array_equal(fixed.vertices[: box.n_vertices], box.vertices)  # old vertices keep their ids


def test_ribbons_and_stray_faces_are_dropped_and_inverted_parts_turned():
    ball = sphere_mesh((0, 0, 0), 10.0, subdivisions=2)
    inverted = Mesh(ball.vertices + [30.0, 0, 0], ball.faces[:, ::-1])
    ribbon = Mesh(np.array([[0, 0, 20.0], [1, 0, 20], [0, 1, 20], [1, 1, 20]]), np.array([[0, 1, 2], [1, 3, 2]]))
    stray = Mesh(ball.vertices[:3], np.array([[0, 1, 2]]))  # a loose face lying on the sphere (own vertices)
    parts = [ball, inverted, ribbon, stray]
    V, F, off = [], [], 0
    for p in parts:
        V.append(p.vertices)
        F.append(p.faces + off)
        off += p.n_vertices
    fixed, report = close_holes(Mesh(np.vstack(V), np.vstack(F)))
    assert report.closed and report.components_dropped == 2 and report.components_flipped == 1
    assert np.isclose(fixed.volume(), 2 * ball.volume())


def test_loops_are_ordered_along_the_boundary():
    box = box_mesh((0, 0, 0), (1, 1, 1))
    keep = ~(box.face_normals()[:, 2] > 0.9)
    loops, open_walks = ordered_boundary_loops(box.faces[keep])
    assert open_walks == 0 and len(loops) == 1 and len(loops[0]) == 4
    loop = loops[0]
    edges = {(int(a), int(b)) for a, b in zip(loop, np.roll(loop, -1))}
    directed = {tuple(e) for e in box.faces[keep][:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2).tolist()}
    assert edges <= directed


def test_a_face_hanging_on_an_edge_comes_off():
    """Like myo-sim's clavicle: a stray face sharing an edge of the surface (three faces on one edge)."""
    ball = sphere_mesh((0, 0, 0), 10.0, subdivisions=2)
    a, b = ball.faces[0, :2]
    V = np.vstack([ball.vertices, [[0.0, 0.0, 30.0]]])
    hanging = Mesh(V, np.vstack([ball.faces, [[a, b, len(V) - 1]]]))
    assert not is_closed(hanging)
    fixed, report = close_holes(hanging)
    assert report.closed and report.components_dropped == 1 and np.isclose(fixed.volume(), ball.volume())
