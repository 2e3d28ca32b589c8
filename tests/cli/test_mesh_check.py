"""``probscap mesh-check``: passes clean meshes, flags self-intersections and slivers, exit status per verdict."""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

import probscap
from probscap.cli import main
from probscap.core.mesh import Mesh, write_mesh

REFERENCE = Path(probscap.__file__).parent / "data" / "scapula_reference.ply"


def sphere(radius=10.0, centre=(0.0, 0.0, 0.0)):
    tm = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    return Mesh(np.asarray(tm.vertices) + centre, tm.faces)


@pytest.fixture
def meshes(tmp_path):
    clean = sphere()
    a, b = sphere(), sphere(7.0, (6.0, 1.0, 2.0))
    crossing = Mesh(np.vstack([a.vertices, b.vertices]), np.vstack([a.faces, b.faces + a.n_vertices]))
    # slivers: split the edge (u, v) near u in both faces that share it
    f = clean.faces
    u, v, w = f[0]
    k = int(np.flatnonzero(((f == v) & (np.roll(f, -1, axis=1) == u)).any(axis=1))[0])
    x = int(np.setdiff1d(f[k], [u, v])[0])
    p = clean.vertices[u] + 0.01 * (clean.vertices[v] - clean.vertices[u])
    p *= 10.0 / np.linalg.norm(p)
    n = clean.n_vertices
    faces = [r for i, r in enumerate(f.tolist()) if i not in (0, k)] + [[u, n, w], [n, v, w], [v, n, x], [n, u, x]]
    sliver = Mesh(np.vstack([clean.vertices, p]), faces)
    paths = {}
    for name, m, ext in (("clean", clean, ".ply"), ("crossing", crossing, ".stl"), ("sliver", sliver, ".obj")):
        paths[name] = str(write_mesh(m, tmp_path / f"{name}{ext}"))
    return paths


def test_clean_mesh_passes(meshes, capsys):
    assert main(["mesh-check", meshes["clean"]]) == 0
    out = capsys.readouterr().out
    assert f"{meshes['clean']}: passed" in out and "self-intersections" in out and "1 of 1 mesh(es) passed" in out


def test_self_intersection_is_flagged(meshes, capsys):
    assert main(["mesh-check", meshes["crossing"]]) == 1
    out = capsys.readouterr().out
    line = next(s for s in out.splitlines() if s.strip().startswith("self-intersections"))
    assert line.rstrip().endswith("FAIL")
    assert "intersecting faces" in out and "failed: " + meshes["crossing"] in out
    # allowed (and the second sphere as a second piece): passes
    assert main(["mesh-check", meshes["crossing"], "--allow-self-intersections", "--allow-multiple-components"]) == 0


def test_slivers_are_flagged_and_thresholds_are_options(meshes, capsys):
    assert main(["mesh-check", meshes["sliver"]]) == 1
    out = capsys.readouterr().out
    assert "aspect ratio (radius_ratio) above 20" in out
    assert main(["mesh-check", meshes["sliver"], "--max-aspect-ratio", "500"]) == 0
    assert main(["mesh-check", meshes["sliver"], "--max-bad-aspect-faces", "2"]) == 0
    assert main(["mesh-check", meshes["sliver"], "--aspect-definition", "edge_ratio", "--max-aspect-ratio", "500"]) == 0


def test_several_files_and_json(meshes, capsys):
    assert main(["mesh-check", meshes["clean"], meshes["sliver"], "--json"]) == 1
    data = json.loads(capsys.readouterr().out)
    assert data[meshes["clean"]]["passed"] is True
    assert data[meshes["sliver"]]["passed"] is False and data[meshes["sliver"]]["reasons"]


def test_bad_file_is_a_one_line_error(tmp_path, capsys):
    assert main(["mesh-check", str(tmp_path / "missing.ply")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.ply: no such mesh file" in err[0]
    assert main(["mesh-check", str(tmp_path / "x.ply"), "--max-aspect-ratio", "0.5"]) == 2


@pytest.mark.skipif(
    not REFERENCE.is_file(),
    reason="probscap/data/scapula_reference.ply is not in the tree yet (a teammate is making it)",
)
def test_reference_scapula_passes(capsys):
    assert main(["mesh-check", str(REFERENCE)]) == 0
