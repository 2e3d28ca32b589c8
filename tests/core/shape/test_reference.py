"""The shipped reference scapula: topology, even edges, landmarks, world frame and the link to myo-sim's scapula.stl.

Nothing here reruns the repair (scripts/derive_reference_scapula.py); the
tests read the shipped files and, for the transform, the installed myo-sim.
"""

import hashlib
import json
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from probscap.core.landmarks import SCAPULA_LANDMARKS, read_landmarks
from probscap.core.mesh import check_mesh, read_mesh
from probscap.core.mesh.metrics import point_to_surface_distance
from probscap.core.mesh.quality import connected_components
from probscap.core.shape import (
    reference,
    reference_landmark_ids,
    reference_landmarks,
    reference_metadata,
    reference_scapula,
)
from probscap.errors import InputError

DATA = Path(str(resources.files("probscap").joinpath("data")))


@pytest.fixture(scope="module")
def mesh():
    return reference_scapula()


@pytest.fixture(scope="module")
def meta():
    return reference_metadata()


@pytest.fixture(scope="module")
def points(mesh):
    return {k: mesh.vertices[i] for k, i in reference_landmark_ids().items()}


# ------------------------------------------------------------------ topology and size
def test_closed_genus0_outward_single_piece(mesh):
    assert mesh.is_watertight()  # every edge in two faces of opposite winding
    assert mesh.n_vertices - len(mesh.edges()) + mesh.n_faces == 2  # Euler characteristic of a sphere: no through-holes
    assert connected_components(mesh).max() == 0
    assert mesh.volume() > 0  # outward normals
    report = check_mesh(mesh)  # also: no self-intersections, no degenerate faces, aspect ratio <= 20
    assert report.passed, report.reasons


def test_vertex_count_and_even_edges(mesh):
    assert 4000 <= mesh.n_vertices <= 10000
    e = mesh.edges()
    lengths = np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1)
    # Botsch-Kobbelt remeshing to a target L splits edges above 4/3 L and collapses those below 4/5 L; lengths
    # spread evenly over that band have a coefficient of variation of (4/3 - 4/5) / sqrt(12) / 1.07 = 0.14.
    # Marching-cubes or quadric-decimated meshes have 0.4 and more, so 0.2 tells an even mesh apart.
    assert lengths.std() / lengths.mean() < 0.2
    assert lengths.min() > 0.5 * lengths.mean() and lengths.max() < 1.5 * lengths.mean()


def test_metadata_describes_the_mesh(mesh, meta):
    m = meta["mesh"]
    assert (m["n_vertices"], m["n_faces"]) == (mesh.n_vertices, mesh.n_faces)
    e = mesh.edges()
    lengths = np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1)
    assert m["edge_length_mm"]["mean"] == pytest.approx(lengths.mean(), rel=1e-9)
    assert m["volume_mm3"] == pytest.approx(mesh.volume(), rel=1e-9)
    d = meta["repair"]["distance_mm"]["repaired_to_original"]
    assert d["mean"] < 0.1 and d["p95"] < 0.5  # "within a fraction of a millimetre of the original"
    assert meta["source"]["package"] == "myo-sim" and len(meta["source"]["sha256"]) == 64


def test_shipped_files_are_small():
    for name in reference.REFERENCE_FILES.values():
        assert (DATA / name).stat().st_size < 1_000_000


# ------------------------------------------------------------------ landmarks
def test_landmark_ids_are_valid_vertices(mesh):
    ids = reference_landmark_ids()
    assert sorted(ids) == sorted(SCAPULA_LANDMARKS)
    assert all(isinstance(i, int) and 0 <= i < mesh.n_vertices for i in ids.values())
    assert len(set(ids.values())) == 6


def test_landmark_json_holds_the_vertex_positions(mesh):
    ids = reference_landmark_ids()
    from_file = read_landmarks(DATA / "scapula_landmarks.json", dim=3, ids=SCAPULA_LANDMARKS)
    assert [lm.id for lm in from_file] == list("ABCDEF")
    for lm in from_file:
        np.testing.assert_array_equal(lm.point, mesh.vertices[ids[lm.id]])
    assert [lm.id for lm in reference_landmarks()] == list("ABCDEF")
    raw = json.loads((DATA / "scapula_landmarks.json").read_text())
    assert all(set(item) <= {"id", "coordinates", "description"} for item in raw)  # Scalismo's landmark JSON


def test_anatomy_in_the_world_frame(mesh, meta, points):
    """LPS mm, right scapula: lateral is -x, posterior +y, superior +z; origin at the bounding-box centre."""
    np.testing.assert_allclose(mesh.bounds().mean(axis=0), 0.0, atol=1e-9)
    A, B, C, D, E, F = (points[k] for k in "ABCDEF")
    centroid = mesh.centroid()
    medial_x = min(A[0], E[0], F[0])
    assert B[0] < medial_x - 30 and D[0] < medial_x - 30  # glenoid rim and acromion lateral of the medial border
    gh = np.asarray(meta["frame"]["glenohumeral_centre_world_mm"])
    assert gh[0] < centroid[0] - 20  # the glenoid faces the humeral head, laterally
    assert E[2] > F[2] > A[2] and E[2] - A[2] > 100  # superior angle above the spine root above the inferior angle
    assert D[2] > B[2] + 20  # acromion above the infraglenoid rim
    assert C[1] < min(B[1], F[1], centroid[1]) - 20  # the coracoid points anteriorly
    assert F[1] > C[1] and A[1] > C[1]  # the blade lies behind the coracoid
    height = mesh.bounds()[1, 2] - mesh.bounds()[0, 2]
    assert 120 < height < 200  # adult scapula, mm


# ------------------------------------------------------------------ the link to myo-sim
def test_transforms_compose(meta):
    f = meta["frame"]
    T_wr = np.asarray(f["T_world_from_myosim_root"])
    T_rs = np.asarray(f["T_myosim_root_from_scapula_body_m"])
    T_ws = np.asarray(f["T_world_from_scapula_stl"])
    for T in (T_wr, T_rs, T_ws):
        R = T[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)
        np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    S = np.diag([1000.0, 1000.0, 1000.0, 1.0])
    expected = T_wr @ S @ T_rs @ np.linalg.inv(S)  # world mm <- root mm <- root m <- body m <- body mm
    np.testing.assert_allclose(T_ws, expected, atol=1e-6)
    names = [link["name"] for link in f["body_chain"]]
    assert names[0] == "Torso" and "arm_attach_r" in names and names[-3:] == ["clavicle_r", "clavphant_r", "scapula_r"]


def _installed_stl(meta):
    myo_sim = pytest.importorskip("myo_sim")
    stl = Path(myo_sim.__file__).parent / "models" / "meshes" / "scapula.stl"
    if not stl.is_file() or hashlib.sha256(stl.read_bytes()).hexdigest() != meta["source"]["sha256"]:
        pytest.skip("the installed myo-sim ships another scapula.stl than the one the reference was derived from")
    return stl


def test_transform_maps_the_stl_onto_the_repaired_surface(mesh, meta):
    stl = read_mesh(_installed_stl(meta))  # 770 welded vertices, metres
    T = np.asarray(meta["frame"]["T_world_from_scapula_stl"])
    world = (1000.0 * stl.vertices) @ T[:3, :3].T + T[:3, 3]
    d = point_to_surface_distance(world, mesh)
    # stated tolerance (docs/reference_scapula.md): half the STL's vertices within 0.25 mm of the repaired
    # surface, 95 % within 1 mm, all within 3 mm (the rest sit on thin edges rounded off by the repair)
    assert np.median(d) < 0.25
    assert np.quantile(d, 0.95) < 1.0
    assert d.max() < 3.0
    # and a wrong frame would not: the same points mirrored to a left scapula miss by centimetres
    assert np.median(point_to_surface_distance(world * [-1, 1, 1], mesh)) > 5.0


# ------------------------------------------------------------------ the loader
def test_fresh_objects_each_call():
    a = reference_metadata()
    a["landmark_ids"]["A"] = -1
    assert reference_metadata()["landmark_ids"]["A"] >= 0
    ids = reference_landmark_ids()
    ids["A"] = -1
    assert reference_landmark_ids()["A"] >= 0
    assert reference_scapula() is not reference_scapula()


@pytest.mark.parametrize(
    "role,call", [("mesh", reference_scapula), ("metadata", reference_metadata), ("landmarks", reference_landmarks)]
)
def test_missing_file_is_an_input_error(monkeypatch, role, call):
    caches = (reference._mesh, reference._metadata_text, reference._landmarks)
    monkeypatch.setitem(reference.REFERENCE_FILES, role, "no_such_file.dat")
    for c in caches:
        c.cache_clear()
    try:
        with pytest.raises(InputError, match="no_such_file.dat.*missing"):
            call()
    finally:
        monkeypatch.undo()
        for c in caches:
            c.cache_clear()
