"""The Mesh record: geometry against closed forms, file round trips, Open3D, bad files."""

import numpy as np
import pytest
import trimesh

from probscap.core.mesh import Mesh, read_mesh, write_mesh
from probscap.errors import InputError


@pytest.fixture(scope="module")
def box():
    tm = trimesh.creation.box(extents=(10.0, 20.0, 30.0))
    return Mesh(tm.vertices, tm.faces)


@pytest.fixture(scope="module")
def sphere():
    tm = trimesh.creation.icosphere(subdivisions=4, radius=25.0)
    return Mesh(tm.vertices, tm.faces)


def test_box_area_volume_normals(box):
    assert box.area() == pytest.approx(2 * (10 * 20 + 20 * 30 + 10 * 30), rel=1e-12)
    assert box.volume() == pytest.approx(10 * 20 * 30, rel=1e-12)
    assert box.is_watertight()
    # outward: each face normal points away from the centre
    centres = box.triangles.mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", box.face_normals(), centres) > 0)


def test_sphere_is_close_to_analytic(sphere):
    r = 25.0
    # an inscribed polyhedron: area and volume fall short of the sphere's by O(h^2)
    assert sphere.area() == pytest.approx(4 * np.pi * r**2, rel=5e-3)
    assert sphere.volume() == pytest.approx(4 / 3 * np.pi * r**3, rel=5e-3)
    radial = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    assert np.min(np.einsum("ij,ij->i", sphere.vertex_normals(), radial)) > 0.999


def test_open_mesh_is_not_watertight(box):
    assert not Mesh(box.vertices, box.faces[1:]).is_watertight()
    flipped = box.faces.copy()
    flipped[0] = flipped[0, ::-1]
    assert not Mesh(box.vertices, flipped).is_watertight()


@pytest.mark.parametrize("suffix,tol", [(".ply", 0.0), (".vtk", 0.0), (".off", 1e-6), (".obj", 1e-6), (".stl", 1e-5)])
def test_round_trip(tmp_path, sphere, suffix, tol):
    path = write_mesh(sphere, tmp_path / f"s{suffix}")
    back = read_mesh(path)
    assert back.n_faces == sphere.n_faces and back.is_watertight()
    assert back.volume() == pytest.approx(sphere.volume(), rel=1e-6)
    if suffix != ".stl":  # STL stores a soup: vertex order changes on welding
        assert np.array_equal(back.faces, sphere.faces)
        assert np.max(np.abs(back.vertices - sphere.vertices)) <= tol


def test_vtk_and_ply_carry_scalars_and_colours(tmp_path, sphere):
    z = sphere.vertices[:, 2].copy()
    back = read_mesh(write_mesh(sphere, tmp_path / "s.vtk", scalars={"std mm": z}))
    assert np.array_equal(back.point_data["std_mm"], z)
    colours = np.zeros((sphere.n_vertices, 4), np.uint8)
    colours[:, 0] = 255
    tm = trimesh.load(write_mesh(sphere, tmp_path / "c.ply", colors=colours, scalars={"std_mm": z}), process=False)
    assert np.all(tm.visual.vertex_colors[:, 0] == 255)
    with pytest.raises(InputError, match="colors"):
        write_mesh(sphere, tmp_path / "bad.ply", colors=np.zeros((3, 3)))


def test_open3d_round_trip(sphere):
    back = Mesh.from_open3d(sphere.to_open3d())
    assert np.array_equal(back.vertices, sphere.vertices) and np.array_equal(back.faces, sphere.faces)
    assert sphere.to_open3d_tensor().vertex.positions.shape[0] == sphere.n_vertices


def test_bad_files_name_the_file(tmp_path):
    junk = tmp_path / "junk.stl"
    junk.write_bytes(b"\x00\x01 not a mesh")
    with pytest.raises(InputError, match="junk.stl"):
        read_mesh(junk)
    with pytest.raises(InputError, match="no such mesh file"):
        read_mesh(tmp_path / "missing.ply")
    with pytest.raises(InputError, match="unknown mesh format '.xyz'"):
        read_mesh(tmp_path / "a.xyz")
    nan = tmp_path / "nan.obj"
    nan.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    with pytest.raises(InputError, match=r"nan.obj.*finite"):
        read_mesh(nan)
    vtk = tmp_path / "bad.vtk"
    vtk.write_text("hello\n")
    with pytest.raises(InputError, match="not a legacy VTK file"):
        read_mesh(vtk)


def test_failed_write_leaves_no_file(tmp_path, sphere):
    with pytest.raises(InputError):
        write_mesh(sphere, tmp_path / "s.vtk", scalars={"x": np.zeros(3)})
    assert list(tmp_path.iterdir()) == []


def test_validation():
    with pytest.raises(InputError, match=r"shape \(any, 3\)"):
        Mesh(np.zeros((4, 2)), [[0, 1, 2]])
    with pytest.raises(InputError, match="refers to vertex 7"):
        Mesh(np.zeros((4, 3)), [[0, 1, 7]])
    with pytest.raises(InputError, match="finite"):
        Mesh(np.full((3, 3), np.nan), [[0, 1, 2]])
