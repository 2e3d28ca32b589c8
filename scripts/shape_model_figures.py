#!/usr/bin/env python
"""Pictures and numbers of the default scapula model for docs/shape_model.md.

    python scripts/shape_model_figures.py                 # about 10 s
    python scripts/shape_model_figures.py --modes 4 --out docs/images

Writes ``shape_model_mode<k>.png`` (the mean and ±3 SD of mode k, AP, LAT
and oblique views, coloured by the displacement along the mean's outward
normal),
``shape_model_samples.png`` (random instances), ``shape_model_prior_std.png``
(the per-vertex prior SD) and prints the statistics quoted in the docs.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

VIEWS = {"AP": 0.0, "LAT": 90.0, "oblique": 45.0}


def mode_figure(model, k: int, sd: float, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize

    from probscap._util.atomic import atomic_path
    from probscap.core.mesh import Mesh
    from probscap.workflows.reports.pictures import _draw_mesh

    shapes = {}
    for s in (-sd, 0.0, sd):
        a = np.zeros(model.rank)
        a[k] = s
        shapes[s] = Mesh(model.instance_points(a), model.reference.faces)
    normals = shapes[0.0].vertex_normals()
    # signed displacement along the mean's outward normal: red grows, blue shrinks
    dist = {s: np.einsum("ij,ij->i", m.vertices - model.mean, normals) for s, m in shapes.items()}
    vmax = max(float(np.abs(d).max()) for d in dist.values())
    norm = Normalize(-vmax, vmax)
    fig, axes = plt.subplots(len(VIEWS), 3, figsize=(9.5, 3.3 * len(VIEWS)), squeeze=False)
    for col, s in enumerate(shapes):
        for row, (name, angle) in enumerate(VIEWS.items()):
            ax = axes[row, col]
            if s == 0:  # the mean in neutral grey
                _draw_mesh(ax, shapes[s], np.full(model.n_vertices, 0.45), angle, Normalize(0.0, 1.0), "Greys")
            else:
                _draw_mesh(ax, shapes[s], dist[s], angle, norm, "coolwarm")
            if row == 0:
                ax.set_title("mean" if s == 0 else f"{s:+g} SD", fontsize=11)
            if col == 0:
                ax.set_ylabel(f"{name} ({angle:g}°)")
    # same limits in every column of a row, so sizes compare
    for row in range(len(VIEWS)):
        xs = [axes[row, c].get_xlim() for c in range(3)]
        ys = [axes[row, c].get_ylim() for c in range(3)]
        for c in range(3):
            axes[row, c].set_xlim(min(x[0] for x in xs), max(x[1] for x in xs))
            axes[row, c].set_ylim(min(y[0] for y in ys), max(y[1] for y in ys))
    sm = plt.cm.ScalarMappable(norm=norm, cmap="coolwarm")
    fig.colorbar(sm, ax=axes.ravel().tolist(), fraction=0.025, pad=0.02).set_label(
        "displacement along the outward normal (mm)"
    )
    rms = np.sqrt(model.eigenvalues[k] / model.n_vertices)
    fig.suptitle(f"Mode {k + 1} at ±{sd:g} SD: RMS vertex displacement {rms:.2f} mm per SD", fontsize=12)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def samples_figure(model, n: int, path, seed: int):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize

    from probscap._util.atomic import atomic_path
    from probscap.workflows.reports.pictures import _draw_mesh

    rng = np.random.default_rng(seed)
    fig, axes = plt.subplots(2, n, figsize=(2.9 * n, 6.2), squeeze=False)
    meshes = [model.sample(rng) for _ in range(n)]
    d = [np.linalg.norm(m.vertices - model.mean, axis=1) for m in meshes]
    norm = Normalize(0.0, max(float(x.max()) for x in d))
    for c, (m, dc) in enumerate(zip(meshes, d)):
        for r, angle in enumerate((0.0, 90.0)):
            _draw_mesh(axes[r, c], m, dc, angle, norm, "magma")
        axes[0, c].set_title(f"sample {c + 1}", fontsize=10)
    axes[0, 0].set_ylabel("AP (0°)")
    axes[1, 0].set_ylabel("LAT (90°)")
    fig.suptitle(
        f"Random instances of the default model (seed {seed}), coloured by distance from the mean (mm)", fontsize=11
    )
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="docs/images", help="folder of the pictures")
    p.add_argument("--modes", type=int, default=3, help="how many leading modes to draw")
    p.add_argument("--sd", type=float, default=3.0, help="how many SDs either side of the mean")
    p.add_argument("--samples", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    from pathlib import Path

    from probscap.core.shape.scapula_model import size_sd
    from probscap.plugins.models import load_model
    from probscap.workflows.reports.pictures import save_vertex_map

    out = Path(args.out)
    model = load_model("scapula")
    for k in range(args.modes):
        mode_figure(model, k, args.sd, out / f"shape_model_mode{k + 1}.png")
    samples_figure(model, args.samples, out / "shape_model_samples.png", args.seed)
    std = model.vertex_std()
    save_vertex_map(
        out / "shape_model_prior_std.png",
        model.mean_instance(),
        std,
        label="prior SD (mm)",
        vmin=0.0,
        title=f"Prior per-vertex SD of the default model (rank {model.rank})",
    )
    ext = np.ptp(model.mean, axis=0)
    stats = {
        "n_vertices": model.n_vertices,
        "rank": model.rank,
        "approximation": model.approximation.as_dict() if model.approximation else None,
        "size_sd": size_sd(model),
        "vertex_std_mm": {
            "min": float(std.min()),
            "median": float(np.median(std)),
            "mean": float(std.mean()),
            "max": float(std.max()),
        },
        "landmark_std_mm": {
            k: float(s) for k, s in zip(sorted(model.landmark_ids), model.vertex_std(sorted(model.landmark_ids)))
        },
        "mode_sd_mm": [float(v) for v in np.sqrt(model.eigenvalues[:10])],
        "extent_mm": [float(v) for v in ext],
    }
    print(json.dumps(stats, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
