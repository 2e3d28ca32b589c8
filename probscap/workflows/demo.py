"""The demo run behind ``probscap demo``: the whole pipeline on a bone whose truth is known.

A bone is sampled from the shape model (the scapula by default), rendered in AP and LAT
in the default scene (the dissertation's binary silhouette images of the
default views) or the scene a config gives, its
silhouettes are found by the ``[contours]`` plugin,
matched automatically between the views by the ``[correspondence]``
plugin (``epipolar`` by default: no landmark, no manual input), and the
model is posed and conditioned on them. The posterior mean mesh, its
per-vertex standard deviation (PLY with colours, VTK, PNG with a colour
bar in mm), the error map against the sample, the contour overlays and a
report (JSON and markdown) go into the output folder.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from probscap._util.validation import as_rng

__all__ = ["run_demo", "bone_name"]


def _say(progress: bool, text: str) -> None:
    if progress:
        import sys

        print(f"[demo] {text}", file=sys.stderr, flush=True)


def run_demo(out: str | Path, *, seed: int = 0, model: str = "scapula", config=None, progress: bool = False) -> dict:
    """Run the demo and return its report (also written to ``out/report.json``).

    Parameters
    ----------
    out : path
        Output folder: missing, empty or an earlier result, which the new one replaces as a whole.
    seed : int
        Seed of the sampled shape (and of the image noise, if the scene has any).
    model : str
        Registered model name or statismo file (overrides the config's ``[model]``).
    config : Config, path, dict or None
        ``[scene]``, ``[renderer]``, ``[contours]``, ``[correspondence]``
        and ``[reconstruct]``; every table at its default when None (the default scene:
        the dissertation's binary AP/LAT silhouettes; canny contours, epipolar matching).

    Views without an ``image_shape`` are sized to the model (a large bone
    gets a larger detector); a bone the detector crops is an
    :class:`~probscap.errors.InputError` naming the view and the edge.
    """
    import warnings

    from probscap import __version__
    from probscap._util.out import check_result_dir, result_folder
    from probscap.core.scene import Scene
    from probscap.core.scene.projection import check_not_cropped
    from probscap.errors import UnreliableReconstructionWarning
    from probscap.plugins.models import load_model
    from probscap.workflows.config import Config, load_config, scene_renderers
    from probscap.workflows.reconstruct import reconstruct
    from probscap.workflows.reports.reconstruction import write_reconstruction

    out = check_result_dir(out)
    cfg = config if isinstance(config, Config) else load_config(config)
    cfg = cfg.replace(model={"name": model})
    rng = as_rng(seed)
    t0 = time.perf_counter()
    _say(progress, f"loading shape model {model!r}")
    gp = load_model(cfg.model.name, rank=cfg.model.rank)
    t_load = time.perf_counter()
    truth = gp.sample(rng)
    scene = Scene.from_settings(cfg.scene, model=gp).with_mesh(_target(cfg), truth)
    lm3d = {k: truth.vertices[v] for k, v in gp.landmark_ids.items()}
    _say(
        progress,
        f"rendering {', '.join(v.name for v in scene.views)} ({', '.join(scene.effects) or 'no effects'}) "
        f"with the {cfg.renderer.method!r} renderer",
    )
    renderer, mask_renderer = scene_renderers(cfg)
    rendered = scene.render(renderer, rng=rng, landmarks=lm3d, mask_renderer=mask_renderer)
    check_not_cropped({name: rv.masks[_target(cfg)] for name, rv in rendered.items()}, what=bone_name(model))
    images = {name: rv.image for name, rv in rendered.items()}
    views = {name: rv.view for name, rv in rendered.items()}
    t_render = time.perf_counter()
    _say(progress, f"reconstructing: contours {cfg.contours.method!r}, correspondence {cfg.correspondence.method!r}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreliableReconstructionWarning)  # the report says so
        rec = reconstruct(images, views, cfg, model=gp, progress=progress)
    t_rec = time.perf_counter()
    _say(progress, f"writing results to {out}")
    extra = {
        "probscap_version": __version__,
        "seed": seed,
        "model": {"name": model, "rank": gp.rank, "n_vertices": gp.n_vertices},
        "scene": {
            "views": [v.name for v in scene.views],
            "effects": list(scene.effects),
            "renderer": cfg.renderer.method,
        },
        "prior_std_mm": {"mean": float(gp.vertex_std().mean()), "max": float(gp.vertex_std().max())},
    }
    from probscap._util.atomic import write_json

    with result_folder(out, kind="demo") as stage:  # written as a set, replacing an earlier demo in one step
        report = write_reconstruction(
            rec, stage, images=images, truth=truth, extra=extra, title=f"probscap demo (seed {seed})"
        )
        err = np.linalg.norm(gp.mean - truth.vertices, axis=1)
        report["prior_mean_errors_mm"] = {"vertex_mean": float(err.mean()), "vertex_max": float(err.max())}
        report["seconds"] = {
            "load_model": t_load - t0,
            "render": t_render - t_load,
            "reconstruct": t_rec - t_render,
            "write": time.perf_counter() - t_rec,
            "total": time.perf_counter() - t0,
        }
        write_json(stage.path / "report.json", report)
    return report


def bone_name(model: str) -> str:
    """How messages name the bone of ``model`` (a registered name or a statismo file)."""
    return f"the bone of model {Path(str(model)).name!r}"


def _target(cfg) -> str:
    specs = [s for s in cfg.scene.objects if s.source == "model"]
    if len(specs) != 1:
        from probscap.errors import ConfigError

        raise ConfigError(
            f"the demo images one shape-model object; the [scene] lists {len(specs)} with source = 'model'",
            key="scene.objects",
        )
    return specs[0].name
