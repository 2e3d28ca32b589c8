"""NIfTI read and write of :class:`~probscap.core.scene.volume.Volume` (nibabel), atomic.

NIfTI's world frame is RAS (x right, y anterior, z superior); probscap's is
LPS. The affine is converted on the way in and out (x and y change sign),
so a volume written and read back lies where it was, and a CT exported from
a scanner lands in probscap's frame. The affine may rotate the voxel axes
but not shear them or mirror them against the world handedness beyond what
NIfTI allows; the unit is stored in the header description (``descrip``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from probscap.core.scene.volume import Volume, check_volume_memory
from probscap.errors import InputError

__all__ = ["read_volume", "write_volume", "NIFTI_SUFFIXES", "LPS_FROM_RAS"]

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
