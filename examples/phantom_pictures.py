"""Draw docs/images/scene_phantom.png: phantom members of the train and held-out families, AP and LAT.

    python examples/phantom_pictures.py          # about half a minute

Top row: a member of family "train" (clean line integrals, as the training data
holds them); bottom row: one of family "heldout" with scatter, blur and noise (as
the held-out test set). 207 x 207 px at 1 mm, shown between the image's 1st and
99th percentiles; the scapula's exact silhouette in red.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "docs" / "images" / "scene_phantom.png"


def main() -> int:
    import cv2

    from probscap.core.scene import Scene
    from probscap.core.scene.chest import draw_member
    from probscap.plugins import registry
    from probscap.plugins.models import load_model
    from probscap.workflows.config import load_config

    model = load_model("scapula")
    views = [{"name": "AP", "angle_deg": 0}, {"name": "LAT", "angle_deg": 90}]
    rows = []
    for family, effects, seed in (("train", ["chest"], 3), ("heldout", ["chest", "scatter", "blur", "noise"], 3)):
        cfg = load_config(
            {
                "scene": {
                    "effects": effects,
                    "views": views,
                    "chest": {"family": family},
                    "noise": {"photons_per_pixel": 1e8},
                    "scatter": {"fraction": 0.08},
                }
            }
        )
        scene = Scene.from_settings(cfg.scene, model=model)
        out = scene.with_chest(draw_member(family, seed)).render(registry.select("renderers", "mesh"), rng=seed)
        tiles = []
        for rv in out.values():
            lo, hi = np.percentile(rv.image, [1, 99])
            gray = (np.clip((rv.image - lo) / (hi - lo), 0, 1) * 255).astype(np.uint8)
            pic = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
            contours, _ = cv2.findContours(
                rv.masks["scapula"].astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
            )
            marked = pic.copy()
            cv2.drawContours(marked, contours, -1, (0, 0, 255), 1)
            tiles += [pic, marked]
        rows.append(np.hstack(tiles))
    big = cv2.resize(np.vstack(rows), None, fx=1.5, fy=1.5, interpolation=cv2.INTER_NEAREST)
    if not cv2.imwrite(str(OUT), big):
        raise SystemExit(f"could not write {OUT}")
    print(OUT)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
