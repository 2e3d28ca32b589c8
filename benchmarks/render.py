"""What DRR accuracy costs in time: probscap's renderers beside DiffDRR on one volume.

The volume is the dissertation's 207 x 89 x 135 mm box at 1 mm holding an
anti-aliased sphere of radius 42 mm (values fall from 1 to 0 across one
voxel at the surface), so every image has an analytic reference: the
sphere's chord along each ray of that renderer's own geometry. The detector
is 256 x 256.

For every configuration it reports the median time per image (after one
warm-up image, which for ``opencl`` includes building the kernel and for
every voxel renderer the upload of the volume), images per second, the peak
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

DiffDRR (``pip install diffdrr``; on this project it was installed with
``--no-deps`` plus its light dependencies, so that it keeps torch 2.13) is
perspective only; it is timed on the CPU with its Siddon and trilinear
renderers, in float32, without torch.compile.

Run on a quiet machine; prints a markdown table for docs/benchmarks.md and,
with ``--json``, writes the numbers::

    python benchmarks/render.py --repeat 10 --json runs/bench-render.json
    python benchmarks/render.py --quick          # a few configurations, a smaller detector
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


def view(kind, angle, size):
    from probscap.core.geometry.view import View

    if kind == "parallel":
        return View.from_angle(angle, image_shape=(size, size), pixel_spacing=1.0)
    return View.from_angle(angle, kind="perspective", image_shape=(size, size), pixel_spacing=1.2, source_to_isocenter=SID, source_to_detector=SDD)


def run_probscap(cfg, size, repeat, fine_step=0.05):
    from probscap.plugins import registry

    v = view(cfg["kind"], cfg["angle"], size)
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
    r = registry.select("renderers", cfg["backend"], cfg.get("params", {}))
    # import what the renderer needs first, so the peak counts rendering, not module code
    __import__({"mesh": "open3d", "opencl": "pyopencl"}.get(cfg["backend"], "scipy.ndimage"))
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    img = r.render(subject, v)  # warm-up: kernel build, uploads, scene build
    times = []
    for _ in range(repeat):
        if cfg.get("fresh"):  # a new volume object each image, as for a new sample: upload (and column sums) included
            from probscap.core.scene.volume import Volume

            subject = Volume(subject.data, subject.spacing, subject.origin, unit=subject.unit)
        t = time.perf_counter()
        img = r.render(subject, v)
        times.append(time.perf_counter() - t)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base
    extra = {"device": r.device_name} if cfg["backend"] == "opencl" else {}
    if cfg.get("subject") == "scapula":  # no analytic reference
        return {"ms": 1000 * float(np.median(times)), "peak_mb": peak / 1024.0, "rel_l2": float("nan"), **extra}
    o, d = v.rays()
    exact = chords(o, d).reshape(v.image_shape)
    err = float(np.linalg.norm(img - exact) / np.linalg.norm(exact))
    if cfg["backend"] != "mesh" and fine_step:
        # the same volume integrated with a 0.05 mm step: what the step alone costs
        fine = registry.select("renderers", "opencl", {"step": fine_step}).render(subject, v)
        extra["rel_l2_fine"] = float(np.linalg.norm(img - fine) / np.linalg.norm(fine))
    return {"ms": 1000 * float(np.median(times)), "peak_mb": peak / 1024.0, "rel_l2": err, **extra}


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
        times = []
        for _ in range(repeat):
            t = time.perf_counter()
            img = drr(rot, xyz, parameterization="euler_angles", convention="ZXY", **kwargs)
            times.append(time.perf_counter() - t)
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
    out = {"ms": 1000 * float(np.median(times)), "peak_mb": peak / 1024.0, "rel_l2": err}
    if cfg["renderer"] == "trilinear" and fine_points:
        # the same renderer with many points: what the sample count alone costs
        # in 64 x 64 patches, so the many points fit in memory
        fine_drr = DRR(subject, sdd=SDD, height=size, delx=1.2, renderer="trilinear", patch_size=min(64, size))
        with torch.no_grad():
            fine = fine_drr(rot, xyz, parameterization="euler_angles", convention="ZXY", n_points=fine_points).reshape(-1).numpy().astype(np.float64)
        out["rel_l2_fine"] = float(np.linalg.norm(got - fine) / np.linalg.norm(fine))
    return out


def configurations(quick: bool):
    cfgs = []
    for kind, angle in [("parallel", 0.0), ("parallel", 90.0), ("parallel", 30.0), ("perspective", 0.0)]:
        cfgs.append({"name": "numpy", "backend": "numpy", "kind": kind, "angle": angle, "step": "slice" + (" (exact sum)" if kind == "parallel" and angle in (0.0, 90.0) else "")})
        if kind == "parallel" and angle == 0.0:
            cfgs.append({"name": "numpy", "backend": "numpy", "kind": kind, "angle": angle, "params": {"exact_axis_aligned": False}, "step": "slice (walk)"})
        steps = [None] if quick else [None, 2.0, 0.5, 0.25]
        aligned = kind == "parallel" and angle in (0.0, 90.0)  # the beam runs along a volume axis
        for st in steps:
            params = {} if st is None else {"step": st}
            if aligned and st is None:
                cfgs.append({"name": "opencl", "backend": "opencl", "kind": kind, "angle": angle, "params": params, "step": "slice (exact sum)"})
                cfgs.append({"name": "opencl", "backend": "opencl", "kind": kind, "angle": angle, "params": params, "fresh": True, "step": "slice (exact sum, new volume each image)"})
            if aligned:  # the walk itself, as at any other angle (the exact sum gives its numbers for every step)
                params = {**params, "exact_axis_aligned": False}
            label = ("slice" if st is None else f"{st:g} mm") + (" (walk)" if aligned else "")
            cfgs.append({"name": "opencl", "backend": "opencl", "kind": kind, "angle": angle, "params": params, "step": label})
        if not quick and angle == 30.0:
            cfgs.append({"name": "numpy", "backend": "numpy", "kind": kind, "angle": angle, "params": {"step": 0.25}, "step": "0.25 mm"})
        cfgs.append({"name": "mesh", "backend": "mesh", "kind": kind, "angle": angle, "step": "exact (10k vertices)"})
        if kind == "parallel" and angle in (0.0, 90.0):
            cfgs.append({"name": "mesh", "backend": "mesh", "subject": "scapula", "kind": kind, "angle": angle, "step": "exact (reference scapula, 6937 vertices)"})
    cfgs.append({"name": "DiffDRR siddon", "diffdrr": True, "renderer": "siddon", "kind": "perspective", "angle": 0.0, "step": "exact (voxels)"})
    for n in [250] if quick else [100, 250, 500, 1000]:
        cfgs.append({"name": "DiffDRR trilinear", "diffdrr": True, "renderer": "trilinear", "n_points": n, "kind": "perspective", "angle": 0.0, "step": f"{n} points"})
    return cfgs


def child(cfg_json: str, size: int, repeat: int) -> None:
    cfg = json.loads(cfg_json)
    try:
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
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.quick:
        args.size, args.repeat = 64, 2
    if args.child:
        child(args.child, args.size, args.repeat)
        return 0
    rows = []
    for cfg in configurations(args.quick):
        proc = subprocess.run(
            [sys.executable, __file__, "--child", json.dumps(cfg), "--size", str(args.size), "--repeat", str(args.repeat)],
            capture_output=True,
            text=True,
        )
        line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
        res = json.loads(line[-1][7:]) if line else {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "no output"}
        rows.append({**cfg, **res})
        print(f"  {cfg['name']:18s} {cfg['kind']:11s} {cfg['angle']:5.0f}  {cfg['step']:22s} " + (f"{res['ms']:9.1f} ms  err {res['rel_l2']:.2e}" if "ms" in res else res["error"]), file=sys.stderr)
    print(f"\nDetector {args.size} x {args.size}, volume {BOX_MM[0]} x {BOX_MM[1]} x {BOX_MM[2]} mm at 1 mm, sphere r = {RADIUS:g} mm; "
          f"{os.cpu_count()} CPU(s), {platform.processor() or platform.machine()}, median of {args.repeat}.\n")
    print("| renderer | view | step | ms / image | images / s | peak MB | rel. L2 vs analytic sphere | rel. L2 vs fine step |")
    print("|---|---|---|---:|---:|---:|---:|---:|")
    for r in rows:
        v = f"{r['kind']} {r['angle']:g}°"
        if "ms" not in r:
            print(f"| {r['name']} | {v} | {r['step']} | – | – | – | {r.get('error', '')} | |")
            continue
        fine = f"{r['rel_l2_fine']:.1e}" if "rel_l2_fine" in r else "–"
        print(f"| {r['name']} | {v} | {r['step']} | {r['ms']:.1f} | {1000 / r['ms']:.1f} | {r['peak_mb']:.0f} | {r['rel_l2']:.2e} | {fine} |")
    if args.json:
        from probscap._util.atomic import write_json

        write_json(args.json, {"size": args.size, "repeat": args.repeat, "cpus": os.cpu_count(), "platform": platform.platform(), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
