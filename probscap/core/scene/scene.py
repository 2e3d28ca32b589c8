"""The scene: objects with materials, views, and the effects to simulate; rendered by any renderer.

A :class:`Scene` holds what is imaged (meshes or voxel volumes, each with a
:class:`~probscap.core.scene.materials.Material`), the detectors
(:class:`~probscap.core.geometry.View`) and the effects it lists. Nothing
else is computed: a scene of homogeneous meshes rendered by the ``mesh``
renderer never voxelizes, no random number is drawn unless ``noise`` is
listed, and only the views asked for are rendered.

Rendering a view (``scene.render(renderer)``, any object with the hooks of
:class:`~probscap.core.scene.renderer.Renderer`):

1. line integrals of density per basis material (water, cortical bone, ...)
   through every object, from the renderer: chord lengths of meshes
   (``mesh``), or line integrals through voxel volumes (``numpy``,
   ``opencl``; meshes are voxelized on a common grid first);
2. ``soft_tissue``: the exact chord lengths through the elliptic body,
   less those through the objects inside it;
3. monoenergetic attenuation at ``energy_kev``, or ``polyenergetic``;
4. ``scatter``, ``blur`` and ``noise`` on the intensity;
5. the image ``-ln(I / I0)``, or with ``binary`` the silhouette;
6. fiducial markers (if asked) as exact sphere line integrals on top.

The beads of a calibration ``phantom`` (if given) are exact sphere line
integrals added to the anatomy's before the intensity effects, so they are
blurred, scattered and noisy like the rest (on top of a ``binary`` image).

Each mesh object can have its silhouette (``mask``) made per view, exact at
pixel centres: by ray casting with a renderer that accepts meshes (the
image's own, or ``mask_renderer``), or by testing the pixel centres against
the projected faces.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from probscap.core.geometry.view import View
from probscap.core.mesh.mesh import Mesh
from probscap.core.scene import effects as fx
from probscap.core.scene import voxelize as vox
from probscap.core.scene.materials import Material
from probscap.core.scene.materials import material as named_material
from probscap.core.scene.projection import check_view_sees, fiducial_line_integrals, project_landmarks, shape_to_fit
from probscap.core.scene.renderer import Renderer, check_renderer
from probscap.core.scene.settings import EFFECTS, SceneSettings, _effects
from probscap.core.scene.volume import Volume, check_volume_memory
from probscap.errors import ConfigError, InputError

__all__ = ["SceneObject", "RenderedView", "Scene", "model_box", "object_material"]


@dataclass(frozen=True, eq=False)
class SceneObject:
    """One imaged object.

    Parameters
    ----------
    name : str
    geometry : Mesh or Volume
        A closed mesh (mm) of uniform ``material``, or a volume in HU.
    material : Material, optional
        Required for meshes; volumes hold HU.
    mask : bool
        Make this object's silhouette per view (meshes only).
    role : {"object", "anatomy"}
        ``"anatomy"`` marks structures added by the ``anatomy`` effect.
    """

    name: str
    geometry: Mesh | Volume
    material: Material | None = None
    mask: bool = False
    role: str = "object"

    def __post_init__(self):
        if isinstance(self.geometry, Mesh):
            if self.material is None:
                raise InputError(f"object {self.name!r}: a mesh object needs a material")
        elif isinstance(self.geometry, Volume):
            if self.geometry.unit != "HU":
                raise InputError(
                    f"object {self.name!r}: a volume object must hold Hounsfield units (unit 'HU'), got "
                    f"unit {self.geometry.unit!r}"
                )
            if self.mask:
                raise InputError(f"object {self.name!r}: silhouettes are made for mesh objects only; set mask = false")
        else:
            raise InputError(
                f"object {self.name!r}: geometry must be a Mesh or a Volume, got {type(self.geometry).__name__}"
            )

    def bounds(self) -> np.ndarray:
        g = self.geometry
        return g.bounds() if isinstance(g, Volume) else np.stack([g.vertices.min(axis=0), g.vertices.max(axis=0)])


@dataclass
class RenderedView:
    """One rendered view.

    Attributes
    ----------
    view : View
    image : ndarray of shape (rows, cols), float64
        ``-ln(I / I0)`` (dimensionless), or the 0/1 silhouette with ``binary``;
        fiducial markers (when rendered) are added as line integrals.
    masks : dict of str to ndarray of shape (rows, cols), bool
        Silhouette of each mask object alone.
    landmarks : dict of str to ndarray of shape (2,)
        Exact (u, v) pixel projections of the landmarks passed to render.
    markers : dict of str to ndarray of shape (2,)
        Exact (u, v) pixel projections of the phantom's bead centres (bead id -> px).
    """

    view: View
    image: np.ndarray
    masks: dict = field(default_factory=dict)
    landmarks: dict = field(default_factory=dict)
    markers: dict = field(default_factory=dict)


def object_material(spec, *, energy_kev: float) -> Material:
    """The Material of an ObjectSpec: a named material, a HU value or a linear attenuation (at most one)."""
    given = [k for k in ("material", "hu", "mu_per_mm") if getattr(spec, k) is not None]
    if len(given) > 1:
        raise ConfigError(
            f"object {spec.name!r} gives {' and '.join(given)}; give only one of material, hu, mu_per_mm",
            key=f"scene.objects.{spec.name}",
        )
    if spec.hu is not None:
        return Material.from_hu(spec.hu, name=f"{spec.name} ({spec.hu:g} HU)")
    if spec.mu_per_mm is not None:
        return Material.from_mu(spec.mu_per_mm, energy_kev, name=f"{spec.name} ({spec.mu_per_mm:g}/mm)")
    return named_material(spec.material or "bone")


def model_box(model, *, sd: float = 3.0, components: int = 5, margin: float = 5.0) -> np.ndarray:
    """The common bounding box (2, 3) mm of a shape model: its mean and ``+-sd`` along each leading component, grown by
    ``margin``.

    The dissertation took the box of one extreme instance (+3 SD on PC1,
    -3 SD on PC2); the union over both signs of the first ``components``
    modes contains that one and the others.
    """
    pts = [np.asarray(model.mean)]
    for k in range(min(int(components), model.rank)):
        for s in (-sd, sd):
            c = np.zeros(model.rank)
            c[k] = s
            pts.append(model.instance_points(c))
    allp = np.vstack(pts)
    return np.stack([allp.min(axis=0) - margin, allp.max(axis=0) + margin])


def _effect_params(effects, settings: SceneSettings) -> dict:
    if isinstance(effects, Mapping):
        names = list(effects)
    else:
        names = list(effects)
    problem = _effects(tuple(names))
    if problem:
        raise InputError(f"parameter `effects`: {problem}")
    out = {}
    for name in names:
        given = effects[name] if isinstance(effects, Mapping) else None
        default = getattr(settings, name)
        if given is None:
            out[name] = default
        elif isinstance(given, Mapping):
            from probscap.params import build

            out[name] = build(type(default), dict(given), where=f"scene.{name}")
        elif isinstance(given, type(default)):
            out[name] = given
        else:
            raise InputError(
                f"parameters of effect {name!r} must be a {type(default).__name__} or a dict, got "
                f"{type(given).__name__}"
            )
    return {k: out[k] for k in EFFECTS if k in out}


class Scene:
    """Objects, views and the effects to simulate.

    Parameters
    ----------
    objects : sequence of SceneObject
    views : sequence of View
        Distinct names.
    effects : sequence of str or dict of str to params
        Effect names (with the parameters of ``settings``) or name ->
        parameters (the effect's dataclass or a dict of its keys).
    energy_kev : float
        Photon energy of monoenergetic rendering, keV.
    box : array_like of shape (2, 3), mm, optional
        Common bounding box (calibration frame and voxel grid); by default
        the objects' box grown by 5 mm.
    spacing : float, mm
        Voxel spacing when a voxel renderer needs the meshes voxelized (the
        default of ``[scene] spacing``; docs/benchmarks.md shows what it
        costs in time and in difference from the exact ``mesh`` renderer).
    supersample : int
        Sub-voxels per axis in that voxelization.
    fiducials : bool
        Render the landmarks passed to :meth:`render` as fiducial spheres.
    fiducial_radius_mm : float
    phantom : Phantom, optional
        A calibration phantom (:class:`~probscap.core.geometry.markers.Phantom`,
        in world mm) whose beads are rendered into every view.
    phantom_mu_per_mm : float
        Linear attenuation of its beads, 1/mm.
    settings : SceneSettings, optional
        Parameters of the effects named without parameters.
    anatomy_transform : ndarray of shape (4, 4), optional
        Myo-sim root frame (mm) to world for the ``anatomy`` effect (default:
        the one shipped with the reference scapula).
    memory_limit_bytes : int, optional
        Largest voxel grid allowed (default: half the free memory).
    """

    def __init__(
        self,
        objects: Sequence[SceneObject],
        views: Sequence[View],
        *,
        effects=(),
        energy_kev: float = 60.0,
        box=None,
        spacing: float = 0.5,
        supersample: int = 1,
        fiducials: bool = False,
        fiducial_radius_mm: float = 1.5,
        phantom=None,
        phantom_mu_per_mm: float = 0.9,
        settings: SceneSettings | None = None,
        anatomy_transform=None,
        memory_limit_bytes: int | None = None,
    ):
        self.settings = settings or SceneSettings()
        self.objects = list(objects)
        if not self.objects:
            raise InputError("a scene needs at least one object")
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names):
            raise InputError(f"object names must be distinct, got {names}")
        self.views = list(views)
        if not self.views or len({v.name for v in self.views}) != len(self.views):
            raise InputError(
                f"a scene needs at least one view, each with its own name; got {[v.name for v in self.views]}"
            )
        for v in self.views:
            if not isinstance(v, View):
                raise InputError(f"views must be probscap View objects, got {type(v).__name__}")
        self.effects = _effect_params(effects, self.settings)
        from probscap.core.scene.materials import mu_water

        mu_water(energy_kev)  # range check
        self.energy_kev = float(energy_kev)
        self.spacing = float(spacing)
        self.supersample = int(supersample)
        self.fiducials = bool(fiducials)
        self.fiducial_radius_mm = float(fiducial_radius_mm)
        self.phantom = phantom
        self.phantom_mu_per_mm = float(phantom_mu_per_mm)
        self.memory_limit_bytes = memory_limit_bytes
        self.anatomy_transform = anatomy_transform
        if box is None:
            b = np.stack([o.bounds() for o in self.objects])
            box = np.stack([b[:, 0].min(axis=0) - 5.0, b[:, 1].max(axis=0) + 5.0])
        self.box = np.asarray(box, dtype=float).reshape(2, 3)
        if np.any(self.box[1] <= self.box[0]):
            raise InputError(f"the scene box must have max > min on every axis, got {self.box.tolist()}")
        self._anatomy: list[SceneObject] = []
        self._body = None
        if "anatomy" in self.effects:
            parts = fx.anatomy(self.effects["anatomy"], transform=anatomy_transform)
            mat = named_material(self.effects["anatomy"].material)
            self._anatomy = [SceneObject(p.name, p.mesh, mat, role="anatomy") for p in parts]
        if "soft_tissue" in self.effects:
            params = self.effects["soft_tissue"]
            rib_box = None
            if any(getattr(params, k) is None for k in ("semi_axes_mm", "center_mm", "z_range_mm")):
                from probscap.core.scene.anatomy import DEFAULT_PARTS, anatomy_meshes

                parts = anatomy_meshes(DEFAULT_PARTS, transform=anatomy_transform)
                b = np.stack([p.mesh.bounds() for p in parts])
                rib_box = np.stack([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])
            self._body = fx.soft_tissue_body(params, rib_cage_bounds=rib_box)
            self._body_material = named_material(params.material)
        for v in self.views:
            for o in self.objects:
                lo, hi = o.bounds()
                check_view_sees(v, lo, hi, what=f"object {o.name!r}")
        self._voxel_cache: dict = {}

    # ------------------------------------------------------------------ construction from config
    @classmethod
    def from_settings(
        cls, settings: SceneSettings, *, model=None, base_dir=None, anatomy_transform=None, memory_limit_bytes=None
    ) -> Scene:
        """A scene from the ``[scene]`` table (``model`` supplies ``source = "model"`` objects; paths are relative to
        ``base_dir``)."""
        from probscap.core.mesh.mesh import read_mesh

        base = Path(base_dir) if base_dir is not None else Path.cwd()
        objects = []
        for spec in settings.objects:
            T = np.asarray(spec.transform, dtype=float).reshape(4, 4) if spec.transform else None
            mask = spec.mask if spec.mask is not None else spec.source == "model"
            if spec.source == "model":
                if model is None:
                    raise ConfigError(
                        f"object {spec.name!r} is an instance of the shape model, but no model was given",
                        key="scene.objects",
                    )
                geom = model.reference.copy(vertices=np.asarray(model.mean))
            else:
                if not spec.path:
                    raise ConfigError(
                        f"object {spec.name!r} (source = {spec.source!r}) needs `path`", key="scene.objects"
                    )
                path = Path(spec.path)
                path = path if path.is_absolute() else base / path
                if spec.source == "mesh":
                    geom = read_mesh(path)
                else:
                    from probscap.core.scene.volume_io import read_volume

                    geom = read_volume(path, unit="HU", memory_limit_bytes=memory_limit_bytes)
            if T is not None:
                geom = geom.transformed(T) if isinstance(geom, Mesh) else _move_volume(geom, T, spec.name)
            mat = None if spec.source == "volume" else object_material(spec, energy_kev=settings.energy_kev)
            objects.append(SceneObject(spec.name, geom, mat, mask=bool(mask) and spec.source != "volume"))
        if settings.box_min is not None or settings.box_max is not None:
            if settings.box_min is None or settings.box_max is None:
                raise ConfigError("give both box_min and box_max, or neither", key="scene")
            box = np.array([settings.box_min, settings.box_max], dtype=float)
        elif model is not None and any(s.source == "model" for s in settings.objects):
            box = model_box(model)
            others = [o.bounds() for o, s in zip(objects, settings.objects) if s.source != "model"]
            if others:
                b = np.stack(others)
                box = np.stack([np.minimum(box[0], b[:, 0].min(axis=0)), np.maximum(box[1], b[:, 1].max(axis=0))])
        else:
            box = None
        if box is None:
            b = np.stack([o.bounds() for o in objects])
            box = np.stack([b[:, 0].min(axis=0) - 5.0, b[:, 1].max(axis=0) + 5.0])
        center = 0.5 * (box[0] + box[1])
        views = []
        for vs in settings.views:
            kw = dict(
                kind=vs.kind,
                pixel_spacing=vs.pixel_spacing,
                isocenter=center if vs.isocenter is None else vs.isocenter,
                source_to_isocenter=vs.source_to_isocenter,
                source_to_detector=vs.source_to_detector,
                name=vs.name,
            )
            shape = vs.image_shape
            if shape is None:  # sized to the scene box, as large as the bone needs
                shape = shape_to_fit(View.from_angle(vs.angle_deg, image_shape=(1, 1), **kw), box)
            views.append(View.from_angle(vs.angle_deg, image_shape=tuple(shape), **kw))
        phantom = None
        if settings.phantom is not None:
            from probscap.core.geometry.markers import load_phantom

            phantom = load_phantom(settings.phantom, base_dir=base)
            if settings.phantom_transform:
                phantom = phantom.transformed(np.asarray(settings.phantom_transform, dtype=float).reshape(4, 4))
        return cls(
            objects,
            views,
            effects=list(settings.effects),
            energy_kev=settings.energy_kev,
            box=box,
            spacing=settings.spacing,
            supersample=settings.supersample,
            fiducials=settings.fiducials,
            fiducial_radius_mm=settings.fiducial_radius_mm,
            phantom=phantom,
            phantom_mu_per_mm=settings.phantom_mu_per_mm,
            settings=settings,
            anatomy_transform=anatomy_transform,
            memory_limit_bytes=memory_limit_bytes,
        )

    def with_mesh(self, name: str, mesh: Mesh) -> Scene:
        """The same scene with object ``name``'s mesh replaced (a new shape-model instance, say); nothing is
        recomputed."""
        idx = [k for k, o in enumerate(self.objects) if o.name == name]
        if not idx:
            raise InputError(f"no object named {name!r}; objects: {[o.name for o in self.objects]}")
        old = self.objects[idx[0]]
        if not isinstance(old.geometry, Mesh):
            raise InputError(f"object {name!r} is a volume; only mesh objects can be replaced")
        new = object.__new__(Scene)
        new.__dict__.update(self.__dict__)
        new.objects = list(self.objects)
        new.objects[idx[0]] = dataclasses.replace(old, geometry=mesh)
        new._voxel_cache = {}
        return new

    # ------------------------------------------------------------------ queries
    def view(self, name: str) -> View:
        for v in self.views:
            if v.name == name:
                return v
        raise InputError(f"no view named {name!r}; views: {[v.name for v in self.views]}")

    @property
    def items(self) -> list[SceneObject]:
        """The objects, then the anatomy structures (when ``anatomy`` is listed)."""
        return self.objects + self._anatomy

    def _mode(self, r) -> str:
        items = self.items
        meshes = [o for o in items if isinstance(o.geometry, Mesh)]
        volumes = [o for o in items if isinstance(o.geometry, Volume)]
        accepts = check_renderer(r)
        if volumes and "volume" not in accepts:
            raise InputError(
                f"object {volumes[0].name!r} is a voxel volume, which renderer {getattr(r, 'name', r)!r} cannot "
                f"integrate; "
                "use a renderer whose `accepts` lists 'volume' (`probscap plugins` lists them)"
            )
        if meshes and "mesh" not in accepts and "volume" not in accepts:
            raise InputError(f"renderer {getattr(r, 'name', r)!r} accepts neither meshes nor volumes")
        if volumes:
            return "voxel"  # volumes need a voxel renderer; meshes beside them are voxelized too
        return "mesh" if "mesh" in accepts else "voxel"

    def voxel_grid(self) -> tuple[np.ndarray, tuple[int, int, int], np.ndarray]:
        """The common grid (origin (3,), shape, spacing (3,)) the mesh items are voxelized on for voxel renderers."""
        meshes = [o for o in self.items if isinstance(o.geometry, Mesh)]
        box = self.box.copy()
        for o in meshes:
            lo, hi = o.bounds()
            box[0] = np.minimum(box[0], lo - self.spacing)
            box[1] = np.maximum(box[1], hi + self.spacing)
        return vox.grid_for_box(box, self.spacing)

    def check(self, renderer: Renderer) -> None:
        """Fail now, before any work, when ``renderer`` cannot render this scene or its voxel grid would not fit in
        memory."""
        r = renderer
        if self._mode(r) == "voxel":
            _, shape, _ = self.voxel_grid()
            bases = len(self._bases()) + 1
            check_volume_memory(
                shape, itemsize=4, copies=bases + 1, limit_bytes=self.memory_limit_bytes, what="scene's voxel grid"
            )
            if self.supersample > 1:
                check_volume_memory(
                    tuple(s * self.supersample for s in shape),
                    itemsize=14,
                    limit_bytes=self.memory_limit_bytes,
                    what="supersampled voxelization grid",
                )

    def _bases(self) -> list[str]:
        out: list[str] = []
        for o in self.items:
            comp = o.material.composition if o.material is not None else {"water": 1, "bone_cortical": 1}
            for b in comp:
                if b not in out:
                    out.append(b)
        if self._body is not None:
            for b in self._body_material.composition:
                if b not in out:
                    out.append(b)
        return out

    # ------------------------------------------------------------------ rendering
    def render(
        self,
        renderer: Renderer,
        *,
        views: Sequence[str] | None = None,
        rng=None,
        landmarks: Mapping | None = None,
        mask_renderer: Renderer | None = None,
    ) -> dict[str, RenderedView]:
        """Render the views of this scene.

        Parameters
        ----------
        renderer : Renderer
            A renderer object (a ``probscap.renderers`` plugin instance; see
            :class:`~probscap.core.scene.renderer.Renderer` for what it must offer).
        views : sequence of str, optional
            Names of the views to render (all by default); the others are not touched.
        rng : numpy.random.Generator, int or None
            Used by the ``noise`` effect only (and never touched otherwise).
        landmarks : dict of str to ndarray of shape (3,), mm, optional
            Projected exactly into every view (and rendered as fiducials when the scene has them).
        mask_renderer : Renderer, optional
            Makes the silhouettes of the mask objects (their chords > 0) when
            ``renderer`` integrates volumes only; without one, a renderer that
            accepts meshes makes them itself, and beside a volume-only one they
            are the pixel centres inside the projected front faces
            (:func:`~probscap.core.geometry.silhouette.projected_mask`), the
            same rays.

        Returns
        -------
        dict of str to RenderedView, in the order of ``views``.
        """
        r = renderer
        selected = [self.view(n) for n in views] if views is not None else list(self.views)
        mode = self._mode(r)
        self.check(r)
        for v in selected:
            for o in self.objects:
                lo, hi = o.bounds()
                check_view_sees(v, lo, hi, what=f"object {o.name!r}")
        poly = "polyenergetic" in self.effects
        out = {}
        for view in selected:
            if mode == "mesh":
                paths, occupied, masks = self._mesh_paths(r, view)
            else:
                paths, occupied, masks = self._voxel_paths(r, view, mask_renderer)
            if self._body is not None:
                tissue = np.clip(fx.soft_tissue_chords(view, self._body) - occupied, 0.0, None)
                for b, rho in self._body_material.composition.items():
                    paths[b] = paths.get(b, 0.0) + rho * tissue
            beads = self._phantom_line_integrals(view)
            image = self._detect(paths, view, poly, rng, beads)
            if self.fiducials and landmarks:
                image = image + fiducial_line_integrals(view, dict(landmarks), radius_mm=self.fiducial_radius_mm)
            lm2d = project_landmarks(view, dict(landmarks)) if landmarks else {}
            markers = {} if self.phantom is None else dict(zip(self.phantom.ids, view.project(self.phantom.points)))
            out[view.name] = RenderedView(view, image, masks, lm2d, markers)
        return out

    def _phantom_line_integrals(self, view: View):
        """Attenuation line integrals (rows, cols) of the phantom's beads in ``view``, or None without a phantom."""
        if self.phantom is None:
            return None
        from probscap.core.scene.projection import sphere_line_integrals

        out = np.zeros(view.image_shape)
        for r in np.unique(self.phantom.radii):
            sel = self.phantom.radii == r
            out += sphere_line_integrals(
                view, self.phantom.points[sel], float(r), np.full(int(sel.sum()), self.phantom_mu_per_mm)
            )
        return out

    def _detect(self, paths: dict, view: View, poly: bool, rng, extra=None) -> np.ndarray:
        """The image from basis-material path lengths; ``extra`` (rows, cols) is attenuation added on the way
        (phantom beads)."""
        shape = view.image_shape
        paths = {b: (p if isinstance(p, np.ndarray) else np.full(shape, float(p))) for b, p in paths.items()}
        if not paths:
            paths = {"water": np.zeros(shape)}
        if "binary" in self.effects:
            line = fx.monoenergetic(paths, self.energy_kev)
            image = fx.binary(line, self.effects["binary"])
            if extra is not None:
                image = image + extra
            if "blur" in self.effects:
                image = fx.blur(image, self.effects["blur"], pixel_spacing=view.pixel_spacing)
            return image
        intensity_effects = [e for e in ("scatter", "blur", "noise") if e in self.effects]
        if poly:
            intensity = fx.polyenergetic(paths, self.effects["polyenergetic"])
            if extra is not None:
                intensity = intensity * np.exp(-extra)
        else:
            line = fx.monoenergetic(paths, self.energy_kev)
            if extra is not None:
                line = line + extra
            if not intensity_effects:
                return line
            intensity = fx.to_intensity(line)
        if "scatter" in self.effects:
            intensity = fx.scatter(intensity, self.effects["scatter"], pixel_spacing=view.pixel_spacing)
        if "blur" in self.effects:
            intensity = fx.blur(intensity, self.effects["blur"], pixel_spacing=view.pixel_spacing)
        if "noise" in self.effects:
            intensity = fx.noise(intensity, self.effects["noise"], rng)
        return fx.to_line_integral(np.clip(intensity, 1e-300, None))

    def _mesh_paths(self, r, view):
        items = self.items
        mesh_items = [o for o in items if isinstance(o.geometry, Mesh)]
        paths: dict = {}
        occupied = 0.0
        masks = {}
        if mesh_items:
            chords = r.chords([o.geometry for o in mesh_items], view)
            for o, c in zip(mesh_items, chords):
                for b, rho in o.material.composition.items():
                    paths[b] = paths.get(b, 0.0) + rho * c
                occupied = occupied + c
                if o.mask:
                    masks[o.name] = c > 0
        return paths, occupied, masks

    def _voxel_volumes(self):
        """Basis density volumes (g/cm^3) and total occupancy of the mesh items on the common grid (cached per
        scene)."""
        if "grid" in self._voxel_cache:
            return self._voxel_cache["grid"]
        origin, shape, sp = self.voxel_grid()
        bases: dict = {}
        occupancy = np.zeros(shape, dtype=np.float32)
        for o in self.items:
            if not isinstance(o.geometry, Mesh):
                continue
            vol = vox.voxelize_meshes(
                [o.geometry],
                spacing=sp,
                box=_grid_box(origin, shape, sp),
                supersample=self.supersample,
                memory_limit_bytes=self.memory_limit_bytes,
            )
            for b, rho in o.material.composition.items():
                if b not in bases:
                    bases[b] = np.zeros(shape, dtype=np.float32)
                bases[b] += np.float32(rho) * vol.data
            occupancy += vol.data
        result = (
            {b: Volume(d, sp, origin, unit="g/cm^3") for b, d in bases.items()},
            Volume(np.clip(occupancy, 0, 1), sp, origin, unit="fraction"),
        )
        self._voxel_cache["grid"] = result
        return result

    def _voxel_paths(self, r, view, mask_renderer):
        paths: dict = {}
        occupied = 0.0
        masks = {}
        mesh_items = [o for o in self.items if isinstance(o.geometry, Mesh)]
        if mesh_items:
            bases, occupancy = self._voxel_volumes()
            for b, vol in bases.items():
                paths[b] = paths.get(b, 0.0) + r.render(vol, view)
            if self._body is not None:
                occupied = r.render(occupancy, view)
            mask_items = [o for o in mesh_items if o.mask]
            if mask_items:
                masks = _masks(mask_items, view, mask_renderer if mask_renderer is not None else r)
        for o in self.items:
            if isinstance(o.geometry, Volume):
                for b, vol in _hu_bases(o.geometry).items():
                    paths[b] = paths.get(b, 0.0) + r.render(vol, view)
        return paths, occupied, masks

    def __repr__(self) -> str:
        return (
            f"Scene(objects={[o.name for o in self.objects]}, views={[v.name for v in self.views]}, "
            f"effects={list(self.effects)}, energy_kev={self.energy_kev:g})"
        )


def _masks(items: list[SceneObject], view: View, r) -> dict[str, np.ndarray]:
    """Silhouettes (rows, cols) bool of mesh objects: chords > 0 of a renderer that accepts meshes, else projected
    faces."""
    if "mesh" in check_renderer(r):
        return {o.name: c > 0 for o, c in zip(items, r.chords([o.geometry for o in items], view))}
    from probscap.core.geometry.silhouette import projected_mask

    return {o.name: projected_mask(o.geometry, view) for o in items}


def _grid_box(origin, shape, spacing) -> np.ndarray:
    lo = np.asarray(origin) - 0.5 * np.asarray(spacing)
    return np.stack([lo, lo + np.asarray(shape) * np.asarray(spacing)])


def _hu_bases(volume: Volume, *, reference_kev: float = 60.0) -> dict:
    """Water and cortical-bone density volumes (g/cm^3) of a HU volume (the two-material split of Material.from_hu)."""
    from probscap.core.scene.materials import DENSITY, mass_attenuation, mu_water

    h = volume.data.astype(np.float64)
    mw = float(mu_water(reference_kev))
    mb = float(DENSITY["bone_cortical"] * mass_attenuation("bone_cortical", reference_kev) / 10.0)
    target = mw * (1.0 + h / 1000.0)
    f = np.clip((target - mw) / (mb - mw), 0.0, None)
    water = np.where(h <= 0, np.clip(1.0 + h / 1000.0, 0.0, None), np.clip(1.0 - f, 0.0, None))
    bone = np.where(
        h <= 0, 0.0, np.where(f <= 1.0, DENSITY["bone_cortical"] * f, DENSITY["bone_cortical"] * target / mb)
    )
    return {
        "water": volume.with_data(water.astype(np.float32), unit="g/cm^3"),
        "bone_cortical": volume.with_data(bone.astype(np.float32), unit="g/cm^3"),
    }


def _move_volume(volume: Volume, T: np.ndarray, name: str) -> Volume:
    R, t = T[:3, :3], T[:3, 3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
        raise ConfigError(
            f"object {name!r}: a volume can only be moved rigidly (rotation + translation), not scaled or mirrored",
            key="scene.objects",
        )
    return Volume(volume.data, volume.spacing, R @ volume.origin + t, R @ volume.direction, volume.unit)
