"""Write the two shipped calibration phantoms, probscap/data/phantom_box.json and phantom_cylinder.json.

    python scripts/make_phantoms.py

Deterministic. The box is the dissertation's calibration box (sections 4.3.6 and 6.1.1, Table 6.2):
beads at the 8 corners of a 207 x 89 x 135 mm box (the size of its volumes), centred on the origin,
numbered 1-8 in the order of Table 6.2. The cylinder carries 60 beads at seeded random places on its
surface (radius 100 mm, height 200 mm, around a shoulder), at least 25 mm apart, so that no rotation
or shift maps more than a few of them onto others (a helix would: a turn plus a shift along the axis
moves every bead onto its neighbour).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1] / "probscap" / "data"

# Table 6.2's corner order: (x, y, z) = lower (-) or upper (+) bound on each axis
BOX_ORDER = [(-1, -1, -1), (-1, -1, 1), (1, -1, -1), (1, -1, 1), (-1, 1, 1), (-1, 1, -1), (1, 1, 1), (1, 1, -1)]
BOX_SIZE = (207.0, 89.0, 135.0)


def box() -> dict:
    half = np.array(BOX_SIZE) / 2.0
    beads = [
        {"id": str(k + 1), "x": s[0] * half[0], "y": s[1] * half[1], "z": s[2] * half[2]}
        for k, s in enumerate(BOX_ORDER)
    ]
    return {
        "name": "dissertation box",
        "description": "steel beads at the 8 corners of a 207 x 89 x 135 mm box centred on the origin (x left-right, y "
        "anterior-posterior, z inferior-superior), numbered as the dissertation's Table 6.2; set it up "
        "with "
        "its long side left-right",
        "units": "mm",
        "bead_radius_mm": 1.5,
        "beads": beads,
    }


def cylinder(
    n: int = 60, radius: float = 100.0, height: float = 200.0, separation: float = 25.0, seed: int = 18
) -> dict:
    rng = np.random.default_rng(seed)
    pts: list[np.ndarray] = []
    while len(pts) < n:
        t = rng.uniform(0.0, 2.0 * np.pi)
        p = np.array([radius * np.cos(t), radius * np.sin(t), rng.uniform(-height / 2.0, height / 2.0)])
        if all(np.linalg.norm(p - q) >= separation for q in pts):
            pts.append(p)
    beads = [
        {"id": f"C{k + 1:02d}", "x": round(float(p[0]), 3), "y": round(float(p[1]), 3), "z": round(float(p[2]), 3)}
        for k, p in enumerate(pts)
    ]
    return {
        "name": "bead cylinder",
        "description": f"{n} steel beads on the surface of a cylinder of radius {radius:g} mm and height {height:g} mm "
        f"(axis along z, centred on the origin), at seeded random places at least {separation:g} mm "
        f"apart",
        "units": "mm",
        "bead_radius_mm": 1.0,
        "beads": beads,
    }


def main() -> None:
    for name, data in (("phantom_box.json", box()), ("phantom_cylinder.json", cylinder())):
        head = {k: v for k, v in data.items() if k != "beads"}
        text = (
            json.dumps(head, indent=1)[:-2]
            + ',\n "beads": [\n'
            + ",\n".join("  " + json.dumps(b) for b in data["beads"])
            + "\n ]\n}\n"
        )
        json.loads(text)
        (DATA / name).write_text(text, encoding="utf-8")
        print(f"wrote {DATA / name} ({len(data['beads'])} beads)")


if __name__ == "__main__":
    main()
