"""Build the demonstration shape model of docs/shape_model.md with ``probscap build-model``.

Bones (written to OUT/bones/, each in a vertex layout of its own; nothing is shipped):

- real: probscap's reference scapula (repaired from myo-sim's ``scapula.stl``,
  MyoSuite's arm model) and the scapula of myo-sim's ``hat_ribs_scap.stl``
  (OpenSim's torso; the file holds two exact mirror images, the one of the
  reference's side is used, metres -> mm), both Apache-2.0 (myo-sim);
- synthetic, in-model: ``--samples`` instances of the default kernel model
  (``load_model("scapula")``), decimated to 3,000 triangles and posed at random;
- synthetic, out-of-model: ``--local`` copies of the reference with one
  process or angle moved by a local Gaussian bump (amplitude 4-6 mm, length
  scale 12 mm: coracoid, acromion, superior angle, inferior angle, in turn),
  scaled by 0.9-1.1, decimated and posed.

Then ``probscap build-model --bones OUT/bones --out OUT/model.h5 --report
OUT/report`` with the options below. Deterministic for a given ``--seed``.
The diffdrr chest CT is never used (held out).

Usage::

    python scripts/build_demo_model.py --out build/demo_model
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def hat_scapula():
    """The scapula of myo-sim's hat_ribs_scap.stl that has the reference's side, in mm (the file's frame)."""
    from importlib import resources

    import trimesh

    from probscap.core.mesh import Mesh
    from probscap.core.mesh.metrics import sample_surface
    from probscap.core.shape.reference import reference_scapula
    from probscap.core.shape.registration import handedness

    path = resources.files("myo_sim").joinpath("models", "meshes", "hat_ribs_scap.stl")
    with resources.as_file(path) as p:
        tm = trimesh.load(p, force="mesh")
    pieces = sorted(tm.split(only_watertight=False), key=lambda m: -len(m.faces))
    scapulae = [
        m for m in pieces if len(m.faces) == 1592
    ]  # the ribs and sternum are other pieces; two mirror-image scapulae
    side = handedness(sample_surface(reference_scapula(), 20000, rng=0))[0]
    for m in scapulae:
        mesh = Mesh(np.asarray(m.vertices) * 1000.0, np.asarray(m.faces))
        if handedness(sample_surface(mesh, 20000, rng=0))[0] == side:
            return mesh
    raise RuntimeError("no scapula of the reference's side found in hat_ribs_scap.stl")


def _decimate_and_pose(mesh, rng, n_faces=3000):
    from scipy.spatial.transform import Rotation

    from probscap.core.mesh import Mesh

    m = mesh.to_open3d().simplify_quadric_decimation(target_number_of_triangles=n_faces)
    out = Mesh(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.triangles, dtype=np.int64))
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
    T[:3, 3] = rng.normal(0.0, 50.0, 3)
    return out.transformed(T)


def make_bones(folder: Path, *, samples: int, local: int, seed: int) -> list[Path]:
    from probscap.core.mesh import write_mesh
    from probscap.core.shape.reference import reference_landmark_ids, reference_scapula
    from probscap.plugins.models import load_model

    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    ref = reference_scapula()
    written = [
        write_mesh(ref, folder / "real_reference_myosim.ply"),
        write_mesh(hat_scapula(), folder / "real_opensim_hat.stl"),
    ]
    model = load_model("scapula")
    for k in range(samples):
        written.append(write_mesh(_decimate_and_pose(model.sample(rng), rng), folder / f"synthetic_sample_{k:02d}.ply"))
    ids = reference_landmark_ids()
    sites = ["C", "D", "E", "A"]
    X = ref.vertices
    c = X.mean(axis=0)
    for k in range(local):
        site = X[ids[sites[k % len(sites)]]]
        w = np.exp(-0.5 * np.sum((X - site) ** 2, axis=1) / 12.0**2)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        Y = c + rng.uniform(0.9, 1.1) * (X - c) + rng.uniform(4.0, 6.0) * w[:, None] * direction
        written.append(
            write_mesh(
                _decimate_and_pose(ref.copy(vertices=Y), rng), folder / f"synthetic_local_{sites[k % 4]}_{k:02d}.ply"
            )
        )
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="build/demo_model")
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--local", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--augment", default="30:1.0,12:0.5")
    args = ap.parse_args(argv)
    out = Path(args.out)
    make_bones(out / "bones", samples=args.samples, local=args.local, seed=args.seed)
    from probscap.cli import main as cli

    return cli(
        [
            "build-model",
            "--bones",
            str(out / "bones"),
            "--out",
            str(out / "model.h5"),
            "--report",
            str(out / "report"),
            "--augment",
            args.augment,
            "--seed",
            str(args.seed),
        ]
    )


if __name__ == "__main__":
    sys.exit(main())
