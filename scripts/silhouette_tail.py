#!/usr/bin/env python
"""Silhouette misfit (mean and 95th percentile, px) of matched and mismatched AP/LAT pairs, for the verdict's limits.

    python scripts/silhouette_tail.py --n 8        # about 3 minutes on 2 cores

Samples ``--n`` scapulae from the default model (in-model data), renders each
in the default scene (binary AP/LAT silhouettes), and reconstructs every
matched pair (AP and LAT of one shape) and every mismatched pair (AP of shape
i, LAT of shape i + 1) with the default pipeline, printing one JSON line per
pair: the verdict, its reasons and the misfit per view (docs/reconstruction.md,
"Verdict").
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import numpy as np


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=8, help="shapes (default 8)")
    parser.add_argument("--config", default=None, help="a TOML config (default: every table at its default)")
    args = parser.parse_args(argv)

    from probscap.core.scene import Scene
    from probscap.plugins.models import load_model
    from probscap.workflows.config import load_config
    from probscap.workflows.reconstruct import reconstruct

    cfg = load_config(args.config)
    gp = load_model(cfg.model.name, rank=cfg.model.rank)
    target = next(s.name for s in cfg.scene.objects if s.source == "model")
    renders = []
    for seed in range(args.n):
        rng = np.random.default_rng(seed)
        truth = gp.sample(rng)
        scene = Scene.from_settings(cfg.scene, model=gp).with_mesh(target, truth)
        rendered = scene.render(cfg.renderer.create(), rng=rng)
        renders.append(({n: rv.image for n, rv in rendered.items()}, {n: rv.view for n, rv in rendered.items()}))
    names = list(renders[0][1])
    pairs = [(i, i) for i in range(args.n)] + [(i, (i + 1) % args.n) for i in range(args.n)]
    for a, b in pairs:
        images = {names[0]: renders[a][0][names[0]], **{n: renders[b][0][n] for n in names[1:]}}
        t = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rec = reconstruct(images, renders[a][1], cfg, model=gp)
        sil = rec.diagnostics["silhouette_mm"]
        row = {
            "first_view_of": a,
            "others_of": b,
            "matched": a == b,
            "reliable": rec.reliable,
            **{f"{v}_{k}": round(x, 3) for v, d in sil.items() for k, x in d.items()},
            "reasons": rec.diagnostics["reasons"],
            "seconds": round(time.perf_counter() - t, 1),
        }
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
