"""Data sets for the U-Net: samples of ``probscap simulate`` output, network-size arrays, augmentation.

Data sets are read with :func:`probscap.core.dataset.open_dataset`
(layout in that module): per sample and view NAME the float32 image
``NAME.npy``, the exact silhouette of the scapula alone ``NAME_mask.png``,
2D landmarks and the views.

Images of any size are padded to a square (edge values) and resized to the
network's ``input_size``; network outputs go back the same way
(:func:`to_network`, :func:`from_network`). Inputs of the ``segment`` task
are normalised by their robust range (0.5 and 99.5 percentiles), inputs of
the cross-view tasks are masks in {0, 1}.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from probscap.core.contours import normalize_image
from probscap.errors import InputError

__all__ = [
    "open_samples",
    "sample_image",
    "to_network",
    "from_network",
    "network_input",
    "task_views",
    "load_arrays",
    "split_indices",
    "augment_batch",
]


def open_samples(path, *, limit: int | None = None) -> list:
    """The finished samples of one or more data set directories, in order.

    A thin wrapper over :func:`probscap.core.dataset.open_dataset`
    (whose samples give ``image(view)``, ``mask(view)``,
    ``landmarks_2d(view)``, ``views()`` and ``view_names``).

    Parameters
    ----------
    path : path or sequence of paths
        Directories made by ``probscap simulate``; their samples are joined
        in the order given.
    limit : int, optional
        Only the first ``limit`` samples (of all of them).
    """
    from probscap.core.dataset import open_dataset

    paths = [path] if isinstance(path, (str, Path)) else list(path)
    samples = []
    for p in paths:
        root = Path(p)
        if not root.is_dir():
            raise InputError(
                f"{root}: no such data set directory; make one with `probscap simulate --config "
                f"scene.toml --out {root}`"
            )
        found = list(open_dataset(root))
        if not found:
            raise InputError(f"{root}: no finished samples; run (or finish) `probscap simulate` for it")
        samples += found
    return samples[:limit] if limit is not None else samples


def sample_image(sample, view: str) -> np.ndarray:
    """The image of ``view`` in a data set sample, ndarray of shape (rows, cols), float64."""
    return np.asarray(sample.image(view), dtype=np.float64)


def _square_pad(shape: tuple[int, int]) -> tuple[int, int, int, int, int]:
    rows, cols = shape
    side = max(rows, cols)
    top, left = (side - rows) // 2, (side - cols) // 2
    return side, top, side - rows - top, left, side - cols - left


def to_network(image: np.ndarray, size: int) -> np.ndarray:
    """Pad an image to a square (edge values) and resize it to ``size`` x ``size``.

    Parameters
    ----------
    image : ndarray of shape (rows, cols), float
    size : int, px

    Returns
    -------
    ndarray of shape (size, size), float32
    """
    import cv2

    side, top, bottom, left, right = _square_pad(image.shape)
    img = np.pad(np.asarray(image, dtype=np.float32), ((top, bottom), (left, right)), mode="edge")
    if side == size:
        return np.ascontiguousarray(img)
    interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return cv2.resize(img, (size, size), interpolation=interp)


def from_network(prob: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Inverse of :func:`to_network`: resize a (S, S) map to the padded square of ``shape`` and crop it.

    Returns
    -------
    ndarray of shape ``shape``, float32
    """
    import cv2

    side, top, bottom, left, right = _square_pad(shape)
    p = np.asarray(prob, dtype=np.float32)
    if p.shape[0] != side:
        p = cv2.resize(p, (side, side), interpolation=cv2.INTER_LINEAR)
    return p[top : top + shape[0], left : left + shape[1]]


def network_input(image: np.ndarray, size: int, *, cross_view: bool) -> np.ndarray:
    """The network input for one image: normalised (segment) or binarised (cross-view), at ``size``.

    Parameters
    ----------
    image : ndarray of shape (rows, cols), float64
    size : int, px
    cross_view : bool
        The image is a mask of the other view (values > 0 are scapula).

    Returns
    -------
    ndarray of shape (size, size), float32 in [0, 1]
    """
    x = (image > 0).astype(np.float32) if cross_view else normalize_image(image)
    return np.clip(to_network(x, size), 0.0, 1.0)


def task_views(task: str, views: tuple[str, ...]) -> list[tuple[str, str]]:
    """(input view, target view) pairs of a task: each of ``views`` to itself, or AP->LAT / LAT->AP."""
    if task == "segment":
        return [(v, v) for v in views]
    if task == "ap2lat":
        return [("AP", "LAT")]
    if task == "lat2ap":
        return [("LAT", "AP")]
    raise InputError(f"unknown task {task!r}; use segment, ap2lat or lat2ap")


def load_arrays(
    samples, task: str, size: int, *, views=("AP", "LAT"), progress: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Network inputs and soft targets for every (sample, view pair) of a task.

    Returns
    -------
    x : ndarray of shape (N, size, size), float16 in [0, 1]
    y : ndarray of shape (N, size, size), float16 in [0, 1]
        The target mask area-averaged to ``size`` (soft at the boundary).
    """
    pairs = task_views(task, tuple(views))
    cross = task != "segment"
    xs, ys = [], []
    from tqdm import tqdm

    for s in tqdm(samples, desc="reading samples", disable=not progress, leave=False):
        for vin, vout in pairs:
            if vin not in s.view_names or vout not in s.view_names:
                lacking = [v for v in dict.fromkeys((vin, vout)) if v not in s.view_names]
                need = f"view {vin}" if vin == vout else f"views {vin} and {vout}"
                raise InputError(
                    f"{s.folder}: the {task} task needs {need}, but the sample has no "
                    f"{' or '.join(lacking)} (it has {', '.join(s.view_names)}); choose --views among "
                    "those"
                )
            src = s.mask(vin).astype(np.float64) if cross else sample_image(s, vin)
            if not cross and float(src.max() - src.min()) <= 0:
                raise InputError(f"{s.folder}: the {vin} image is constant; the data set sample is broken")
            xs.append(network_input(src, size, cross_view=cross).astype(np.float16))
            ys.append(np.clip(to_network(s.mask(vout).astype(np.float32), size), 0, 1).astype(np.float16))
    return np.stack(xs), np.stack(ys)


def split_indices(n: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic train / validation split of ``n`` samples (at least one of each when n >= 2)."""
    if n < 2:
        raise InputError(f"training needs at least 2 samples (one for validation), got {n}")
    order = np.random.default_rng(seed).permutation(n)
    n_val = min(n - 1, max(1, int(round(val_fraction * n))))
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def _affine(size: int, angle_deg: float, scale: float, shift: tuple[float, float], flip: bool) -> np.ndarray:
    import cv2

    c = (size - 1) / 2.0
    M = cv2.getRotationMatrix2D((c, c), angle_deg, scale)
    if flip:
        F = np.array([[-1.0, 0.0, 2 * c], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        M = M @ F
    M[:, 2] += shift
    return M


def augment_batch(
    x: np.ndarray, y: np.ndarray, rng: np.random.Generator, *, task: str
) -> tuple[np.ndarray, np.ndarray]:
    """Random geometric and intensity changes of a batch (same draws on input and target).

    ``segment``: rotation ±15°, scale 0.85 to 1.15, shift ±10 %, horizontal
    flip (a left scapula), gamma 0.67 to 1.5, contrast 0.8 to 1.2, additive
    noise of SD up to 0.03. Cross-view tasks: only changes both views share
    under parallel projection (a vertical shift ±8 % and a scale 0.9 to 1.1
    about the image centre, the isocentre).

    Parameters
    ----------
    x, y : ndarray of shape (B, S, S), float in [0, 1]
    rng : numpy.random.Generator

    Returns
    -------
    x, y : ndarray of shape (B, S, S), float32
    """
    import cv2

    xb = np.asarray(x, dtype=np.float32).copy()
    yb = np.asarray(y, dtype=np.float32).copy()
    size = xb.shape[-1]
    for i in range(len(xb)):
        if task == "segment":
            M = _affine(
                size,
                rng.uniform(-15, 15),
                rng.uniform(0.85, 1.15),
                tuple(rng.uniform(-0.1, 0.1, 2) * size),
                bool(rng.random() < 0.5),
            )
            border = cv2.BORDER_REFLECT
        else:
            M = _affine(size, 0.0, rng.uniform(0.9, 1.1), (0.0, rng.uniform(-0.08, 0.08) * size), False)
            border = cv2.BORDER_CONSTANT
        xb[i] = cv2.warpAffine(xb[i], M, (size, size), flags=cv2.INTER_LINEAR, borderMode=border)
        yb[i] = cv2.warpAffine(
            yb[i],
            M,
            (size, size),
            flags=cv2.INTER_LINEAR,
            borderMode=border if task == "segment" else cv2.BORDER_CONSTANT,
        )
        if task == "segment":
            xi = np.clip(xb[i], 0.0, 1.0) ** np.exp(rng.uniform(-0.4, 0.4))
            xi = (xi - 0.5) * rng.uniform(0.8, 1.2) + 0.5 + rng.uniform(-0.1, 0.1)
            xi = xi + rng.normal(0.0, rng.uniform(0.0, 0.03), xi.shape)
            xb[i] = np.clip(xi, 0.0, 1.0)
    return xb, np.clip(yb, 0.0, 1.0)
