"""The renderer contract: line integrals through a volume or through closed meshes, per view.

A renderer is a :class:`~probscap.plugins.base.Plugin` registered in the
``probscap.renderers`` entry-point group, with the hooks a scene calls
(:mod:`probscap.core.scene.renderer`). It says what it can integrate in
``accepts`` (``"volume"``, ``"mesh"`` or both) and implements
``_render_volume`` and/or ``_render_meshes``; :meth:`Renderer.render` returns for every detector pixel the line
integral along the ray through that pixel centre (the rays of
:meth:`probscap.core.geometry.View.rays`, from the source towards the
detector for perspective views):

- for a :class:`~probscap.core.scene.volume.Volume`, the integral of its
  trilinear interpolant (zero outside), in the volume's unit times mm;
  attenuation in 1/mm gives a dimensionless line integral;
- for closed meshes, the summed chord lengths in mm, each mesh weighted by
  its ``weight`` (an attenuation in 1/mm gives again a dimensionless integral).

Images are ``(rows, cols)`` float64 arrays, row ``v`` and column ``u`` as
everywhere in probscap.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, TypeAlias

import numpy as np

from probscap.core.geometry.view import View
from probscap.core.mesh.mesh import Mesh
from probscap.core.scene.volume import Volume
from probscap.errors import InputError
from probscap.plugins.base import Plugin

__all__ = ["Renderer", "WeightedMesh", "as_weighted_meshes", "RayGrid", "ray_grid", "slab_interval"]

#: What :func:`as_weighted_meshes` accepts: a Mesh, a WeightedMesh, a (Mesh, weight) pair or a sequence of those.
MeshesLike: TypeAlias = "Mesh | WeightedMesh | tuple[Mesh, float] | Sequence[Mesh | WeightedMesh | tuple[Mesh, float]]"


@dataclass(frozen=True, eq=False)
class WeightedMesh:
    """A closed mesh with a uniform value inside (``weight``: e.g. attenuation in 1/mm; 1 gives chord lengths in mm)."""

    mesh: Mesh
    weight: float = 1.0
    name: str = ""


def as_weighted_meshes(subject: MeshesLike) -> list[WeightedMesh]:
    """Normalise a Mesh, a WeightedMesh, a (mesh, weight) pair or a sequence of those to a list of WeightedMesh."""
    if isinstance(subject, (Mesh, WeightedMesh)) or (
        isinstance(subject, tuple) and len(subject) == 2 and isinstance(subject[0], Mesh)
    ):
        subject = [subject]
    if not isinstance(subject, Sequence) or isinstance(subject, (str, bytes)):
        raise InputError(f"expected a Mesh, a WeightedMesh or a sequence of them, got {type(subject).__name__}")
    out = []
    for k, item in enumerate(subject):
        if isinstance(item, WeightedMesh):
            out.append(item)
        elif isinstance(item, Mesh):
            out.append(WeightedMesh(item, 1.0, f"mesh{k}"))
        elif isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], Mesh):
            out.append(WeightedMesh(item[0], float(item[1]), f"mesh{k}"))
        else:
            raise InputError(f"item {k} is a {type(item).__name__}, not a Mesh, WeightedMesh or (Mesh, weight) pair")
    return out


class Renderer(Plugin):
    """Base of the DRR renderers (the ``probscap.renderers`` group).

    Subclasses set ``accepts`` and implement :meth:`_render_volume` and/or
    :meth:`_render_meshes`; :meth:`render` checks the input and dispatches.
    """

    accepts: ClassVar[tuple[str, ...]] = ()

    def render(self, subject: Volume | MeshesLike, view: View) -> np.ndarray:
        """Line integrals through every pixel of ``view``.

        Parameters
        ----------
        subject : Volume, Mesh, WeightedMesh or sequence of meshes
            What to integrate; see the module text for the units.
        view : View
            The projection; parallel or perspective, any orientation.

        Returns
        -------
        ndarray of shape (rows, cols), float64
            Volume unit x mm for a volume; sum of weight x chord (mm) for meshes.
        """
        if not isinstance(view, View):
            raise InputError(f"parameter `view` must be a probscap View, got {type(view).__name__}")
        if isinstance(subject, Volume):
            if "volume" not in self.accepts:
                raise InputError(
                    f"renderer {self.name!r} integrates closed meshes only, not voxel volumes; use a renderer whose "
                    f"`accepts` "
                    "lists 'volume' for volumes (`probscap plugins` lists them)"
                )
            return self._render_volume(subject, view)
        meshes = as_weighted_meshes(subject)
        if "mesh" not in self.accepts:
            raise InputError(
                f"renderer {self.name!r} integrates voxel volumes only; voxelize the meshes first "
                "(probscap.core.scene.voxelize.voxelize_meshes) or use a renderer whose `accepts` lists 'mesh'"
            )
        return self._render_meshes(meshes, view)

    def chords(self, meshes: MeshesLike, view: View) -> np.ndarray:
        """Chord length (M, rows, cols), mm, of every pixel ray through each of ``meshes`` separately (weights ignored).

        The scene uses it for per-material paths and silhouettes; this default
        renders each mesh alone with weight 1, and renderers that can share
        work between meshes (``mesh``) override it.
        """
        meshes = as_weighted_meshes(meshes)
        if "mesh" not in self.accepts:
            raise InputError(
                f"renderer {self.name!r} integrates voxel volumes only, so it has no chords through meshes"
            )
        if not isinstance(view, View):
            raise InputError(f"parameter `view` must be a probscap View, got {type(view).__name__}")
        return np.stack([self._render_meshes([WeightedMesh(m.mesh, 1.0, m.name)], view) for m in meshes])

    def render_views(self, subject: Volume | MeshesLike, views: Sequence[View]) -> list[np.ndarray]:
        """:meth:`render` for several views of the same subject (renderers may reuse work between them)."""
        return [self.render(subject, v) for v in views]

    def _render_volume(self, volume: Volume, view: View) -> np.ndarray:  # pragma: no cover - per backend
        raise NotImplementedError

    def _render_meshes(self, meshes: list[WeightedMesh], view: View) -> np.ndarray:  # pragma: no cover - per backend
        raise NotImplementedError


@dataclass(frozen=True)
class RayGrid:
    """The rays of all pixel centres of a view as affine functions of (u, v), in a volume's index space.

    For pixel ``(u, v)``: the ray starts at ``o0 + u*ou + v*ov`` (index units)
    and, per mm travelled in the world, moves by
    ``(e0 + u*eu + v*ev) / |f0 + u*fu + v*fv|`` (index units), where the
    ``f`` vectors give the un-normalised world direction. For a parallel view
    ``eu = ev = fu = fv = 0`` and ``|f0| = 1``. The start point lies at
    ``t = 0``; ``t`` counts world mm along the ray.
    """

    o0: np.ndarray
    ou: np.ndarray
    ov: np.ndarray
    e0: np.ndarray
    eu: np.ndarray
    ev: np.ndarray
    f0: np.ndarray
    fu: np.ndarray
    fv: np.ndarray
    parallel: bool

    def rays(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Start points (K, 3) and index-space steps per world mm (K, 3) of pixels (u, v) (K,)."""
        o = self.o0 + u[:, None] * self.ou + v[:, None] * self.ov
        if self.parallel:
            e = self.e0 / np.linalg.norm(self.f0)
            return o, np.broadcast_to(e, o.shape)
        e = self.e0 + u[:, None] * self.eu + v[:, None] * self.ev
        f = self.f0 + u[:, None] * self.fu + v[:, None] * self.fv
        return o, e / np.linalg.norm(f, axis=1, keepdims=True)


def ray_grid(view: View, volume: Volume | None = None) -> RayGrid:
    """Express the pixel rays of ``view`` in the voxel index space of ``volume`` (see :class:`RayGrid`).

    Without a volume the rays are in world mm (origins) and unit world
    directions, as :meth:`View.rays` gives them, but as cheap affine maps.
    """
    Ainv = np.eye(4) if volume is None else np.linalg.inv(volume.affine)
    L = Ainv[:3, :3]
    zero = np.zeros(3)
    M, p4 = view.P[:, :3], view.P[:, 3]
    if view.kind == "parallel":
        # origin(u, v): minimum-norm solution of M[:2] X = (u, v) - p4[:2], affine in (u, v)
        A = M[:2]
        G = A.T @ np.linalg.inv(A @ A.T)  # (3, 2)
        base = -G @ p4[:2]
        d = view.direction
        return RayGrid(
            o0=L @ base + Ainv[:3, 3],
            ou=L @ G[:, 0],
            ov=L @ G[:, 1],
            e0=L @ d,
            eu=zero,
            ev=zero,
            f0=d.copy(),
            fu=zero,
            fv=zero,
            parallel=True,
        )
    src = view.source
    Minv = np.linalg.inv(M)
    return RayGrid(
        o0=L @ src + Ainv[:3, 3],
        ou=zero,
        ov=zero,
        e0=L @ Minv[:, 2],
        eu=L @ Minv[:, 0],
        ev=L @ Minv[:, 1],
        f0=Minv[:, 2].copy(),
        fu=Minv[:, 0].copy(),
        fv=Minv[:, 1].copy(),
        parallel=False,
    )


def slab_interval(
    origins: np.ndarray, steps: np.ndarray, lo: np.ndarray, hi: np.ndarray, *, forward_only: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Where rays ``origins + t * steps`` lie inside the box ``[lo, hi]`` (Kay-Kajiya slabs).

    Parameters
    ----------
    origins, steps : ndarray of shape (K, 3)
    lo, hi : ndarray of shape (3,)
    forward_only : bool
        Clip to ``t >= 0`` (perspective rays start at the source).

    Returns
    -------
    t0, t1 : ndarray of shape (K,)
        Entry and exit parameters; ``t1 <= t0`` where a ray misses the box.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / steps
        ta = (lo - origins) * inv
        tb = (hi - origins) * inv
    tmin = np.minimum(ta, tb)
    tmax = np.maximum(ta, tb)
    # axis-parallel rays: inside the slab -> no constraint, outside -> empty
    flat = steps == 0
    inside = (origins >= lo) & (origins <= hi)
    tmin = np.where(flat, np.where(inside, -np.inf, np.inf), tmin)
    tmax = np.where(flat, np.where(inside, np.inf, -np.inf), tmax)
    t0 = tmin.max(axis=1)
    t1 = tmax.min(axis=1)
    if forward_only:
        t0 = np.maximum(t0, 0.0)
    return t0, t1
