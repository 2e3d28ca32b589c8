"""What DRR accuracy costs in time: probscap's renderers beside DiffDRR on one volume.

The volume is the dissertation's 207 x 89 x 135 mm box at 1 mm holding an
anti-aliased sphere of radius 42 mm (values fall from 1 to 0 across one
voxel at the surface), so every image has an analytic reference: the
sphere's chord along each ray of that renderer's own geometry. The detector
is 256 x 256.

For every configuration it reports the median time per image (after one
warm-up image, which for ``opencl`` includes building the kernel and for
every voxel renderer the upload of the volume), the median CPU time of the
process per image (all its threads: pocl's and torch's as well; on a shared
machine it is inflated far less than the wall time), images per second, the peak
memory the rendering added (``ru_maxrss`` of a fresh process before and
after; each configuration runs in its own process) and the relative L2
error against the analytic image and against the same renderer's fine-step
image (``opencl`` at 0.05 mm for the voxel renderers, DiffDRR's trilinear
with 4000 points), as the step (or DiffDRR's ``n_points``) changes. The
analytic error includes the volume's own discretisation (a 1 mm sphere of
radius 42 mm: about 1.2 %, the same for every step); the fine-step error is
what the step alone costs. ``mesh`` renders a closed sphere mesh of 10242 vertices
(the scapula's size) instead of the volume, and the reference scapula
(no analytic reference).

"dense" rows render the same sphere on a background of 0.01 filling the
box, so the walk cannot skip empty space (rays are clipped to the support
of the interpolant): they show the cost per sample; their fine-step column
is the only reference. ``numpy`` perspective also runs at 512 x 512 with
0.6 mm pixels (the same field of view, four times the rays).

DiffDRR (``pip install diffdrr``; on this project it was installed with
``--no-deps`` plus its light dependencies, so that it keeps torch 2.13) is
perspective only; it is timed on the CPU with its Siddon and trilinear
renderers, in float32, without torch.compile.

A second table compares the voxel renderers with the exact ``mesh``
renderer on the thin scapula (the reference scapula and model samples,
seeds 0, 1, 2 of the default model): each shape is voxelized
(``voxelize_meshes``, its own box grown by one voxel) at every spacing and
supersample, rendered by ``opencl`` (the ``numpy`` renderer's numbers to
float32 rounding) in AP, LAT, a 40 degree oblique and a 20 degree
perspective view (207 x 207 px, 1 mm pixels; perspective 1.2 mm) at the
slice step and at 0.25 mm, and compared with ``mesh``'s chords: relative L2
over the four views (mean, worst), the voxelization time and the time per
oblique and perspective image.

Run on a quiet machine; prints a markdown table for docs/benchmarks.md and,
with ``--json``, writes the numbers::

    python benchmarks/render.py --repeat 10 --json runs/bench-render.json
    python benchmarks/render.py --quick          # a few configurations, a smaller detector
    python benchmarks/render.py --only scapula   # the voxel-vs-mesh table alone
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

import numpy as np

BOX_MM = (207, 89, 135)
RADIUS = 42.0
DETECTOR = 256
SDD, SID = 1200.0, 1000.0


def sphere_volume():
    from probscap.core.scene.volume import Volume

    n = np.array(BOX_MM)
    origin = -(n - 1) / 2.0
    x, y, z = (origin[a] + np.arange(n[a]) for a in range(3))
    r = np.sqrt(x[:, None, None] ** 2 + y[None, :, None] ** 2 + z[None, None, :] ** 2)
    return Volume(np.clip(0.5 - (r - RADIUS), 0.0, 1.0).astype(np.float32), np.ones(3), origin, unit="fraction")


def chords(origins, directions, lengths=None):
    """Analytic sphere chords (K,) along rays; ``lengths`` clips segments (DiffDRR's source -> target)."""
    along = -np.einsum("ij,ij->i", origins, directions)
    d2 = np.einsum("ij,ij->i", origins, origins) - along**2
    half = np.sqrt(np.clip(RADIUS**2 - d2, 0.0, None))
    t0, t1 = along - half, along + half
    if lengths is not None:
        t0, t1 = np.clip(t0, 0, lengths), np.clip(t1, 0, lengths)
    return t1 - t0


def view(kind, angle, size, pixel=None):
    from probscap.core.geometry.view import View

    if kind == "parallel":
        return View.from_angle(angle, image_shape=(size, size), pixel_spacing=pixel or 1.0)
    return View.from_angle(
        angle,
        kind="perspective",
        image_shape=(size, size),
        pixel_spacing=pixel or 1.2,
        source_to_isocenter=SID,
        source_to_detector=SDD,
    )


def run_probscap(cfg, size, repeat, fine_step=0.05):
    from probscap.plugins import registry

    size = cfg.get("size", size)
    v = view(cfg["kind"], cfg["angle"], size, cfg.get("pixel"))
    if cfg.get("subject") == "scapula":
        from probscap.core.shape.reference import reference_scapula

        subject = reference_scapula()
    elif cfg["backend"] == "mesh":
        import trimesh

        from probscap.core.mesh.mesh import Mesh

        tm = trimesh.creation.icosphere(subdivisions=cfg.get("subdivisions", 5), radius=RADIUS)
        subject = Mesh(np.asarray(tm.vertices), np.asarray(tm.faces))
    else:
        subject = sphere_volume()
        if cfg.get("subject") == "dense":  # a background everywhere: no empty space to skip
            subject = subject.with_data(subject.data + np.float32(0.01))
    r = registry.select("renderers", cfg["backend"], cfg.get("params", {}))
    # import what the renderer needs first, so the peak counts rendering, not module code
    __import__({"mesh": "open3d", "opencl": "pyopencl"}.get(cfg["backend"], "scipy.ndimage"))
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    img = r.render(subject, v)  # warm-up: kernel build, uploads, scene build
    times, cpu = [], []
    for _ in range(repeat):
        if cfg.get("fresh"):  # a new volume object each image, as for a new sample: upload (and column sums) included
            from probscap.core.scene.volume import Volume

            subject = Volume(subject.data, subject.spacing, subject.origin, unit=subject.unit)
        t, c = time.perf_counter(), time.process_time()
        img = r.render(subject, v)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base
    extra = {"device": r.device_name} if cfg["backend"] == "opencl" else {}
    if cfg.get("subject") == "scapula":  # no analytic reference
        return {
            "ms": 1000 * float(np.median(times)),
            "cpu_ms": 1000 * float(np.median(cpu)),
            "peak_mb": peak / 1024.0,
            "rel_l2": float("nan"),
            **extra,
        }
    err = float("nan")
    if cfg.get("subject") != "dense":
        o, d = v.rays()
        exact = chords(o, d).reshape(v.image_shape)
        err = float(np.linalg.norm(img - exact) / np.linalg.norm(exact))
    if cfg["backend"] != "mesh" and fine_step:
        # the same volume integrated with a 0.05 mm step: what the step alone costs
        fine = registry.select("renderers", "opencl", {"step": fine_step}).render(subject, v)
        extra["rel_l2_fine"] = float(np.linalg.norm(img - fine) / np.linalg.norm(fine))
    return {
        "ms": 1000 * float(np.median(times)),
        "cpu_ms": 1000 * float(np.median(cpu)),
        "peak_mb": peak / 1024.0,
        "rel_l2": err,
        **extra,
    }


def run_diffdrr(cfg, size, repeat, fine_points=4000):
    import torch
    from diffdrr.data import read
    from diffdrr.drr import DRR
    from torchio import ScalarImage

    torch.set_num_threads(os.cpu_count() or 1)
    vol = sphere_volume()
    affine = np.diag([1.0, 1.0, 1.0, 1.0])
    affine[:3, 3] = vol.origin
    subject = read(ScalarImage(tensor=torch.from_numpy(vol.data[None].copy()), affine=affine), orientation="AP")
    kwargs = {} if cfg["renderer"] == "siddon" else {"n_points": cfg["n_points"]}
    drr = DRR(subject, sdd=SDD, height=size, delx=1.2, renderer=cfg["renderer"])
    rot = torch.tensor([[0.0, 0.0, 0.0]])
    xyz = torch.tensor([[0.0, SID, 0.0]])
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with torch.no_grad():
        img = drr(rot, xyz, parameterization="euler_angles", convention="ZXY", **kwargs)
        times, cpu = [], []
        for _ in range(repeat):
            t, c = time.perf_counter(), time.process_time()
            img = drr(rot, xyz, parameterization="euler_angles", convention="ZXY", **kwargs)
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        from diffdrr.pose import convert

        pose = convert(rot, xyz, parameterization="euler_angles", convention="ZXY")
        source, target = drr.detector(pose, None)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base
    s = source.reshape(-1, 3).numpy().astype(np.float64)
    tg = target.reshape(-1, 3).numpy().astype(np.float64)
    s = np.broadcast_to(s, tg.shape)
    seg = tg - s
    L = np.linalg.norm(seg, axis=1)
    exact = chords(s, seg / L[:, None], L)
    got = img.reshape(-1).numpy().astype(np.float64)
    err = float(np.linalg.norm(got - exact) / np.linalg.norm(exact))
    out = {
        "ms": 1000 * float(np.median(times)),
        "cpu_ms": 1000 * float(np.median(cpu)),
        "peak_mb": peak / 1024.0,
        "rel_l2": err,
    }
    if cfg["renderer"] == "trilinear" and fine_points:
        # the same renderer with many points: what the sample count alone costs
        # in 64 x 64 patches, so the many points fit in memory
        fine_drr = DRR(subject, sdd=SDD, height=size, delx=1.2, renderer="trilinear", patch_size=min(64, size))
        with torch.no_grad():
            fine = (
                fine_drr(rot, xyz, parameterization="euler_angles", convention="ZXY", n_points=fine_points)
                .reshape(-1)
                .numpy()
                .astype(np.float64)
            )
        out["rel_l2_fine"] = float(np.linalg.norm(got - fine) / np.linalg.norm(fine))
    return out


def configurations(quick: bool):
    cfgs = []
    for kind, angle in [("parallel", 0.0), ("parallel", 90.0), ("parallel", 30.0), ("perspective", 0.0)]:
        cfgs.append(
            {
                "name": "numpy",
                "backend": "numpy",
                "kind": kind,
                "angle": angle,
                "step": "slice" + (" (exact sum)" if kind == "parallel" and angle in (0.0, 90.0) else ""),
            }
        )
        if kind == "parallel" and angle == 0.0:
            cfgs.append(
                {
                    "name": "numpy",
                    "backend": "numpy",
                    "kind": kind,
                    "angle": angle,
                    "params": {"exact_axis_aligned": False},
                    "step": "slice (walk)",
                }
            )
        steps = [None] if quick else [None, 2.0, 0.5, 0.25]
        aligned = kind == "parallel" and angle in (0.0, 90.0)  # the beam runs along a volume axis
        for st in steps:
            params = {} if st is None else {"step": st}
            if aligned and st is None:
                cfgs.append(
                    {
                        "name": "opencl",
                        "backend": "opencl",
                        "kind": kind,
                        "angle": angle,
                        "params": params,
                        "step": "slice (exact sum)",
                    }
                )
                cfgs.append(
                    {
                        "name": "opencl",
                        "backend": "opencl",
                        "kind": kind,
                        "angle": angle,
                        "params": params,
                        "fresh": True,
                        "step": "slice (exact sum, new volume each image)",
                    }
                )
            if aligned:  # the walk itself, as at any other angle (the exact sum gives its numbers for every step)
                params = {**params, "exact_axis_aligned": False}
            label = ("slice" if st is None else f"{st:g} mm") + (" (walk)" if aligned else "")
            cfgs.append(
                {"name": "opencl", "backend": "opencl", "kind": kind, "angle": angle, "params": params, "step": label}
            )
        if not quick and angle == 30.0:
            cfgs.append(
                {
                    "name": "numpy",
                    "backend": "numpy",
                    "kind": kind,
                    "angle": angle,
                    "params": {"step": 0.25},
                    "step": "0.25 mm",
                }
            )
        if angle == 30.0 or kind == "perspective":  # the general walk: a new volume each image; no empty space to skip
            at = {"kind": kind, "angle": angle}
            cfgs.append(
                {"name": "opencl", "backend": "opencl", **at, "fresh": True, "step": "slice (new volume each image)"}
            )
            for name in ("numpy", "opencl"):
                cfgs.append({"name": name, "backend": name, **at, "subject": "dense", "step": "slice (dense)"})
        if kind == "perspective":  # four times the rays over the same field
            for subject in ("sphere", "dense"):
                label = "slice (512 x 512, 0.6 mm" + (", dense)" if subject == "dense" else ")")
                cfgs.append(
                    {
                        "name": "numpy",
                        "backend": "numpy",
                        "kind": kind,
                        "angle": angle,
                        "subject": subject,
                        "size": 512,
                        "pixel": 0.6,
                        "step": label,
                    }
                )
        cfgs.append({"name": "mesh", "backend": "mesh", "kind": kind, "angle": angle, "step": "exact (10k vertices)"})
        if kind == "parallel" and angle in (0.0, 90.0):
            cfgs.append(
                {
                    "name": "mesh",
                    "backend": "mesh",
                    "subject": "scapula",
                    "kind": kind,
                    "angle": angle,
                    "step": "exact (reference scapula, 6937 vertices)",
                }
            )
    cfgs.append(
        {
            "name": "DiffDRR siddon",
            "diffdrr": True,
            "renderer": "siddon",
            "kind": "perspective",
            "angle": 0.0,
            "step": "exact (voxels)",
        }
    )
    for n in [250] if quick else [100, 250, 500, 1000]:
        cfgs.append(
            {
                "name": "DiffDRR trilinear",
                "diffdrr": True,
                "renderer": "trilinear",
                "n_points": n,
                "kind": "perspective",
                "angle": 0.0,
                "step": f"{n} points",
            }
        )
    return cfgs


SCAPULA_SHAPES = ("reference", 0, 1, 2)  # the reference scapula, then model samples with these seeds


def scapula_shapes(which):
    """The reference scapula and samples of the default scapula model (seed per sample)."""
    from probscap.core.shape.reference import reference_scapula

    out = []
    model = None
    for w in which:
        if w == "reference":
            out.append(("reference", reference_scapula()))
            continue
        if model is None:
            from probscap.plugins.models import load_model

            model = load_model("scapula")
        out.append((f"sample {w}", model.sample(np.random.default_rng(int(w)))))
    return out


def scapula_views(center):
    from probscap.core.geometry.view import View

    par = {"image_shape": (207, 207), "pixel_spacing": 1.0, "isocenter": center}
    return [
        View.from_angle(0.0, name="AP", **par),
        View.from_angle(90.0, name="LAT", **par),
        View.from_angle(40.0, name="oblique 40", **par),
        View.from_angle(
            20.0,
            kind="perspective",
            name="perspective 20",
            source_to_isocenter=SID,
            source_to_detector=SDD,
            **{**par, "pixel_spacing": 1.2},
        ),
    ]


def run_scapula(cfg, repeat):
    """Voxelize each shape at cfg's spacing and supersample; rel. L2 of opencl (each step) against mesh, and times."""
    from probscap.core.scene.voxelize import voxelize_meshes
    from probscap.plugins import registry

    exact = registry.select("renderers", "mesh")
    renderers = {st: registry.select("renderers", "opencl", {} if st is None else {"step": st}) for st in cfg["steps"]}
    __import__("pyopencl")
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    errs = {str(st): [] for st in cfg["steps"]}
    vox_s, voxels, ms = [], [], {str(st): {"oblique 40": [], "perspective 20": []} for st in cfg["steps"]}
    for _, mesh in scapula_shapes(cfg["shapes"]):
        lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
        views = scapula_views((lo + hi) / 2)
        refs = [exact.render(mesh, v) for v in views]
        t = time.perf_counter()
        vol = voxelize_meshes([mesh], spacing=cfg["spacing"], supersample=cfg["supersample"])
        vox_s.append(time.perf_counter() - t)
        for st, r in renderers.items():
            for v, ref in zip(views, refs):
                img = r.render(vol, v)  # first image: upload (and kernel build)
                errs[str(st)].append(float(np.linalg.norm(img - ref) / np.linalg.norm(ref)))
                if v.name in ms[str(st)]:
                    times = []
                    for _ in range(repeat):
                        t = time.perf_counter()
                        r.render(vol, v)
                        times.append(time.perf_counter() - t)
                    ms[str(st)][v.name].append(1000 * float(np.median(times)))
        voxels.append(int(np.prod(vol.shape)))
        del vol
    peak = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) / 1024.0
    return {
        "voxels": float(np.mean(voxels)),
        "voxelize_s": float(np.median(vox_s)),
        "peak_mb": peak,
        "steps": {
            st: {
                "rel_l2_mean": float(np.mean(e)),
                "rel_l2_max": float(np.max(e)),
                "ms_oblique": float(np.median(ms[st]["oblique 40"])),
                "ms_perspective": float(np.median(ms[st]["perspective 20"])),
            }
            for st, e in errs.items()
        },
    }


def scapula_configurations(quick: bool):
    if quick:
        return [{"scapula": True, "spacing": 1.0, "supersample": 1, "steps": [None], "shapes": ["reference"]}]
    grid = [(1.0, 1), (1.0, 2), (1.0, 3), (0.75, 1), (0.75, 2), (0.5, 1), (0.5, 2), (0.35, 1), (0.25, 1)]
    return [
        {"scapula": True, "spacing": h, "supersample": s, "steps": [None, 0.25], "shapes": list(SCAPULA_SHAPES)}
        for h, s in grid
    ]


def child(cfg_json: str, size: int, repeat: int) -> None:
    cfg = json.loads(cfg_json)
    try:
        if cfg.get("scapula"):
            out = run_scapula(cfg, max(1, min(repeat, 3)))
        else:
            out = run_diffdrr(cfg, size, repeat) if cfg.get("diffdrr") else run_probscap(cfg, size, repeat)
    except ImportError as exc:
        out = {"error": f"{type(exc).__name__}: {exc}"}
    print("RESULT " + json.dumps(out))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=10, help="timed images per configuration (median reported)")
    ap.add_argument("--size", type=int, default=DETECTOR, help="detector rows = cols")
    ap.add_argument("--quick", action="store_true", help="few configurations, 64 x 64 detector, 2 repeats")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--only", choices=["renderers", "scapula"], help="run one of the two tables")
    ap.add_argument(
        "--renderers",
        help="comma-separated renderer names to run (as in the table: numpy, opencl, mesh, 'DiffDRR siddon', "
        "'DiffDRR trilinear'); default all",
    )
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.quick:
        args.size, args.repeat = 64, 2
    if args.child:
        child(args.child, args.size, args.repeat)
        return 0
    rows, scapula_rows = [], []
    if args.only in (None, "renderers"):
        keep = None if not args.renderers else {n.strip() for n in args.renderers.split(",")}
        for cfg in configurations(args.quick):
            if keep is not None and cfg["name"] not in keep:
                continue
            res = _run_child(cfg, args)
            rows.append({**cfg, **res})
            got = f"{res['ms']:9.1f} ms  err {res['rel_l2']:.2e}" if "ms" in res else res["error"]
            print(
                f"  {cfg['name']:18s} {cfg['kind']:11s} {cfg['angle']:5.0f}  {cfg['step']:22s} {got}", file=sys.stderr
            )
    if args.only in (None, "scapula"):
        for cfg in scapula_configurations(args.quick):
            res = _run_child(cfg, args)
            scapula_rows.append({**cfg, **res})
            steps = res.get("steps", {})
            got = " ".join(f"{st}: {100 * r['rel_l2_mean']:.2f} %" for st, r in steps.items()) or res.get("error", "")
            print(f"  scapula spacing {cfg['spacing']:4.2f} supersample {cfg['supersample']}: {got}", file=sys.stderr)
    machine = f"{os.cpu_count()} CPU(s), {platform.processor() or platform.machine()}"
    if rows:
        print(
            f"\nDetector {args.size} x {args.size}, volume {BOX_MM[0]} x {BOX_MM[1]} x {BOX_MM[2]} mm at 1 mm, "
            f"sphere r = {RADIUS:g} mm; {machine}, median of {args.repeat}.\n"
        )
        print(
            "| renderer | view | step | ms / image | CPU ms / image | images / s | peak MB "
            "| rel. L2 vs analytic sphere | rel. L2 vs fine step |"
        )
        print("|---|---|---|---:|---:|---:|---:|---:|---:|")
        for r in rows:
            v = f"{r['kind']} {r['angle']:g}°"
            if "ms" not in r:
                print(f"| {r['name']} | {v} | {r['step']} | – | – | – | – | {r.get('error', '')} | |")
                continue
            err = "–" if r["rel_l2"] != r["rel_l2"] else f"{r['rel_l2']:.2e}"
            fine = f"{r['rel_l2_fine']:.1e}" if "rel_l2_fine" in r else "–"
            print(
                f"| {r['name']} | {v} | {r['step']} | {r['ms']:.1f} | {r['cpu_ms']:.1f} | {1000 / r['ms']:.1f} "
                f"| {r['peak_mb']:.0f} | {err} | {fine} |"
            )
    if scapula_rows:
        shapes = ", ".join(map(str, scapula_rows[0]["shapes"]))
        print(
            f"\nVoxel renderers (opencl) against the exact mesh renderer on the scapula: shapes {shapes}; "
            f"views AP, LAT, oblique 40°, perspective 20°, 207 x 207; {machine}.\n"
        )
        print(
            "| spacing (mm) | supersample | voxels (mean) | voxelize (s) | peak MB | step | rel. L2 mean "
            "| rel. L2 worst | ms oblique | ms perspective |"
        )
        print("|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|")
        for r in scapula_rows:
            if "steps" not in r:
                print(f"| {r['spacing']:g} | {r['supersample']} | – | – | – | – | {r.get('error', '')} | | | |")
                continue
            for st, x in r["steps"].items():
                label = "slice" if st == "None" else f"{float(st):g} mm"
                print(
                    f"| {r['spacing']:g} | {r['supersample']} | {r['voxels'] / 1e6:.1f} M | {r['voxelize_s']:.2f} "
                    f"| {r['peak_mb']:.0f} | {label} | {100 * x['rel_l2_mean']:.2f} % "
                    f"| {100 * x['rel_l2_max']:.2f} % | {x['ms_oblique']:.1f} | {x['ms_perspective']:.1f} |"
                )
    if args.json:
        from probscap._util.atomic import write_json

        def finite(x):  # JSON has no NaN: rows without a reference get null
            if isinstance(x, dict):
                return {k: finite(v) for k, v in x.items()}
            return None if isinstance(x, float) and x != x else x

        out = {"size": args.size, "repeat": args.repeat, "cpus": os.cpu_count(), "platform": platform.platform()}
        write_json(args.json, {**out, "rows": [finite(r) for r in rows], "scapula": [finite(r) for r in scapula_rows]})
    return 0


def _run_child(cfg, args) -> dict:
    """One configuration in a fresh process (so that its peak memory is its own)."""
    proc = subprocess.run(
        [sys.executable, __file__, "--child", json.dumps(cfg), "--size", str(args.size), "--repeat", str(args.repeat)],
        capture_output=True,
        text=True,
    )
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if line:
        return json.loads(line[-1][7:])
    return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "no output"}


if __name__ == "__main__":
    sys.exit(main())
