"""statismo / Scalismo HDF5 shape models (.h5), read and written with h5py.

The layout (statismo 0.9, what Scalismo's ``StatismoIO`` reads and writes)::

    /version/majorVersion        int32 scalar   0
    /version/minorVersion        int32 scalar   9
    /representer                 group, string attributes name, datasetType
                                 ("POLYGON_MESH" or "POINT_SET"), version/majorVersion, version/minorVersion
    /representer/points          float32 (3, N)  the reference, one row per axis
    /representer/cells           int32 (3, F)    triangles, one row per corner (meshes only)
    /model/mean                  float32 (3N,)   absolute mean positions, interleaved x1, y1, z1, x2, ...
    /model/pcaBasis              float32 (3N, r) orthonormal columns (0.9); U diag(√λ) in 0.8 files
    /model/pcaVariance           float32 (r,)    λ, mm²
    /model/noiseVariance         float32 scalar  mm²
    /modelinfo/build-time, /modelinfo/scores, /modelinfo/modelBuilder-0/{builderName, buildTime, dataInfo/, parameters/}

Scalismo reads only float32 arrays and int32 scalars/cells (its jhdf
reader casts to exactly those types), so that is what is written. probscap
adds a ``/probscap`` group, ignored by statismo and Scalismo, with the same
arrays in float64 and the landmark ids, so a probscap file loads back
bit-for-bit; without it (a file from Scalismo or ``exact=False``) the
float32 arrays are used and the basis is re-orthonormalised by the nearest
orthonormal matrix (``B (BᵀB)^{-1/2}``, a change at float32 rounding level
that mixes no components). Version 0.8 files store ``U diag(√λ)``; the
columns are divided by ``√λ`` (components of zero variance are dropped).
A file without ``/version`` is read as 0.8 or 0.9 according to whether its
basis columns have unit length or length ``√λ``.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from pathlib import Path

import numpy as np

from probscap.errors import InputError

__all__ = ["write_statismo", "read_statismo", "STATISMO_VERSION"]

STATISMO_VERSION = (0, 9)
_PROBSCAP_FORMAT = 1
_REQUIRED = ("representer", "model/mean", "model/pcaBasis", "model/pcaVariance")


def _text(value) -> str:
    if isinstance(value, np.ndarray):
        value = value.reshape(-1)[0] if value.size else b""
    if isinstance(value, bytes):
        return value.split(b"\0", 1)[0].decode("utf-8", "replace")
    return str(value)


def _bytes(text: str) -> np.bytes_:
    return np.bytes_(str(text).encode("ascii", "replace"))


def write_statismo(model, path: str | os.PathLike, *, exact: bool = True) -> Path:
    """Write ``model`` as a statismo 0.9 file Scalismo can read, atomically.

    Parameters
    ----------
    model : LowRankGP
    path : path
        Target file (``.h5``).
    exact : bool, default True
        Also store float64 copies in ``/probscap`` so probscap reads the model
        back exactly (the statismo arrays are float32, as Scalismo needs).
    """
    import h5py

    from probscap._util.atomic import atomic_path

    path = Path(path)
    ref = model.reference
    stamp = time.asctime()
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("version/majorVersion", data=np.int32(STATISMO_VERSION[0]))
            f.create_dataset("version/minorVersion", data=np.int32(STATISMO_VERSION[1]))
            rep = f.create_group("representer")
            rep.attrs["name"] = _bytes("itkStandardMeshRepresenter")
            rep.attrs["version/majorVersion"] = _bytes("0")
            rep.attrs["version/minorVersion"] = _bytes("9")
            rep.attrs["datasetType"] = _bytes("POLYGON_MESH" if ref.n_faces else "POINT_SET")
            rep.create_dataset("points", data=np.ascontiguousarray(ref.vertices.T, dtype=np.float32))
            if ref.n_faces:
                rep.create_dataset("cells", data=np.ascontiguousarray(ref.faces.T, dtype=np.int32))
            m = f.create_group("model")
            m.create_dataset("mean", data=model.mean.reshape(-1).astype(np.float32))
            m.create_dataset("pcaBasis", data=model.basis.astype(np.float32))
            m.create_dataset("pcaVariance", data=model.eigenvalues.astype(np.float32))
            m.create_dataset("noiseVariance", data=np.float32(model.noise_variance))
            info = f.create_group("modelinfo")
            info.create_dataset("build-time", data=_bytes(stamp))
            info.create_dataset("scores", data=np.zeros((1, 1), np.float32))  # statismo's "no scores" marker
            b = info.create_group("modelBuilder-0")
            b.create_dataset("builderName", data=_bytes(model.info.get("builder", "probscap")))
            b.create_dataset("buildTime", data=_bytes(stamp))
            b.create_group("dataInfo")
            params = b.create_group("parameters")
            for k, v in model.info.items():
                if k != "builder" and "/" not in k and k:
                    params.create_dataset(k, data=_bytes(v))
            p = f.create_group("probscap")
            p.attrs["format"] = np.int32(_PROBSCAP_FORMAT)
            p.attrs["landmark_ids"] = _bytes(json.dumps(model.landmark_ids, sort_keys=True))
            p.attrs["info"] = np.bytes_(json.dumps(model.info, sort_keys=True).encode("utf-8"))
            if exact:
                p.create_dataset("points", data=ref.vertices)
                p.create_dataset("mean", data=model.mean)
                p.create_dataset("basis", data=model.basis)
                p.create_dataset("eigenvalues", data=model.eigenvalues)
                p.create_dataset("noise_variance", data=np.float64(model.noise_variance))
    return path


def _fail(path: Path, text: str) -> InputError:
    return InputError(f"{path}: {text}")


def _read_int(f, name: str, path: Path) -> int:
    v = np.asarray(f[name][()])
    if v.size != 1 or v.dtype.kind not in "iuf":
        raise _fail(path, f"/{name} must hold one integer, got {v!r}")
    return int(v.reshape(-1)[0])


def _vector(f, name: str, size: int | None, path: Path) -> np.ndarray:
    ds = f[name]
    if not isinstance(ds, _dataset_type()):
        raise _fail(path, f"/{name} is a group, expected a dataset")
    v = np.asarray(ds[()], dtype=np.float64)
    if v.ndim == 2 and 1 in v.shape:
        v = v.reshape(-1)
    if v.ndim != 1 or (size is not None and v.shape[0] != size):
        want = f"({size},)" if size is not None else "1-dimensional"
        raise _fail(path, f"/{name} has shape {v.shape}, expected {want}")
    if not np.all(np.isfinite(v)):
        raise _fail(path, f"/{name} holds NaN or infinite values")
    return v


def _dataset_type():
    import h5py

    return h5py.Dataset


def _representer(f, path: Path):
    from probscap.core.mesh import Mesh

    rep = f["representer"]
    name = _text(rep.attrs.get("name", b""))
    kind = _text(rep.attrs.get("datasetType", b""))
    if "points" not in rep and name in ("vtkPolyDataRepresenter", "itkMeshRepresenter") and "reference" in rep:
        return _embedded_vtk(rep, path), name
    if kind not in ("", "POLYGON_MESH", "POINT_SET"):
        raise _fail(
            path,
            f"representer datasetType {kind!r} is not a surface or point set; probscap reads "
            f"POLYGON_MESH and POINT_SET models",
        )
    if "points" not in rep:
        raise _fail(path, "missing dataset /representer/points (the reference, float (3, N))")
    pts = np.asarray(rep["points"][()], dtype=np.float64)
    if pts.ndim != 2 or pts.shape[0] != 3:
        raise _fail(path, f"/representer/points has shape {pts.shape}, expected (3, N): one row per axis")
    if not np.all(np.isfinite(pts)):
        raise _fail(path, "/representer/points holds NaN or infinite values")
    faces = np.zeros((0, 3), np.int64)
    if "cells" in rep:
        cells = np.asarray(rep["cells"][()])
        if cells.ndim != 2 or cells.shape[0] != 3 or cells.dtype.kind not in "iu":
            raise _fail(
                path,
                f"/representer/cells has shape {cells.shape} and type {cells.dtype}, expected integers "
                f"(3, F): one row per triangle corner",
            )
        faces = cells.T.astype(np.int64)
        if faces.size and (faces.min() < 0 or faces.max() >= pts.shape[1]):
            raise _fail(
                path, f"/representer/cells refers to vertex {int(faces.max())}, but there are {pts.shape[1]} points"
            )
    elif kind == "POLYGON_MESH":
        raise _fail(path, "a POLYGON_MESH representer needs /representer/cells (int (3, F))")
    return Mesh(pts.T, faces), name


def _embedded_vtk(rep, path: Path):
    import tempfile

    from probscap.core.mesh._vtk import read_vtk

    raw = np.asarray(rep["reference"][()]).astype(np.uint8).tobytes()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d) / "reference.vtk"
        tmp.write_bytes(raw)
        try:
            return read_vtk(tmp)
        except InputError as exc:
            raise _fail(
                path,
                f"the embedded VTK reference (old statismo vtkPolyDataRepresenter) could not be read: "
                f"{exc}; "
                "re-save the model with Scalismo or statismo 0.9 to get the standard layout",
            ) from exc


def _nearest_orthonormal(B: np.ndarray, path: Path) -> np.ndarray:
    if B.shape[1] == 0:
        return B
    G = B.T @ B
    dev = float(np.abs(G - np.eye(len(G))).max())
    if dev > 1e-3:
        raise _fail(
            path,
            f"the columns of /model/pcaBasis are not orthonormal (largest |BᵀB - I| = {dev:.3g}); "
            "check /version (0.8 files store U·sqrt(variance), 0.9 files U)",
        )
    if dev == 0.0:
        return B
    w, V = np.linalg.eigh(G)
    return B @ ((V / np.sqrt(w)) @ V.T)


def read_statismo(path: str | os.PathLike):
    """Read a statismo (0.8 or 0.9) or Scalismo shape model file.

    Returns
    -------
    LowRankGP

    Raises
    ------
    InputError
        Not an HDF5 file, missing datasets, mismatched shapes, NaN values,
        an unsupported version or representer; the message names the file.
    """
    import h5py

    from probscap.core.shape.gp import LowRankGP

    path = Path(path)
    if not path.is_file():
        raise _fail(path, "no such statismo file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise _fail(path, f"not an HDF5 (statismo .h5) file: {exc}") from exc
    with f:
        missing = [f"/{k}" for k in _REQUIRED if k not in f]
        if missing:
            raise _fail(
                path,
                f"missing {', '.join(missing)}; a statismo shape model has /representer, /model/mean, "
                f"/model/pcaBasis and /model/pcaVariance",
            )
        ref, _ = _representer(f, path)
        N = ref.n_vertices
        if "version/majorVersion" in f and "version/minorVersion" in f:
            version = (_read_int(f, "version/majorVersion", path), _read_int(f, "version/minorVersion", path))
        else:
            version = None
        if version is not None and version not in ((0, 8), (0, 9)) and version[0] != 1:
            raise _fail(
                path, f"unsupported statismo version {version[0]}.{version[1]}; probscap reads 0.8, 0.9 and 1.x"
            )
        mean = _vector(f, "model/mean", 3 * N, path)
        ds = f["model/pcaBasis"]
        if not isinstance(ds, h5py.Dataset):
            raise _fail(path, "/model/pcaBasis is a group, expected a dataset")
        B = np.asarray(ds[()], dtype=np.float64)
        if B.ndim == 1 and B.shape[0] == 3 * N:
            B = B[:, None]
        if B.ndim != 2 or B.shape[0] != 3 * N:
            raise _fail(path, f"/model/pcaBasis has shape {B.shape}, expected ({3 * N}, r) for {N} reference points")
        if not np.all(np.isfinite(B)):
            raise _fail(path, "/model/pcaBasis holds NaN or infinite values")
        lam = _vector(f, "model/pcaVariance", B.shape[1], path)
        if np.any(lam < -1e-6 * max(float(np.abs(lam).max()), 1e-300)):
            raise _fail(
                path, f"/model/pcaVariance has negative variances (min {lam.min():.3g}); variances must be >= 0"
            )
        lam = np.clip(lam, 0.0, None)
        noise = 0.0
        if "model/noiseVariance" in f:
            nv = np.asarray(f["model/noiseVariance"][()], dtype=np.float64).reshape(-1)
            if nv.size != 1 or not np.isfinite(nv[0]) or nv[0] < 0:
                raise _fail(path, f"/model/noiseVariance must be one number >= 0, got {nv.tolist()}")
            noise = float(nv[0])
        if version is None:
            norms = np.linalg.norm(B, axis=0)
            version = (0, 9) if np.allclose(norms, 1.0, atol=1e-3) else (0, 8)
        if version == (0, 8):
            keep = np.sqrt(lam) > 1e-8
            B = B[:, keep] / np.sqrt(lam[keep])
            lam = lam[keep]
        info, landmarks = {}, {}
        if "modelinfo/modelBuilder-0/parameters" in f:
            for k, v in f["modelinfo/modelBuilder-0/parameters"].items():
                if isinstance(v, h5py.Dataset):
                    info[k] = _text(v[()])
        if "modelinfo/modelBuilder-0/builderName" in f:
            info["builder"] = _text(f["modelinfo/modelBuilder-0/builderName"][()])
        p = f["probscap"] if "probscap" in f else None
        if p is not None:
            try:
                landmarks = json.loads(_text(p.attrs.get("landmark_ids", b"{}")))
                info = json.loads(_text(p.attrs["info"])) if "info" in p.attrs else info
            except json.JSONDecodeError as exc:
                raise _fail(path, f"/probscap attributes are not valid JSON: {exc}") from exc
            exact = all(k in p for k in ("points", "mean", "basis", "eigenvalues", "noise_variance"))
            if exact:
                pts64 = np.asarray(p["points"][()], dtype=np.float64)
                mean64 = np.asarray(p["mean"][()], dtype=np.float64)
                B64 = np.asarray(p["basis"][()], dtype=np.float64)
                lam64 = np.asarray(p["eigenvalues"][()], dtype=np.float64)
                same = (
                    pts64.shape == (N, 3)
                    and mean64.shape == (N, 3)
                    and B64.shape == B.shape
                    and lam64.shape == lam.shape
                    and np.array_equal(pts64.astype(np.float32), ref.vertices.astype(np.float32))
                    and np.array_equal(mean64.reshape(-1).astype(np.float32), mean.astype(np.float32))
                    and np.array_equal(B64.astype(np.float32), B.astype(np.float32))
                    and np.array_equal(lam64.astype(np.float32), lam.astype(np.float32))
                )
                if same:
                    ref = ref.copy(vertices=pts64)
                    model = LowRankGP(
                        ref,
                        mean64,
                        B64,
                        lam64,
                        noise_variance=float(np.asarray(p["noise_variance"][()])),
                        landmark_ids=landmarks,
                        info=info,
                        _check=False,
                    )
                    return model
                warnings.warn(
                    f"{path}: the /probscap float64 copy does not match the statismo arrays (edited by "
                    f"another tool?); "
                    "using the statismo arrays",
                    RuntimeWarning,
                    stacklevel=2,
                )
    B = _nearest_orthonormal(B, path)
    try:
        return LowRankGP(ref, mean.reshape(N, 3), B, lam, noise_variance=noise, landmark_ids=landmarks, info=info)
    except InputError as exc:
        raise _fail(path, str(exc)) from exc
