"""``probscap build-model``: a statismo shape model from segmented bones (meshes or NIfTI label maps).

Steps, for bones in any vertex layout:

1. read each bone: a mesh (STL, PLY, OBJ, OFF, VTK; ``units`` scales it to
   mm) or a NIfTI label map (the voxels of ``label``: marching cubes on the
   padded mask, so the surface is closed, then light Taubin smoothing);
   refuse open meshes and meshes of several pieces, naming the file;
2. align it with the reference by a similarity (ICP from principal axes;
   a bone of the other side is refused, or mirrored with ``mirror``), and
   register the reference to it (Gaussian-process registration, coarse to
   fine: :func:`probscap.core.shape.registration.register`); the result is
   moved back to the bone's own frame and size and cached in the output
   folder, so a rerun skips the bones done (resume);
3. generalised Procrustes (rigid or similarity) and PCA of the registered
   bones, optionally augmented by a kernel; the model is moved rigidly onto
   the reference's frame (where the default scenes expect a scapula), keeps
   the reference's landmarks by vertex id, and is written as statismo
   ``.h5`` (:meth:`LowRankGP.save`);
4. with ``report``: compactness, leave-one-out generalisation and
   specificity, as a table (markdown and JSON) and plots (PNG).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from probscap.core.mesh import MESH_SUFFIXES, Mesh
from probscap.errors import InputError

__all__ = [
    "build_model",
    "BuildResult",
    "find_bones",
    "read_bone",
    "label_map_surface",
    "parse_kernel_terms",
    "BONE_SUFFIXES",
    "UNITS",
]

#: NIfTI label-map suffixes.
NIFTI_SUFFIXES = (".nii", ".nii.gz")
#: File suffixes read as bones.
BONE_SUFFIXES = MESH_SUFFIXES + NIFTI_SUFFIXES
#: Unit name -> factor to mm (for mesh files).
UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
#: Version of the cache records; bump when the registration changes what it writes.
CACHE_VERSION = 1


def _is_nifti(path: Path) -> bool:
    return path.name.lower().endswith(NIFTI_SUFFIXES)


def find_bones(paths) -> list[Path]:
    """Bone files from files and folders (a folder gives its bone files, sorted by name; not recursive).

    Raises
    ------
    InputError
        A path that does not exist, a file of another type, or no bones at all.
    """
    items = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.is_file() and q.name.lower().endswith(BONE_SUFFIXES))
            if not found:
                raise InputError(f"{p}: the folder holds no bone files ({', '.join(BONE_SUFFIXES)})")
            out.extend(found)
        elif p.is_file():
            if not p.name.lower().endswith(BONE_SUFFIXES):
                raise InputError(
                    f"{p}: not a bone file; use a mesh ({', '.join(MESH_SUFFIXES)}) or a NIfTI label map "
                    "(.nii, .nii.gz)"
                )
            out.append(p)
        else:
            raise InputError(f"{p}: no such file or folder")
    seen, unique = set(), []
    for p in out:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(p)
    if len(unique) < 2:
        raise InputError(
            f"a shape model needs at least 2 bones, got {len(unique)} ({', '.join(map(str, unique)) or 'none'})"
        )
    return unique


def label_map_surface(
    volume, label: int | None, *, name: str = "the label map", smoothing_iterations: int = 10
) -> Mesh:
    """The closed surface (mm, LPS) of the voxels of ``label`` in a label map.

    Marching cubes (scikit-image) at 0.5 on the mask padded by one empty
    voxel (so the surface closes where the bone touches the volume's edge),
    mapped through the volume's affine, faces turned outward, then
    ``smoothing_iterations`` Taubin iterations (Open3D; volume-preserving
    smoothing of the voxel steps; 0 to skip).

    Parameters
    ----------
    volume : Volume
        A label map (integer values stored as numbers).
    label : int or None
        The bone's label; ``None`` when the map holds exactly one non-zero label.
    name : str
        How errors name the map (its file).

    Raises
    ------
    InputError
        ``label`` not in the map (the message lists those present), or no label given for a map of several.
    """
    from skimage.measure import marching_cubes

    data = np.asarray(volume.data)
    values = np.unique(data)
    present = [v for v in values.tolist() if v != 0]
    shown = ", ".join(f"{v:g}" for v in present[:20]) + (" ..." if len(present) > 20 else "")
    if label is None:
        if len(present) != 1:
            raise InputError(
                f"{name}: the label map holds {len(present)} non-zero labels ({shown or 'none'}); "
                "say which is the bone with label= / --label"
            )
        label = present[0]
    if label not in present:
        raise InputError(f"{name}: label {label} is not in the label map; it holds {shown or 'no non-zero labels'}")
    mask = np.pad(data == label, 1)
    verts, faces, _, _ = marching_cubes(mask.astype(np.float32), 0.5, allow_degenerate=False)
    world = volume.index_to_world(verts - 1.0)
    mesh = Mesh(world, faces.astype(np.int64))
    if mesh.volume() < 0:
        mesh = Mesh(world, faces[:, ::-1].astype(np.int64))
    if smoothing_iterations:
        m = mesh.to_open3d().filter_smooth_taubin(number_of_iterations=int(smoothing_iterations))
        mesh = Mesh(np.asarray(m.vertices, dtype=np.float64), mesh.faces)
    return mesh


def read_bone(
    path,
    *,
    label: int | None = None,
    units: str = "mm",
    largest_component: bool = False,
    smoothing_iterations: int = 10,
) -> Mesh:
    """A bone's closed surface in mm from a mesh file or a NIfTI label map, checked.

    Parameters
    ----------
    path : path
    label : int, optional
        The bone's label in a label map.
    units : {"mm", "cm", "m"}
        The unit of a mesh file's coordinates (NIfTI affines are in mm).
    largest_component : bool
        Keep the largest piece of a mesh of several instead of refusing it.
    smoothing_iterations : int
        Taubin iterations for label maps.

    Raises
    ------
    InputError
        Unreadable file, open surface (holes), several pieces, a label not in the map; each message names the file.
    """
    from probscap.core.mesh import read_mesh
    from probscap.core.mesh.quality import boundary_loops, connected_components

    path = Path(path)
    if units not in UNITS:
        raise InputError(f"parameter `units` must be one of {list(UNITS)}, got {units!r}")
    if _is_nifti(path):
        from probscap.core.scene.volume_io import read_volume

        mesh = label_map_surface(
            read_volume(path, unit="label"), label, name=str(path), smoothing_iterations=smoothing_iterations
        )
    else:
        mesh = read_mesh(path)
        if UNITS[units] != 1.0:
            mesh = mesh.copy(vertices=mesh.vertices * UNITS[units])
    labels = connected_components(mesh)
    n_pieces = int(labels.max()) + 1 if len(labels) else 0
    if n_pieces > 1:
        sizes = np.bincount(labels)
        if not largest_component:
            raise InputError(
                f"{path}: the surface has {n_pieces} separate pieces (faces per piece, largest first: "
                f"{', '.join(map(str, sorted(sizes.tolist(), reverse=True)[:5]))}); give one bone per file, "
                "or keep the largest "
                "piece with largest_component=True / --largest-component"
            )
        keep = mesh.faces[labels == int(np.argmax(sizes))]
        used, inverse = np.unique(keep, return_inverse=True)
        mesh = Mesh(mesh.vertices[used], inverse.reshape(-1, 3))
    loops = boundary_loops(mesh)
    if loops:
        n_edges = sum(len(lp) for lp in loops)
        raise InputError(
            f"{path}: the surface is open: {len(loops)} hole(s) with {n_edges} boundary vertices; "
            "a segmented bone must be a "
            "closed surface: fill the holes (for example in MeshLab or with trimesh's fill_holes) and rerun; "
            "`probscap mesh-check FILE` lists them"
        )
    return mesh


def parse_kernel_terms(spec) -> list[tuple[float, float]]:
    """``"20:1.5,8:0.5"`` (length scale mm : SD mm pairs) or a sequence of pairs -> [(20.0, 1.5), (8.0, 0.5)]."""
    if isinstance(spec, str):
        pairs = []
        for part in spec.split(","):
            part = part.strip()
            if not part:
                continue
            try:
                ls, sd = (float(x) for x in part.split(":"))
            except ValueError as exc:
                raise InputError(f"augmentation term {part!r} must be LENGTH_MM:SD_MM, for example 20:1.5") from exc
            pairs.append((ls, sd))
    else:
        pairs = [(float(a), float(b)) for a, b in spec]
    if not pairs:
        raise InputError("give at least one LENGTH_MM:SD_MM augmentation term, for example 20:1.5")
    return pairs


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _reference(reference, landmarks) -> tuple[Mesh, dict, str]:
    """The reference mesh, its landmark ids, and how to name it."""
    from probscap.plugins.models import landmark_vertex_ids

    if isinstance(reference, Mesh):
        mesh, label = reference, "the given reference mesh"
        ids = {}
    elif str(reference) == "scapula":
        from probscap.core.shape.reference import reference_landmark_ids, reference_scapula

        mesh, label = reference_scapula(), "probscap's reference scapula"
        ids = reference_landmark_ids()
    else:
        from probscap.core.mesh import read_mesh

        mesh, label = read_mesh(reference), str(reference)
        ids = {}
    if landmarks is not None:
        ids.update(landmark_vertex_ids(mesh.vertices, landmarks))
    return mesh, ids, label


@dataclass
class BuildResult:
    """What :func:`build_model` made.

    Attributes
    ----------
    model : LowRankGP
        The model written (augmented when asked), in the reference's frame.
    pca : LowRankGP
        The PCA model of the registered bones (before augmentation), same frame.
    bones : list of dict
        Per bone: file, whether it was mirrored or came from the cache, the
        pre-alignment and registration distances (mm), seconds.
    measures : dict or None
        Compactness, generalisation and specificity (with ``report``).
    files : dict of str to str
        What was written.
    """

    model: object
    pca: object
    bones: list = field(default_factory=list)
    measures: dict | None = None
    files: dict = field(default_factory=dict)


def _settings_key(reference: Mesh, settings: dict) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(reference.vertices).tobytes())
    h.update(np.ascontiguousarray(reference.faces).tobytes())
    h.update(json.dumps(settings, sort_keys=True, default=str).encode())
    return h.hexdigest()


def _cache_name(path: Path) -> str:
    name = path.name
    for suffix in BONE_SUFFIXES:
        if name.lower().endswith(suffix):
            name = name[: -len(suffix)]
            break
    return f"{name}-{hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:8]}"


def build_model(
    paths,
    out=None,
    *,
    reference="scapula",
    landmarks=None,
    alignment: str = "similarity",
    label: int | None = None,
    mirror: str = "check",
    units: str = "mm",
    largest_component: bool = False,
    augment=None,
    augment_rank: int = 100,
    rank: int | None = None,
    retained_variance: float | None = None,
    report=None,
    levels=None,
    n_observations: int = 2000,
    cache_dir=None,
    resume: bool = True,
    specificity_samples: int = 50,
    distance: str = "surface",
    progress: bool = True,
    rng: int = 0,
) -> BuildResult:
    """Build a statismo shape model from segmented bones.

    Parameters
    ----------
    paths : path or sequence of paths
        Bone files and/or folders of them (meshes or NIfTI label maps).
    out : path, optional
        The ``.h5`` to write (atomically); nothing is written when omitted.
    reference : "scapula", a mesh path or a Mesh
        The mesh registered to every bone (its vertices and faces become the model's).
    landmarks : path, optional
        Scalismo landmark JSON on the reference (the scapula's A-F are used for ``"scapula"``).
    alignment : {"similarity", "rigid"}
        Generalised Procrustes before PCA: with ``"similarity"`` size is removed from the shape variation.
    label : int, optional
        The bone's label in NIfTI label maps.
    mirror : {"check", "auto", "always", "never"}
        Bones of the other side: refuse (``"check"``), mirror them (``"auto"``), mirror all, or do not check.
    units : {"mm", "cm", "m"}
        Unit of the mesh files.
    largest_component : bool
        Keep the largest piece of a mesh of several.
    augment : str or sequence of (length_mm, sd_mm), optional
        Gaussian kernel terms added to the PCA covariance (``"20:1.5,8:0.5"``).
    augment_rank : int
        Rank of the augmented model.
    rank, retained_variance : optional
        Truncation of the PCA model.
    report : path, optional
        Folder for the measures (``ssm_measures.md``, ``.json``, PNG plots) and ``bones.json``.
    levels : sequence of RegistrationLevel, optional
        Registration levels (:func:`probscap.core.shape.registration.default_levels`).
    n_observations : int
        Closest-point observations per direction and iteration.
    cache_dir : path, optional
        Where registered bones are cached (``<out>.registered/`` beside ``out`` by default; none without ``out``).
    resume : bool
        Reuse cached registrations made with the same file contents and settings.
    specificity_samples : int
        Random instances for the specificity.
    distance : {"surface", "vertex"}
        Distance of the generalisation and specificity.
    progress : bool
        A tqdm progress bar over the bones.
    rng : int
        Seed of every random choice (surface samples, specificity draws).

    Returns
    -------
    BuildResult
    """
    from probscap._util.validation import check_in
    from probscap.core.mesh import read_mesh, write_mesh
    from probscap.core.shape.alignment import apply_transform, rigid_align, similarity_matrix
    from probscap.core.shape.pca import pca_model
    from probscap.core.shape.registration import default_levels, prealign, register, registration_models

    check_in(alignment, "alignment", ("similarity", "rigid"))
    check_in(mirror, "mirror", ("check", "auto", "always", "never"))
    check_in(units, "units", tuple(UNITS))
    check_in(distance, "distance", ("surface", "vertex"))
    files = find_bones(paths)
    ref, lm_ids, ref_label = _reference(reference, landmarks)
    levels = default_levels(ref) if levels is None else tuple(levels)
    settings = {
        "version": CACHE_VERSION,
        "levels": [(repr(lv.kernel), lv.rank, lv.iterations, lv.noise_sd) for lv in levels],
        "label": label,
        "units": units,
        "mirror": mirror,
        "largest_component": largest_component,
        "n_observations": n_observations,
        "rng": rng,
    }
    key = _settings_key(ref, settings)
    if cache_dir is None and out is not None:
        cache_dir = Path(out).with_suffix("").as_posix() + ".registered"
    cache = None if cache_dir is None else Path(cache_dir)
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)

    from tqdm.auto import tqdm

    models = None
    shapes, bones = [], []
    bar = tqdm(files, desc="registering bones", unit="bone", disable=not progress)
    for path in bar:
        bar.set_postfix_str(path.name)
        t0 = time.perf_counter()
        sha = _sha256(path)
        stem = None if cache is None else cache / _cache_name(path)
        record = None
        if stem is not None and resume and stem.with_suffix(".json").is_file() and stem.with_suffix(".ply").is_file():
            try:
                record = json.loads(stem.with_suffix(".json").read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError):
                record = None
            if record is not None and (record.get("settings_key") != key or record.get("source_sha256") != sha):
                record = None
        if record is not None:
            mesh = read_mesh(stem.with_suffix(".ply"))
            if mesh.n_vertices != ref.n_vertices or not np.array_equal(mesh.faces, ref.faces):
                record = None
        if record is None:
            bone = read_bone(path, label=label, units=units, largest_component=largest_component)
            pa = prealign(ref, bone, scale=True, mirror=mirror, rng=rng, name=str(path))
            if models is None:
                models = registration_models(ref, levels, rng=0)
            res = register(
                ref,
                bone.transformed(pa.transform),
                levels=levels,
                models=models,
                n_observations=n_observations,
                rng=rng,
            )
            # back to the bone's place and size; a mirrored bone stays mirrored (of the reference's side)
            back = pa.mirror_matrix @ np.linalg.inv(pa.transform)
            mesh = Mesh(apply_transform(back, res.mesh.vertices), ref.faces)
            record = {
                "source": str(path),
                "source_sha256": sha,
                "settings_key": key,
                "mirrored": pa.mirrored,
                "size_ratio": pa.size_ratio,
                "prealign_distance_mm": pa.distance,
                "registration_distance_mm": res.mean_distance,
                "registration_max_distance_mm": res.max_distance,
                "iterations": res.iterations,
                "rejected_fraction": res.rejected_fraction,
                "bone_vertices": bone.n_vertices,
                "seconds": time.perf_counter() - t0,
                "cached": False,
            }
            if stem is not None:
                from probscap._util.atomic import write_json

                write_mesh(mesh, stem.with_suffix(".ply"))
                write_json(stem.with_suffix(".json"), record)
        else:
            record = dict(record, cached=True)
        shapes.append(mesh.vertices)
        bones.append(record)
    bar.close()

    meshes = [Mesh(x, ref.faces) for x in shapes]  # faces: the model's reference is a mesh, not a point cloud
    pca = pca_model(meshes, align=alignment, rank=rank, retained_variance=retained_variance, landmark_ids=lm_ids)
    pca.info.update(
        {
            "builder": "probscap build-model: GP registration + generalised Procrustes + PCA",
            "reference": ref_label,
            "n_bones": str(len(files)),
            "bones": "; ".join(f"{Path(b['source']).name} ({_sha_short(b)})" for b in bones),
            "mirrored": ", ".join(Path(b["source"]).name for b in bones if b["mirrored"]) or "none",
        }
    )
    R, t, _ = rigid_align(pca.mean, ref.vertices)  # into the reference's frame (rigid: the model keeps its size)
    pca = pca.transformed(similarity_matrix(R, t))
    model = pca
    if augment is not None:
        from probscap.core.shape.kernels import multiscale_gaussian

        terms = parse_kernel_terms(augment)
        model = pca.augmented(multiscale_gaussian(terms), rank=augment_rank)
        model.info["augmented_with"] = ", ".join(f"Gaussian {ls:g} mm sd {sd:g} mm" for ls, sd in terms)
    written = {}
    if out is not None:
        written["model"] = str(model.save(out))
    measures = None
    if report is not None:
        measures = ssm_measures(
            shapes,
            ref.faces,
            align=alignment,
            n_samples=specificity_samples,
            distance=distance,
            rng=rng,
            n_shapes=len(shapes),
            pca=pca,
        )
        written.update(write_measures_report(measures, report, bones=bones, model_path=out))
    if cache is not None:
        written["registered"] = str(cache)
    return BuildResult(model, pca, bones, measures, written)


def _sha_short(record: dict) -> str:
    return "sha256 " + str(record.get("source_sha256", ""))[:12]


def ssm_measures(
    shapes, faces, *, align: str, n_samples: int = 50, distance: str = "surface", rng=0, n_shapes=None, pca=None
) -> dict:
    """Compactness, generalisation and specificity of the PCA model of registered shapes, as a JSON-able dict."""
    from probscap.core.shape.measures import compactness, generalisation, specificity
    from probscap.core.shape.pca import pca_model

    X = np.stack([np.asarray(s, dtype=float) for s in shapes])
    out = {"n_shapes": len(X), "alignment": align, "distance": distance}
    model = pca if pca is not None else pca_model(list(X), align=align)
    out["compactness"] = compactness(model, n_shapes=len(X)).as_dict()
    if len(X) >= 3:
        out["generalisation"] = generalisation(X, faces, align=align, distance=distance).as_dict()
        out["specificity"] = specificity(
            X, faces, align=align, n_samples=n_samples, distance=distance, rng=rng
        ).as_dict()
        out["specificity"]["n_samples"] = int(n_samples)
    return out


def measures_table(measures: dict) -> str:
    """The measures as a markdown table (one row per number of modes)."""
    comp = measures["compactness"]
    gen, spec = measures.get("generalisation"), measures.get("specificity")
    head = "| modes | variance (mm²) | cumulative fraction |"
    sep = "|---|---|---|"
    if gen:
        head += " generalisation (mm) |"
        sep += "---|"
    if spec:
        head += " specificity (mm) |"
        sep += "---|"
    rows = [head, sep]
    for k, M in enumerate(comp["modes"]):
        row = f"| {M} | {comp['variance'][k]:.1f} | {comp['fraction'][k]:.3f} |"
        for curve in (gen, spec):
            if curve:
                if M in curve["modes"]:
                    j = curve["modes"].index(M)
                    row += f" {curve['mean'][j]:.2f} ± {curve['standard_error'][j]:.2f} |"
                else:
                    row += " – |"
        rows.append(row)
    return "\n".join(rows)


def write_measures_report(measures: dict, folder, *, bones=None, model_path=None) -> dict:
    """Write ``ssm_measures.md``, ``ssm_measures.json``, ``bones.json`` and the plots (PNG) into ``folder``."""
    from probscap._util.atomic import write_json, write_text

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files = {"measures_json": str(write_json(folder / "ssm_measures.json", measures))}
    if bones is not None:
        files["bones_json"] = str(write_json(folder / "bones.json", bones))
    what = measures.get("distance", "surface")
    dist_name = "symmetric average surface distance" if what == "surface" else "mean corresponding-vertex distance"
    lines = [
        "# Shape model measures",
        "",
        f"Model: {model_path or '(not written)'}; {measures['n_shapes']} registered bones, "
        f"{measures['alignment']} alignment.",
        f"Generalisation: leave-one-out, {dist_name} (mm, mean ± standard error over the bones).",
        f"Specificity: {measures.get('specificity', {}).get('n_samples', 0)} random instances, "
        f"{dist_name} to the nearest "
        "training bone (mm, mean ± standard error).",
        "Compactness: variance of the first M modes (mm²) and its fraction of the total.",
        "",
        measures_table(measures),
        "",
    ]
    files.update(_plots(measures, folder))
    for name in ("compactness_png", "generalisation_png", "specificity_png"):
        if name in files:
            lines.append(f"![{name[:-4]}]({Path(files[name]).name})")
    files["measures_md"] = str(write_text(folder / "ssm_measures.md", "\n".join(lines) + "\n"))
    return files


def _plots(measures: dict, folder: Path) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from probscap._util.atomic import atomic_path

    files = {}
    comp = measures["compactness"]
    panels = [("compactness", comp["modes"], comp["fraction"], None, "cumulative variance fraction")]
    for name in ("generalisation", "specificity"):
        c = measures.get(name)
        if c:
            panels.append((name, c["modes"], c["mean"], c["standard_error"], f"{name} (mm)"))
    for name, x, y, err, ylabel in panels:
        fig, ax = plt.subplots(figsize=(4.5, 3.2), dpi=120)
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3)
        ax.set_xlabel("number of modes")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        path = folder / f"{name}.png"
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png")
        plt.close(fig)
        files[f"{name}_png"] = str(path)
    return files
