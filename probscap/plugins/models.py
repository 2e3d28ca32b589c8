"""Shape models found through the ``probscap.models`` entry points, and :func:`load_model`.

``load_model("scapula")`` builds the default model on the shipped reference
scapula (a few seconds, then cached for the process); ``load_model(path)``
reads any statismo/Scalismo ``.h5`` file. A third-party package registers a
model the same way probscap does::

    [project.entry-points."probscap.models"]
    femur = "mypkg.models:FemurModel"   # a Plugin subclass with load(rank=None) -> LowRankGP
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

from probscap.errors import InputError
from probscap.params import Params, option
from probscap.plugins.base import Plugin

__all__ = ["ScapulaModel", "load_model", "landmark_vertex_ids", "STATISMO_SUFFIXES"]

#: File suffixes read as statismo models.
STATISMO_SUFFIXES = (".h5", ".hdf5")


def _positive(v) -> str | None:
    return None if isinstance(v, int) and v > 0 else "must be a positive integer"


@dataclass(frozen=True)
class ScapulaParams(Params):
    """Parameters of the default scapula model."""

    rank: int = option(
        100,
        help="components of the shape block (the model adds its regional and model-error blocks: docs/shape_model.md)",
        check=_positive,
    )
    n_inducing: int = option(
        1200, help="Nyström inducing points (farthest-point sample of the reference vertices)", check=_positive
    )


@functools.lru_cache(maxsize=4)
def _scapula(rank: int, n_inducing: int):
    from probscap.core.shape.scapula_model import build_scapula_model

    return build_scapula_model(rank=rank, n_inducing=n_inducing)


class ScapulaModel(Plugin):
    """The default adult scapula model: a Gaussian-process prior on the reference scapula."""

    name = "scapula"
    description = (
        "adult scapula: size (6 %), proportions and multi-scale shape, regional terms at the processes "
        "and angles and a model-error term, amplitudes fit per case by the evidence; pose removed "
        "(A-F landmarks)"
    )
    url = "docs/shape_model.md"
    requires = ("scipy",)
    Params = ScapulaParams

    def load(self, rank: int | None = None):
        """The model (a :class:`~probscap.core.shape.LowRankGP`), built once per process and parameters."""
        r = self.params.rank if rank is None else rank
        if isinstance(r, bool) or not isinstance(r, int) or r < 1:
            raise InputError(f"parameter `rank` must be a positive integer, got {r!r}")
        return _scapula(r, self.params.n_inducing)


def _is_file_spec(spec) -> bool:
    """A path (not a registered name): a PathLike, a .h5/.hdf5 name, a name with a folder, or an existing file."""
    if isinstance(spec, os.PathLike):
        return True
    if not isinstance(spec, str):
        return False
    if spec.lower().endswith(STATISMO_SUFFIXES) or os.sep in spec:
        return True
    from probscap.plugins import registry

    return spec not in registry.names("models") and Path(spec).is_file()


def landmark_vertex_ids(vertices, path) -> dict[str, int]:
    """Landmarks from a Scalismo JSON file, each as the id of its nearest vertex among ``vertices`` (N, 3) mm.

    Raises
    ------
    InputError
        A landmark lies farther than 5 % of the bounding-box diagonal from every vertex (another frame or unit).
    """
    import numpy as np
    from scipy.spatial import cKDTree

    from probscap.core.landmarks import read_landmarks

    lms = read_landmarks(path, dim=3)
    pts = np.stack([lm.point for lm in lms]) if lms else np.zeros((0, 3))
    dist, idx = cKDTree(vertices).query(pts)
    diag = float(np.linalg.norm(np.ptp(vertices, axis=0)))
    far = [(lm.id, d) for lm, d in zip(lms, dist) if d > 0.05 * diag]
    if far:
        name, d = far[0]
        raise InputError(
            f"{path}: landmark {name!r} lies {d:.1f} mm from the model's reference surface; "
            "the landmarks must be given on the reference (same frame and units)"
        )
    return {lm.id: int(i) for lm, i in zip(lms, idx)}


def _attach_landmarks(model, path):
    """Landmarks from a Scalismo JSON file, each at its nearest reference vertex."""
    ids = model.landmark_ids
    ids.update(landmark_vertex_ids(model.reference.vertices, path))
    return model._derive(landmark_ids=ids)


def load_model(name_or_path="scapula", *, rank: int | None = None, landmarks=None):
    """A shape model by registered name or from a statismo/Scalismo ``.h5`` file.

    Parameters
    ----------
    name_or_path : str or path, default "scapula"
        A name in the ``probscap.models`` group (``probscap plugins`` lists
        them) or a statismo file.
    rank : int, optional
        Keep only the leading ``rank`` components.
    landmarks : path, optional
        A Scalismo landmark JSON file on the model's reference; each
        landmark is attached to its nearest reference vertex.

    Returns
    -------
    LowRankGP
    """
    if _is_file_spec(name_or_path):
        from probscap.core.shape.statismo import read_statismo

        model = read_statismo(name_or_path)
        if rank is not None:
            if isinstance(rank, bool) or not isinstance(rank, int) or rank < 1:
                raise InputError(f"parameter `rank` must be a positive integer, got {rank!r}")
            if rank > model.rank:
                raise InputError(f"{name_or_path}: the model has rank {model.rank}; ask for rank <= {model.rank}")
            model = model.truncate(rank)
    else:
        from probscap.plugins import registry

        plugin = registry.select("models", name_or_path)
        model = plugin.load(rank=rank)
    if landmarks is not None:
        model = _attach_landmarks(model, landmarks)
    return model
