"""Mesh quality: aspect ratios from their formulas, topology on hand-built meshes, intersections against Open3D."""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

import probscap
from probscap.core.mesh import Mesh, read_mesh
from probscap.core.mesh._intersect import candidate_pairs
from probscap.core.mesh.quality import (
    QualityThresholds,
    boundary_edges,
    boundary_loops,
    check_mesh,
    connected_components,
    degenerate_faces,
    duplicate_faces,
    non_manifold_edges,
    non_manifold_vertices,
    orientation_defects,
    self_intersections,
    triangle_aspect_ratios,
)
from probscap.errors import ConfigError, InputError
from probscap.params import build

REFERENCE = Path(probscap.__file__).parent / "data" / "scapula_reference.ply"


def sphere(radius=10.0, subdivisions=2, centre=(0.0, 0.0, 0.0)):
    tm = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return Mesh(np.asarray(tm.vertices) + centre, tm.faces)


def joined(*meshes):
    verts, faces, n = [], [], 0
    for m in meshes:
        verts.append(m.vertices)
        faces.append(m.faces + n)
        n += m.n_vertices
    return Mesh(np.vstack(verts), np.vstack(faces))


def with_sliver(mesh, t=0.01):
    """Split the edge (u, v) of two faces at u + t (v - u), pushed onto the sphere: two needles at u."""
    f = mesh.faces
    u, v, w = f[0]
    k = np.flatnonzero(((f == v) & (np.roll(f, -1, axis=1) == u)).any(axis=1))[0]  # face running v -> u
    g = np.roll(f[k], -int(np.flatnonzero(f[k] == v)[0]))  # (v, u, x)
    x = g[2]
    p = mesh.vertices[u] + t * (mesh.vertices[v] - mesh.vertices[u])
    p *= np.linalg.norm(mesh.vertices[u]) / np.linalg.norm(p)
    m = mesh.n_vertices
    faces = [row for i, row in enumerate(f.tolist()) if i not in (0, k)]
    faces += [[u, m, w], [m, v, w], [v, m, x], [m, u, x]]
    return Mesh(np.vstack([mesh.vertices, p]), faces)


# ---------------------------------------------------------------- aspect ratio
def test_aspect_ratio_of_known_triangles():
    s3 = np.sqrt(3.0)
    m = Mesh(
        [[0, 0, 0], [1, 0, 0], [0.5, s3 / 2, 0], [0, 1, 0], [2, 0, 0], [1, 0.001, 0]],
        [[0, 1, 2], [0, 1, 3], [0, 4, 5]],
    )
    rr = triangle_aspect_ratios(m)
    er = triangle_aspect_ratios(m, definition="edge_ratio")
    assert rr[0] == pytest.approx(1.0, abs=1e-12) and er[0] == pytest.approx(1.0, abs=1e-12)
    # right isosceles: R = sqrt(2)/2, r = (2 - sqrt(2))/2
    assert rr[1] == pytest.approx((np.sqrt(2) / 2) / (2 - np.sqrt(2)), rel=1e-12)
    assert er[1] == pytest.approx(np.sqrt(2), rel=1e-12)
    # a flat cap: the edge ratio stays near 2, the radius ratio sees it
    assert er[2] == pytest.approx(2.0 / np.hypot(1, 0.001), rel=1e-12)
    a, b, c = 2.0, np.hypot(1, 0.001), np.hypot(1, 0.001)
    area = 0.5 * 2 * 0.001
    R, r = a * b * c / (4 * area), area / ((a + b + c) / 2)
    assert rr[2] == pytest.approx(R / (2 * r), rel=1e-9)
    assert rr[2] > 1e5


def test_aspect_ratio_is_scale_free_and_infinite_when_flat():
    m = sphere(subdivisions=1)
    assert np.allclose(triangle_aspect_ratios(m), triangle_aspect_ratios(m.copy(vertices=m.vertices * 1e3)), rtol=1e-9)
    flat = Mesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]])
    assert np.isinf(triangle_aspect_ratios(flat)[0])
    with pytest.raises(InputError, match="definition"):
        triangle_aspect_ratios(m, definition="amira")


# ---------------------------------------------------------------- faces and topology
def test_degenerate_and_duplicate_faces():
    m = Mesh(
        [[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1e-7, 0]],
        [[0, 1, 3], [0, 1, 2], [0, 0, 3], [3, 1, 0], [0, 2, 4]],
    )
    assert degenerate_faces(m).tolist() == [1, 2]
    # 2 * area / l_max^2 of the last face is 1e-7 / 4: degenerate only at a looser tolerance
    assert degenerate_faces(m, tolerance=1e-6).tolist() == [1, 2, 4]
    assert duplicate_faces(m).tolist() == [3]


def test_clean_sphere_and_box_pass():
    for mesh in (sphere(), Mesh.from_trimesh(trimesh.creation.box(extents=[2, 3, 4]))):
        r = check_mesh(mesh)
        assert r.passed and r.reasons == []
        assert r.is_closed and r.n_holes == 0 and r.n_components == 1 and r.signed_volume > 0
        assert len(r.self_intersections) == 0


def test_open_mesh_counts_its_holes():
    m = sphere()
    far = int(np.argmin(m.triangles.mean(axis=1) @ m.triangles[0].mean(axis=0)))  # the face opposite face 0
    one = Mesh(m.vertices, np.delete(m.faces, [0], axis=0))
    two = Mesh(m.vertices, np.delete(m.faces, [0, far], axis=0))
    assert len(boundary_edges(one)) == 3 and len(boundary_loops(one)) == 1
    assert len(boundary_edges(two)) == 6 and len(boundary_loops(two)) == 2
    r = check_mesh(two)
    assert not r.passed and any("2 hole(s)" in s for s in r.reasons)
    assert r.signed_volume is None
    assert check_mesh(two, thresholds=QualityThresholds(allow_holes=True)).passed


def test_non_manifold_edge_and_pinched_vertex():
    fin = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], [[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    assert non_manifold_edges(fin).tolist() == [[0, 1]]
    r = check_mesh(fin)
    assert any("non-manifold" in s and "more than two faces" in s for s in r.reasons)

    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    tf = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    bowtie = Mesh(np.vstack([tet, -tet[1:]]), np.vstack([tf, np.where(tf == 0, 0, tf + 3)[:, [0, 2, 1]]]))
    assert non_manifold_edges(bowtie).size == 0
    assert non_manifold_vertices(bowtie).tolist() == [0]
    assert non_manifold_vertices(sphere()).size == 0
    assert non_manifold_vertices(Mesh(sphere().vertices, sphere().faces[1:])).size == 0  # a boundary fan is fine
    r = check_mesh(bowtie)
    assert r.is_closed and any("pinched" in s for s in r.reasons)
    assert r.n_components == 1  # one piece through the shared vertex


def test_orientation_and_inverted_normals():
    m = sphere()
    flipped_one = Mesh(m.vertices, np.vstack([m.faces[:1, ::-1], m.faces[1:]]))
    assert len(orientation_defects(flipped_one)) == 3
    r = check_mesh(flipped_one)
    assert any("opposite winding" in s for s in r.reasons)
    inverted = Mesh(m.vertices, m.faces[:, ::-1])
    assert len(orientation_defects(inverted)) == 0
    r = check_mesh(inverted)
    assert r.signed_volume < 0 and any("inward normals" in s for s in r.reasons)
    assert check_mesh(inverted, thresholds=QualityThresholds(allow_inverted=True)).passed


def test_components():
    two = joined(sphere(), sphere(centre=(30.0, 0, 0)))
    labels = connected_components(two)
    assert labels.max() + 1 == 2 and len(np.unique(labels[: sphere().n_faces])) == 1
    r = check_mesh(two)
    assert r.reasons == ["2 connected components (expected one piece)"]


def test_sliver_triangles_fail_the_aspect_ratio():
    m = with_sliver(sphere())
    r = check_mesh(m)
    assert r.is_closed and len(r.inconsistent_edges) == 0 and len(r.self_intersections) == 0
    assert len(r.bad_aspect_faces) == 2 and r.aspect_ratios[r.bad_aspect_faces].min() > 50
    assert not r.passed and len(r.reasons) == 1 and "aspect ratio (radius_ratio) above 20" in r.reasons[0]
    assert check_mesh(m, thresholds=QualityThresholds(max_bad_aspect_faces=2)).passed
    assert check_mesh(m, thresholds=QualityThresholds(max_aspect_ratio=200.0)).passed
    assert not check_mesh(m, thresholds=QualityThresholds(aspect_ratio_definition="edge_ratio")).passed


# ---------------------------------------------------------------- self-intersections
def _reference_pairs(mesh):
    """Pairs found by casting every edge as a segment against the whole mesh with Open3D (all hits)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32))
    )
    F = mesh.faces
    found = set()
    for k in range(3):
        s, e = F[:, k], F[:, (k + 1) % 3]
        d = mesh.vertices[e] - mesh.vertices[s]
        length = np.linalg.norm(d, axis=1)
        rays = np.c_[mesh.vertices[s], d / length[:, None]].astype(np.float32)
        res = scene.list_intersections(o3d.core.Tensor(rays))
        split, ids, t = (res[key].numpy() for key in ("ray_splits", "primitive_ids", "t_hit"))
        for face in range(len(F)):
            for j in range(split[face], split[face + 1]):
                hit = int(ids[j])
                if 1e-6 < t[j] < length[face] - 1e-6 and not {s[face], e[face]} & set(F[hit]):
                    found.add((min(face, hit), max(face, hit)))
    return found


@pytest.mark.parametrize("seed", [1, 2])
def test_overlapping_spheres_intersect_where_open3d_says(seed):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    b = sphere(7.0)
    R = Rotation.random(random_state=seed).as_matrix()
    b = b.copy(vertices=b.vertices @ R.T + rng.uniform(3, 6, size=3))
    m = joined(sphere(10.0), b)
    mine = {tuple(map(int, p)) for p in self_intersections(m)}
    assert len(mine) > 20
    assert mine == _reference_pairs(m)


def test_a_surface_pushed_through_itself_is_caught():
    m = sphere()
    top = int(np.argmax(m.vertices[:, 2]))
    v = m.vertices.copy()
    v[top] = [0.0, 0.0, -15.0]
    pushed = Mesh(v, m.faces)
    r = check_mesh(pushed)
    assert len(r.self_intersections) > 0 and any("intersecting faces" in s for s in r.reasons)
    skipped = check_mesh(pushed, thresholds=QualityThresholds(allow_self_intersections=True))
    assert skipped.self_intersections is None and skipped.intersecting_faces is None


def test_adjacent_faces_count_only_real_overlaps():
    def pairs(v, f):
        return self_intersections(Mesh(v, f)).tolist()

    o, x, y = [0, 0, 0], [1, 0, 0], [0, 1, 0]
    assert pairs([o, x, y, [0.3, 0.5, 0]], [[0, 1, 2], [1, 0, 3]]) == [[0, 1]]  # coplanar, folded over the shared edge
    assert pairs([o, x, y, [0.3, -0.5, 0]], [[0, 1, 2], [1, 0, 3]]) == []  # coplanar, unfolded
    assert pairs([o, x, y, [0.5, 0.5, 1]], [[0, 1, 2], [1, 0, 3]]) == []  # a crease
    big = [o, [2, 0, 0], [0, 2, 0]]
    assert pairs(big + [[0.5, 0.5, -1], [0.5, 0.5, 1]], [[0, 1, 2], [0, 3, 4]]) == [[0, 1]]  # shared vertex, pierces
    assert pairs(big + [[-0.5, -0.5, -1], [-0.5, -0.5, 1]], [[0, 1, 2], [0, 3, 4]]) == []  # shared vertex only
    assert pairs(big + [[2, 1, 0], [1, 2, 0]], [[0, 1, 2], [0, 3, 4]]) == [[0, 1]]  # coplanar sectors overlap
    assert pairs(big + [[-2, -1, 0], [-1, -2, 0]], [[0, 1, 2], [0, 3, 4]]) == []  # coplanar, apart
    # no shared vertex, touching
    assert pairs([o, x, y, [0.2, 0.2, 0], [1, 0, 0.5], [0, 1, 0.5]], [[0, 1, 2], [3, 4, 5]]) == [[0, 1]]


def test_flat_grid_and_unwelded_seams_are_not_intersections():
    x, y = np.meshgrid(np.arange(6.0), np.arange(6.0))
    v = np.c_[x.ravel(), y.ravel(), np.zeros(36)]
    f = [[i * 6 + j, i * 6 + j + 1, i * 6 + j + 7] for i in range(5) for j in range(5)]
    f += [[i * 6 + j, i * 6 + j + 7, i * 6 + j + 6] for i in range(5) for j in range(5)]
    assert self_intersections(Mesh(v, f)).size == 0
    m = sphere()
    soup = Mesh(m.triangles.reshape(-1, 3), np.arange(3 * m.n_faces).reshape(-1, 3))
    assert self_intersections(soup).size == 0
    assert len(boundary_edges(soup)) == 3 * m.n_faces


def test_broad_phase_finds_every_overlapping_box():
    rng = np.random.default_rng(6)
    centres = rng.uniform(0, 20, size=(400, 1, 3))
    tri = centres + rng.normal(size=(400, 3, 3)) * rng.lognormal(0, 0.7, size=(400, 1, 1))
    tri[7] = [[-50, -50, 0], [80, -50, 5], [0, 80, 10]]  # one huge face among small ones
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    overlap = np.all((lo[:, None] <= hi[None]) & (lo[None] <= hi[:, None]), axis=2)
    i, j = np.nonzero(np.triu(overlap, 1))
    expected = set(zip(i.tolist(), j.tolist()))
    for cells in (4096, 8):  # hashed, and brute force for faces over 8 cells
        got = {tuple(p) for p in candidate_pairs(tri, max_cells_per_face=cells).tolist()}
        assert got == expected


# ---------------------------------------------------------------- summary and thresholds
def test_report_summary_is_json_and_thresholds_fit_a_config_table():
    r = check_mesh(with_sliver(sphere()))
    d = r.to_dict()
    text = json.dumps(d, allow_nan=False)
    assert json.loads(text)["passed"] is False
    assert d["aspect_ratio"]["n_above_max"] == 2 and d["thresholds"]["max_aspect_ratio"] == 20.0
    assert "FAIL" in r.to_text() and "aspect ratio" in r.to_text()
    flat = Mesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]])
    json.dumps(check_mesh(flat).to_dict(), allow_nan=False)  # infinite aspect ratios stay JSON-able

    t = build(QualityThresholds, {"max_aspect_ratio": 10, "allow_holes": True}, where="mesh_quality")
    assert t.max_aspect_ratio == 10.0 and t.allow_holes
    with pytest.raises(ConfigError, match="unknown key"):
        build(QualityThresholds, {"max_aspect": 10})
    with pytest.raises(ConfigError, match=">= 1"):
        build(QualityThresholds, {"max_aspect_ratio": 0.5})
    with pytest.raises(ConfigError):
        build(QualityThresholds, {"aspect_ratio_definition": "amira"})
    with pytest.raises(InputError, match="max_aspect_ratio"):
        QualityThresholds(max_aspect_ratio=0.5)
    with pytest.raises(InputError, match="QualityThresholds"):
        check_mesh(sphere(), thresholds={"max_aspect_ratio": 5})


@pytest.mark.skipif(
    not REFERENCE.is_file(),
    reason="probscap/data/scapula_reference.ply is not in the tree yet (a teammate is making it)",
)
def test_reference_scapula_passes():
    r = check_mesh(read_mesh(REFERENCE))
    assert r.passed, r.reasons
