"""statismo/Scalismo .h5: exact round trip, the Scalismo layout to the letter, files built with h5py, bad files."""

import os
import types

import h5py
import numpy as np
import pytest
from _shape_models import mixed_model, model_cov, rel

from probscap.core.shape import LowRankGP, read_statismo, write_statismo
from probscap.errors import InputError


def scalismo_file(path, points, faces, mean, basis, variance, *, version=(0, 9), noise=None, vlen_strings=False):
    """A model file laid out as Scalismo's StatismoIO.writeStatismoPDM writes it, built with h5py only."""
    text = (lambda s: s) if vlen_strings else (lambda s: np.bytes_(s.encode()))
    with h5py.File(path, "w") as f:
        f["model/mean"] = np.asarray(mean, np.float32).reshape(-1)
        f["model/noiseVariance"] = np.array([0.0 if noise is None else noise], np.float32)  # Scalismo: Array(0f)
        f["model/pcaBasis"] = np.asarray(basis, np.float32)
        f["model/pcaVariance"] = np.asarray(variance, np.float32)
        f["modelinfo/build-time"] = text("Mon Jan 01 00:00:00 CET 2024")
        rep = f.create_group("representer")
        rep.attrs["name"] = text("itkStandardMeshRepresenter")
        rep.attrs["version/majorVersion"] = text("0")
        rep.attrs["version/minorVersion"] = text("9")
        rep.attrs["datasetType"] = text("POLYGON_MESH" if faces is not None else "POINT_SET")
        rep["points"] = np.asarray(points, np.float32).T
        if faces is not None:
            rep["cells"] = np.asarray(faces, np.int32).T
        if version is not None:
            f["version/majorVersion"] = np.int32(version[0])
            f["version/minorVersion"] = np.int32(version[1])
        f["modelinfo/modelBuilder-0/buildTime"] = text("Mon Jan 01 00:00:00 CET 2024")
        f["modelinfo/modelBuilder-0/builderName"] = text("This is a useless info.")
        f.create_group("modelinfo/modelBuilder-0/parameters")
        f.create_group("modelinfo/modelBuilder-0/dataInfo")


def _source():
    m = mixed_model()
    return m, m.reference.vertices, m.reference.faces, m.mean, m.basis, m.eigenvalues


def test_probscap_file_round_trips_exactly(tmp_path):
    m = mixed_model().posterior([1, 2], mixed_model().mean[[1, 2]] + 3.0, 1.0)
    m = LowRankGP(
        m.reference,
        m.mean,
        m.basis,
        m.eigenvalues,
        noise_variance=0.25,
        landmark_ids=m.landmark_ids,
        info={"kernel": "k", "note": "é"},
    )
    path = m.save(tmp_path / "model.h5")
    back = LowRankGP.load(path)
    assert np.array_equal(back.reference.vertices, m.reference.vertices)
    assert np.array_equal(back.reference.faces, m.reference.faces)
    for name in ("mean", "basis", "eigenvalues"):
        assert np.array_equal(getattr(back, name), getattr(m, name)), name
    assert back.noise_variance == m.noise_variance
    assert back.landmark_ids == m.landmark_ids and back.info == m.info
    again = back.save(tmp_path / "again.h5")
    assert np.array_equal(LowRankGP.load(again).basis, m.basis)


def test_written_file_has_scalismos_layout(tmp_path):
    m = mixed_model()
    path = write_statismo(m, tmp_path / "model.h5")
    N, r, F = m.n_vertices, m.rank, m.reference.n_faces
    with h5py.File(path, "r") as f:
        for name in ("version/majorVersion", "version/minorVersion"):
            assert f[name].dtype == np.int32 and f[name].shape == ()
        assert (int(f["version/majorVersion"][()]), int(f["version/minorVersion"][()])) == (0, 9)
        rep = f["representer"]
        assert rep.attrs["name"] == b"itkStandardMeshRepresenter"
        assert rep.attrs["datasetType"] == b"POLYGON_MESH"
        assert rep["points"].dtype == np.float32 and rep["points"].shape == (3, N)
        assert rep["cells"].dtype == np.int32 and rep["cells"].shape == (3, F)
        assert np.array_equal(rep["points"][()][:, 5], m.reference.vertices[5].astype(np.float32))  # one row per axis
        assert np.array_equal(rep["cells"][()][:, 7], m.reference.faces[7])
        mean = f["model/mean"][()]
        assert mean.dtype == np.float32 and mean.shape == (3 * N,)
        assert np.array_equal(mean[3:6], m.mean[1].astype(np.float32))  # interleaved x1, y1, z1, x2, ...
        assert f["model/pcaBasis"].dtype == np.float32 and f["model/pcaBasis"].shape == (3 * N, r)
        assert f["model/pcaVariance"].dtype == np.float32 and f["model/pcaVariance"].shape == (r,)
        assert f["model/noiseVariance"].dtype == np.float32
        B = f["model/pcaBasis"][()].astype(np.float64)
        assert np.abs(B.T @ B - np.eye(r)).max() < 1e-5  # orthonormal (0.9), not scaled by √λ
        for name in (
            "modelinfo/build-time",
            "modelinfo/scores",
            "modelinfo/modelBuilder-0/builderName",
            "modelinfo/modelBuilder-0/buildTime",
            "modelinfo/modelBuilder-0/parameters",
            "modelinfo/modelBuilder-0/dataInfo",
        ):
            assert name in f, name


def test_float32_only_file_loads_with_an_orthonormal_basis(tmp_path):
    m = mixed_model()
    back = LowRankGP.load(write_statismo(m, tmp_path / "m.h5", exact=False))
    assert np.abs(back.basis.T @ back.basis - np.eye(m.rank)).max() < 1e-12
    assert rel(model_cov(back), model_cov(m)) < 1e-5  # float32 storage
    assert back.landmark_ids == m.landmark_ids


@pytest.mark.parametrize("vlen", [False, True])
def test_scalismo_layout_file_built_with_h5py_loads(tmp_path, vlen):
    m, pts, faces, mean, basis, lam = _source()
    path = tmp_path / "scalismo.h5"
    scalismo_file(path, pts, faces, mean, basis, lam, vlen_strings=vlen)
    got = read_statismo(path)
    assert got.n_vertices == m.n_vertices and got.rank == m.rank
    assert np.array_equal(got.reference.faces, faces)
    assert np.abs(got.reference.vertices - pts).max() < 1e-5
    assert np.abs(got.mean - mean).max() < 1e-5
    assert np.abs(got.eigenvalues - lam).max() < 1e-6 * lam.max()
    assert np.abs(np.abs(got.basis) - np.abs(basis)).max() < 1e-5  # same columns, no mixing
    assert got.noise_variance == 0.0 and got.landmark_ids == {}


def test_version_08_file_stores_the_basis_scaled_by_sqrt_variance(tmp_path):
    m, pts, faces, mean, basis, lam = _source()
    path = tmp_path / "old.h5"
    scalismo_file(path, pts, faces, mean, basis * np.sqrt(lam), lam, version=(0, 8))
    got = read_statismo(path)
    assert np.abs(got.basis - basis).max() < 1e-4
    assert rel(model_cov(got), model_cov(m)) < 1e-5


def test_file_without_version_is_read_by_its_basis_norms(tmp_path):
    m, pts, faces, mean, basis, lam = _source()
    scalismo_file(tmp_path / "a.h5", pts, faces, mean, basis, lam, version=None)
    scalismo_file(tmp_path / "b.h5", pts, faces, mean, basis * np.sqrt(lam), lam, version=None)
    for name in ("a.h5", "b.h5"):
        assert rel(model_cov(read_statismo(tmp_path / name)), model_cov(m)) < 1e-5


def test_point_set_model(tmp_path):
    m, pts, _, mean, basis, lam = _source()
    scalismo_file(tmp_path / "p.h5", pts, None, mean, basis, lam)
    got = read_statismo(tmp_path / "p.h5")
    assert got.reference.n_faces == 0 and got.n_vertices == m.n_vertices
    marg = m.marginal([0, 1, 2, 3])
    assert read_statismo(marg.save(tmp_path / "marg.h5")).reference.n_faces == 0


# ---------------------------------------------------------------- bad files
def _broken(path, edit):
    m, pts, faces, mean, basis, lam = _source()
    scalismo_file(path, pts, faces, mean, basis, lam)
    with h5py.File(path, "a") as f:
        edit(f)
    return path


def _replace(name, value):
    def edit(f):
        del f[name]
        f[name] = value

    return edit


N, R = mixed_model().n_vertices, mixed_model().rank


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda f: f.__delitem__("model/pcaBasis"), "missing /model/pcaBasis"),
        (lambda f: f.__delitem__("representer/points"), "missing dataset /representer/points"),
        (lambda f: f.__delitem__("representer/cells"), "needs /representer/cells"),
        (_replace("model/mean", np.zeros(3 * N - 3, np.float32)), r"/model/mean has shape"),
        (_replace("model/pcaBasis", np.zeros((3 * N - 3, R), np.float32)), r"/model/pcaBasis has shape"),
        (_replace("model/pcaVariance", np.ones(R + 1, np.float32)), r"/model/pcaVariance has shape"),
        (_replace("representer/points", np.zeros((N, 3), np.float32)), r"expected \(3, N\)"),
        (_replace("representer/cells", np.full((3, 4), 10**6, np.int32)), "refers to vertex"),
        (_replace("model/pcaBasis", np.full((3 * N, R), np.nan, np.float32)), "NaN"),
        (_replace("model/pcaBasis", np.ones((3 * N, R), np.float32)), "not orthonormal"),
        (_replace("model/pcaVariance", -np.ones(R, np.float32)), "negative variances"),
        (_replace("version/majorVersion", np.int32(2)), "unsupported statismo version"),
    ],
)
def test_bad_statismo_files_raise_input_error_naming_the_file(tmp_path, edit, message):
    path = _broken(tmp_path / "bad.h5", edit)
    with pytest.raises(InputError, match=message) as info:
        read_statismo(path)
    assert str(path) in str(info.value)


def test_not_an_hdf5_file(tmp_path):
    path = tmp_path / "model.h5"
    path.write_text("solid not a model\n")
    with pytest.raises(InputError, match="not an HDF5") as info:
        read_statismo(path)
    assert str(path) in str(info.value)
    with pytest.raises(InputError, match="no such statismo file"):
        read_statismo(tmp_path / "absent.h5")


class _ExplodingInfo(dict):
    def items(self):
        raise RuntimeError("disk full (simulated)")


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    m = mixed_model()
    path = m.save(tmp_path / "model.h5")
    before = path.read_bytes()
    fake = types.SimpleNamespace(
        **{
            k: getattr(m, k)
            for k in (
                "reference",
                "n_vertices",
                "rank",
                "mean",
                "basis",
                "eigenvalues",
                "noise_variance",
                "landmark_ids",
            )
        }
    )
    fake.info = _ExplodingInfo(builder="x")
    with pytest.raises(RuntimeError, match="simulated"):
        write_statismo(fake, path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["model.h5"]


def test_old_vtk_polydata_representer_with_embedded_reference(tmp_path):
    from probscap.core.mesh._vtk import write_vtk

    m, pts, faces, mean, basis, lam = _source()
    write_vtk(m.reference, tmp_path / "ref.vtk")
    raw = np.frombuffer((tmp_path / "ref.vtk").read_bytes(), dtype=np.int8)
    path = tmp_path / "old.h5"
    with h5py.File(path, "w") as f:  # statismo 0.8 with vtkPolyDataRepresenter: no /version, basis U·sqrt(λ)
        rep = f.create_group("representer")
        rep.attrs["name"] = np.bytes_(b"vtkPolyDataRepresenter")
        rep["reference"] = raw
        f["model/mean"] = mean.reshape(-1).astype(np.float32)
        f["model/pcaBasis"] = (basis * np.sqrt(lam)).astype(np.float32)
        f["model/pcaVariance"] = lam.astype(np.float32)
        f["model/noiseVariance"] = np.float32(0.0)
    got = read_statismo(path)
    assert np.array_equal(got.reference.faces, faces) and np.abs(got.reference.vertices - pts).max() < 1e-9
    assert rel(model_cov(got), model_cov(m)) < 1e-5
