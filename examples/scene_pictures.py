"""Draw the pictures of docs/scenes.md: the mean scapula alone, as a silhouette, among the myo-sim anatomy, and
cluttered.

    python examples/scene_pictures.py            # writes docs/images/scene_*.png (about a minute)

Each picture is one row per view (AP, LAT) of 300 x 300 px at 1 mm (parallel),
with the scapula's exact silhouette in red and the projected landmarks A-F in
green; the images are scaled to their 99.9th percentile.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "docs" / "images"

CASES = {
    "alone": [],
    "binary": ["binary"],
    "anatomy": ["anatomy"],
    "cluttered": ["anatomy", "soft_tissue", "polyenergetic", "scatter", "blur", "noise"],
}


def main() -> int:
    import cv2

    from probscap.core.scene import Scene
    from probscap.plugins import registry
    from probscap.plugins.models import load_model
    from probscap.workflows.config import load_config

    model = load_model("scapula")
    landmarks = {k: model.mean[v] for k, v in model.landmark_ids.items()}
    views = [
        {"name": "AP", "angle_deg": 0, "image_shape": [300, 300]},
        {"name": "LAT", "angle_deg": 90, "image_shape": [300, 300]},
    ]
    tiles = []
    for name, effects in CASES.items():
        cfg = load_config({"scene": {"effects": effects, "views": views, "noise": {"photons_per_pixel": 3e5}}})
        out = Scene.from_settings(cfg.scene, model=model).render(
            registry.select("renderers", "mesh"), rng=0, landmarks=landmarks
        )
        row = []
        for rv in out.values():
            img = rv.image
            top = float(np.percentile(img, 99.9)) or 1.0
            gray = np.clip(img / top * 255, 0, 255).astype(np.uint8)
            pic = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
            contours, _ = cv2.findContours(
                rv.masks["scapula"].astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
            )
            cv2.drawContours(pic, contours, -1, (0, 0, 255), 1)
            for lid, (u, v) in rv.landmarks.items():
                cv2.circle(pic, (int(round(u)), int(round(v))), 3, (0, 200, 0), 1)
                cv2.putText(pic, lid, (int(u) + 4, int(v) - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 200, 0), 1)
            cv2.putText(pic, f"{name} {rv.view.name}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 0), 1)
            row.append(pic)
        tiles.append(np.hstack(row))
        OUT.mkdir(parents=True, exist_ok=True)
        from probscap._util.atomic import atomic_path

        with atomic_path(OUT / f"scene_{name}.png") as tmp:
            cv2.imwrite(str(tmp), np.hstack(row))
        print(f"wrote {OUT / f'scene_{name}.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
