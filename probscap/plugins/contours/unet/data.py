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

Domain randomisation (:func:`randomize_batch`, ``segment`` only) works on
the raw line integrals at the network's size (:func:`load_raw_arrays`),
before normalisation, so that what it varies is physical where it can be:
bone density (where the data set holds the bones' share,
``[simulate] components = ["bone"]``), scatter, detector blur and quantum
noise on the intensity of clean images, the blur of thick CT slices along
the superior axis, a collimator, a field of view that cuts the image,
occluders (wires, electrodes), then window, level and gamma. Geometric
changes and flips follow in :func:`augment_batch`.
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
    "local_contrast",
    "with_channels",
    "task_views",
    "load_arrays",
    "split_indices",
    "augment_batch",
    "RandomizeParams",
    "load_raw_arrays",
    "randomize_batch",
    "randomize_line_integral",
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


def local_contrast(x: np.ndarray, *, sigma_fraction: float = 1.0 / 16.0) -> np.ndarray:
    """The local contrast of network inputs, in [0, 1]: ``0.5 + 0.5 tanh((x - m) / (2 s + 0.005))``.

    ``m`` and ``s`` are the local mean and standard deviation (Gaussian
    window of SD ``sigma_fraction`` of the image side: 8 px at 128): an edge
    of a few per cent of the image's range stands out almost as much as the
    body's outline (the 0.005 keeps flat noise from being blown up).

    Parameters
    ----------
    x : ndarray of shape (S, S) or (B, S, S), float in [0, 1]

    Returns
    -------
    ndarray of the same shape, float32
    """
    from scipy import ndimage

    x = np.asarray(x, dtype=np.float32)
    sig = float(sigma_fraction) * x.shape[-1]
    sigma = [0.0] * (x.ndim - 2) + [sig, sig]
    m = ndimage.gaussian_filter(x, sigma, mode="reflect")
    d = x - m
    s = np.sqrt(np.maximum(ndimage.gaussian_filter(d * d, sigma, mode="reflect"), 0.0))
    return (0.5 + 0.5 * np.tanh(d / (2.0 * s + 0.005))).astype(np.float32)


def with_channels(x: np.ndarray, spec) -> np.ndarray:
    """Network inputs (B, S, S) as the channels ``spec`` wants: as they are, or (B, 2, S, S) with their local
    contrast."""
    if not getattr(spec, "local_contrast", False):
        return x
    return np.stack([np.asarray(x, dtype=np.float32), local_contrast(x)], axis=1)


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


# ---------------------------------------------------------------- domain randomisation
from dataclasses import dataclass  # noqa: E402


@dataclass(frozen=True)
class RandomizeParams:
    """What :func:`randomize_batch` varies, and how much (lengths in px of the network input)."""

    density: tuple = (0.2, 1.5)  #: bone density scale (uniform), images with a bone component
    scatter_fraction: tuple = (0.0, 0.5)  #: Ohnesorge scatter amplitude (clean images)
    scatter_sigma_px: tuple = (6.0, 25.0)  #: its kernel's SD
    blur_px: tuple = (0.0, 0.8)  #: detector blur SD (clean images)
    photons: tuple = (1e6, 1e9)  #: unattenuated photons per pixel, log-uniform (clean images)
    electronic_sd: float = 3.0  #: electronic noise, photon counts
    slice_blur_px: tuple = (0.0, 1.2)  #: SD of the blur along rows (a CT's slice thickness), with p_slice_blur
    p_slice_blur: float = 0.5
    p_collimation: float = 0.3
    transmission: tuple = (0.03, 0.3)  #: collimator transmission
    p_fov_cut: float = 0.2
    fov_keep: tuple = (0.0, 0.6)  #: share of the line integral left beyond the cut
    p_occluders: float = 0.3
    window_low: tuple = (0.0, 0.25)  #: lower window end, share of the robust range
    window_high: tuple = (0.75, 1.0)
    gamma: tuple = (0.5, 2.0)  #: log-uniform
    margin_px: float = 4.0  #: collimator blades and cuts keep this clear of the target's box
    #: share of the images left as their data set made them (normalised, no randomisation), so that a network
    #: trained for the unseen also keeps the look of the simulated families it is trained on
    p_plain: float = 0.0

    def __post_init__(self):
        bad = [f"{k} = {v}" for k, v in vars(self).items() if k.startswith("p_") and not 0.0 <= float(v) <= 1.0]
        if bad:
            raise InputError(f"domain-randomisation probabilities must lie in [0, 1]: {', '.join(bad)}")

    @classmethod
    def from_dict(cls, d: dict | None) -> RandomizeParams:
        from dataclasses import fields

        d = dict(d or {})
        known = {f.name for f in fields(cls)}
        bad = sorted(set(d) - known)
        if bad:
            raise InputError(f"unknown domain-randomisation setting(s) {bad}; known: {', '.join(sorted(known))}")
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


def load_raw_arrays(samples, size: int, *, views=("AP", "LAT"), progress: bool = False):
    """Raw line integrals, bone components and target masks of every (sample, view) at the network's size (``segment``).

    Returns
    -------
    p : ndarray of shape (N, size, size), float32
        The images (line integrals, any scale).
    bone : ndarray of shape (N, size, size), float32
        The bones' share of ``p`` (zeros where the data set has none).
    has_bone : ndarray of shape (N,), bool
    clean : ndarray of shape (N,), bool
        The data set lists none of scatter, blur, noise, binary: the
        randomisation may add them.
    y : ndarray of shape (N, size, size), float16 in [0, 1]
    """
    from tqdm import tqdm

    ps, bs, hb, cl, ys = [], [], [], [], []
    effects_of = {}
    for s in tqdm(samples, desc="reading samples", disable=not progress, leave=False):
        root = s.folder.parent.parent
        if root not in effects_of:
            import json

            manifest = json.loads((root / "manifest.json").read_text(encoding="utf-8"))
            effects_of[root] = set(manifest.get("config", {}).get("scene", {}).get("effects", []))
        clean = not (effects_of[root] & {"scatter", "blur", "noise", "binary"})
        present = [v for v in views if v in s.view_names]
        if not present:
            raise InputError(
                f"{s.folder}: the segment task needs one of the views {', '.join(views)}; this sample "
                f"has {', '.join(s.view_names)}"
            )
        for v in present:  # data sets with other views can be joined: each gives the views it has
            img = sample_image(s, v)
            if float(img.max() - img.min()) <= 0:
                raise InputError(f"{s.folder}: the {v} image is constant; the data set sample is broken")
            ps.append(to_network(img, size).astype(np.float32))
            has = bool(s.has_component(v)) if hasattr(s, "has_component") else False
            bs.append(
                to_network(np.asarray(s.component(v), dtype=np.float64), size).astype(np.float32)
                if has
                else np.zeros((size, size), np.float32)
            )
            hb.append(has)
            cl.append(clean)
            ys.append(np.clip(to_network(s.mask(v).astype(np.float32), size), 0, 1).astype(np.float16))
    return np.stack(ps), np.stack(bs), np.array(hb), np.array(cl), np.stack(ys)


def _log_uniform(rng, lo, hi):
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _clear_span(lo: int, hi: int, n: int, margin: float, rng):
    """A random column (or row) index outside [lo - margin, hi + margin] and the side it lies on, or None."""
    left = int(lo - margin)
    right = int(np.ceil(hi + margin))
    options = []
    if left > 1:
        options.append(("low", 1, left))
    if right < n - 1:
        options.append(("high", right, n - 1))
    if not options:
        return None
    side, a, b = options[int(rng.integers(len(options)))]
    return side, int(rng.integers(a, b + 1))


def randomize_line_integral(
    p, bone, has_bone: bool, clean: bool, target, rng, params: RandomizeParams | None = None
) -> np.ndarray:
    """The physical part of :func:`randomize_batch` for one image: a randomised line integral (S, S) float64.

    In this order: bone density (``p + (k - 1) bone``, where there is a bone
    component), the blur of thick slices (along rows: the superior axis), a
    field-of-view cut (beyond a column clear of the target, only a share of
    the line integral is left), occluders (wires, discs: attenuation added);
    then, on the intensity ``exp(-p)`` of clean images, scatter (Ohnesorge),
    detector blur and quantum plus electronic noise; a collimator
    (:func:`probscap.core.scene.effects.collimate`) on any image.
    """
    from scipy import ndimage

    from probscap.core.scene import effects as fx

    P = params or RandomizeParams()
    x = np.asarray(p, dtype=np.float64).copy()
    size = x.shape[0]
    target = np.asarray(target) >= 0.5
    if has_bone:
        x = x + (rng.uniform(*P.density) - 1.0) * np.asarray(bone, dtype=np.float64)
    if rng.random() < P.p_slice_blur:
        x = ndimage.gaussian_filter1d(x, rng.uniform(*P.slice_blur_px) + 1e-6, axis=0, mode="nearest")
    if rng.random() < P.p_fov_cut:
        cols = np.nonzero(target.any(axis=0))[0]
        cut = _clear_span(cols[0], cols[-1], size, P.margin_px, rng) if len(cols) else None
        if cut is not None:
            side, c = cut
            keep = rng.uniform(*P.fov_keep)
            if side == "low":
                x[:, :c] *= keep
            else:
                x[:, c:] *= keep
    if rng.random() < P.p_occluders:
        vv, uu = np.mgrid[0:size, 0:size].astype(np.float64)
        for _ in range(int(rng.integers(1, 4))):
            if rng.random() < 0.5:  # a wire: a thin band along a random line
                a = rng.uniform(0, np.pi)
                d = (uu - rng.uniform(0, size)) * np.sin(a) - (vv - rng.uniform(0, size)) * np.cos(a)
                x += rng.uniform(0.05, 0.3) * np.exp(-0.5 * (d / rng.uniform(0.5, 1.5)) ** 2)
            else:  # an electrode or a button: a disc
                r = rng.uniform(0.02, 0.08) * size
                d = np.hypot(uu - rng.uniform(0, size), vv - rng.uniform(0, size))
                x += rng.uniform(0.1, 0.5) * np.clip(r + 0.5 - d, 0.0, 1.0)
    intensity = None
    if clean:
        intensity = np.exp(-x)
        f = rng.uniform(*P.scatter_fraction)
        if f > 0:
            intensity = intensity + f * ndimage.gaussian_filter(
                intensity * x, rng.uniform(*P.scatter_sigma_px), mode="nearest"
            )
        b = rng.uniform(*P.blur_px)
        if b > 0:
            intensity = ndimage.gaussian_filter(intensity, b, mode="nearest")
        n0 = _log_uniform(rng, *P.photons)
        counts = rng.poisson(np.clip(intensity, 0, None) * n0).astype(np.float64) + rng.normal(
            0.0, P.electronic_sd, intensity.shape
        )
        intensity = np.maximum(counts, 0.5) / n0
    if rng.random() < P.p_collimation:
        window = fx.collimation_window((size, size), target, rng, margin_px=P.margin_px, transmission=P.transmission)
        intensity = fx.collimate(np.exp(-x) if intensity is None else intensity, window)
    return x if intensity is None else -np.log(intensity)


def randomize_batch(p, bone, has_bone, clean, y, rng, params: RandomizeParams | None = None) -> np.ndarray:
    """Domain-randomised network inputs (B, S, S) float32 in [0, 1] from raw line integrals (see the module text).

    Each image: :func:`randomize_line_integral`, then normalised by its
    robust range, a random window (its ends drawn from ``window_low`` and
    ``window_high``, shares of that range) and gamma (log-uniform); with
    probability ``p_plain`` an image is only normalised, as the detector
    normalises it (:func:`normalize_image`).

    Parameters
    ----------
    p, bone : ndarray of shape (B, S, S), float
        Line integrals and the bones' share of them.
    has_bone, clean : ndarray of shape (B,), bool
    y : ndarray of shape (B, S, S)
        Target masks (kept clear of collimator blades and field-of-view cuts).
    rng : numpy.random.Generator
    params : RandomizeParams, optional
    """
    P = params or RandomizeParams()
    out = np.empty(np.shape(p), dtype=np.float32)
    for i in range(len(p)):
        if P.p_plain > 0 and rng.random() < P.p_plain:  # no draw when off: the default sequence stays the same
            out[i] = normalize_image(np.asarray(p[i], dtype=np.float64))
            continue
        x = randomize_line_integral(p[i], bone[i], bool(has_bone[i]), bool(clean[i]), y[i], rng, P)
        z = normalize_image(x)
        lo, hi = rng.uniform(*P.window_low), rng.uniform(*P.window_high)
        out[i] = np.clip((z - lo) / (hi - lo), 0.0, 1.0) ** _log_uniform(rng, *P.gamma)
    return out
