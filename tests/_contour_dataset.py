"""A tiny data set in the ``probscap simulate`` layout (read by ``open_dataset``), for the U-Net, train and evaluate
tests.

Each sample is a random ellipsoid seen in a parallel AP view (its x-z
ellipse) and LAT view (its y-z ellipse), so the two views share the vertical
extent and a cross-view network has something to learn. Images are the
area-averaged silhouettes with rib-like clutter and noise; masks the exact
silhouettes; 2D landmarks A to F lie on the silhouette.
"""

from __future__ import annotations

import json
from pathlib import Path

import _contour_synthetic as _synthetic
import numpy as np

IDS = ["A", "B", "C", "D", "E", "F"]


def _ellipse(cu, cv, a, b, n=360):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([cu + a * np.cos(t), cv + b * np.sin(t)])


def write_dataset(root, n=12, size=32, *, seed=0, clutter=True) -> Path:
    """Write ``n`` samples of ``size`` x ``size`` px AP and LAT views under ``root``; return ``root``."""
    import cv2

    from probscap._util.atomic import write_json
    from probscap.core.geometry.view import View, save_views
    from probscap.core.landmarks.io import Landmark, write_landmarks

    root = Path(root)
    rng = np.random.default_rng(seed)
    write_json(root / "manifest.json", {"n": n, "note": "synthetic ellipsoids for the contour tests"})
    views = [View.from_angle(0.0, image_shape=(size, size)), View.from_angle(90.0, image_shape=(size, size))]
    for i in range(n):
        d = root / "samples" / f"{i:06d}"
        d.mkdir(parents=True, exist_ok=True)
        semi = rng.uniform(0.18, 0.33, 3) * size
        centre = (size - 1) / 2 + rng.uniform(-0.08, 0.08, 3) * size
        save_views(d / "views.json", views)
        files = ["views.json"]
        for name, (ax, cx) in {"AP": (semi[0], centre[0]), "LAT": (semi[1], centre[1])}.items():
            poly = _ellipse(cx, centre[2], ax, semi[2])
            exact = _synthetic.render([poly], (size, size))
            img = _synthetic.clutter(exact, rng, ribs=2, noise_sd=0.03) if clutter else exact
            np.save(d / f"{name}.npy", img.astype(np.float32))
            cv2.imwrite(str(d / f"{name}_mask.png"), ((exact >= 0.5) * 255).astype(np.uint8))
            t = np.linspace(0, 2 * np.pi, len(IDS), endpoint=False) + 0.3
            pts = np.column_stack([cx + ax * np.cos(t), centre[2] + semi[2] * np.sin(t)])
            write_landmarks(d / f"{name}_landmarks.json", [Landmark(k, p) for k, p in zip(IDS, pts)])
            files += [f"{name}.npy", f"{name}_mask.png", f"{name}_landmarks.json"]
        write_json(d / "sample.json", {"index": i, "status": "ok", "files": files})  # last: marks the sample finished
    return root


if __name__ == "__main__":  # pragma: no cover - handy for trying the CLI by hand
    import sys

    write_dataset(
        sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 12, int(sys.argv[3]) if len(sys.argv) > 3 else 32
    )
    print(json.dumps({"written": sys.argv[1]}))
