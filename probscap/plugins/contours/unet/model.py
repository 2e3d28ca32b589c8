"""The U-Net of the dissertation (section 5.2) with configurable depth, base width and input size.

``depth`` encoder levels of two 3x3 convolutions (zero padding, ReLU) and
2x2 max pooling, a bottleneck of two 3x3 convolutions, ``depth`` decoder
levels of a stride-2 2x2 transposed convolution, concatenation with the
encoder's skip and two 3x3 convolutions, and a 1x1 convolution to one
output channel. Level ``i`` has ``base_width * 2**i`` channels. The
network returns logits; the sigmoid of the dissertation is applied by
:func:`predict_probability` (and folded into the loss in training, which is
the same binary cross-entropy computed stably). The dissertation's model is
``UNetSpec(depth=4, base_width=64, input_size=256)``.

``batch_norm=True`` (not in the dissertation) puts a batch normalisation
between every 3x3 convolution and its ReLU (the convolution then has no
bias); with it the network trains in far fewer epochs, which matters on a CPU.

torch is imported only when a network is built.
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass

import numpy as np

from probscap.errors import InputError

__all__ = ["UNetSpec", "TASKS", "build_unet", "count_parameters", "predict_probability", "save_weights", "load_weights"]

#: Training tasks: what the input is and which view the output mask belongs to.
TASKS = {
    "segment": "image of a view -> scapula mask of the same view",
    "ap2lat": "AP scapula mask -> LAT scapula mask (cross_view)",
    "lat2ap": "LAT scapula mask -> AP scapula mask (cross_view)",
}


@dataclass(frozen=True)
class UNetSpec:
    """Architecture and input geometry of a U-Net.

    Parameters
    ----------
    depth : int
        Number of encoder (and decoder) levels, 1 to 6.
    base_width : int
        Channels of the first level; level i has ``base_width * 2**i``.
    input_size : int
        Side of the square network input, px; a multiple of ``2**depth``.
    task : str
        One of :data:`TASKS`.
    batch_norm : bool
        Batch normalisation after every 3x3 convolution (not in the dissertation).
    local_contrast : bool
        ``segment``: a second input channel, the image's local contrast
        (:func:`~probscap.plugins.contours.unet.data.local_contrast`), so that
        faint edges (a thin blade over lung and ribs) stand out as much as
        strong ones.
    """

    depth: int = 4
    base_width: int = 16
    input_size: int = 128
    task: str = "segment"
    batch_norm: bool = False
    local_contrast: bool = False

    def __post_init__(self):
        for name in ("depth", "base_width", "input_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise InputError(f"U-Net `{name}` must be a positive integer, got {v!r}")
        if not 1 <= self.depth <= 6:
            raise InputError(f"U-Net `depth` must be between 1 and 6, got {self.depth}")
        if self.input_size % (2**self.depth):
            raise InputError(
                f"U-Net `input_size` {self.input_size} must be a multiple of 2**depth = {2**self.depth} (depth "
                f"{self.depth}); "
                f"use e.g. {max(2**self.depth, self.input_size // 2**self.depth * 2**self.depth)}"
            )
        if self.task not in TASKS:
            raise InputError(f"U-Net `task` must be one of {', '.join(TASKS)}, got {self.task!r}")
        if not isinstance(self.batch_norm, bool):
            raise InputError(f"U-Net `batch_norm` must be true or false, got {self.batch_norm!r}")
        if not isinstance(self.local_contrast, bool) or (self.local_contrast and self.task != "segment"):
            raise InputError(
                f"U-Net `local_contrast` must be true or false, and true only for the segment task; got "
                f"{self.local_contrast!r} for {self.task!r}"
            )

    @property
    def channels(self) -> int:
        """Input channels: the image, and its local contrast when ``local_contrast``."""
        return 2 if self.local_contrast else 1

    @property
    def cross_view(self) -> bool:
        """True for the ap2lat and lat2ap tasks."""
        return self.task != "segment"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> UNetSpec:
        known = {"depth", "base_width", "input_size", "task", "batch_norm", "local_contrast"}
        return cls(**{k: d[k] for k in known if k in d})


@functools.cache
def _network_class():
    import torch
    from torch import nn

    def double_conv(cin: int, cout: int, bn: bool) -> nn.Sequential:
        layers = []
        for a, b in ((cin, cout), (cout, cout)):
            layers.append(nn.Conv2d(a, b, 3, padding=1, bias=not bn))
            if bn:
                layers.append(nn.BatchNorm2d(b))
            layers.append(nn.ReLU(inplace=True))
        return nn.Sequential(*layers)

    class UNet(nn.Module):
        """U-Net returning logits of shape (batch, 1, S, S) for input (batch, 1, S, S)."""

        def __init__(self, depth: int, base_width: int, batch_norm: bool = False, channels: int = 1):
            super().__init__()
            bn = batch_norm
            widths = [base_width * 2**i for i in range(depth + 1)]
            self.down = nn.ModuleList()
            cin = channels
            for w in widths[:-1]:
                self.down.append(double_conv(cin, w, bn))
                cin = w
            self.pool = nn.MaxPool2d(2)
            self.bottleneck = double_conv(widths[-2], widths[-1], bn)
            self.up = nn.ModuleList()
            self.merge = nn.ModuleList()
            for i in reversed(range(depth)):
                self.up.append(nn.ConvTranspose2d(widths[i + 1], widths[i], 2, stride=2))
                self.merge.append(double_conv(2 * widths[i], widths[i], bn))
            self.head = nn.Conv2d(widths[0], 1, 1)

        def forward(self, x):
            skips = []
            for block in self.down:
                x = block(x)
                skips.append(x)
                x = self.pool(x)
            x = self.bottleneck(x)
            for up, merge, skip in zip(self.up, self.merge, reversed(skips)):
                x = merge(torch.cat([up(x), skip], dim=1))
            return self.head(x)

    return UNet


def build_unet(spec: UNetSpec):
    """A freshly initialised ``torch.nn.Module`` for ``spec`` (torch's default initialisation)."""
    return _network_class()(spec.depth, spec.base_width, spec.batch_norm, spec.channels)


def count_parameters(model) -> int:
    """Number of trainable parameters of a torch module."""
    return int(sum(p.numel() for p in model.parameters() if p.requires_grad))


def predict_probability(model, batch: np.ndarray, *, device: str = "cpu") -> np.ndarray:
    """Sigmoid output of ``model`` for a batch of network inputs.

    Parameters
    ----------
    model : torch.nn.Module
    batch : ndarray of shape (B, S, S) or (B, C, S, S), float32 in [0, 1]
    device : str

    Returns
    -------
    ndarray of shape (B, S, S), float32 in [0, 1]
    """
    import torch

    with torch.inference_mode():
        b = np.ascontiguousarray(batch, dtype=np.float32)
        x = torch.from_numpy(b[:, None] if b.ndim == 3 else b).to(device)
        return torch.sigmoid(model(x))[:, 0].float().cpu().numpy()


#: ``format`` tag of a probscap U-Net weights file.
WEIGHTS_FORMAT = "probscap-unet"
WEIGHTS_VERSION = 1


def save_weights(
    path,
    model,
    spec: UNetSpec,
    *,
    metrics: dict | None = None,
    training: dict | None = None,
    half: bool = False,
    error_model: dict | None = None,
):
    """Write a weights file atomically: architecture, task, state dict, metrics and training settings.

    Parameters
    ----------
    path : path
        Target ``.pt`` file.
    model : torch.nn.Module
    spec : UNetSpec
    metrics : dict, optional
        E.g. ``{"val_dice": 0.97, "epoch": 12}``.
    training : dict, optional
        The training settings (JSON-able values).
    half : bool
        Store the parameters as float16 (half the size; they are cast back to float32 on loading).
    error_model : dict, optional
        The contours' measured error (:func:`store_error_model`).
    """
    import torch

    from probscap._util.atomic import atomic_path

    state = {
        k: (v.detach().cpu().half() if half and v.is_floating_point() else v.detach().cpu())
        for k, v in model.state_dict().items()
    }
    payload = {
        "format": WEIGHTS_FORMAT,
        "version": WEIGHTS_VERSION,
        "spec": spec.to_dict(),
        "state_dict": state,
        "metrics": dict(metrics or {}),
        "training": dict(training or {}),
    }
    if error_model:
        payload["error_model"] = _checked_error_model(error_model, path)
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def _checked_error_model(em: dict, path) -> dict:
    """``em`` as ``{"sd_px": float > 0, "correlation_px": float > 0, "measured_on": str}``, or an InputError."""
    try:
        sd, corr = float(em["sd_px"]), float(em["correlation_px"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: an error model needs numbers sd_px and correlation_px (px), got {em!r}") from exc
    if not (np.isfinite(sd) and sd > 0 and np.isfinite(corr) and corr > 0):
        raise InputError(f"{path}: the error model's sd_px and correlation_px must be finite and > 0 px, got {em!r}")
    return {"sd_px": sd, "correlation_px": corr, "measured_on": str(em.get("measured_on", ""))}


def store_error_model(path, sd_px: float, correlation_px: float, *, measured_on: str = "") -> dict:
    """Record the contours' measured error in a weights file (atomically; the parameters are untouched).

    The ``unet`` detector gives every contour it finds with these weights
    this error model (``Contours.error_sd_px``, ``error_correlation_px``),
    which the verdict's limits and the sampler's silhouette term use.

    Parameters
    ----------
    path : path
        A weights file written by :func:`save_weights`.
    sd_px : float
        RMS signed offset of the detected contour from the true one, px (> 0).
    correlation_px : float
        Correlation length of those offsets along the contour, px (> 0).
    measured_on : str
        Which images it was measured on (a data set, the command).

    Returns
    -------
    dict
        The error model as stored.
    """
    import torch

    from probscap._util.atomic import atomic_path

    load_weights(path)  # a readable weights file, or the InputError that says why not
    payload = torch.load(path, map_location="cpu", weights_only=True)
    payload["error_model"] = _checked_error_model(
        {"sd_px": sd_px, "correlation_px": correlation_px, "measured_on": measured_on}, path
    )
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return payload["error_model"]


def load_weights(path, *, device: str = "cpu"):
    """Read a weights file written by :func:`save_weights` and build its network.

    Returns
    -------
    spec : UNetSpec
    model : torch.nn.Module
        In eval mode on ``device``, float32.
    meta : dict
        ``metrics``, ``training`` and ``error_model`` (empty when none was stored) of the file.

    Raises
    ------
    InputError
        The file is missing, not a probscap U-Net weights file, or its
        parameters do not fit the architecture it declares.
    """
    from pathlib import Path

    import torch

    p = Path(path)
    if not p.is_file():
        raise InputError(
            f"U-Net weights file {p} does not exist; train one with `probscap train --task segment "
            f"--data DIR --out DIR` (it writes DIR/model.pt)"
        )
    try:
        payload = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise InputError(
            f"{p} is not a probscap U-Net weights file (torch could not read it: {type(exc).__name__}: {exc})"
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != WEIGHTS_FORMAT:
        raise InputError(
            f"{p} is not a probscap U-Net weights file (no format tag {WEIGHTS_FORMAT!r}); pass a "
            f"model.pt written by `probscap train`"
        )
    if payload.get("version") != WEIGHTS_VERSION:
        raise InputError(
            f"{p} is a version {payload.get('version')!r} U-Net weights file; this probscap reads "
            f"version {WEIGHTS_VERSION}"
        )
    try:
        spec = UNetSpec.from_dict(payload.get("spec") or {})
    except (InputError, TypeError) as exc:
        raise InputError(f"{p}: invalid architecture in the weights file: {exc}") from exc
    model = build_unet(spec)
    state = {k: (v.float() if v.is_floating_point() else v) for k, v in (payload.get("state_dict") or {}).items()}
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        raise InputError(
            f"{p}: the parameters do not fit the U-Net it declares (depth {spec.depth}, base width {spec.base_width}): "
            f"{first[1].strip() if len(first) > 1 else first[0]}"
        ) from exc
    model.to(device).eval()
    meta = {
        "metrics": dict(payload.get("metrics") or {}),
        "training": dict(payload.get("training") or {}),
        "error_model": dict(payload.get("error_model") or {}),
    }
    return spec, model, meta
