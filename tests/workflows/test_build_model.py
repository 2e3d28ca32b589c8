"""``build_model`` / ``probscap build-model``: end to end on a tiny set, resume, NIfTI label maps, every bad input."""

import numpy as np
import pytest
from _bones import scapula_bone, small_scapula

from probscap.core.landmarks import Landmark, write_landmarks
from probscap.core.mesh import Mesh, write_mesh
from probscap.errors import InputError
from probscap.workflows.build_model import build_model, find_bones, label_map_surface, read_bone


def _reference_files(folder):
    """The decimated scapula as reference (502 vertices), landmarks A-F at its vertices nearest the full ones."""
    from scipy.spatial import cKDTree

    from probscap.core.shape import reference_landmark_ids, reference_scapula

    ref = small_scapula(1000)
    full = reference_scapula()
    lms = [
        Landmark(k, ref.vertices[cKDTree(ref.vertices).query(full.vertices[v])[1]])
        for k, v in reference_landmark_ids().items()
    ]
    write_mesh(ref, folder / "ref.ply")
    write_landmarks(folder / "ref_landmarks.json", lms)
    return folder / "ref.ply", folder / "ref_landmarks.json"


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    root = tmp_path_factory.mktemp("bones")
    bones = root / "bones"
    bones.mkdir()
    for seed, suffix in zip(range(4), (".stl", ".ply", ".obj", ".vtk")):
        write_mesh(scapula_bone(seed), bones / f"bone{seed}{suffix}")
    ref, lms = _reference_files(root)
    return root, bones, ref, lms


@pytest.mark.slow
def test_cli_end_to_end_then_resume_from_the_cache(tiny_set, capsys):
    import probscap
    from probscap.cli import main

    root, bones, ref, lms = tiny_set
    out = root / "model.h5"
    code = main(
        [
            "build-model",
            "--bones",
            str(bones),
            "--out",
            str(out),
            "--reference",
            str(ref),
            "--landmarks",
            str(lms),
            "--report",
            str(root / "report"),
            "--specificity-samples",
            "5",
            "--quiet",
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "rank 3" in printed and "4 bones (0 from the cache" in printed
    model = probscap.load_model(str(out))
    assert model.n_vertices == 502 and model.rank == 3 and sorted(model.landmark_ids) == list("ABCDEF")
    assert np.array_equal(model.reference.faces, read_bone(ref).faces) and model.sample(0).is_watertight()
    assert "build-model" in model.info["builder"] and model.info["n_bones"] == "4"
    # in the reference's frame: its landmarks near the reference's (bones differ by up to 10 % in size and 3 mm bumps)
    ref_mesh = read_bone(ref)
    lm = model.landmark_ids
    d = np.linalg.norm(model.mean[list(lm.values())] - ref_mesh.vertices[list(lm.values())], axis=1)
    assert d.max() < 15.0
    for name in (
        "ssm_measures.md",
        "ssm_measures.json",
        "bones.json",
        "compactness.png",
        "generalisation.png",
        "specificity.png",
    ):
        assert (root / "report" / name).is_file(), name
    assert "| modes |" in (root / "report" / "ssm_measures.md").read_text()

    # resume: the same settings find every bone in the cache and give the same model
    res = probscap.build_model(bones, out, reference=ref, landmarks=lms, progress=False)
    assert all(b["cached"] for b in res.bones) and len(res.bones) == 4
    assert all(b["registration_distance_mm"] < 1.0 for b in res.bones)
    again = probscap.load_model(str(out))
    assert np.array_equal(again.mean, model.mean) and np.array_equal(again.eigenvalues, model.eigenvalues)
    # a changed bone is registered again, the others come from the cache
    write_mesh(scapula_bone(7), bones / "bone1.ply")
    res = build_model(bones, out, reference=ref, landmarks=lms, progress=False, augment="20:1.0", augment_rank=20)
    assert [b["cached"] for b in res.bones] == [True, False, True, True]
    assert res.model.rank == 20 and res.pca.rank == 3
    assert res.model.total_variance() > res.pca.total_variance()


def test_label_map_surface_is_a_closed_sphere_where_the_affine_puts_it(tmp_path):
    """A ball of radius 15 mm in an anisotropic grid: closed, one piece, its volume and centre as made (LPS mm)."""
    from probscap.core.scene.volume import Volume
    from probscap.core.scene.volume_io import write_volume

    spacing = np.array([0.8, 1.0, 1.2])
    centre = np.array([12.0, -30.0, 55.0])
    shape = (60, 48, 40)
    origin = centre - spacing * (np.array(shape) - 1) / 2
    idx = np.indices(shape).reshape(3, -1).T * spacing + origin
    data = np.zeros(shape, np.float32)
    data.reshape(-1)[np.linalg.norm(idx - centre, axis=1) <= 15.0] = 3
    data[0, 0, 0] = 1  # another label, elsewhere
    path = write_volume(Volume(data, spacing, origin, np.eye(3), "label"), tmp_path / "ball.nii.gz", dtype=np.int16)
    mesh = read_bone(path, label=3)
    assert mesh.is_watertight() and mesh.volume() > 0
    r = np.linalg.norm(mesh.vertices - centre, axis=1)
    assert np.abs(mesh.centroid() - centre).max() < 0.1
    assert abs(r.mean() - 15.0) < 0.5 * spacing.max()  # within half a voxel of the true sphere
    assert mesh.volume() == pytest.approx(4 / 3 * np.pi * 15.0**3, rel=0.06)
    with pytest.raises(InputError, match=r"ball\.nii\.gz: label 5 is not in the label map; it holds 1, 3"):
        read_bone(path, label=5)
    with pytest.raises(InputError, match=r"ball\.nii\.gz: the label map holds 2 non-zero labels \(1, 3\); say which"):
        read_bone(path)


def test_bad_bones_are_refused_naming_the_file(tmp_path):
    bone = small_scapula(1000)
    open_mesh = Mesh(bone.vertices, bone.faces[1:])  # one triangle missing: one hole
    write_mesh(open_mesh, tmp_path / "open.ply")
    with pytest.raises(InputError, match=r"open\.ply: the surface is open: 1 hole\(s\) with 3 boundary vertices"):
        read_bone(tmp_path / "open.ply")
    two = Mesh(np.vstack([bone.vertices, bone.vertices + 200.0]), np.vstack([bone.faces, bone.faces + bone.n_vertices]))
    write_mesh(two, tmp_path / "two.stl")
    with pytest.raises(InputError, match=r"two\.stl: the surface has 2 separate pieces.*--largest-component"):
        read_bone(tmp_path / "two.stl")
    assert read_bone(tmp_path / "two.stl", largest_component=True).n_vertices == bone.n_vertices
    (tmp_path / "broken.stl").write_bytes(b"\x00\x01 not an stl at all")
    with pytest.raises(InputError, match=r"broken\.stl"):
        read_bone(tmp_path / "broken.stl")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(InputError, match=r"notes\.txt: not a bone file"):
        find_bones([tmp_path / "notes.txt", tmp_path / "two.stl"])
    with pytest.raises(InputError, match="at least 2 bones"):
        find_bones([tmp_path / "two.stl"])
    with pytest.raises(InputError, match=r"missing: no such file or folder"):
        find_bones([tmp_path / "missing"])


def test_a_bone_of_the_other_side_or_in_metres_is_refused_naming_the_file(tiny_set, tmp_path):
    root, _, ref, lms = tiny_set
    bone = scapula_bone(0)
    write_mesh(Mesh(bone.vertices * [-1.0, 1.0, 1.0], bone.faces[:, ::-1]), tmp_path / "a_left.stl")
    write_mesh(bone, tmp_path / "b_right.stl")
    with pytest.raises(InputError, match=r"a_left\.stl: it looks like a bone of the other side.*--mirror auto"):
        build_model(tmp_path, reference=ref, progress=False)
    metres = tmp_path / "m"
    metres.mkdir()
    write_mesh(bone.copy(vertices=bone.vertices / 1000.0), metres / "a_in_metres.stl")
    write_mesh(bone, metres / "b.stl")
    with pytest.raises(InputError, match=r"a_in_metres\.stl: its size .* --units m"):
        build_model(metres, reference=ref, progress=False)


def test_label_map_without_the_label_is_refused_before_any_registration(tmp_path):
    from probscap.core.scene.volume import Volume

    vol = Volume(np.zeros((8, 8, 8), np.float32), np.ones(3), np.zeros(3), np.eye(3), "label")
    with pytest.raises(InputError, match="no non-zero labels"):
        label_map_surface(vol, 2, name="empty.nii")
