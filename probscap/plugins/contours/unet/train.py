"""Training a U-Net: resumable, seeded, with validation Dice every epoch and early stopping.

What lands in the output directory ``OUT``:

- ``checkpoint.pt`` after every epoch (atomic): the network, the Adam
  state, the epoch, the numpy and torch random states, the settings and
  the history. A run that is killed (even with ``kill -9``) and started
  again with the same settings continues after the last finished epoch and
  ends with the same weights as an uninterrupted run (on the same machine
  and thread count).
- ``model.pt`` (atomic), the weights of the epoch with the best validation
  Dice, in the format :func:`~probscap.plugins.contours.unet.model.load_weights`
  reads (with the SHA-256 of the ``init`` file a fine-tuning run started from).
- ``history.json`` (atomic): per epoch the training loss, validation Dice
  (also per data set), the training images drawn from each data set,
  seconds and peak memory.

The loss is the dissertation's binary cross-entropy (on logits, which is
the same thing computed stably), plus a soft Dice term unless
``loss = "bce"``; the optimiser is Adam (learning rate 4e-4 by default, as
the dissertation).
"""

from __future__ import annotations

import json
import resource
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from probscap.errors import InputError

__all__ = ["TrainSettings", "train", "dice_scores", "epoch_order", "initial_model", "RESUMABLE_CHANGES"]

#: Settings that may differ when a run is resumed (everything else must match the checkpoint).
RESUMABLE_CHANGES = frozenset({"epochs", "patience"})

#: The architecture settings and their values when neither the caller nor an ``init`` weights file gives them.
ARCHITECTURE_DEFAULTS = {"depth": 4, "base_width": 16, "input_size": 128, "batch_norm": False, "local_contrast": False}

CHECKPOINT_FORMAT = "probscap-unet-checkpoint"


@dataclass(frozen=True)
class TrainSettings:
    """Everything that determines a training run (stored in its checkpoint).

    Parameters
    ----------
    task : {"segment", "ap2lat", "lat2ap"}
    data : tuple of str
        Data set directories (``probscap simulate`` layout), joined.
    val_data : tuple of str, optional
        Separate validation data sets; by default ``val_fraction`` of ``data``.
    epochs : int
        Most epochs to run.
    batch_size : int
    lr : float
        Adam learning rate.
    depth, base_width, input_size : int, optional
        The architecture (:class:`~probscap.plugins.contours.unet.model.UNetSpec`);
        None: the ``init`` file's, or 4, 16 and 128 (:data:`ARCHITECTURE_DEFAULTS`).
    batch_norm : bool, optional
        Batch normalisation after every 3x3 convolution (not in the dissertation; trains faster).
        None: the ``init`` file's, or False.
    local_contrast : bool, optional
        ``segment``: the image's local contrast as a second input channel
        (:class:`~probscap.plugins.contours.unet.model.UNetSpec`). None: the
        ``init`` file's, or False.
    init : str, optional
        Fine-tuning: a probscap U-Net weights file (``model.pt`` of a run,
        :func:`~probscap.plugins.contours.unet.model.save_weights`), or
        ``"shipped"`` for the packaged weights of ``task``, whose parameters
        the network starts from (a fresh Adam state). The architecture is the
        file's; an architecture setting that contradicts it is an error, and
        so is another task.
    data_weights : tuple of float, optional
        One weight > 0 per data set of ``data``: every epoch draws as many
        images as the training split holds, an image of set k ``w_k`` times
        as likely as one of weight 1 (set k's expected share ``w_k n_k /
        sum_j w_j n_j`` with ``n_k`` its training images; :func:`epoch_order`,
        seeded). None: every training image once per epoch, in a random
        order. With weights (and no ``val_data``) the validation Dice that
        picks the best epoch is the mean over the validation images weighted
        the same way.
    patience : int
        Stop after this many epochs without a validation Dice gain of ``min_delta``.
    lr_patience : int
        Halve the learning rate after every ``lr_patience`` epochs without a
        gain (0: never).
    min_delta : float
    val_fraction : float
    seed : int
    augment : bool
        Random augmentation of every training batch (see
        :func:`~probscap.plugins.contours.unet.data.augment_batch`).
    randomize : bool
        ``segment``: domain randomisation of every training batch before it
        (:func:`~probscap.plugins.contours.unet.data.randomize_batch`: bone
        density, scatter, blur, noise, slice blur, collimator, field-of-view
        cuts, occluders, window, level and gamma); the validation images are
        randomised once, with a fixed seed.
    randomize_params : dict, optional
        Ranges that differ from :class:`~probscap.plugins.contours.unet.data.RandomizeParams`.
    loss : {"bce+dice", "bce"}
    views : tuple of str
        Views used by the ``segment`` task.
    limit : int, optional
        Use only the first ``limit`` samples of ``data``.
    half : bool
        Store ``model.pt`` with float16 parameters.
    """

    task: str
    data: tuple
    val_data: tuple | None = None
    epochs: int = 30
    batch_size: int = 8
    lr: float = 4e-4
    depth: int | None = None
    base_width: int | None = None
    input_size: int | None = None
    batch_norm: bool | None = None
    local_contrast: bool | None = None
    patience: int = 6
    lr_patience: int = 2
    min_delta: float = 1e-4
    val_fraction: float = 0.2
    seed: int = 0
    augment: bool = True
    randomize: bool = True
    randomize_params: dict | None = None
    loss: str = "bce+dice"
    views: tuple = ("AP", "LAT")
    limit: int | None = None
    half: bool = False
    init: str | None = None
    data_weights: tuple | None = None

    def __post_init__(self):
        from probscap.plugins.contours.unet.model import TASKS

        if self.task not in TASKS:
            raise InputError(f"--task must be one of {', '.join(TASKS)}, got {self.task!r}")
        if not isinstance(self.lr_patience, int) or self.lr_patience < 0:
            raise InputError(f"--lr-patience must be an integer >= 0, got {self.lr_patience!r}")
        for name in ("epochs", "batch_size", "patience"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise InputError(f"--{name.replace('_', '-')} must be a positive integer, got {v!r}")
        if not (self.lr > 0 and np.isfinite(self.lr)):
            raise InputError(f"--lr must be > 0, got {self.lr!r}")
        if not 0 < self.val_fraction < 1:
            raise InputError(f"--val-fraction must lie in (0, 1), got {self.val_fraction!r}")
        if self.loss not in ("bce+dice", "bce"):
            raise InputError(f"--loss must be 'bce+dice' or 'bce', got {self.loss!r}")
        if self.limit is not None and self.limit < 2:
            raise InputError(f"--limit must be at least 2 (one sample to train on, one to validate), got {self.limit}")
        object.__setattr__(self, "views", tuple(self.views))
        for name in ("data", "val_data"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, (str(v),) if isinstance(v, (str, Path)) else tuple(str(x) for x in v))
        if not self.data:
            raise InputError("--data needs at least one data set directory")
        if self.data_weights is not None:
            object.__setattr__(self, "data_weights", _checked_weights(self.data_weights, len(self.data)))
        if self.init is not None:
            object.__setattr__(self, "init", str(self.init))
        for name, value in _resolved_architecture(self).items():
            object.__setattr__(self, name, value)
        if self.randomize_params is not None:
            from probscap.plugins.contours.unet.data import RandomizeParams

            object.__setattr__(self, "randomize_params", RandomizeParams.from_dict(self.randomize_params).to_dict())
        self.spec()  # validates the architecture

    def spec(self):
        from probscap.plugins.contours.unet.model import UNetSpec

        return UNetSpec(
            depth=self.depth,
            base_width=self.base_width,
            input_size=self.input_size,
            task=self.task,
            batch_norm=self.batch_norm,
            local_contrast=self.local_contrast,
        )

    def to_dict(self) -> dict:
        d = asdict(self)
        for name in ("views", "data", "val_data", "data_weights"):
            if d[name] is not None:
                d[name] = list(d[name])
        return d

    def init_path(self) -> Path | None:
        """The weights file ``init`` names (the shipped file of ``task`` for ``"shipped"``), or None."""
        if self.init is None:
            return None
        if self.init == "shipped":
            from probscap.plugins.contours.unet.plugin import shipped_weights

            return shipped_weights(self.task)
        return Path(self.init)


def _checked_weights(weights, n_sets: int) -> tuple:
    try:
        w = tuple(float(x) for x in weights)
    except (TypeError, ValueError) as exc:
        raise InputError(f"--data-weights takes numbers, one per --data set, got {weights!r}") from exc
    if len(w) != n_sets:
        raise InputError(
            f"--data-weights gives {len(w)} weight(s) for {n_sets} --data set(s); give one per set, in their order"
        )
    if not all(np.isfinite(x) and x > 0 for x in w):
        raise InputError(f"--data-weights must all be > 0 (leave a set out of --data to drop it), got {list(w)}")
    return w


def _resolved_architecture(settings: TrainSettings) -> dict:
    """The architecture settings with None filled from the ``init`` file or :data:`ARCHITECTURE_DEFAULTS`.

    Raises InputError where a given setting (or the task) contradicts the ``init`` file.
    """
    given = {k: getattr(settings, k) for k in ARCHITECTURE_DEFAULTS}
    path = settings.init_path()
    if path is None:
        return {k: (ARCHITECTURE_DEFAULTS[k] if v is None else v) for k, v in given.items()}
    from probscap.plugins.contours.unet.model import load_weights

    spec = load_weights(path)[0]
    if spec.task != settings.task:
        raise InputError(
            f"--init {path} holds {spec.task} weights, not {settings.task}; pass --task {spec.task} or other weights"
        )
    stored = spec.to_dict()
    # the input size is no part of the parameters (the network is convolutional): a fine-tune may change it
    clash = [k for k, v in given.items() if v is not None and v != stored[k] and k != "input_size"]
    if clash:
        flags = ", ".join(f"--{k.replace('_', '-')} {given[k]!r} (the file: {stored[k]!r})" for k in clash)
        raise InputError(
            f"--init {path} fixes the architecture; {flags} contradict it: leave those flags out to take the file's"
        )
    return {k: (given[k] if k == "input_size" and given[k] is not None else stored[k]) for k in given}


def dice_scores(prob: np.ndarray, target: np.ndarray, *, threshold: float = 0.5) -> np.ndarray:
    """Dice 2TP / (2TP + FP + FN) per image of a batch (1 where both masks are empty).

    Parameters
    ----------
    prob, target : ndarray of shape (B, S, S), float in [0, 1]

    Returns
    -------
    ndarray of shape (B,), float64
    """
    p = prob >= threshold
    t = target >= threshold
    inter = np.count_nonzero(p & t, axis=(1, 2)).astype(np.float64)
    total = (np.count_nonzero(p, axis=(1, 2)) + np.count_nonzero(t, axis=(1, 2))).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where(total > 0, 2 * inter / total, 1.0)
    return d


def _peak_memory_mb(device: str) -> float:
    if device == "cuda":
        import torch

        return torch.cuda.max_memory_allocated() / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _check_resumable(stored: dict, settings: TrainSettings, ckpt: Path) -> None:
    new = settings.to_dict()
    diffs = [k for k in new if k not in RESUMABLE_CHANGES and stored.get(k) != new[k]]
    if diffs:
        text = ", ".join(f"{k} = {stored.get(k)!r} there, {new[k]!r} now" for k in diffs)
        raise InputError(
            f"{ckpt} belongs to a run with other settings ({text}); rerun with the same settings to resume, "
            "or pass --restart to start over, or use another --out"
        )


def _validate(model, x: np.ndarray, y: np.ndarray, batch_size: int, device: str, spec=None) -> np.ndarray:
    from probscap.plugins.contours.unet.data import with_channels
    from probscap.plugins.contours.unet.model import predict_probability

    model.eval()
    scores = []
    for lo in range(0, len(x), batch_size):
        prob = predict_probability(
            model, with_channels(x[lo : lo + batch_size].astype(np.float32), spec), device=device
        )
        scores.append(dice_scores(prob, y[lo : lo + batch_size].astype(np.float32)))
    return np.concatenate(scores)


def _randomizing(settings: TrainSettings) -> bool:
    return settings.task == "segment" and settings.randomize


def _load_data(settings: TrainSettings, progress: bool):
    """Training inputs (normalised, or raw for domain randomisation), targets, the validation inputs and targets.

    The last item is ``{"train": sets, "val": sets}``: the data set index of every training and validation image
    (of ``data``, or of ``val_data`` for the validation images when it is given).
    """
    from probscap.plugins.contours.unet.data import (
        RandomizeParams,
        load_arrays,
        load_raw_arrays,
        randomize_batch,
        split_indices,
    )

    samples, set_of = _joined_samples(settings.data, settings.limit)
    if settings.val_data:
        train_s, train_set = samples, set_of
        val_s, val_set = _joined_samples(settings.val_data, None)
    else:
        tr, va = split_indices(len(samples), settings.val_fraction, settings.seed)
        train_s, val_s = [samples[i] for i in tr], [samples[i] for i in va]
        train_set, val_set = set_of[tr], set_of[va]
    sets = {
        "train": _image_sets(train_s, train_set, settings),
        "val": _image_sets(val_s, val_set, settings),
    }
    if not _randomizing(settings):
        xt, yt = load_arrays(train_s, settings.task, settings.input_size, views=settings.views, progress=progress)
        xv, yv = load_arrays(val_s, settings.task, settings.input_size, views=settings.views, progress=progress)
        return xt, yt, xv, yv, sets
    raw = load_raw_arrays(train_s, settings.input_size, views=settings.views, progress=progress)
    p, bone, has, clean, yv = load_raw_arrays(val_s, settings.input_size, views=settings.views, progress=progress)
    params = RandomizeParams.from_dict(settings.randomize_params)
    xv = randomize_batch(p, bone, has, clean, yv, np.random.default_rng(settings.seed + 2), params).astype(np.float16)
    return raw, raw[4], xv, yv, sets


def _joined_samples(dirs, limit):
    """The samples of the data sets ``dirs`` joined in order (first ``limit``), and each one's set index, (N,) int."""
    from probscap.plugins.contours.unet.data import open_samples

    samples, set_of = [], []
    for k, d in enumerate(dirs):
        found = open_samples(d)
        samples += found
        set_of += [k] * len(found)
    end = limit if limit is not None else len(samples)
    return samples[:end], np.asarray(set_of[:end], dtype=np.int64)


def _image_sets(samples, set_of: np.ndarray, settings: TrainSettings) -> np.ndarray:
    """The data set index of every network image of ``samples``, in the order the loaders stack them, (N,) int."""
    from probscap.plugins.contours.unet.data import task_views

    if _randomizing(settings):
        counts = [sum(v in s.view_names for v in settings.views) for s in samples]
    else:
        counts = [len(task_views(settings.task, settings.views))] * len(samples)
    return np.repeat(set_of, counts)


def epoch_order(image_sets: np.ndarray, weights, rng: np.random.Generator) -> np.ndarray:
    """The training images of one epoch drawn by data set weight (``TrainSettings.data_weights``).

    As many images as ``image_sets`` holds are drawn; how many come from set
    k is multinomial with probabilities ``w_k n_k / sum_j w_j n_j`` (``n_k``
    its images), and within a set the images are taken from random
    permutations of it, one after the other, so that none repeats before all
    of its set were drawn.

    Parameters
    ----------
    image_sets : ndarray of shape (N,), int
        The data set index of every training image.
    weights : sequence of float
        One weight > 0 per data set (index).
    rng : numpy.random.Generator

    Returns
    -------
    ndarray of shape (N,), int
        Indices into the training images, shuffled.
    """
    image_sets = np.asarray(image_sets)
    w = np.asarray(weights, dtype=np.float64)
    members = [np.flatnonzero(image_sets == k) for k in range(len(w))]
    mass = w * np.array([len(m) for m in members], dtype=np.float64)
    counts = rng.multinomial(len(image_sets), mass / mass.sum())
    picked = []
    for m, c in zip(members, counts):
        if c:
            rounds = -(-int(c) // len(m))
            picked.append(np.concatenate([rng.permutation(m) for _ in range(rounds)])[:c])
    return rng.permutation(np.concatenate(picked))


def _image_weights(image_sets: np.ndarray, weights) -> np.ndarray:
    """Per-image weights of the validation mean: the image's set weight (ones without weights), (N,) float64."""
    if weights is None:
        return np.ones(len(image_sets))
    return np.asarray(weights, dtype=np.float64)[image_sets]


def _summarised(scores: np.ndarray, image_sets: np.ndarray, weights: np.ndarray, n_sets: int):
    """The (weighted) mean validation Dice and the mean of each set (None for a set without images)."""
    by_set = [float(scores[image_sets == k].mean()) if np.any(image_sets == k) else None for k in range(n_sets)]
    return float(np.average(scores, weights=weights)), by_set


def _by_set_text(by_set) -> str:
    if len(by_set) < 2:
        return ""
    return "; by set " + ", ".join("-" if d is None else f"{d:.4f}" for d in by_set)


def initial_model(settings: TrainSettings, device: str = "cpu"):
    """The network a fresh run starts from: seeded initialisation, then the ``init`` file's parameters if one is named.

    Returns
    -------
    model : torch.nn.Module
        On ``device``, float32.
    init_sha256 : str or None
        The SHA-256 of the ``init`` file (recorded in the run's weights and history).
    """
    import hashlib

    import torch

    from probscap.plugins.contours.unet.model import build_unet, load_weights

    torch.manual_seed(settings.seed)
    model = build_unet(settings.spec())
    path = settings.init_path()
    digest = None
    if path is not None:
        _, loaded, _ = load_weights(path)
        model.load_state_dict(loaded.state_dict(), strict=True)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return model.to(device), digest


def train(
    settings: TrainSettings,
    out,
    *,
    device: str = "auto",
    threads: int | None = None,
    progress: bool = True,
    restart: bool = False,
    log=None,
) -> dict:
    """Train (or resume training) a U-Net; see the module docstring for what is written.

    Parameters
    ----------
    settings : TrainSettings
    out : path
        Output directory; holds the checkpoint a rerun resumes from.
    device : {"auto", "cpu", "cuda"}
    threads : int, optional
        torch CPU threads.
    progress : bool
        Show tqdm progress bars (on stderr).
    restart : bool
        Ignore an existing checkpoint and start over.
    log : callable, optional
        Receives one line per epoch (default: print to stdout).

    Returns
    -------
    dict
        ``best_dice``, ``best_epoch``, ``epochs_run``, ``stopped`` (why it
        ended), ``train_seconds`` (all sessions), ``model`` (path),
        ``resumed_from`` (epoch or None).
    """
    import torch
    import torch.nn.functional as F
    from tqdm import tqdm

    from probscap._util.atomic import atomic_path, write_json
    from probscap.plugins.contours.unet.data import augment_batch, with_channels
    from probscap.plugins.contours.unet.model import build_unet, count_parameters, save_weights
    from probscap.plugins.contours.unet.plugin import resolve_device

    say = log or (lambda line: print(line, flush=True))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path, model_path, history_path = out / "checkpoint.pt", out / "model.pt", out / "history.json"
    device = resolve_device(device)
    if threads:
        torch.set_num_threads(int(threads))

    ckpt = None
    if ckpt_path.exists() and not restart:
        try:
            ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise InputError(
                f"{ckpt_path} cannot be read ({type(exc).__name__}: {exc}); pass --restart to start over"
            ) from exc
        if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
            raise InputError(
                f"{ckpt_path} is not a probscap training checkpoint; pass --restart to overwrite it or "
                f"use another --out"
            )
        _check_resumable(ckpt["settings"], settings, ckpt_path)
        done = int(ckpt["epoch"])
        if done >= settings.epochs or int(ckpt["bad_epochs"]) >= settings.patience:
            say(
                f"training in {out} already finished after epoch {done} ({ckpt.get('reason', 'done')}); best val Dice "
                f"{ckpt['best_dice']:.4f} at epoch {ckpt['best_epoch']}"
            )
            return _summary(ckpt, model_path, resumed_from=done)

    spec = settings.spec()
    model, init_sha256 = initial_model(settings, device) if ckpt is None else (build_unet(spec).to(device), None)
    opt = torch.optim.Adam(model.parameters(), lr=settings.lr)
    rng = np.random.default_rng(settings.seed + 1)
    history: list[dict] = []
    best_dice, best_epoch, bad_epochs, start = -1.0, 0, 0, 1
    resumed_from = None
    if ckpt is not None:
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        rng.bit_generator.state = json.loads(ckpt["numpy_rng"])
        torch.set_rng_state(ckpt["torch_rng"])
        if device == "cuda" and ckpt.get("cuda_rng"):
            torch.cuda.set_rng_state_all(ckpt["cuda_rng"])
        history = list(ckpt["history"])
        init_sha256 = ckpt.get("init_sha256")
        best_dice, best_epoch, bad_epochs = float(ckpt["best_dice"]), int(ckpt["best_epoch"]), int(ckpt["bad_epochs"])
        start = resumed_from = int(ckpt["epoch"])
        start += 1
        say(
            f"resuming {out} from the checkpoint of epoch {resumed_from} (best val Dice {best_dice:.4f} at epoch "
            f"{best_epoch})"
        )

    xt, yt, xv, yv, sets = _load_data(settings, progress)
    val_weights = _image_weights(sets["val"], None if settings.val_data else settings.data_weights)
    n_sets = len(settings.val_data or settings.data)
    randomizing = _randomizing(settings)
    if randomizing:
        from probscap.plugins.contours.unet.data import RandomizeParams, randomize_batch

        raw, xt = xt, xt[0]
        params = RandomizeParams.from_dict(settings.randomize_params)
    say(
        f"task {settings.task}: {len(xt)} training and {len(xv)} validation images at {spec.input_size} px"
        f"{' (domain randomised)' if randomizing else ''}; "
        f"U-Net depth {spec.depth}, base width {spec.base_width}{', batch norm' if spec.batch_norm else ''}, "
        f"{count_parameters(model):,} parameters; device {device}"
        f"{f'; from {settings.init_path()}' if settings.init else ''}"
        f"{f'; data weights {list(settings.data_weights)}' if settings.data_weights else ''}"
    )
    if ckpt is None and settings.init:  # the start is the first candidate: fine-tuning must beat it on validation
        start_val = _summarised(
            _validate(model, xv, yv, max(settings.batch_size, 8), device, spec), sets["val"], val_weights, n_sets
        )
        best_dice = start_val[0]
        save_weights(
            model_path,
            model,
            spec,
            metrics={"val_dice": best_dice, "val_dice_by_set": start_val[1], "epoch": 0, "train_seconds": 0.0},
            training={**settings.to_dict(), "init_sha256": init_sha256},
            half=settings.half,
        )
        say(f"epoch 0 (the --init weights): val Dice {best_dice:.4f}{_by_set_text(start_val[1])}")
    elif ckpt is not None:
        start_val = ckpt.get("init_val")
    else:
        start_val = None
    n_batches = int(np.ceil(len(xt) / settings.batch_size))
    stopped = "epochs"
    for epoch in range(start, settings.epochs + 1):
        t0 = time.perf_counter()
        model.train()
        if settings.data_weights is None:
            order = rng.permutation(len(xt))
        else:
            order = epoch_order(sets["train"], settings.data_weights, rng)
        total, seen = 0.0, 0
        bar = tqdm(
            total=n_batches,
            desc=f"epoch {epoch}/{settings.epochs}",
            disable=not progress,
            leave=False,
            file=sys.stderr,
            dynamic_ncols=True,
        )
        for b in range(n_batches):
            idx = order[b * settings.batch_size : (b + 1) * settings.batch_size]
            yb = yt[idx].astype(np.float32)
            if randomizing:
                xb = randomize_batch(raw[0][idx], raw[1][idx], raw[2][idx], raw[3][idx], yb, rng, params)
            else:
                xb = xt[idx].astype(np.float32)
            if settings.augment:
                xb, yb = augment_batch(xb, yb, rng, task=settings.task)
            xb = with_channels(xb, spec)
            x = torch.from_numpy(np.ascontiguousarray(xb[:, None] if xb.ndim == 3 else xb)).to(device)
            y = torch.from_numpy(yb[:, None]).to(device)
            logits = model(x)
            loss = F.binary_cross_entropy_with_logits(logits, y)
            if settings.loss == "bce+dice":
                p = torch.sigmoid(logits)
                inter = (p * y).sum(dim=(1, 2, 3))
                soft = 1.0 - (2.0 * inter + 1.0) / (p.sum(dim=(1, 2, 3)) + y.sum(dim=(1, 2, 3)) + 1.0)
                loss = loss + soft.mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            seen += len(idx)
            bar.update(1)
            bar.set_postfix(loss=f"{total / seen:.4f}")
        bar.close()
        scores = _validate(model, xv, yv, max(settings.batch_size, 8), device, spec)
        val_dice, by_set = _summarised(scores, sets["val"], val_weights, n_sets)
        seconds = time.perf_counter() - t0
        improved = val_dice > best_dice + settings.min_delta
        if improved:
            best_dice, best_epoch, bad_epochs = val_dice, epoch, 0
        else:
            bad_epochs += 1
        history.append(
            {
                "epoch": epoch,
                "train_loss": total / max(seen, 1),
                "val_dice": val_dice,
                "val_dice_sd": float(scores.std()),
                "val_dice_by_set": by_set,
                "train_images_by_set": np.bincount(sets["train"][order], minlength=len(settings.data)).tolist(),
                "val_images_by_set": np.bincount(sets["val"], minlength=n_sets).tolist(),
                "seconds": seconds,
                "lr": float(opt.param_groups[0]["lr"]),
                "peak_memory_mb": _peak_memory_mb(device),
            }
        )
        train_seconds = float(sum(h["seconds"] for h in history))
        if improved:
            save_weights(
                model_path,
                model,
                spec,
                metrics={
                    "val_dice": val_dice,
                    "val_dice_sd": float(scores.std()),
                    "val_dice_by_set": by_set,
                    "epoch": epoch,
                    "train_seconds": train_seconds,
                },
                training={**settings.to_dict(), "init_sha256": init_sha256},
                half=settings.half,
            )
        finished = bad_epochs >= settings.patience or epoch >= settings.epochs
        say(
            f"epoch {epoch}/{settings.epochs}: loss {history[-1]['train_loss']:.4f}, val Dice {val_dice:.4f} "
            f"(best {best_dice:.4f} at epoch {best_epoch}), {seconds:.1f} s"
            f"{_by_set_text(by_set)}"
        )
        if not finished and settings.lr_patience and bad_epochs and bad_epochs % settings.lr_patience == 0:
            for group in opt.param_groups:
                group["lr"] *= 0.5
            say(f"no val Dice gain for {bad_epochs} epochs: learning rate halved to {opt.param_groups[0]['lr']:.3g}")
        if bad_epochs >= settings.patience:
            stopped = f"early stop: no val Dice gain for {bad_epochs} epochs"
        state = {
            "format": CHECKPOINT_FORMAT,
            "settings": settings.to_dict(),
            "spec": spec.to_dict(),
            "epoch": epoch,
            "model": model.state_dict(),
            "optimizer": opt.state_dict(),
            "numpy_rng": json.dumps(rng.bit_generator.state),
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state_all() if device == "cuda" else [],
            "history": history,
            "init_sha256": init_sha256,
            "init_val": start_val,
            "best_dice": best_dice,
            "best_epoch": best_epoch,
            "bad_epochs": bad_epochs,
            "finished": finished,
            "reason": stopped,
        }
        with atomic_path(ckpt_path) as tmp:
            torch.save(state, tmp)
        write_json(
            history_path,
            {
                "settings": settings.to_dict(),
                "spec": spec.to_dict(),
                "init_sha256": init_sha256,
                "init_val_dice": None if start_val is None else start_val[0],
                "init_val_dice_by_set": None if start_val is None else start_val[1],
                "history": history,
            },
        )
        if bad_epochs >= settings.patience:
            say(stopped)
            break
    summary = {
        "best_dice": best_dice,
        "best_epoch": best_epoch,
        "epochs_run": len(history),
        "stopped": stopped,
        "train_seconds": float(sum(h["seconds"] for h in history)),
        "model": str(model_path),
        "resumed_from": resumed_from,
    }
    say(
        f"best val Dice {best_dice:.4f} at epoch {best_epoch}; {summary['train_seconds']:.0f} s of training; weights: "
        f"{model_path}"
    )
    return summary


def _summary(ckpt: dict, model_path: Path, *, resumed_from) -> dict:
    history = ckpt["history"]
    return {
        "best_dice": float(ckpt["best_dice"]),
        "best_epoch": int(ckpt["best_epoch"]),
        "epochs_run": len(history),
        "stopped": ckpt.get("reason", "epochs"),
        "train_seconds": float(sum(h["seconds"] for h in history)),
        "model": str(model_path),
        "resumed_from": resumed_from,
    }
