"""How fast a CT scene renders: a 512 x 512 x N HU volume with a label map, per renderer and view kind.

A synthetic chest-sized CT (air around an elliptic body of soft tissue with
lungs and a few bony ellipsoids, 0.7 x 0.7 x ``--slice`` mm voxels at 512, the
scapula label an ellipsoid) is written as NIfTI and imaged through
``[scene] ct``: the first render of each view includes the HU split into
basis densities and, for opencl, the upload; later samples of the same CT
reuse the per-view renders (the CT does not change between samples), so
the table also gives the cost of a new view and of the mask alone::

    python benchmarks/ct_render.py --slices 300 --image 512 --repeat 2 [--renderers numpy,opencl] [--json FILE]

Run it on a quiet machine for the docs; on a busy one the numbers are upper bounds.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np


def synthetic_ct(n_xy: int, n_z: int, spacing):
    """HU (n_xy, n_xy, n_z) float32 and labels of a chest-like phantom (mm, LPS, centred on the origin)."""
    sp = np.asarray(spacing, float)
    ax = [(np.arange(n) - (n - 1) / 2) * s for n, s in zip((n_xy, n_xy, n_z), sp)]
    x, y, z = np.meshgrid(*ax, indexing="ij", sparse=True)
    hu = np.full((n_xy, n_xy, n_z), -1000.0, dtype=np.float32)
    body = (x / 160.0) ** 2 + (y / 110.0) ** 2 <= 1.0
    hu[np.broadcast_to(body, hu.shape)] = 40.0
    for cx in (-70.0, 70.0):
        lung = ((x - cx) / 55.0) ** 2 + ((y + 5) / 70.0) ** 2 + (z / (0.45 * n_z * sp[2])) ** 2 <= 1.0
        hu[lung] = -850.0
    spine = (x / 18.0) ** 2 + ((y - 70.0) / 18.0) ** 2 <= 1.0
    hu[np.broadcast_to(spine, hu.shape)] = 400.0
    scap = ((x + 110.0) / 45.0) ** 2 + ((y - 60.0) / 8.0) ** 2 + (z / 70.0) ** 2 <= 1.0
    hu[scap] = 700.0
    return hu, scap.astype(np.float32) * 13


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--slices", type=int, default=300)
    parser.add_argument("--size", type=int, default=512, help="voxels along x and y")
    parser.add_argument("--slice", type=float, default=1.0, help="slice spacing, mm")
    parser.add_argument("--image", type=int, default=512, help="detector side, px (0.8 mm at 512)")
    parser.add_argument("--renderers", default="numpy,opencl")
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--json")
    args = parser.parse_args(argv)

    from probscap._util.atomic import write_json
    from probscap.core.scene import Scene
    from probscap.core.scene.settings import SceneSettings
    from probscap.core.scene.volume import Volume
    from probscap.core.scene.volume_io import write_volume
    from probscap.params import build

    xy = 0.7 * 512 / args.size  # a 358 mm field of view whatever the voxel count
    spacing = (xy, xy, args.slice)
    t = time.perf_counter()
    hu, labels = synthetic_ct(args.size, args.slices, spacing)
    origin = -(np.array(hu.shape) - 1) / 2 * np.array(spacing)
    tmp = Path(tempfile.mkdtemp(prefix="ct_render_"))
    write_volume(Volume(hu, spacing, origin, unit="HU"), tmp / "ct.nii.gz", dtype=np.int16)
    write_volume(Volume(labels, spacing, origin, unit="label"), tmp / "labels.nii.gz", dtype=np.int16)
    print(f"CT {hu.shape} at {spacing} mm written in {time.perf_counter() - t:.1f} s", flush=True)
    px = 0.8 * 512 / args.image  # a 410 mm detector whatever its pixel count
    views = [
        {
            "name": "AP",
            "angle_deg": 0.0,
            "image_shape": [args.image, args.image],
            "pixel_spacing": px,
            "isocenter": [0.0, 0.0, 0.0],
        },
        {
            "name": "LAT",
            "angle_deg": 90.0,
            "image_shape": [args.image, args.image],
            "pixel_spacing": px,
            "isocenter": [0.0, 0.0, 0.0],
        },
        {
            "name": "OBL30",
            "angle_deg": 30.0,
            "image_shape": [args.image, args.image],
            "pixel_spacing": px,
            "isocenter": [0.0, 0.0, 0.0],
        },
        {
            "name": "PERSP",
            "angle_deg": 0.0,
            "kind": "perspective",
            "image_shape": [args.image, args.image],
            "pixel_spacing": px,
            "isocenter": [0.0, 0.0, 0.0],
        },
    ]
    from probscap.plugins import registry

    renderers = {name: registry.select("renderers", name) for name in args.renderers.split(",")}
    rows = []
    for rname in renderers:
        settings = build(
            SceneSettings,
            {
                "ct": str(tmp / "ct.nii.gz"),
                "labels": str(tmp / "labels.nii.gz"),
                "target_label": 13,
                "objects": [],
                "effects": [],
                "views": views,
            },
        )
        t = time.perf_counter()
        scene = Scene.from_settings(settings)
        load = time.perf_counter() - t
        for v in views:
            first = None
            again = []
            for k in range(args.repeat + 1):
                t = time.perf_counter()
                scene.render(renderers[rname], views=[v["name"]])
                dt = time.perf_counter() - t
                if k == 0:
                    first = dt
                else:
                    again.append(dt)
            rows.append(
                {
                    "renderer": rname,
                    "view": v["name"],
                    "kind": v.get("kind", "parallel"),
                    "load_s": load,
                    "first_s": first,
                    "again_s": float(np.median(again)),
                }
            )
            print(
                f"{rname:7s} {v['name']:6s} first {first:7.2f} s, again {np.median(again):6.3f} s (mask and cached "
                f"CT render)",
                flush=True,
            )
    print()
    print(
        f"CT {args.size} x {args.size} x {args.slices}, detector {args.image} x {args.image} px; "
        f"{platform.processor() or platform.machine()}"
    )
    print("| renderer | view | first render (s) | next samples (s) |")
    print("|---|---|---:|---:|")
    for r in rows:
        print(f"| {r['renderer']} | {r['view']} ({r['kind']}) | {r['first_s']:.2f} | {r['again_s']:.3f} |")
    if args.json:
        write_json(
            args.json, {"rows": rows, "shape": list(hu.shape), "spacing": list(spacing), "machine": platform.platform()}
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
