"""``probscap train``: train a U-Net contour model (segment, ap2lat or lat2ap) on a simulated data set."""

from __future__ import annotations

import argparse

HELP = "train a U-Net contour model on a simulated data set (resumable: rerun the same command after a kill)"
DESCRIPTION = (
    "Train a U-Net (dissertation chapter 5) on a data set made by `probscap simulate`. "
    "Tasks: segment (image -> mask of the same view), ap2lat (AP mask -> LAT mask), lat2ap (LAT mask -> AP mask). "
    "Every epoch prints the validation Dice and writes OUT/checkpoint.pt atomically; rerunning the same command "
    "continues from the last checkpoint. The best weights go to OUT/model.pt (use them with method = \"unet\", "
    "weights = \"OUT/model.pt\")."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--task", required=True, choices=["segment", "ap2lat", "lat2ap"], help="what the network learns"
    )
    parser.add_argument(
        "--data",
        required=True,
        nargs="+",
        metavar="DIR",
        help="data set directories from `probscap simulate` (several are joined)",
    )
    parser.add_argument(
        "--out", required=True, metavar="DIR", help="output directory (checkpoint.pt, model.pt, history.json)"
    )
    parser.add_argument(
        "--val-data", nargs="+", metavar="DIR", help="separate validation data sets (default: --val-fraction of --data)"
    )
    parser.add_argument("--epochs", type=int, default=30, help="most epochs (default 30)")
    parser.add_argument(
        "--batch-size", type=int, default=8, help="images per step (default 8; the dissertation used 1)"
    )
    parser.add_argument("--lr", type=float, default=4e-4, help="Adam learning rate (default 4e-4, as the dissertation)")
    parser.add_argument(
        "--init",
        metavar="WEIGHTS",
        help="fine-tune: start from this probscap-unet weights file (a model.pt), or 'shipped' for the packaged "
        "weights of --task; the architecture is the file's (leave the architecture flags out; --input-size may "
        "change, the network being convolutional)",
    )
    parser.add_argument(
        "--data-weights",
        metavar="W1,W2,...",
        help="one weight per --data set, e.g. 1,3,1: each epoch draws its images by set, an image of a set of "
        "weight 3 three times as likely as one of weight 1 (seeded); the validation Dice is weighted the same way",
    )
    parser.add_argument(
        "--depth", type=int, help="encoder/decoder levels (default 4, as the dissertation; or the --init file's)"
    )
    parser.add_argument(
        "--base-width",
        type=int,
        help="channels of the first level (default 16, or the --init file's; the dissertation's U-Net has 64)",
    )
    parser.add_argument(
        "--input-size",
        type=int,
        help="network input side, px, a multiple of 2**depth (default 128, or the --init file's; the dissertation "
        "used 256)",
    )
    parser.add_argument(
        "--local-contrast",
        action="store_true",
        default=None,
        help="segment: the image's local contrast as a second input channel (faint edges stand out)",
    )
    parser.add_argument(
        "--batch-norm",
        action="store_true",
        default=None,
        help="batch normalisation after every 3x3 convolution (not in the dissertation; trains in fewer epochs)",
    )
    parser.add_argument(
        "--patience", type=int, default=6, help="early stopping: epochs without validation Dice gain (default 6)"
    )
    parser.add_argument(
        "--lr-patience",
        type=int,
        default=2,
        help="halve the learning rate after every N epochs without validation Dice gain (default 2; 0 = never)",
    )
    parser.add_argument(
        "--val-fraction",
        type=float,
        default=0.2,
        help="validation share of --data when --val-data is not given (default 0.2)",
    )
    parser.add_argument(
        "--views", default="AP,LAT", help="views used by the segment task, comma separated (default AP,LAT)"
    )
    parser.add_argument("--limit", type=int, help="use only the first N samples of --data")
    parser.add_argument(
        "--loss",
        choices=["bce+dice", "bce"],
        default="bce+dice",
        help="binary cross-entropy plus soft Dice (default), or BCE alone as the dissertation",
    )
    parser.add_argument("--no-augment", action="store_true", help="train without random augmentation")
    parser.add_argument(
        "--no-randomize",
        action="store_true",
        help="segment: train without domain randomisation "
        "(bone density, scatter, blur, noise, slice blur, collimator, field-of-view cuts, occluders, "
        "window/level/gamma)",
    )
    parser.add_argument(
        "--randomize-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="change one "
        "domain-randomisation range, e.g. density=0.3,1.2 or p_occluders=0.5 (repeatable; docs/contours.md)",
    )
    parser.add_argument("--half", action="store_true", help="store model.pt with float16 parameters (half the size)")
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of initialisation, split, shuffling and augmentation (default 0)"
    )
    parser.add_argument(
        "--device",
        choices=["auto", "cpu", "cuda"],
        default="auto",
        help="where to train (default auto: cuda when available)",
    )
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--restart", action="store_true", help="ignore an existing checkpoint in --out and start over")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from dataclasses import fields
    from pathlib import Path

    from probscap._util.out import check_out_dir, removed_on_failure

    check_out_dir(args.out)
    from probscap.plugins.contours.unet.train import TrainSettings, train

    given = {f.name: getattr(args, f.name) for f in fields(TrainSettings) if hasattr(args, f.name)}
    given["data"] = tuple(str(Path(d).resolve()) for d in args.data)
    given["val_data"] = tuple(str(Path(d).resolve()) for d in args.val_data) if args.val_data else None
    given["views"] = tuple(v.strip() for v in args.views.split(",") if v.strip())
    given["augment"] = not args.no_augment
    given["randomize"] = not args.no_randomize
    given["randomize_params"] = _randomize_overrides(args.randomize_set) or None
    given["init"] = args.init if args.init in (None, "shipped") else str(Path(args.init).resolve())
    given["data_weights"] = _data_weights(args.data_weights)
    settings = TrainSettings(**given)
    with removed_on_failure(args.out):  # a run that fails before it writes anything leaves no empty folder
        train(
            settings, args.out, device=args.device, threads=args.threads, progress=not args.quiet, restart=args.restart
        )
    return 0


def _data_weights(text: str | None) -> tuple | None:
    from probscap.errors import InputError

    if text is None:
        return None
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError as exc:
        raise InputError(f"--data-weights takes comma-separated numbers, one per --data set, got {text!r}") from exc


def _randomize_overrides(items) -> dict:
    from probscap.errors import InputError

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise InputError(f"--randomize-set takes KEY=VALUE, got {item!r}")
        try:
            nums = [float(v) for v in value.split(",")]
        except ValueError as exc:
            raise InputError(f"--randomize-set {key}: {value!r} is not a number or a comma-separated pair") from exc
        out[key.strip()] = nums[0] if len(nums) == 1 else tuple(nums)
    return out
