"""Volumes from files: NIfTI read and write (nibabel, atomic) and DICOM CT series (pydicom).

NIfTI's world frame is RAS (x right, y anterior, z superior); probscap's is
LPS. The affine is converted on the way in and out (x and y change sign),
so a volume written and read back lies where it was, and a CT exported from
a scanner lands in probscap's frame. The affine may rotate the voxel axes
but not shear them or mirror them against the world handedness beyond what
NIfTI allows; the unit is stored in the header description (``descrip``).

A DICOM series (:func:`read_dicom_series`) is already in LPS: its slices
are ordered along the normal of their ``ImageOrientationPatient``, spaced
by the distance between consecutive ``ImagePositionPatient`` (which must be
uniform), and their stored values mapped to HU with ``RescaleSlope`` and
``RescaleIntercept``. :func:`read_ct` takes either form.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from probscap.core.scene.volume import Volume, check_volume_memory
from probscap.errors import InputError

__all__ = ["read_volume", "write_volume", "read_dicom_series", "read_ct", "NIFTI_SUFFIXES", "LPS_FROM_RAS"]

NIFTI_SUFFIXES = (".nii", ".nii.gz")

#: Homogeneous matrix from RAS to LPS millimetres (its own inverse).
LPS_FROM_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])


def _check_suffix(path: Path) -> None:
    if not path.name.lower().endswith(NIFTI_SUFFIXES):
        raise InputError(f"{path}: a NIfTI volume must end in .nii or .nii.gz")


def read_volume(path: str | os.PathLike, *, unit: str | None = None, memory_limit_bytes: int | None = None) -> Volume:
    """Read a NIfTI-1/2 volume into the LPS world frame.

    Parameters
    ----------
    path : path
        ``.nii`` or ``.nii.gz``.
    unit : str, optional
        What the values are; by default the unit written by
        :func:`write_volume` in the header, else ``"HU"`` (a CT).
    memory_limit_bytes : int, optional
        Refuse, before loading, a volume needing more (default: half the free memory).

    Returns
    -------
    Volume
        float32 data with the scaling slope and intercept applied.
    """
    import nibabel as nib

    path = Path(path)
    _check_suffix(path)
    if not path.is_file():
        raise InputError(f"{path}: no such NIfTI file")
    try:
        img = nib.load(str(path))
    except Exception as exc:
        raise InputError(f"{path}: not a readable NIfTI volume: {exc}") from exc
    shape = img.shape
    if len(shape) == 4 and shape[3] == 1:
        shape = shape[:3]
    if len(shape) != 3:
        raise InputError(f"{path}: expected a 3D volume, got shape {img.shape}")
    check_volume_memory(shape, itemsize=4, limit_bytes=memory_limit_bytes, what=f"volume in {path.name}")
    data = np.asarray(img.dataobj, dtype=np.float32).reshape(shape)
    affine = LPS_FROM_RAS @ np.asarray(img.affine, dtype=float)
    lin = affine[:3, :3]
    spacing = np.linalg.norm(lin, axis=0)
    if np.any(spacing <= 0):
        raise InputError(f"{path}: the affine has a zero-length voxel axis: {img.affine.tolist()}")
    direction = lin / spacing
    if not np.allclose(direction.T @ direction, np.eye(3), atol=1e-5):
        raise InputError(
            f"{path}: the voxel axes are sheared (not orthogonal); resample the volume onto an orthogonal grid first"
        )
    # re-orthonormalise tiny rounding away
    u, _, vt = np.linalg.svd(direction)
    direction = u @ vt
    if unit is None:
        descrip = img.header.get("descrip", b"") if hasattr(img.header, "get") else b""
        text = bytes(np.asarray(descrip).tobytes()).split(b"\0")[0].decode("ascii", "replace")
        unit = text[len("probscap unit=") :] if text.startswith("probscap unit=") else "HU"
    return Volume(data, spacing, affine[:3, 3], direction, unit)


def write_volume(volume: Volume, path: str | os.PathLike, *, dtype=np.float32) -> Path:
    """Write ``volume`` as NIfTI-1 (RAS affine, gzip for ``.nii.gz``) atomically.

    Parameters
    ----------
    volume : Volume
    path : path
        ``.nii`` or ``.nii.gz``.
    dtype : numpy dtype
        Stored voxel type (float32 by default; int16 suits HU volumes).
    """
    import nibabel as nib

    from probscap._util.atomic import atomic_path

    path = Path(path)
    _check_suffix(path)
    data = volume.data
    if np.issubdtype(np.dtype(dtype), np.integer):
        info = np.iinfo(dtype)
        if data.min() < info.min or data.max() > info.max:
            raise InputError(
                f"volume values {data.min():g}..{data.max():g} do not fit in {np.dtype(dtype).name}; "
                f"write float32 instead"
            )
        data = np.rint(data)
    img = nib.Nifti1Image(np.asarray(data, dtype=dtype), LPS_FROM_RAS @ volume.affine)
    img.header.set_xyzt_units("mm")
    img.header["descrip"] = f"probscap unit={volume.unit}"[:79].encode("ascii", "replace")
    img.set_qform(img.affine, code=1)
    img.set_sform(img.affine, code=1)
    with atomic_path(path) as tmp:
        nib.save(img, str(tmp))
    return path


def _dicom_files(path: Path) -> list[Path]:
    if path.is_dir():
        return sorted(p for p in path.rglob("*") if p.is_file())
    if path.is_file():
        return sorted(p for p in path.parent.iterdir() if p.is_file())
    raise InputError(f"{path}: no such DICOM file or folder")


def read_dicom_series(
    path: str | os.PathLike, *, series_uid: str | None = None, memory_limit_bytes: int | None = None
) -> Volume:
    """Read a DICOM CT series (one slice per file) into a HU :class:`Volume` in LPS.

    Parameters
    ----------
    path : path
        The folder holding the series (searched recursively), or one of its files.
    series_uid : str, optional
        ``SeriesInstanceUID`` to read when the folder holds several series.
    memory_limit_bytes : int, optional
        Refuse, before loading the pixels, a volume needing more (default: half the free memory).

    Returns
    -------
    Volume
        float32 HU; index ``(i, j, k)`` = (column, row, slice), so the
        direction's columns are the row direction, the column direction and
        the slice normal of ``ImageOrientationPatient``.
    """
    try:
        import pydicom
    except ImportError as exc:  # pragma: no cover - pydicom is a dependency
        from probscap.errors import MissingDependencyError

        raise MissingDependencyError(
            "reading DICOM needs pydicom; install it with: pip install 'pydicom>=3,<4'"
        ) from exc
    path = Path(path)
    if path.is_file() and series_uid is None:  # one file names its series; its folder may hold others
        try:
            series_uid = str(pydicom.dcmread(str(path), stop_before_pixels=True).get("SeriesInstanceUID", "")) or None
        except Exception as exc:
            raise InputError(f"{path}: not a readable DICOM file: {exc}") from exc
    headers = []
    for f in _dicom_files(path):
        try:
            ds = pydicom.dcmread(str(f), stop_before_pixels=True)
        except Exception:
            continue
        if "ImagePositionPatient" in ds and "ImageOrientationPatient" in ds and "PixelSpacing" in ds:
            headers.append((f, ds))
    if not headers:
        raise InputError(
            f"{path}: no DICOM image slices with ImagePositionPatient, ImageOrientationPatient and PixelSpacing found"
        )
    uids = sorted({str(ds.get("SeriesInstanceUID", "")) for _, ds in headers})
    if series_uid is not None:
        headers = [(f, ds) for f, ds in headers if str(ds.get("SeriesInstanceUID", "")) == series_uid]
        if not headers:
            raise InputError(f"{path}: no slices of series {series_uid!r}; the folder holds {', '.join(uids)}")
    elif len(uids) > 1:
        raise InputError(
            f"{path} holds {len(uids)} DICOM series ({', '.join(uids)}); pass the one to read as series_uid"
        )
    iop = np.array([float(x) for x in headers[0][1].ImageOrientationPatient])
    row_dir, col_dir = iop[:3], iop[3:]
    normal = np.cross(row_dir, col_dir)
    if not (
        abs(np.linalg.norm(row_dir) - 1) < 1e-3
        and abs(np.linalg.norm(col_dir) - 1) < 1e-3
        and abs(row_dir @ col_dir) < 1e-3
    ):
        raise InputError(f"{path}: ImageOrientationPatient {iop.tolist()} is not two orthonormal directions")
    for f, ds in headers:
        if not np.allclose([float(x) for x in ds.ImageOrientationPatient], iop, atol=1e-4):
            raise InputError(
                f"{f}: its ImageOrientationPatient differs from the series' first slice; a tilted or "
                f"mixed series must be resampled first"
            )
    pos = np.array([[float(x) for x in ds.ImagePositionPatient] for _, ds in headers])
    depth = pos @ normal
    order = np.argsort(depth)
    headers = [headers[i] for i in order]
    pos, depth = pos[order], depth[order]
    if len(headers) > 1:
        gaps = np.diff(depth)
        if np.any(gaps <= 1e-6):
            raise InputError(
                f"{path}: two slices lie at the same position ({depth[np.argmin(gaps)]:.3f} mm along the "
                f"normal); remove duplicates"
            )
        if np.ptp(gaps) > 1e-2 * max(float(np.median(gaps)), 1e-6) + 1e-3:
            raise InputError(
                f"{path}: the slices are not evenly spaced ({gaps.min():.3f}-{gaps.max():.3f} mm); resample the "
                f"series onto a regular grid first"
            )
        dz = float(np.mean(gaps))
    else:
        dz = float(headers[0][1].get("SliceThickness", 1.0) or 1.0)
    first = headers[0][1]
    rows, cols = int(first.Rows), int(first.Columns)
    ps = [float(x) for x in first.PixelSpacing]  # (between rows, between columns), mm
    check_volume_memory(
        (cols, rows, len(headers)), itemsize=4, limit_bytes=memory_limit_bytes, what=f"CT series in {path}"
    )
    data = np.empty((cols, rows, len(headers)), dtype=np.float32)
    for k, (f, _) in enumerate(headers):
        ds = pydicom.dcmread(str(f))
        if int(ds.Rows) != rows or int(ds.Columns) != cols:
            raise InputError(f"{f}: {ds.Rows}x{ds.Columns} pixels, the series' first slice {rows}x{cols}")
        px = ds.pixel_array.astype(np.float32)
        slope = float(ds.get("RescaleSlope", 1.0) or 1.0)
        intercept = float(ds.get("RescaleIntercept", 0.0) or 0.0)
        data[:, :, k] = (px * slope + intercept).T
    direction = np.stack([row_dir, col_dir, normal], axis=1)
    u, _, vt = np.linalg.svd(direction)
    return Volume(data, np.array([ps[1], ps[0], dz]), pos[0], u @ vt, "HU")


def read_ct(path: str | os.PathLike, *, memory_limit_bytes: int | None = None) -> Volume:
    """A CT in HU from a NIfTI file (``.nii``, ``.nii.gz``) or a DICOM series (its folder, or one of its files)."""
    path = Path(path)
    if path.name.lower().endswith(NIFTI_SUFFIXES):
        return read_volume(path, unit="HU", memory_limit_bytes=memory_limit_bytes)
    if not path.exists():
        raise InputError(f"{path}: no such CT (give a .nii / .nii.gz file or a DICOM series' folder)")
    return read_dicom_series(path, memory_limit_bytes=memory_limit_bytes)
