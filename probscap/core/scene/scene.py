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
    role : {"object", "anatomy", "mask", "ct"}
        ``"anatomy"`` marks structures added by the ``anatomy`` effect;
        ``"mask"`` a surface imaged only for its silhouette (it attenuates
        nothing: a CT's labelled target, which the CT itself images);
        ``"ct"`` the CT of ``[scene] ct``, into which the mesh objects are
        put (they take the place of its tissue, on its grid).
    layers : LayeredBone, optional
        Image the mesh as a cortical shell around a trabecular interior
        (:mod:`probscap.core.scene.bone`) instead of its uniform ``material``.
    """

    name: str
    geometry: Mesh | Volume
    material: Material | None = None
    mask: bool = False
    role: str = "object"
    layers: object = None

    def __post_init__(self):
        if self.role not in ("object", "anatomy", "mask", "ct"):
            raise InputError(
                f"object {self.name!r}: role must be 'object', 'anatomy', 'mask' or 'ct', got {self.role!r}"
            )
        if self.role == "mask" and not (isinstance(self.geometry, Mesh) and self.mask):
            raise InputError(f"object {self.name!r}: a mask-only object must be a mesh with mask = true")
        if isinstance(self.geometry, Mesh):
            if self.material is None and self.role != "mask":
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
    components : dict of str to ndarray of shape (rows, cols), float64
        Asked-for parts of the monoenergetic line integral: ``"bone"``, that
        of every bone (objects of material ``bone`` or layered, the anatomy's
        and the phantom's bones) at ``energy_kev``.
    """

    view: View
    image: np.ndarray
    masks: dict = field(default_factory=dict)
    landmarks: dict = field(default_factory=dict)
    markers: dict = field(default_factory=dict)
    components: dict = field(default_factory=dict)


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
    bone_model : {"solid", "layered"}
        ``"layered"``: every bone object (material ``bone``, and the anatomy)
        is imaged as :class:`~probscap.core.scene.bone.LayeredBone` of ``bone``.
    bone : BoneParams, optional
        The layered model's parameters (default: ``settings.bone``).
    insertion : dict, optional
        For mesh objects put into a CT (hybrid pairs): ``transform`` (4x4,
        from the model's frame to the CT's place of the bone),
        ``rotation_deg`` and ``shift_mm`` (SDs of the random pose per
        sample); see :meth:`place`.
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
        bone_model: str | None = None,
        bone=None,
        insertion: dict | None = None,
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
        self.bone_model = self.settings.bone_model if bone_model is None else bone_model
        if self.bone_model not in ("solid", "layered"):
            raise InputError(f"parameter `bone_model` must be 'solid' or 'layered', got {self.bone_model!r}")
        if self.bone_model == "layered":
            from probscap.core.scene.bone import LayeredBone

            layered = LayeredBone.from_params(bone or self.settings.bone)
            self.objects = [_layer(o, layered) for o in self.objects]
            self._anatomy = [_layer(o, layered) for o in self._anatomy]
        self.bone_fine_mm = float((bone or self.settings.bone).fine_mm)
        self.insertion = dict(insertion) if insertion else None
        hosts = [o for o in self.objects if o.role == "ct"]
        if len(hosts) > 1:
            raise InputError(f"a scene holds at most one CT (role 'ct'), got {[o.name for o in hosts]}")
        # (renderer, view) -> the CT's basis line integrals; kept by with_mesh (the CT does not change)
        self._ct_renders: dict = {}
        # the chest phantom's member imaged (the 'chest' effect), drawn per render unless set by with_chest
        self._member = None
        self._body_mesh = None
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
        insertion = None
        if settings.ct is not None:
            ct_objects, insertion = _ct_objects(settings, objects, base, memory_limit_bytes, model)
            # the model objects where they are imaged (each sample's instance is placed alike)
            if insertion is not None:
                objects = [
                    dataclasses.replace(o, geometry=o.geometry.transformed(insertion["transform"]))
                    if spec.source == "model"
                    else o
                    for o, spec in zip(objects, settings.objects)
                ]
            objects = ct_objects + objects
        elif settings.labels is not None or settings.target_label is not None or settings.remove_target:
            raise ConfigError("labels, target_label and remove_target belong to a CT: give `ct` too", key="scene")
        if settings.box_min is not None or settings.box_max is not None:
            if settings.box_min is None or settings.box_max is None:
                raise ConfigError("give both box_min and box_max, or neither", key="scene")
            box = np.array([settings.box_min, settings.box_max], dtype=float)
        elif model is not None and any(s.source == "model" for s in settings.objects) and settings.ct is None:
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
            insertion=insertion,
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

    def with_chest(self, member) -> Scene:
        """The same scene with the phantom ``member`` (a :class:`~probscap.core.scene.chest.ChestMember`) around its
        objects.

        Its bones (layered, each with the member's density) and lungs join
        the anatomy items, its body of soft tissue takes the place of the
        ``soft_tissue`` body, and bone objects (the imaged scapula) take the
        member's layered bone of kind ``"scapula"``.
        """
        from probscap.core.scene.chest import chest_parts

        if "chest" not in self.effects:
            raise InputError("this scene does not list the 'chest' effect")
        target = [o for o in self.objects if o.mask and isinstance(o.geometry, Mesh)]
        tb = None
        if target:
            b = np.stack([o.bounds() for o in target])
            tb = np.stack([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])
        parts = chest_parts(member, target_bounds=tb, transform=self.anatomy_transform)
        bone = named_material("bone")
        new = object.__new__(Scene)
        new.__dict__.update(self.__dict__)
        new._member = member
        new._voxel_cache = {}
        new._anatomy = []
        for p in parts:
            if p.kind == "body":
                new._body_mesh = SceneObject(p.name, p.mesh, named_material("soft_tissue"), role="anatomy")
            elif p.kind == "lung":
                new._anatomy.append(
                    SceneObject(p.name, p.mesh, Material.from_hu(member.lung_hu, name="lung"), role="anatomy")
                )
            else:
                new._anatomy.append(SceneObject(p.name, p.mesh, bone, role="anatomy", layers=member.bone(p.kind)))
        new.objects = [
            dataclasses.replace(o, layers=member.bone("scapula"))
            if (o.material is not None and o.material.name == "bone" and isinstance(o.geometry, Mesh))
            else o
            for o in self.objects
        ]
        return new

    @property
    def host(self) -> SceneObject | None:
        """The CT the mesh objects are put into (role ``"ct"``), or None."""
        return next((o for o in self.objects if o.role == "ct"), None)

    def place(self, mesh: Mesh, rng=None) -> Mesh:
        """A model instance moved to where it is imaged: by ``insertion["transform"]``, then a random pose about its
        centre.

        Without an insertion (no CT host) the mesh is returned as it is.
        The random rotation (about a uniformly random axis, angle normal with
        SD ``rotation_deg``) and shift (normal, SD ``shift_mm`` per axis) are
        drawn from ``rng`` only when their SDs are not zero.
        """
        if not self.insertion:
            return mesh
        from probscap._util.validation import as_rng

        T = np.asarray(self.insertion.get("transform", np.eye(4)), dtype=float)
        placed = mesh.transformed(T)
        rot, shift = float(self.insertion.get("rotation_deg", 0.0)), float(self.insertion.get("shift_mm", 0.0))
        if rot == 0 and shift == 0:
            return placed
        g = as_rng(rng)
        axis = g.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = np.radians(g.normal(0.0, rot)) if rot > 0 else 0.0
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)
        c = placed.vertices.mean(axis=0)
        t = g.normal(0.0, shift, size=3) if shift > 0 else np.zeros(3)
        M = np.eye(4)
        M[:3, :3] = R
        M[:3, 3] = c - R @ c + t
        return placed.transformed(M)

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
        if self._mode(r) == "voxel" and self._gridded():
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
            if o.role == "mask":
                continue
            if o.layers is not None:
                comp = dict.fromkeys(o.layers.bases, 1)
            else:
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
        components=(),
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
            Used by the ``noise`` and ``chest`` effects only (and never touched otherwise):
            the chest phantom's member (unless :meth:`with_chest` set one) and its collimator.
        landmarks : dict of str to ndarray of shape (3,), mm, optional
            Projected exactly into every view (and rendered as fiducials when the scene has them).
        mask_renderer : Renderer, optional
            Makes the silhouettes of the mask objects (their chords > 0) when
            ``renderer`` integrates volumes only; without one, a renderer that
            accepts meshes makes them itself, and beside a volume-only one they
            are the pixel centres inside the projected front faces
            (:func:`~probscap.core.geometry.silhouette.projected_mask`), the
            same rays.
        components : sequence of str
            Parts of the line integral to return too (``"bone"``; see :class:`RenderedView`).

        Returns
        -------
        dict of str to RenderedView, in the order of ``views``.
        """
        if "chest" in self.effects and self._member is None:
            from probscap._util.validation import as_rng
            from probscap.core.scene.chest import draw_member

            rng = as_rng(rng)
            return self.with_chest(draw_member(self.effects["chest"].family, rng)).render(
                renderer,
                views=views,
                rng=rng,
                landmarks=landmarks,
                mask_renderer=mask_renderer,
                components=components,
            )
        r = renderer
        selected = [self.view(n) for n in views] if views is not None else list(self.views)
        mode = self._mode(r)
        if self._body_mesh is not None and mode != "mesh":
            raise InputError(
                "the 'chest' effect is made of meshes for the `mesh` renderer; use [renderer] method = \"mesh\""
            )
        self.check(r)
        for v in selected:
            for o in self.objects:
                lo, hi = o.bounds()
                check_view_sees(v, lo, hi, what=f"object {o.name!r}")
        poly = "polyenergetic" in self.effects
        out = {}
        unknown = [c for c in components if c != "bone"]
        if unknown:
            raise InputError(f"unknown component(s) {unknown}; the scene can return: bone")
        for view in selected:
            bone_paths: dict = {}
            if mode == "mesh":
                paths, occupied, masks = self._mesh_paths(r, view, bone_paths)
            else:
                paths, occupied, masks = self._voxel_paths(r, view, mask_renderer)
                if components:
                    raise InputError("components are made by the `mesh` renderer only")
            if self._body is not None:
                tissue = np.clip(fx.soft_tissue_chords(view, self._body) - occupied, 0.0, None)
                for b, rho in self._body_material.composition.items():
                    paths[b] = paths.get(b, 0.0) + rho * tissue
            window = None
            if self._member is not None and self._member.collimation:
                params = self.effects["chest"]
                keep = np.zeros(view.image_shape, dtype=bool)
                for m in masks.values():
                    keep |= m
                window = fx.collimation_window(
                    view.image_shape,
                    keep,
                    rng,
                    margin_px=params.collimation_margin_mm / view.pixel_spacing,
                    transmission=tuple(params.collimation_transmission),
                )
            beads = self._phantom_line_integrals(view)
            image = self._detect(paths, view, poly, rng, beads, window=window)
            if self.fiducials and landmarks:
                image = image + fiducial_line_integrals(view, dict(landmarks), radius_mm=self.fiducial_radius_mm)
            lm2d = project_landmarks(view, dict(landmarks)) if landmarks else {}
            markers = {} if self.phantom is None else dict(zip(self.phantom.ids, view.project(self.phantom.points)))
            comps = {}
            if "bone" in components:
                shape = view.image_shape
                comps["bone"] = fx.monoenergetic(bone_paths, self.energy_kev) if bone_paths else np.zeros(shape)
                comps["bone"] = np.broadcast_to(comps["bone"], shape).astype(np.float64)
            out[view.name] = RenderedView(view, image, masks, lm2d, markers, comps)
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

    def _detect(self, paths: dict, view: View, poly: bool, rng, extra=None, *, window=None) -> np.ndarray:
        """The image from basis-material path lengths; ``extra`` (rows, cols) is attenuation added on the way
        (phantom beads), ``window`` (rows, cols) the collimator's transmission."""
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
                # the collimator multiplies the intensity: adds -ln(transmission) outside its window
                if window is not None:
                    line = fx.to_line_integral(fx.collimate(fx.to_intensity(line), window))
                return line
            intensity = fx.to_intensity(line)
        if window is not None:
            intensity = fx.collimate(intensity, window)
        if "scatter" in self.effects:
            intensity = fx.scatter(intensity, self.effects["scatter"], pixel_spacing=view.pixel_spacing)
        if "blur" in self.effects:
            intensity = fx.blur(intensity, self.effects["blur"], pixel_spacing=view.pixel_spacing)
        if "noise" in self.effects:
            intensity = fx.noise(intensity, self.effects["noise"], rng)
        return fx.to_line_integral(np.clip(intensity, 1e-300, None))

    def _mesh_paths(self, r, view, bone_paths=None):
        items = self.items
        mesh_items = [o for o in items if isinstance(o.geometry, Mesh)]
        if self._body_mesh is not None:
            mesh_items = mesh_items + [self._body_mesh]
        paths: dict = {}
        occupied = 0.0
        masks = {}
        if mesh_items:
            meshes = [o.geometry for o in mesh_items]
            shells = None
            if any(o.layers is not None for o in mesh_items):
                if not hasattr(r, "shell_chords"):
                    raise InputError(
                        f"renderer {getattr(r, 'name', r)!r} cannot image layered bone (it gives no shell lengths); "
                        "use the `mesh` renderer, or the `numpy` or `opencl` renderer, which voxelize it"
                    )
                thick = [o.layers.thickness_mm if o.layers is not None else 0.0 for o in mesh_items]
                chords, shells = r.shell_chords(meshes, view, thick)
            else:
                chords = r.chords(meshes, view)
            body = None
            for k, (o, c) in enumerate(zip(mesh_items, chords)):
                if o.mask:
                    masks[o.name] = c > 0
                if o.role == "mask":
                    continue
                if o is self._body_mesh:
                    body = c
                    continue
                comp = (
                    o.layers.paths(c, shells[k])
                    if o.layers is not None
                    else {b: rho * c for b, rho in o.material.composition.items()}
                )
                for b, B in comp.items():
                    paths[b] = paths.get(b, 0.0) + B
                    if bone_paths is not None and (o.layers is not None or o.material.name == "bone"):
                        bone_paths[b] = bone_paths.get(b, 0.0) + B
                occupied = occupied + c
            if body is not None:  # the phantom's soft tissue, where nothing else is
                tissue = np.clip(body - occupied, 0.0, None)
                for b, rho in self._body_mesh.material.composition.items():
                    paths[b] = paths.get(b, 0.0) + rho * tissue
        return paths, occupied, masks

    def _voxel_volumes(self):
        """Basis density volumes (g/cm^3) and total occupancy of the mesh items on the common grid (cached per
        scene)."""
        if "grid" in self._voxel_cache:
            return self._voxel_cache["grid"]
        origin, shape, sp = self.voxel_grid()
        bases: dict = {}
        occupancy = np.zeros(shape, dtype=np.float32)
        for o in self._gridded():
            if o.layers is not None:
                from probscap.core.scene.bone import shell_fractions

                inside, shell = shell_fractions(
                    o.geometry,
                    origin=origin,
                    shape=shape,
                    spacing=sp,
                    thickness_mm=o.layers.thickness_mm,
                    fine_mm=self.bone_fine_mm,
                    memory_limit_bytes=self.memory_limit_bytes,
                )
                comp = o.layers.paths(inside, shell)
                frac = inside
            else:
                frac = vox.voxelize_meshes(
                    [o.geometry],
                    spacing=sp,
                    box=_grid_box(origin, shape, sp),
                    supersample=self.supersample,
                    memory_limit_bytes=self.memory_limit_bytes,
                ).data
                comp = {b: np.float32(rho) * frac for b, rho in o.material.composition.items()}
            for b, d in comp.items():
                if b not in bases:
                    bases[b] = np.zeros(shape, dtype=np.float32)
                bases[b] += d.astype(np.float32)
            occupancy += frac
        result = (
            {b: Volume(d, sp, origin, unit="g/cm^3") for b, d in bases.items()},
            Volume(np.clip(occupancy, 0, 1), sp, origin, unit="fraction"),
        )
        self._voxel_cache["grid"] = result
        return result

    def _gridded(self) -> list[SceneObject]:
        """The mesh items voxelized on the common grid: all that attenuate, except those put into a CT."""
        inserted = self.host is not None
        return [
            o
            for o in self.items
            if isinstance(o.geometry, Mesh) and o.role != "mask" and not (inserted and o.role == "object")
        ]

    def _voxel_paths(self, r, view, mask_renderer):
        paths: dict = {}
        occupied = 0.0
        masks = {}
        mesh_items = [o for o in self.items if isinstance(o.geometry, Mesh)]
        if self._gridded():
            bases, occupancy = self._voxel_volumes()
            for b, vol in bases.items():
                paths[b] = paths.get(b, 0.0) + r.render(vol, view)
            if self._body is not None:
                occupied = r.render(occupancy, view)
        mask_items = [o for o in mesh_items if o.mask]
        if mask_items:
            masks = _masks(mask_items, view, mask_renderer if mask_renderer is not None else r)
        for o in self.items:
            if not isinstance(o.geometry, Volume):
                continue
            parts = (
                self._ct_paths(r, view, o)
                if o.role == "ct"
                else {b: r.render(vol, view) for b, vol in _hu_bases(o.geometry).items()}
            )
            for b, img in parts.items():
                paths[b] = paths.get(b, 0.0) + img
        host = self.host
        if host is not None:
            for b, img in self._inserted_paths(r, view, host).items():
                paths[b] = paths.get(b, 0.0) + img
        return paths, occupied, masks

    def _ct_paths(self, r, view, host: SceneObject) -> dict:
        """The CT's basis line integrals in ``view``, rendered once per renderer and view (the CT is the same for
        every sample)."""
        key = (
            type(r).__name__,
            repr(getattr(r, "params", None)),
            view.name,
            view.kind,
            tuple(view.image_shape),
            np.asarray(view.P).tobytes(),
        )
        if key not in self._ct_renders:
            bases = self._ct_bases(host)
            self._ct_renders[key] = {b: r.render(vol, view) for b, vol in bases.items()}
        return self._ct_renders[key]

    def _ct_bases(self, host: SceneObject) -> dict:
        """The CT's basis densities; without ``polyenergetic`` one water-equivalent volume, exact at ``energy_kev``
        (half the work)."""
        if "ct_bases" not in self._ct_renders:
            bases = _hu_bases(host.geometry)
            if "polyenergetic" not in self.effects:
                from probscap.core.scene.materials import mass_attenuation

                w = {
                    b: float(mass_attenuation(b, self.energy_kev) / mass_attenuation("water", self.energy_kev))
                    for b in bases
                }
                eq = bases["water"].data
                # in place: the water volume becomes the sum
                eq += np.float32(w["bone_cortical"]) * bases["bone_cortical"].data
                bases = {"water": bases["water"].with_data(eq, unit="g/cm^3")}
            self._ct_renders["ct_bases"] = bases
        return self._ct_renders["ct_bases"]

    def _inserted_paths(self, r, view, host: SceneObject) -> dict:
        """What the mesh objects put into the CT change in its line integrals: their bone in, the CT's tissue there out.

        On the CT's own grid, in the box of the voxels each mesh meets: the
        voxels' new CT numbers (:meth:`LayeredBone.hu`, or the uniform
        material's) minus the old, split into basis densities and rendered.
        """
        from probscap.core.scene.bone import _sub_grid, shell_fractions

        ct = host.geometry
        out: dict = {}
        for o in self.objects:
            if o.role != "object" or not isinstance(o.geometry, Mesh):
                continue
            lo, hi = o.geometry.bounds()
            clo, chi = ct.bounds()
            if np.any(lo < clo) or np.any(hi > chi):
                raise InputError(
                    f"object {o.name!r} reaches outside the CT it is put into (its box "
                    f"{np.round(lo, 1).tolist()}..{np.round(hi, 1).tolist()} mm, "
                    f"the CT's {np.round(clo, 1).tolist()}..{np.round(chi, 1).tolist()} mm); its part outside would "
                    f"not be imaged: "
                    "move it (insert_shift_mm, ct_transform) or use a CT that holds it"
                )
            box = _sub_grid(o.geometry, ct.origin, ct.shape, ct.spacing)
            key = ("inserted", o.name, id(o.geometry))
            delta = self._voxel_cache.get(key)
            if delta is None:
                if not np.allclose(ct.direction, np.eye(3), atol=1e-9):
                    raise InputError(
                        f"object {o.name!r} is put into the CT, whose axes are turned; resample the CT "
                        f"onto axes along x, y, z first"
                    )
                sub_origin = ct.origin + ct.spacing * np.array([b.start for b in box])
                sub_shape = tuple(b.stop - b.start for b in box)
                old = ct.data[box].astype(np.float64)
                if o.layers is not None:
                    inside, shell = shell_fractions(
                        o.geometry,
                        origin=sub_origin,
                        shape=sub_shape,
                        spacing=ct.spacing,
                        thickness_mm=o.layers.thickness_mm,
                        fine_mm=self.bone_fine_mm,
                        memory_limit_bytes=self.memory_limit_bytes,
                    )
                    new = o.layers.hu(inside, shell, outside_hu=old)
                else:
                    inside = vox.voxelize_mesh(
                        o.geometry,
                        origin=sub_origin,
                        shape=sub_shape,
                        spacing=ct.spacing,
                        supersample=max(self.supersample, 2),
                    )
                    new = (1.0 - inside) * old + inside * o.material.hu(60.0)
                sub = Volume(old.astype(np.float32), ct.spacing, sub_origin, unit="HU")
                before, after = _hu_bases(sub), _hu_bases(sub.with_data(new.astype(np.float32)))
                delta = {b: after[b].with_data(after[b].data - before[b].data, unit="g/cm^3") for b in after}
                self._voxel_cache[key] = delta
            for b, vol in delta.items():
                out[b] = out.get(b, 0.0) + r.render(vol, view)
        return out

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


def _layer(o: SceneObject, layered) -> SceneObject:
    """``o`` imaged as layered bone when it is a bone mesh (material ``bone``)."""
    if (
        isinstance(o.geometry, Mesh)
        and o.role in ("object", "anatomy")
        and o.material is not None
        and o.material.name == "bone"
    ):
        return dataclasses.replace(o, layers=layered)
    return o


def _grid_box(origin, shape, spacing) -> np.ndarray:
    lo = np.asarray(origin) - 0.5 * np.asarray(spacing)
    return np.stack([lo, lo + np.asarray(shape) * np.asarray(spacing)])


def _hu_bases(volume: Volume, *, reference_kev: float = 60.0, chunk_voxels: int = 4_000_000) -> dict:
    """Water and cortical-bone density volumes (g/cm^3) of a HU volume (the two-material split of Material.from_hu).

    Computed in slabs of about ``chunk_voxels`` voxels, so a 512 x 512 x N CT needs only its two outputs in memory.
    """
    from probscap.core.scene.materials import DENSITY, mass_attenuation, mu_water

    mw = float(mu_water(reference_kev))
    mb = float(DENSITY["bone_cortical"] * mass_attenuation("bone_cortical", reference_kev) / 10.0)
    water = np.empty(volume.shape, dtype=np.float32)
    bone = np.empty(volume.shape, dtype=np.float32)
    step = max(1, int(chunk_voxels) // max(1, volume.shape[1] * volume.shape[2]))
    for i in range(0, volume.shape[0], step):
        h = volume.data[i : i + step].astype(np.float64)
        target = mw * (1.0 + h / 1000.0)
        f = np.clip((target - mw) / (mb - mw), 0.0, None)
        water[i : i + step] = np.where(h <= 0, np.clip(1.0 + h / 1000.0, 0.0, None), np.clip(1.0 - f, 0.0, None))
        bone[i : i + step] = np.where(
            h <= 0, 0.0, np.where(f <= 1.0, DENSITY["bone_cortical"] * f, DENSITY["bone_cortical"] * target / mb)
        )
    return {
        "water": volume.with_data(water, unit="g/cm^3"),
        "bone_cortical": volume.with_data(bone, unit="g/cm^3"),
    }


def _ct_objects(
    settings: SceneSettings, objects: list, base: Path, memory_limit_bytes, model
) -> tuple[list, dict | None]:
    """The objects of ``[scene] ct``: the CT (role ``"ct"``) and its target's mask, and where model objects go in it."""
    from probscap.core.scene import ct as ctmod
    from probscap.core.scene.volume_io import read_ct, read_volume

    def resolve(p):
        p = Path(p)
        return p if p.is_absolute() else base / p

    ct = read_ct(resolve(settings.ct), memory_limit_bytes=memory_limit_bytes)
    labels = None
    if settings.labels is not None:
        labels = ctmod.labels_on_grid(
            read_volume(resolve(settings.labels), unit="label", memory_limit_bytes=memory_limit_bytes), ct
        )
    if settings.ct_transform:
        T = np.asarray(settings.ct_transform, dtype=float).reshape(4, 4)
        ct = _move_volume(ct, T, "ct")
        labels = _move_volume(labels, T, "labels") if labels is not None else None
    if (settings.target_label is None) != (labels is None):
        raise ConfigError(
            "give both `labels` and `target_label` (the label map and the target's label in it), or neither",
            key="scene",
        )
    if settings.remove_target and labels is None:
        raise ConfigError("remove_target needs the CT's `labels` and `target_label`", key="scene")
    out = []
    target_centre = None
    if labels is not None:
        surface = ctmod.label_surface(labels, settings.target_label)
        target_centre = surface.vertices.mean(axis=0)
        if settings.remove_target:
            ct, _ = ctmod.remove_label(ct, labels, settings.target_label, fill_hu=settings.fill_hu)
        else:
            if any(o.name == settings.target for o in objects):
                raise ConfigError(
                    f"the CT's target is named {settings.target!r}, like another object; set objects = [] to image "
                    f"the CT alone, "
                    "[scene] target to another name, or remove_target = true to image a model bone in its place",
                    key="scene",
                )
            out.append(SceneObject(settings.target, surface, None, mask=True, role="mask"))
    out.insert(0, SceneObject("ct", ct, None, role="ct"))
    insertion = None
    models = [o for o, spec in zip(objects, settings.objects) if spec.source == "model"]
    if models:
        T = np.eye(4)
        if target_centre is not None and settings.remove_target:
            # the model's mean centred where the target was
            T[:3, 3] = target_centre - np.asarray(model.mean).mean(axis=0)
        insertion = {"transform": T, "rotation_deg": settings.insert_rotation_deg, "shift_mm": settings.insert_shift_mm}
    return out, insertion


def _move_volume(volume: Volume, T: np.ndarray, name: str) -> Volume:
    R, t = T[:3, :3], T[:3, 3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
        raise ConfigError(
            f"object {name!r}: a volume can only be moved rigidly (rotation + translation), not scaled or mirrored",
            key="scene.objects",
        )
    return Volume(volume.data, volume.spacing, R @ volume.origin + t, R @ volume.direction, volume.unit)
