"""``unet``: the U-Net contour detector (segment an image, or predict one view's mask from the other's).

Weights come from ``probscap train`` (``DIR/model.pt``); with none given the
shipped ``segment`` weights (``probscap/data/unet_segment.pt``, see
probscap/data/README.md) are used. The weights file declares its
architecture and task; expected values given as parameters are checked
against it, so weights for another architecture or input size fail with
:class:`~probscap.errors.InputError` before any image is processed.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np

from probscap.core.contours import Contours
from probscap.errors import InputError, ProbscapWarning
from probscap.params import Params, option
from probscap.plugins.contours.base import ContourDetector

__all__ = ["UNetContours", "UNetParams", "shipped_weights", "smooth_shading"]


def _positive_or_none(v):
    return None if v is None or v > 0 else "must be > 0 (or left out to take it from the weights)"


def _open_unit(v):
    return None if 0 < v < 1 else "must lie in (0, 1)"


@dataclass(frozen=True)
class UNetParams(Params):
    """Parameters of the ``unet`` detector."""

    weights: str | None = option(
        None,
        help="weights file written by `probscap train` (DIR/model.pt); when absent the "
        "shipped weights of `task` (segment, ap2lat, lat2ap; segment by default)",
    )
    task: Literal["segment", "cross_view", "ap2lat", "lat2ap"] | None = option(
        None, help="expected task of the weights (cross_view = ap2lat or lat2ap); checked when given"
    )
    depth: int | None = option(
        None, help="expected U-Net depth; checked against the weights when given", check=_positive_or_none
    )
    base_width: int | None = option(
        None, help="expected base width (channels of the first level); checked when given", check=_positive_or_none
    )
    input_size: int | None = option(
        None, help="expected network input size, px; checked when given", check=_positive_or_none
    )
    threshold: float = option(0.5, help="probability above which a pixel is bone", check=_open_unit)
    flip_average: bool = option(
        True,
        help="segment: average the probability of the image and of its mirror image "
        "(networks are trained with flips; twice the time, and about 0.01 more Dice on held-out phantoms)",
    )
    min_area_mm2: float = option(
        30.0,
        help="drop predicted regions smaller than this, mm² at the object (converted by "
        "the view's pixel size at its isocentre; px² without a view)",
        check=lambda v: None if v >= 0 else "must be >= 0",
    )
    spacing_mm: float = option(
        1.0,
        help="vertex spacing of the returned polylines, mm at the object (px without a "
        "view): "
        "the same number of vertices at any pixel size",
        check=lambda v: None if v > 0 else "must be > 0",
    )
    device: Literal["cpu", "cuda", "auto"] = option("cpu", help="where the network runs (auto: cuda when available)")
    threads: int | None = option(
        None,
        help="torch CPU threads while the network runs (restored after; default torch's own). 1 is fastest on a "
        "busy machine",
        check=_positive_or_none,
    )


#: The shipped weights file of each task (probscap/data/README.md says how each was made).
SHIPPED = {"segment": "unet_segment.pt", "ap2lat": "unet_ap2lat.pt", "lat2ap": "unet_lat2ap.pt"}


def shipped_weights(task: str = "segment") -> Path:
    """Path of the shipped weights of ``task`` (probscap/data/unet_segment.pt, unet_ap2lat.pt, unet_lat2ap.pt)."""
    if task not in SHIPPED:
        raise InputError(
            f"no weights ship for task {task!r}; shipped tasks: {', '.join(SHIPPED)} (for cross_view "
            f"name ap2lat or lat2ap, or give weights)"
        )
    return Path(str(resources.files("probscap") / "data" / SHIPPED[task]))


#: An image that a quadratic trend in (u, v) explains to within this share of its intensity range holds no object
#: (smooth shading). Images of the binary, cluttered and phantom families leave at least 0.18 of it (3,180 images,
#: docs/contours.md); a U-Net, which has only seen images with a scapula, would still draw one in the shading.
SMOOTH_SHADING_SHARE = 0.01


def smooth_shading(image: np.ndarray, share: float = SMOOTH_SHADING_SHARE) -> bool:
    """Whether ``image`` is smooth shading alone: a quadratic trend in (u, v) leaves almost nothing.

    Parameters
    ----------
    image : ndarray of shape (rows, cols), float
        One grayscale image (any intensity scale); larger images are
        subsampled to about 256 px a side.
    share : float
        The 99.5th percentile of the absolute residual of the least-squares
        quadratic, over the 0.5-99.5 % intensity range, below which the image
        counts as smooth shading.

    Returns
    -------
    bool
    """
    step = max(1, int(np.ceil(max(image.shape) / 256)))
    x = np.asarray(image, dtype=np.float64)[::step, ::step]
    lo, hi = np.percentile(x, [0.5, 99.5])
    if not hi > lo:
        return True
    rows, cols = x.shape
    v, u = np.mgrid[0:rows, 0:cols]
    u = 2.0 * u / max(cols - 1, 1) - 1.0  # coordinates in [-1, 1]: a well-conditioned design matrix
    v = 2.0 * v / max(rows - 1, 1) - 1.0
    A = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=-1).reshape(-1, 6)
    y = (x.ravel() - lo) / (hi - lo)
    coef = np.linalg.lstsq(A, y, rcond=None)[0]
    return bool(np.percentile(np.abs(y - A @ coef), 99.5) < share)


def resolve_device(device: str) -> str:
    """``cpu``, ``cuda`` or ``auto`` (cuda when available) as a torch device name."""
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise InputError("device 'cuda' was asked for but torch sees no CUDA GPU; use device = 'cpu' or 'auto'")
    if device not in ("cpu", "cuda"):
        raise InputError(f"device must be 'cpu', 'cuda' or 'auto', got {device!r}")
    return device


class UNetContours(ContourDetector):
    """U-Net (dissertation chapter 5) silhouettes: a probability map, contoured at ``threshold`` with sub-pixel
    precision.

    ``segment`` weights map an image to the scapula mask of the same view;
    ``ap2lat`` / ``lat2ap`` (cross-view) weights map the AP mask to the LAT
    mask or back: pass the source view's mask as ``image`` and the target
    view as ``view`` (its ``image_shape`` sets the output size).
    """

    name = "unet"
    description = (
        "U-Net (torch) segmentation of the scapula silhouette, or cross-view AP<->LAT mask prediction; "
        "shipped segment weights"
    )
    url = "https://arxiv.org/abs/1505.04597"
    requires = ("torch", "cv2")
    install = "torch opencv-contrib-python-headless"
    Params = UNetParams
    #: The error model of a weights file that stores none (the shipped segment file stores these same numbers;
    #: :meth:`error_model`). Measured for the shipped segment weights on unseen radiograph-like phantoms
    #: (examples/scene_phantom_check.toml, seed 5, 40 cases: RMS 1.87 px pooled over AP 0.95 and LAT 2.46, correlated
    #: over 22 px: a U-Net errs smoothly, by whole stretches; benchmarks/contour_error.py, docs/contours.md). On
    #: cluttered images it errs less (0.9 px, 17 px), on binary silhouettes far less: set [inference]
    #: silhouette_sd_mm for those, and measure your own weights the same way.
    error_sd_px = 1.87
    error_correlation_px = 22.0

    def __init__(self, params=None, /, **kwargs):
        super().__init__(params, **kwargs)
        self._loaded = None
        self._warned_error_model = False

    def error_model(self) -> tuple[float, float]:
        """(SD, correlation length), px, of the contours found with the loaded weights.

        The error model stored in the weights file (``python
        benchmarks/contour_error.py --data DIR --weights FILE --store`` measures
        and stores it); for a file without one, the class's (the shipped
        segment weights' numbers), with a warning once when the file is
        the user's own: the verdict's limits and the sampler's silhouette
        term would then assume another network's error.
        """
        em = self.metrics.get("error_model") or {}
        if em:
            return float(em["sd_px"]), float(em["correlation_px"])
        if self.params.weights and not self._warned_error_model:
            self._warned_error_model = True
            warnings.warn(
                f"unet: the weights file {self.weights_path} stores no measured contour error; its contours are given "
                f"the shipped weights' {self.error_sd_px:g} px over {self.error_correlation_px:g} px, which the "
                "reliability verdict and the sampler use. Measure and store yours on held-out images: python "
                f"benchmarks/contour_error.py --data DIR --model unet --weights {self.weights_path} --store",
                ProbscapWarning,
                stacklevel=3,
            )
        return float(self.error_sd_px), float(self.error_correlation_px)

    # ------------------------------------------------------------------ weights
    @property
    def weights_path(self) -> Path:
        """The weights file: ``weights``, or the shipped file of ``task`` (segment when no task is given)."""
        return Path(self.params.weights) if self.params.weights else shipped_weights(self.params.task or "segment")

    def _load(self):
        if self._loaded is not None:
            return self._loaded
        from probscap.plugins.contours.unet.model import load_weights

        device = resolve_device(self.params.device)
        path = self.weights_path
        if not path.exists() and not self.params.weights:
            raise InputError(
                f"the shipped U-Net weights {path} are missing from this installation; "
                "reinstall probscap or pass weights = 'DIR/model.pt' from `probscap train`"
            )
        spec, model, meta = load_weights(path, device=device)
        p = self.params
        for key in ("depth", "base_width", "input_size"):
            want = getattr(p, key)
            if want is not None and want != getattr(spec, key):
                raise InputError(
                    f"U-Net weights {path} are for {key} = {getattr(spec, key)}, but {key} = {want} was asked for; "
                    f"use weights trained with {key} {want} (`probscap train --{key.replace('_', '-')} {want} ...`) "
                    f"or drop the {key} setting"
                )
        if p.task is not None and not (p.task == spec.task or (p.task == "cross_view" and spec.cross_view)):
            raise InputError(
                f"U-Net weights {path} were trained for task {spec.task!r}, but task = {p.task!r} was "
                f"asked for; pass weights for that task"
            )
        self._loaded = (spec, model, device, meta)
        return self._loaded

    @property
    def spec(self):
        """The :class:`~probscap.plugins.contours.unet.model.UNetSpec` of the loaded weights."""
        return self._load()[0]

    @property
    def metrics(self) -> dict:
        """What the weights file records of its training: ``{"metrics": {...}, "training": {...}}``."""
        return self._load()[3]

    # ------------------------------------------------------------------ detection
    @property
    def same_view(self) -> bool:  # type: ignore[override]
        return not self.spec.cross_view

    def probability(self, image, view=None) -> np.ndarray:
        """Per-pixel scapula probability, ndarray of shape (rows, cols), float32 in [0, 1].

        ``(rows, cols)`` is ``view.image_shape`` when a view is given, else the image's shape.
        """
        from probscap.core.contours import check_image, check_view_shape

        img = check_image(image)
        if not self._load()[0].cross_view:
            check_view_shape(img, view)
        return self._probability(img, view)

    def _probability(self, image: np.ndarray, view) -> np.ndarray:
        from probscap.plugins.contours.unet.data import from_network, network_input, with_channels
        from probscap.plugins.contours.unet.model import predict_probability

        spec, model, device, _ = self._load()
        if spec.cross_view and view is not None and view.name in ("AP", "LAT"):
            source, target = ("AP", "LAT") if spec.task == "ap2lat" else ("LAT", "AP")
            if view.name != target:
                raise InputError(
                    f"{spec.task} weights predict the {target} mask from the {source} mask; "
                    f"view {view.name!r} was given: pass the {target} view and the {source} mask as image"
                )
        out_shape = tuple(view.image_shape) if view is not None else image.shape
        x = with_channels(network_input(image, spec.input_size, cross_view=spec.cross_view)[None], spec)
        if self.params.flip_average and not spec.cross_view:
            both = np.concatenate([x, x[..., ::-1]])
            p2 = self._run(lambda: predict_probability(model, both, device=device))
            prob = 0.5 * (p2[0] + p2[1][:, ::-1])
        else:
            prob = self._run(lambda: predict_probability(model, x, device=device)[0])
        return np.clip(from_network(prob, out_shape), 0.0, 1.0)

    def _run(self, fn):
        """Call ``fn()`` with ``threads`` torch CPU threads (when set), restoring the previous number."""
        if not self.params.threads:
            return fn()
        import torch

        before = torch.get_num_threads()
        torch.set_num_threads(self.params.threads)
        try:
            return fn()
        finally:
            torch.set_num_threads(before)

    def _detect(self, image: np.ndarray, view) -> Contours:
        from scipy import ndimage

        p = self.params
        if not self.spec.cross_view and smooth_shading(image):
            return Contours.empty(tuple(view.image_shape) if view is not None else image.shape, method=self.name)
        from probscap.plugins.contours.base import object_pixel_mm

        mm = object_pixel_mm(view)
        min_area, spacing = p.min_area_mm2 / mm**2, p.spacing_mm / mm
        prob = self._probability(image, view)
        region = prob >= p.threshold
        labels, n = ndimage.label(region, structure=np.ones((3, 3), dtype=bool))
        if n:
            sizes = np.bincount(labels.ravel(), minlength=n + 1)
            keep = sizes >= max(min_area, 1.0)
            keep[0] = False
            region = keep[labels]
        if not region.any():
            return Contours.empty(prob.shape, method=self.name)
        # contour the probability only where it belongs to a kept region (small blobs are removed from both)
        grown = ndimage.binary_dilation(region, iterations=2)
        field_ = np.where(grown, prob, 0.0)
        found = Contours.from_mask(
            field_, level=p.threshold, sigma=0.0, min_area=min_area, spacing=spacing, binary=False, method=self.name
        )
        return Contours(found.polylines, found.normals, region, prob, self.name)
