"""A voxel volume on a regular grid in the LPS world frame, and the memory check made before building one.

The volume holds one value per voxel (linear attenuation in 1/mm, Hounsfield
units, an occupancy fraction, ...) at the voxel *centres*. Index ``(i, j, k)``
lies at world point ``origin + direction @ (spacing * (i, j, k))`` (mm); with
the default identity ``direction`` the axes i, j, k run along x (left), y
(posterior) and z (superior). Between centres the volume is the trilinear
interpolant of the values, and it is zero outside (one voxel beyond the last
centre it has fallen to zero): this continuous function is what the
``numpy`` and ``opencl`` renderers integrate.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from probscap._util.validation import as_array
from probscap.errors import InputError

__all__ = ["Volume", "available_memory_bytes", "check_volume_memory", "DEFAULT_MEMORY_FRACTION"]

#: At most this fraction of the memory free now may go to one volume (see :func:`check_volume_memory`).
DEFAULT_MEMORY_FRACTION = 0.5


@dataclass(frozen=True, eq=False)
class Volume:
    """Values on a regular 3D grid.

    Parameters
    ----------
    data : ndarray of shape (I, J, K), float32 or float64
        One value per voxel centre, in ``unit``.
    spacing : array_like of shape (3,), float64, mm
        Voxel size along i, j, k.
    origin : array_like of shape (3,), float64, mm
        World (LPS) position of the centre of voxel (0, 0, 0).
    direction : ndarray of shape (3, 3), float64, optional
        Orthonormal matrix whose *columns* are the world directions of the
        i, j and k axes (identity: i = x, j = y, k = z).
    unit : str
        What the values are: ``"1/mm"`` (linear attenuation), ``"HU"``,
        ``"fraction"`` (occupancy in [0, 1]) or any label.
    """

    data: np.ndarray
    spacing: np.ndarray = field(default_factory=lambda: np.ones(3))
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    direction: np.ndarray = field(default_factory=lambda: np.eye(3))
    unit: str = "1/mm"

    def __post_init__(self):
        data = np.asarray(self.data)
        if data.ndim != 3 or min(data.shape) < 1:
            raise InputError(
                f"parameter `data` must be a 3-dimensional array with every axis >= 1, got shape {data.shape}"
            )
        if data.dtype not in (np.float32, np.float64):
            data = data.astype(np.float32)
        if not np.all(np.isfinite(data)):
            raise InputError(
                f"parameter `data` must be finite, got {int(np.count_nonzero(~np.isfinite(data)))} NaN "
                f"or infinite voxels"
            )
        spacing = as_array(self.spacing, "spacing", shape=(3,), copy=True)
        if np.any(spacing <= 0):
            raise InputError(f"parameter `spacing` must be > 0 mm on every axis, got {spacing.tolist()}")
        origin = as_array(self.origin, "origin", shape=(3,), copy=True)
        direction = as_array(self.direction, "direction", shape=(3, 3), copy=True)
        if not np.allclose(direction.T @ direction, np.eye(3), atol=1e-9):
            raise InputError(
                "parameter `direction` must be an orthonormal 3x3 matrix (columns: world directions of "
                "the i, j, k axes)"
            )
        for a in (spacing, origin, direction):
            a.setflags(write=False)
        object.__setattr__(self, "data", data)
        object.__setattr__(self, "spacing", spacing)
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "direction", direction)

    # ------------------------------------------------------------------ geometry
    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.data.shape)

    @property
    def nbytes(self) -> int:
        return int(self.data.nbytes)

    @property
    def affine(self) -> np.ndarray:
        """The 4x4 matrix from homogeneous voxel indices to world mm (LPS)."""
        A = np.eye(4)
        A[:3, :3] = self.direction * self.spacing[None, :]
        A[:3, 3] = self.origin
        return A

    def index_to_world(self, index) -> np.ndarray:
        """World points (K, 3) mm of (fractional) voxel indices (K, 3)."""
        ijk = as_array(index, "index", shape=(None, 3))
        return ijk @ (self.direction * self.spacing[None, :]).T + self.origin

    def world_to_index(self, points) -> np.ndarray:
        """Fractional voxel indices (K, 3) of world points (K, 3) mm."""
        X = as_array(points, "points", shape=(None, 3))
        return ((X - self.origin) @ self.direction) / self.spacing

    def corners(self) -> np.ndarray:
        """World positions (8, 3) mm of the corners of the region where the volume can be non-zero.

        That region reaches one voxel beyond the outer centres (where the
        trilinear interpolant has fallen to zero).
        """
        n = np.array(self.shape, dtype=float)
        lo, hi = -np.ones(3), n
        c = np.array(
            [[hi[0] if i & 1 else lo[0], hi[1] if i & 2 else lo[1], hi[2] if i & 4 else lo[2]] for i in range(8)]
        )
        return self.index_to_world(c)

    def bounds(self) -> np.ndarray:
        """Axis-aligned world box (2, 3) mm enclosing :meth:`corners`."""
        c = self.corners()
        return np.stack([c.min(axis=0), c.max(axis=0)])

    def with_data(self, data, *, unit: str | None = None) -> Volume:
        """The same grid holding other values (same shape)."""
        data = np.asarray(data)
        if data.shape != self.shape:
            raise InputError(f"parameter `data` must have the volume's shape {self.shape}, got {data.shape}")
        return Volume(data, self.spacing, self.origin, self.direction, self.unit if unit is None else unit)

    def __repr__(self) -> str:
        return (
            f"Volume(shape={self.shape}, spacing={self.spacing.tolist()} mm, "
            f"origin={np.round(self.origin, 3).tolist()} mm, "
            f"unit={self.unit!r}, dtype={self.data.dtype})"
        )


def available_memory_bytes() -> int | None:
    """Memory available to a new allocation now (bytes), or ``None`` when the system does not say."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def check_volume_memory(
    shape, *, itemsize: int = 4, copies: int = 1, limit_bytes: int | None = None, what: str = "volume"
) -> int:
    """Check, before any work, that ``copies`` arrays of ``shape`` fit in memory.

    Parameters
    ----------
    shape : sequence of int
        Voxels per axis.
    itemsize : int
        Bytes per voxel (4 for float32).
    copies : int
        How many such arrays the caller will hold at once.
    limit_bytes : int, optional
        Hard limit; by default :data:`DEFAULT_MEMORY_FRACTION` of the memory
        available now.
    what : str
        Named in the error.

    Returns
    -------
    int
        The bytes needed.

    Raises
    ------
    InputError
        Too large; the message says by how much and what to change.
    """
    shape = tuple(int(s) for s in shape)
    need = int(np.prod(np.array(shape, dtype=np.float64)) * itemsize * copies)
    if limit_bytes is None:
        avail = available_memory_bytes()
        limit_bytes = None if avail is None else int(avail * DEFAULT_MEMORY_FRACTION)
    if limit_bytes is not None and need > limit_bytes:
        raise InputError(
            f"the {what} of {shape[0]}x{shape[1]}x{shape[2]} voxels needs {need / 2**20:.0f} MiB "
            f"({copies} array(s) of {itemsize} bytes per voxel), more than the {limit_bytes / 2**20:.0f} MiB allowed; "
            "use a coarser voxel spacing, a smaller bounding box, or the `mesh` renderer, which needs no voxels"
        )
    return need
