"""Bone as a CT sees it: a cortical shell around a trabecular interior, thickness-dependent, with partial volume.

A solid mesh of cortical bone (1.92 g/cm^3, about +1,935 HU at 60 keV)
makes the scapula far too bright: its blade is a thin plate, and its thick
parts (glenoid, spine, processes, lateral border) are mostly trabecular
bone and marrow. :class:`LayeredBone` is the model used instead for every
bone of a realistic scene:

- a point of a closed bone mesh at depth ``d`` below its surface is
  cortical bone where ``d <= thickness_mm`` and trabecular bone deeper;
  so where the bone is thinner than twice the shell (the blade, thin
  ribs) it is cortical through and through, and where it is thick the
  shell is a small part of it (thickness-dependent by construction);
- the two tissues are CT numbers (``cortical_hu``, ``trabecular_hu``) split
  into water and cortical bone as everywhere in probscap
  (:meth:`Material.from_hu`), scaled together by ``density_scale`` (the
  excess over water, so 0.2 is osteoporotic and 1.5 dense bone).

Defaults, from the literature rather than from any CT used here: cortical
bone as ICRU-44 cortical bone (NIST SRD 126: 1.92 g/cm^3, +1,935 HU at
60 keV), cancellous bone +250 HU (the middle of the +150 to +400 HU that
clinical CT gives trabecular bone of the shoulder and spine), a shell of
1.0 mm (the cortical thickness of the glenoid neck and the scapular
borders is 1-2 mm, of the blade's faces 0.3-1 mm).

It is computed in two ways, which agree exactly for planar surfaces:

- **along rays** (:meth:`LayeredBone.paths`, with the ``shell`` lengths
  of the ``mesh`` renderer, :meth:`probscap.backends.mesh.MeshRenderer.shell_chords`):
  a ray entering or leaving through a face at incidence cosine ``c``
  spends ``thickness / c`` in the shell there, at most the whole stretch
  between the entry and its exit. Exact for planar faces; on a curved
  surface it underestimates the shell of grazing rays (for a sphere of
  radius R the image-integrated shell is ``4 pi t R^2 - (8 pi / 3) (t R)^1.5``
  instead of its volume ``4 pi (t R^2 - t^2 R + t^3 / 3)``: 10 % less at
  R = 20 mm, t = 1 mm);
- **on voxels** (:func:`shell_fractions`, for CT volumes and the voxel
  renderers): the mesh is voxelized on a grid ``fine_mm`` fine inside each
  voxel of the target grid, every inside point gets its depth below the
  surface (the distance to the nearest of the exact points where the fine
  grid's lines cross the surface), and each target voxel holds the
  fractions of its volume inside the bone and inside the shell: the
  partial volume at the CT's voxel size, so a 2.5 mm slice through the
  blade averages it with the tissue around it, as a real CT does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from probscap._util.validation import check_positive
from probscap.core.scene.materials import Material
from probscap.errors import InputError

__all__ = ["LayeredBone", "CORTICAL_HU", "shell_fractions", "layered_volume"]

#: CT number of ICRU-44 cortical bone (1.92 g/cm^3) at 60 keV: 1000 (mu_bone - mu_water) / mu_water.
CORTICAL_HU = 1935.0


@dataclass(frozen=True)
class LayeredBone:
    """A cortical shell of ``thickness_mm`` around a trabecular interior (see the module text).

    Parameters
    ----------
    cortical, trabecular : Material
    thickness_mm : float
        Shell thickness, mm (> 0).
    """

    cortical: Material
    trabecular: Material
    thickness_mm: float

    def __post_init__(self):
        check_positive(self.thickness_mm, "thickness_mm")

    @classmethod
    def from_hu(
        cls,
        *,
        cortical_hu: float = CORTICAL_HU,
        trabecular_hu: float = 250.0,
        thickness_mm: float = 1.0,
        density_scale: float = 1.0,
    ) -> LayeredBone:
        """The model from CT numbers (at 60 keV), their excess over water scaled by ``density_scale``."""
        k = check_positive(density_scale, "density_scale")
        for name, h in (("cortical_hu", cortical_hu), ("trabecular_hu", trabecular_hu)):
            if not np.isfinite(h) or h < -1000:
                raise InputError(f"parameter `{name}` must be a CT number >= -1000 HU, got {h!r}")
        return cls(
            Material.from_hu(max(-1000.0, k * cortical_hu), name=f"cortical bone ({k * cortical_hu:.0f} HU)"),
            Material.from_hu(max(-1000.0, k * trabecular_hu), name=f"trabecular bone ({k * trabecular_hu:.0f} HU)"),
            float(thickness_mm),
        )

    @classmethod
    def from_params(cls, params, *, density_scale: float | None = None) -> LayeredBone:
        """From a :class:`~probscap.core.scene.settings.BoneParams` (``density_scale`` overrides its own)."""
        k = params.density_scale if density_scale is None else density_scale
        return cls.from_hu(
            cortical_hu=params.cortical_hu,
            trabecular_hu=params.trabecular_hu,
            thickness_mm=params.cortical_mm,
            density_scale=k,
        )

    @property
    def bases(self) -> list[str]:
        out = list(self.trabecular.composition)
        return out + [b for b in self.cortical.composition if b not in out]

    def paths(self, chord, shell) -> dict:
        """Basis density line integrals (g/cm^3 x mm) of rays with ``chord`` mm in the bone, ``shell`` mm of it in the
        shell.

        Parameters
        ----------
        chord, shell : ndarray or float, mm
            ``0 <= shell <= chord``.

        Returns
        -------
        dict of str to ndarray
            ``trabecular * (chord - shell) + cortical * shell`` per basis material.
        """
        out = {}
        for b in self.bases:
            rt = self.trabecular.composition.get(b, 0.0)
            rc = self.cortical.composition.get(b, 0.0)
            out[b] = rt * (np.asarray(chord) - np.asarray(shell)) + rc * np.asarray(shell)
        return out

    def hu(self, inside, shell, *, outside_hu=-1000.0, energy_kev: float = 60.0) -> np.ndarray:
        """CT numbers of voxels holding the fractions ``inside`` (bone) and ``shell`` (cortex, part of ``inside``) of
        their volume.

        The rest of each voxel holds ``outside_hu`` (a number or an array of
        the same shape); mixing is linear in attenuation at ``energy_kev``.
        """
        from probscap.core.scene.materials import mu_to_hu

        hc = float(mu_to_hu(self.cortical.mu(energy_kev), energy_kev))
        ht = float(mu_to_hu(self.trabecular.mu(energy_kev), energy_kev))
        inside = np.asarray(inside, dtype=np.float64)
        shell = np.asarray(shell, dtype=np.float64)
        return (1.0 - inside) * np.asarray(outside_hu, dtype=np.float64) + (inside - shell) * ht + shell * hc


def _sub_grid(mesh, origin, shape, spacing, margin: int = 1):
    """Index ranges (3 slices) of the voxels of a grid that can meet ``mesh``, grown by ``margin`` voxels; None when
    none."""
    lo, hi = mesh.bounds()
    i0 = np.floor((lo - origin) / spacing + 0.5).astype(int) - margin
    i1 = np.ceil((hi - origin) / spacing - 0.5).astype(int) + margin + 1
    i0 = np.maximum(i0, 0)
    i1 = np.minimum(i1, np.asarray(shape))
    if np.any(i1 <= i0):
        return None
    return tuple(slice(int(a), int(b)) for a, b in zip(i0, i1))


def _surface_samples(mesh, origin, shape, spacing) -> np.ndarray:
    """Exact surface points (P, 3) mm: where the grid lines along x, y and z cross the mesh (Open3D ray casting)."""
    import open3d as o3d

    centre = 0.5 * (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor((mesh.vertices - centre).astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32))
    )
    out = []
    for a in range(3):
        b, c = [k for k in range(3) if k != a]
        gb = origin[b] + spacing[b] * np.arange(shape[b]) - centre[b]
        gc = origin[c] + spacing[c] * np.arange(shape[c]) - centre[c]
        rays = np.zeros((len(gb) * len(gc), 6), dtype=np.float32)
        rays[:, b] = np.repeat(gb, len(gc))
        rays[:, c] = np.tile(gc, len(gb))
        rays[:, a] = origin[a] - spacing[a] - centre[a]
        rays[:, 3 + a] = 1.0
        hits = scene.list_intersections(o3d.core.Tensor(rays))
        rid = hits["ray_ids"].numpy().astype(np.int64)
        pts = rays[rid, :3].astype(np.float64)
        pts[:, a] += hits["t_hit"].numpy().astype(np.float64)
        out.append(pts + centre)
    return np.concatenate(out)


def shell_fractions(
    mesh, *, origin, shape, spacing, thickness_mm: float, fine_mm: float = 0.5, memory_limit_bytes: int | None = None
):
    """Fractions of every voxel of a grid inside a closed mesh and inside its cortical shell.

    Each voxel is split into ``ceil(spacing / fine_mm)`` parts per axis; a
    part's centre is inside by the ray-parity vote of
    :func:`~probscap.core.scene.voxelize.voxelize_mesh` and in the shell
    where its depth, the distance to the nearest of the exact points where
    the parts' grid lines cross the surface, is less than ``thickness_mm``.

    Parameters
    ----------
    mesh : Mesh
        Closed, outward oriented (mm).
    origin : array_like of shape (3,), mm
        Centre of voxel (0, 0, 0) (axes along x, y, z).
    shape : tuple of 3 int
    spacing : array_like of shape (3,), mm
    thickness_mm : float
        Shell thickness, mm.
    fine_mm : float
        Largest spacing of the parts, mm.
    memory_limit_bytes : int, optional

    Returns
    -------
    inside, shell : ndarray of shape ``shape``, float32 in [0, 1]
        ``shell <= inside``.
    """
    from probscap.core.scene.volume import check_volume_memory
    from probscap.core.scene.voxelize import voxelize_mesh

    t = check_positive(thickness_mm, "thickness_mm")
    fine = check_positive(fine_mm, "fine_mm")
    origin = np.asarray(origin, dtype=float)
    spacing = np.broadcast_to(np.asarray(spacing, dtype=float), (3,)).copy()
    shape = tuple(int(s) for s in shape)
    inside = np.zeros(shape, dtype=np.float32)
    shell = np.zeros(shape, dtype=np.float32)
    box = _sub_grid(mesh, origin, shape, spacing)
    if box is None:
        return inside, shell
    sub_shape = tuple(b.stop - b.start for b in box)
    sub_origin = origin + spacing * np.array([b.start for b in box])
    s = np.maximum(1, np.ceil(spacing / fine - 1e-9)).astype(int)
    fsp = spacing / s
    fshape = tuple(int(n * k) for n, k in zip(sub_shape, s))
    check_volume_memory(
        fshape, itemsize=14 + 8, limit_bytes=memory_limit_bytes, what="fine grid of the bone's cortical shell"
    )
    forigin = sub_origin - 0.5 * spacing + 0.5 * fsp
    fin = voxelize_mesh(mesh, origin=forigin, shape=fshape, spacing=fsp) > 0.5
    fshell = np.zeros(fshape, dtype=bool)
    if fin.any():
        from scipy import ndimage
        from scipy.spatial import cKDTree

        # a point of depth < t has an outside point within t plus a fine diagonal, so within k fine voxels
        # along each axis: the points that k erosions (3x3x3) remove hold the shell; their depth is the
        # distance to the nearest exact surface point (grid-line crossings, a fine voxel apart or less)
        k = int(np.ceil((t + float(np.linalg.norm(fsp))) / float(fsp.min())))
        core = ndimage.binary_erosion(np.pad(fin, 1), structure=np.ones((3, 3, 3), dtype=bool), iterations=k)[
            1:-1, 1:-1, 1:-1
        ]
        band = np.argwhere(fin & ~core)
        if len(band):
            tree = cKDTree(_surface_samples(mesh, forigin, fshape, fsp))
            depth, _ = tree.query(forigin + band * fsp, k=1, distance_upper_bound=t)
            hit = band[np.isfinite(depth) & (depth < t)]
            fshell[hit[:, 0], hit[:, 1], hit[:, 2]] = True
    I, J, K = sub_shape
    inside[box] = fin.reshape(I, s[0], J, s[1], K, s[2]).mean(axis=(1, 3, 5), dtype=np.float64)
    shell[box] = fshell.reshape(I, s[0], J, s[1], K, s[2]).mean(axis=(1, 3, 5), dtype=np.float64)
    return inside, shell


def layered_volume(
    mesh,
    bone: LayeredBone,
    volume,
    *,
    fine_mm: float = 0.5,
    energy_kev: float = 60.0,
    memory_limit_bytes: int | None = None,
):
    """A HU volume with ``mesh`` made of ``bone`` put into it: each voxel keeps the share of it outside the bone.

    Parameters
    ----------
    mesh : Mesh
        Closed bone surface (mm, world).
    bone : LayeredBone
    volume : Volume
        In HU, axes along x, y, z (identity ``direction``).
    fine_mm : float
        See :func:`shell_fractions`.

    Returns
    -------
    Volume
        HU, same grid.
    """
    if volume.unit != "HU":
        raise InputError(f"parameter `volume` must hold HU, got unit {volume.unit!r}")
    if not np.allclose(volume.direction, np.eye(3), atol=1e-9):
        raise InputError(
            "layered_volume needs a volume with axes along x, y, z (identity direction); resample it first"
        )
    inside, shell = shell_fractions(
        mesh,
        origin=volume.origin,
        shape=volume.shape,
        spacing=volume.spacing,
        thickness_mm=bone.thickness_mm,
        fine_mm=fine_mm,
        memory_limit_bytes=memory_limit_bytes,
    )
    box = _sub_grid(mesh, volume.origin, volume.shape, volume.spacing)
    data = volume.data.astype(np.float32, copy=True)
    if box is not None:
        data[box] = bone.hu(inside[box], shell[box], outside_hu=volume.data[box], energy_kev=energy_kev).astype(
            np.float32
        )
    return volume.with_data(data)
