"""The demo run behind ``probscap demo``: sample, observe, condition, write, report.

It grows with the project: today it conditions the default shape model on the
six landmarks of a sampled scapula; the reconstruction pipeline replaces the
landmark observation with rendered X-rays when it lands.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from probscap._validation import as_rng, check_positive

__all__ = ["run_demo"]


def _say(progress: bool, text: str) -> None:
    if progress:
        import sys

        print(f"[demo] {text}", file=sys.stderr, flush=True)


def run_demo(out: str | Path, *, seed: int = 0, noise_sd: float = 1.0, model: str = "scapula", progress: bool = False) -> dict:
    """Run the demo and return its report (also written to ``out/report.json``).

    Parameters
    ----------
    out : path
        Output folder; created if missing.
    seed : int
        Seed of the sampled shape and the landmark noise.
    noise_sd : float
        Standard deviation (mm) of the noise added to each landmark coordinate.
    model : str
        Registered model name or statismo file.
    """
    from probscap import __version__
    from probscap._atomic import write_json
    from probscap.core.landmarks import Landmark, write_landmarks
    from probscap.core.mesh import write_mesh
    from probscap.plugins.models import load_model
    from probscap.viz import colorize, save_vertex_map

    noise_sd = check_positive(noise_sd, "noise_sd")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = as_rng(seed)
    t0 = time.perf_counter()
    _say(progress, f"loading shape model {model!r}")
    gp = load_model(model)
    t_load = time.perf_counter()
    truth = gp.sample(rng)
    ids = sorted(gp.landmark_ids)
    vids = np.array([gp.landmark_ids[k] for k in ids])
    observed = truth.vertices[vids] + rng.normal(0.0, noise_sd, size=(len(ids), 3))
    _say(progress, f"conditioning on {len(ids)} landmarks ({', '.join(ids)}) with {noise_sd:g} mm noise")
    post = gp.posterior(vids, observed, noise_sd)
    mean = post.instance(np.zeros(post.rank))
    std = post.vertex_std()
    prior_std = gp.vertex_std()
    t_post = time.perf_counter()

    _say(progress, f"writing results to {out}")
    err = np.linalg.norm(mean.vertices - truth.vertices, axis=1)
    files = {
        "truth_mesh": write_mesh(truth, out / "sampled_scapula.ply"),
        "mean_mesh": write_mesh(mean, out / "posterior_mean.ply"),
        "std_map_ply": write_mesh(mean, out / "posterior_std.ply", colors=colorize(std, vmin=0.0), scalars={"std_mm": std}),
        "std_map_vtk": write_mesh(mean, out / "posterior_std.vtk", scalars={"std_mm": std, "error_mm": err}),
        "landmarks_observed": write_landmarks(
            out / "observed_landmarks.json",
            [Landmark(k, p, uncertainty_sd=np.full(3, noise_sd)) for k, p in zip(ids, observed)],
        ),
    }
    files["std_map_png"] = save_vertex_map(
        out / "posterior_std.png", mean, std, label="posterior std (mm)", vmin=0.0,
        title=f"Posterior std after {len(ids)} landmarks at {noise_sd:g} mm noise (seed {seed})",
    )
    files["error_map_png"] = save_vertex_map(
        out / "error_map.png", mean, err, label="|mean - truth| (mm)", vmin=0.0, cmap="magma",
        title="Error of the posterior mean against the sampled scapula",
    )
    t_end = time.perf_counter()
    report = {
        "probscap_version": __version__,
        "model": {"name": model, "rank": gp.rank, "n_vertices": gp.n_vertices},
        "seed": seed,
        "observation": {"landmarks": ids, "noise_sd_mm": noise_sd},
        "errors_mm": {
            "vertex_mean": float(err.mean()),
            "vertex_rms": float(np.sqrt((err**2).mean())),
            "vertex_max": float(err.max()),
            "landmarks": {k: float(e) for k, e in zip(ids, err[vids])},
        },
        "posterior_std_mm": {"mean": float(std.mean()), "max": float(std.max()), "min": float(std.min())},
        "prior_std_mm": {"mean": float(prior_std.mean()), "max": float(prior_std.max())},
        "seconds": {"load_model": t_load - t0, "posterior": t_post - t_load, "write": t_end - t_post, "total": t_end - t0},
        "outputs": {k: str(v) for k, v in files.items()},
    }
    report["outputs"]["report"] = str(out / "report.json")
    write_json(out / "report.json", report)
    return report
