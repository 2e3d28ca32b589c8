"""The ``[scene]`` and ``[simulate]`` config tables: what a scene holds and how a data set is made.

Every key has its meaning, unit and default here; ``probscap config
schema`` lists them and docs/scenes.md explains them with examples. The
config module imports this one, so it loads nothing heavier than numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from probscap.core.mesh.quality import QualityThresholds
from probscap.params import Params, option

__all__ = [
    "EFFECTS",
    "MATERIAL_NAMES",
    "ObjectSpec",
    "ViewSpec",
    "AnatomyParams",
    "SoftTissueParams",
    "PolyenergeticParams",
    "ScatterParams",
    "NoiseParams",
    "BlurParams",
    "BinaryParams",
    "BoneParams",
    "ChestParams",
    "SceneSettings",
    "SimulateSettings",
]

#: Effects a scene may list, in the order they act on the image.
EFFECTS = ("chest", "anatomy", "soft_tissue", "polyenergetic", "scatter", "blur", "noise", "binary")

#: Named materials (probscap.core.scene.materials.MATERIALS).
MATERIAL_NAMES = ("bone", "water", "soft_tissue", "air", "aluminium")

_PART_NAMES = ("thorax", "spine", "clavicle", "humerus")


def _positive(v):
    return None if v > 0 else "must be > 0"


def _non_negative(v):
    return None if v >= 0 else "must be >= 0"


def _optional_positive(v):
    return None if v is None or v > 0 else "must be > 0 (or absent)"


def _material_name(v):
    return (
        None
        if v is None or v in MATERIAL_NAMES
        else (f"unknown material; known materials: {', '.join(MATERIAL_NAMES)} (or give `hu` or `mu_per_mm`)")
    )


def _vector3(v):
    return None if v is None or len(v) == 3 else "must be three numbers (x, y, z), mm"


def _matrix16(v):
    return None if len(v) in (0, 16) else "must be 16 numbers (a 4x4 matrix, row by row, mm) or empty"


@dataclass(frozen=True)
class ObjectSpec(Params):
    """One imaged object: a shape-model instance, a mesh file or a NIfTI volume, with its material."""

    name: str = option(help="label of the object (e.g. 'scapula'); masks and files use it")
    source: Literal["model", "mesh", "volume"] = option(
        "model",
        help="'model': an instance of the [model] shape "
        "model (sampled per data-set sample); 'mesh': a mesh file; 'volume': a NIfTI volume in HU",
    )
    path: str | None = option(
        None,
        help="the mesh file (STL, PLY, OBJ, OFF, VTK) or NIfTI volume (.nii, .nii.gz); relative to the config file",
    )
    material: str | None = option(
        None,
        help=f"named material: {', '.join(MATERIAL_NAMES)} (default bone; ignored for volumes, which hold HU)",
        check=_material_name,
    )
    hu: float | None = option(
        None,
        help="CT number of the whole object instead of a named material, HU",
        check=lambda v: None if v is None or v >= -1000 else "must be >= -1000 HU",
    )
    mu_per_mm: float | None = option(
        None,
        help="linear attenuation at `energy_kev` instead of a material, 1/mm (water-like energy dependence)",
        check=lambda v: None if v is None or v >= 0 else "must be >= 0",
    )
    transform: tuple[float, ...] = option(
        (), help="4x4 matrix (16 numbers, row by row, mm) placing the object in the world", check=_matrix16
    )
    mask: bool | None = option(
        None, help="write this object's silhouette per view (default: true for source = 'model')"
    )


@dataclass(frozen=True)
class ViewSpec(Params):
    """One detector: a View.from_angle (AP = 0, LAT = 90 degrees about the superior axis)."""

    name: str = option(help="label of the view, e.g. 'AP'; image files are named after it")
    angle_deg: float = option(0.0, help="rotation about the superior axis, degrees (AP 0, LAT 90; any angle)")
    kind: Literal["parallel", "perspective"] = option("parallel", help="orthographic (parallel rays) or a point source")
    image_shape: tuple[int, ...] | None = option(
        None,
        check=lambda v: (
            None if v is None or (len(v) == 2 and min(v) > 0) else "must be two positive integers (rows, cols)"
        ),
        help="detector (rows, cols), pixels; absent: sized to the scene box (its projection around the isocentre plus "
        "2 px, at least the dissertation's 207 mm field at the isocentre: 207 x 207 px at 1 mm for the scapula)",
    )
    pixel_spacing: float = option(1.0, help="detector pixel size, mm", check=_positive)
    isocenter: tuple[float, ...] | None = option(
        None,
        help="world point imaged at the detector centre, mm (default: the centre of the scene box)",
        check=_vector3,
    )
    source_to_isocenter: float = option(1000.0, help="perspective only: source to isocentre, mm", check=_positive)
    source_to_detector: float = option(1200.0, help="perspective only: source to detector, mm", check=_positive)


@dataclass(frozen=True)
class AnatomyParams(Params):
    parts: tuple[str, ...] = option(
        ("thorax", "spine", "clavicle", "humerus"),
        help=f"myo-sim structures placed around the scapula: {', '.join(_PART_NAMES)}",
        check=lambda v: (
            None if v and all(p in _PART_NAMES for p in v) else f"give one or more of {', '.join(_PART_NAMES)}"
        ),
    )
    material: str = option("bone", help="material of the structures", check=_material_name)


@dataclass(frozen=True)
class SoftTissueParams(Params):
    semi_axes_mm: tuple[float, ...] | None = option(
        None,
        help="(left-right, anterior-posterior) semi-axes of the "
        "elliptic body, mm (default: the myo-sim skeleton's box grown by `margin_mm`)",
        check=lambda v: None if v is None or (len(v) == 2 and min(v) > 0) else "must be two positive numbers, mm",
    )
    center_mm: tuple[float, ...] | None = option(
        None,
        help="(x, y) of the body axis, mm (default: the centre of the myo-sim skeleton's box)",
        check=lambda v: None if v is None or len(v) == 2 else "must be two numbers (x, y), mm",
    )
    z_range_mm: tuple[float, ...] | None = option(
        None,
        help="(bottom, top) of the body along z, mm (default: the myo-sim skeleton's box grown by `margin_mm`)",
        check=lambda v: (
            None if v is None or (len(v) == 2 and v[1] > v[0]) else "must be (bottom, top) with top > bottom, mm"
        ),
    )
    margin_mm: float = option(
        20.0,
        help="tissue around the skeleton (rib cage, spine, clavicle, humerus) when the shape is not given, mm",
        check=_non_negative,
    )
    material: str = option("soft_tissue", help="material of the body (water equivalent)", check=_material_name)


@dataclass(frozen=True)
class PolyenergeticParams(Params):
    kvp: float = option(
        80.0, help="tube voltage, kV (20-150)", check=lambda v: None if 20 <= v <= 150 else "must lie in 20-150 kV"
    )
    filtration_mm_al: float = option(2.5, help="aluminium filtration, mm", check=_non_negative)
    bin_kev: float = option(2.0, help="energy bin width of the spectrum, keV", check=_positive)
    detector: Literal["energy_integrating", "photon_counting"] = option(
        "energy_integrating", help="how the detector weights photons"
    )


@dataclass(frozen=True)
class ScatterParams(Params):
    fraction: float = option(
        0.3,
        help="scatter amplitude: scatter-to-primary ratio per unit of attenuation line integral",
        check=_non_negative,
    )
    sigma_mm: float = option(
        30.0, help="width (SD) of the Gaussian scatter kernel at the detector, mm", check=_positive
    )


@dataclass(frozen=True)
class NoiseParams(Params):
    photons_per_pixel: float = option(
        1e5, help="expected photon count of an unattenuated pixel (Poisson quantum noise)", check=_positive
    )
    electronic_sd: float = option(
        3.0, help="SD of the additive Gaussian electronic noise, in photon counts", check=_non_negative
    )


@dataclass(frozen=True)
class BlurParams(Params):
    sigma_mm: float = option(
        0.4, help="SD of the detector's Gaussian point-spread function, mm at the detector", check=_positive
    )


@dataclass(frozen=True)
class BinaryParams(Params):
    threshold: float = option(
        1e-6, help="a pixel is 1 where the attenuation line integral exceeds this (dimensionless)", check=_non_negative
    )


@dataclass(frozen=True)
class BoneParams(Params):
    """The layered bone model (``bone_model = "layered"``; probscap.core.scene.bone)."""

    cortical_mm: float = option(
        1.0,
        help="thickness of the cortical shell, mm (where the bone is thinner than twice this it is cortical through)",
        check=_positive,
    )
    cortical_hu: float = option(
        1935.0,
        help="CT number of the cortical shell at 60 keV, HU (ICRU-44 cortical bone, 1.92 g/cm^3: 1935)",
        check=lambda v: None if v > 0 else "must be > 0 HU",
    )
    trabecular_hu: float = option(
        250.0,
        help="CT number of the trabecular interior at 60 keV, HU",
        check=lambda v: None if v >= -1000 else "must be >= -1000 HU",
    )
    density_scale: float = option(
        1.0, help="scale of both CT numbers' excess over water (0.2: osteoporotic, 1.5: dense)", check=_positive
    )
    fine_mm: float = option(
        0.5,
        help="voxel renderers and CT insertion: grid inside each voxel on which depths below the surface are found, mm",
        check=_positive,
    )


@dataclass(frozen=True)
class ChestParams(Params):
    """The 'chest' effect: a chest phantom around the scapula, one member of a family per sample
    (probscap.core.scene.chest)."""

    family: Literal["train", "heldout"] = option(
        "train",
        help="the family members are drawn from: 'train', or "
        "'heldout' (other body and lung shapes, bone densities, arm poses)",
    )
    collimation_transmission: tuple[float, ...] = option(
        (0.03, 0.3),
        help="range of the collimator's transmission outside its window (members with collimation)",
        check=lambda v: None if len(v) == 2 and 0 < v[0] <= v[1] <= 1 else "give (low, high) in (0, 1]",
    )
    collimation_margin_mm: float = option(
        10.0,
        help="the collimator's window clears the target's silhouette by at least this, mm at the detector",
        check=_non_negative,
    )


def _effects(v):
    unknown = [e for e in v if e not in EFFECTS]
    if unknown:
        return f"unknown effect(s) {unknown}; known effects: {', '.join(EFFECTS)}"
    if len(set(v)) != len(v):
        return "lists an effect twice"
    if "binary" in v:
        clash = [e for e in v if e in ("polyenergetic", "scatter", "noise", "chest")]
        if clash:
            return f"'binary' makes silhouettes, which {clash} would not change; drop them or drop 'binary'"
    if "chest" in v:
        clash = [e for e in v if e in ("anatomy", "soft_tissue")]
        if clash:
            return f"'chest' brings its own skeleton and body; drop {clash}"
    return None


_DEFAULT_VIEWS = (ViewSpec(name="AP", angle_deg=0.0), ViewSpec(name="LAT", angle_deg=90.0))


@dataclass(frozen=True)
class SceneSettings(Params):
    """The ``[scene]`` table."""

    objects: tuple[ObjectSpec, ...] = option(
        (ObjectSpec(name="scapula", source="model", material="bone"),),
        help="imaged objects ([[scene.objects]] tables); objects = [] with a `ct` images the CT alone",
        check=lambda v: None if v is not None else "list the objects",
    )
    views: tuple[ViewSpec, ...] = option(
        _DEFAULT_VIEWS,
        help="detectors ([[scene.views]] tables); the dissertation's AP and LAT by default",
        check=lambda v: (
            None if v and len({x.name for x in v}) == len(v) else "list at least one view, each with its own name"
        ),
    )
    effects: tuple[str, ...] = option(
        ("binary",),
        help="effects to simulate, each off unless listed (default: the "
        "dissertation's binary silhouettes; [] for a plain DRR): " + ", ".join(EFFECTS),
        check=_effects,
    )
    energy_kev: float = option(
        60.0,
        help="photon energy of monoenergetic rendering (no 'polyenergetic'), keV (10-150)",
        check=lambda v: None if 10 <= v <= 150 else "must lie in 10-150 keV",
    )
    box_min: tuple[float, ...] | None = option(
        None,
        help="minimum corner of the common bounding box (calibration "
        "frame, voxel grid), mm; default from the model's extremes",
        check=_vector3,
    )
    box_max: tuple[float, ...] | None = option(
        None, help="maximum corner of the common bounding box, mm", check=_vector3
    )
    spacing: float = option(
        0.5,
        help="voxel spacing for the voxel renderers (numpy, opencl), mm; their difference from the exact mesh "
        "renderer falls in proportion (on the thin scapula 2.4 % relative L2 at 0.5 mm, about 0.2 mm for 1 %: "
        "docs/scenes.md#voxel-size)",
        check=_positive,
    )
    supersample: int = option(
        1,
        help="sub-voxels per axis when voxelizing meshes (1: binary voxels as the dissertation's; 2-4: partial "
        "volume, at supersample**3 times the voxelization cost; a finer spacing buys more)",
        check=lambda v: None if 1 <= v <= 8 else "must lie in 1-8",
    )
    fiducials: bool = option(
        False,
        help="render the landmarks as small spheres of unique attenuation (the "
        "dissertation's virtual fiducial markers)",
    )
    fiducial_radius_mm: float = option(1.5, help="radius of the fiducial spheres, mm", check=_positive)
    phantom: str | None = option(
        None,
        help="a calibration phantom rendered into every view (its beads as exact "
        "sphere line integrals, attenuated like the anatomy, before noise): a shipped name ('box': the dissertation's "
        "calibration box; 'cylinder') or a phantom JSON file (bead id, x, y, z mm), relative to the config file",
    )
    phantom_transform: tuple[float, ...] = option(
        (),
        help="4x4 rigid matrix (16 numbers, row by row, mm) placing the "
        "phantom in the world (default: as its file says, centred on the origin for the shipped ones)",
        check=_matrix16,
    )
    phantom_mu_per_mm: float = option(
        0.9, help="linear attenuation of the phantom's beads, 1/mm (steel: about 0.9 at 60 keV)", check=_positive
    )
    chest: ChestParams = option(default_factory=ChestParams, help="the 'chest' effect")
    anatomy: AnatomyParams = option(default_factory=AnatomyParams, help="the 'anatomy' effect")
    soft_tissue: SoftTissueParams = option(default_factory=SoftTissueParams, help="the 'soft_tissue' effect")
    polyenergetic: PolyenergeticParams = option(default_factory=PolyenergeticParams, help="the 'polyenergetic' effect")
    scatter: ScatterParams = option(default_factory=ScatterParams, help="the 'scatter' effect")
    noise: NoiseParams = option(default_factory=NoiseParams, help="the 'noise' effect")
    blur: BlurParams = option(default_factory=BlurParams, help="the 'blur' effect")
    binary: BinaryParams = option(default_factory=BinaryParams, help="the 'binary' effect")
    bone_model: Literal["solid", "layered"] = option(
        "solid",
        help="bone objects (material 'bone', the anatomy): "
        "'solid' cortical bone, or 'layered': a cortical shell around trabecular bone, as in a CT ([scene.bone])",
    )
    bone: BoneParams = option(default_factory=BoneParams, help="the layered bone model")
    ct: str | None = option(
        None,
        help="a CT volume imaged as it is: NIfTI (.nii, .nii.gz) or a DICOM series (its "
        "folder); HU; relative to the config file",
    )
    labels: str | None = option(
        None, help="label map of the CT on its grid (NIfTI, integer labels); the target's silhouette is made from it"
    )
    target_label: int | None = option(
        None,
        help="label of the target bone in `labels`; its silhouette is written as the mask of `target`",
        check=lambda v: None if v is None or v > 0 else "must be a positive label",
    )
    target: str = option("scapula", help="name of the CT's target bone (its mask's name)")
    remove_target: bool = option(
        False,
        help="replace the labelled target in the CT by the soft tissue around it "
        "(fill_hu) before imaging: with a source = 'model' object, a model bone is imaged in its place (hybrid pairs)",
    )
    fill_hu: float | None = option(
        None,
        help="CT number the removed target is filled with, HU (default: the median "
        "of the non-bone tissue within 5 mm of it)",
        check=lambda v: None if v is None or v >= -1000 else "must be >= -1000 HU",
    )
    ct_transform: tuple[float, ...] = option(
        (),
        help="4x4 rigid matrix (16 numbers, row by row, mm) moving the CT (and its labels) in the world",
        check=_matrix16,
    )
    insert_rotation_deg: float = option(
        0.0,
        help="hybrid pairs: SD of the random rotation of each inserted model "
        "bone about its centre, degrees (drawn per sample)",
        check=_non_negative,
    )
    insert_shift_mm: float = option(
        0.0, help="hybrid pairs: SD of the random shift of each inserted model bone, mm, per axis", check=_non_negative
    )


@dataclass(frozen=True)
class SimulateSettings(Params):
    """The ``[simulate]`` table: how ``probscap simulate`` samples and checks shapes."""

    seed: int = option(
        0,
        help="base seed; sample i uses the seed sequence (seed, i), so any sample can be made alone",
        check=_non_negative,
    )
    coefficient_sd: float = option(
        1.0,
        help="scale of the sampled shape coefficients in standard deviations (1: the model's own distribution)",
        check=_positive,
    )
    on_faulty: Literal["reject", "repair", "keep"] = option(
        "reject",
        help="a sampled mesh failing the quality check "
        "is resampled ('reject'), smoothed where faulty and checked again ('repair', resampled if still faulty) or "
        "kept and flagged ('keep')",
    )
    max_attempts: int = option(
        20, help="shape draws per sample before giving up", check=lambda v: None if v >= 1 else "must be >= 1"
    )
    repair_iterations: int = option(
        10,
        help="'repair': smoothing passes over the faulty region at most",
        check=lambda v: None if v >= 1 else "must be >= 1",
    )
    quality: QualityThresholds = option(
        default_factory=QualityThresholds, help="the mesh quality check (probscap mesh-check)"
    )
    png_max: float | None = option(
        None,
        help="image value mapped to 65535 in the 16-bit PNGs (default: each image's "
        "own maximum, recorded in sample.json)",
        check=_optional_positive,
    )
    components: tuple[str, ...] = option(
        (),
        help="parts of each image written beside it (NAME_bone.npy: the bones' "
        "monoenergetic line integral, for training with bone density varied; mesh renderer)",
        check=lambda v: None if all(c == "bone" for c in v) else "the only component is 'bone'",
    )
    write_volume: bool = option(
        False,
        help="also write each sample's HU volume on the common grid (volume.nii.gz: "
        "air outside, the object's material inside), as the dissertation's NIfTI volumes",
    )
