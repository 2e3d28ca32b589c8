"""How far, and how coherently, a contour detector errs: the numbers ``[inference] silhouette_*`` should hold.

For each held-out sample and view of a ``probscap simulate`` data set, the
exact silhouette (the scapula mask's outer contour) is sampled along its arc
and each point's signed distance to the detected contour is taken (positive
where the detected region covers the exact boundary, i.e. where the detector
dilates). Reported per image and summarised: the RMS signed offset (px), the
candidate for ``silhouette_sd_px``, and the integrated correlation length of
the offsets along the contour (px: spacing x (1 + 2 x the sum of the
autocorrelation up to its first zero)), the candidate for
``silhouette_correlation_px``.

It also scores the *true* mesh the way the reconstruction's verdict scores
its result (:func:`probscap.core.pipeline.silhouette_residuals`: the mean
and 95th percentile of the distances between the projected silhouette and
the detected contour, both ways), in px and in units of the detector's
``error_sd_px``: what a perfect fit would show with this detector's
errors, the scale of ``[reconstruct] max_silhouette_sd`` and
``max_silhouette_p95_sd``.

    python benchmarks/contour_error.py --data data-sets/segment-test --model unet --n 25
    python benchmarks/contour_error.py --data data-sets/binary-test --model canny --n 25
    python benchmarks/contour_error.py --data data-sets/phantom-check --model unet --n 40 --weights W --threads 1

The error model a detector carries is the last line's pooled RMS (the
root of the mean squared offset over every image and view) and median
correlation length. ``--store`` (unet only) writes them into the
``--weights`` file, whose contours then carry them
(:func:`probscap.plugins.contours.unet.model.store_error_model`): measure
on held-out images like those the weights will see, never on their
training images.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def offsets(detected, exact_mask) -> tuple[np.ndarray, float]:
    """Signed offsets (M,) px of the exact outer contour's points from the detected contour, and their spacing (px)."""
    from probscap.core.contours import Contours

    pts = Contours.from_mask(exact_mask).outer
    d = detected.distance_to(pts)
    u = np.clip(np.rint(pts[:, 0]).astype(int), 0, exact_mask.shape[1] - 1)
    v = np.clip(np.rint(pts[:, 1]).astype(int), 0, exact_mask.shape[0] - 1)
    sign = np.where(detected.mask[v, u], 1.0, -1.0)
    spacing = float(np.median(np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)))
    return sign * d, spacing


def pooled_rms(rows: list[dict]) -> float:
    """The RMS offset (px) over every image of ``rows``: the root of the mean of their squared per-image RMS."""
    return float(np.sqrt(np.mean([r["rms_px"] ** 2 for r in rows])))


def correlation_length(r: np.ndarray, spacing: float, max_lag: int = 200) -> float:
    """Integrated correlation length (px) of a closed sequence of offsets."""
    r0 = r - r.mean()
    var = float(np.mean(r0**2))
    if var == 0.0:
        return float("nan")
    ac = np.array([np.mean(r0 * np.roll(r0, lag)) for lag in range(1, min(max_lag, len(r0) // 2))]) / var
    stop = int(np.argmax(ac <= 0)) if np.any(ac <= 0) else len(ac)
    return spacing * (1.0 + 2.0 * float(ac[:stop].sum()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="held-out data set (probscap simulate layout)")
    ap.add_argument("--model", default="unet", help="contour plugin name (default unet: the shipped weights)")
    ap.add_argument("--views", default="AP,LAT")
    ap.add_argument("--n", type=int, default=25, help="samples (default 25)")
    ap.add_argument("--json", help="also write the per-image numbers here")
    ap.add_argument("--weights", help="the unet's weights file (default: the shipped ones)")
    ap.add_argument("--threads", type=int, help="the unet's torch threads")
    ap.add_argument(
        "--store", action="store_true", help="write the pooled RMS and median correlation into the --weights file"
    )
    args = ap.parse_args(argv)
    if args.store and (args.model != "unet" or not args.weights):
        ap.error("--store writes into a unet weights file: pass --model unet and --weights FILE")

    from probscap.core.dataset import open_dataset
    from probscap.core.pipeline import silhouette_residuals
    from probscap.plugins import registry

    params = {k: v for k, v in (("weights", args.weights), ("threads", args.threads)) if v is not None}
    det = registry.select("contours", args.model, params or None)
    rows = []
    for k, s in enumerate(open_dataset(args.data)):
        if k >= args.n:
            break
        for v in args.views.split(","):
            c = det.detect(s.image(v), s.views()[v])
            if c.is_empty:
                rows.append({"sample": k, "view": v, "empty": True})
                continue
            r, spacing = offsets(c, s.mask(v))
            at_truth = silhouette_residuals(s.mesh(), {v: s.views()[v]}, {v: c})[v]
            rows.append(
                {
                    "sample": k,
                    "view": v,
                    "rms_px": float(np.sqrt(np.mean(r**2))),
                    "mean_px": float(r.mean()),
                    "correlation_px": correlation_length(r, spacing),
                    "truth_mean_px": at_truth["mean"] / at_truth["mm_per_px"],
                    "truth_p95_px": at_truth["p95"] / at_truth["mm_per_px"],
                    "error_sd_px": c.error_sd_px,
                }
            )
    ok = [r for r in rows if not r.get("empty")]
    for v in args.views.split(","):
        sel = [r for r in ok if r["view"] == v]
        if sel:
            print(
                f"{args.model} {v}: n {len(sel)}, RMS offset median {np.median([r['rms_px'] for r in sel]):.2f} px "
                f"(pooled {pooled_rms(sel):.2f}), "
                f"mean offset {np.mean([r['mean_px'] for r in sel]):+.2f} px, correlation length median "
                f"{np.nanmedian([r['correlation_px'] for r in sel]):.1f} px"
            )
    _at_truth(ok, args.views.split(","), args.model)
    if not ok:
        print(f"{args.model}: no contour in any of the {len(rows)} images; nothing to measure", file=sys.stderr)
        return 1
    pooled = pooled_rms(ok)
    corr = float(np.nanmedian([r["correlation_px"] for r in ok]))
    print(
        f"{args.model} all: RMS offset median {np.median([r['rms_px'] for r in ok]):.2f} px, pooled {pooled:.2f} px; "
        f"correlation length median {corr:.1f} px; {len(rows) - len(ok)} images without a contour"
    )
    if args.json:
        from probscap._util.atomic import atomic_path

        with atomic_path(args.json) as tmp, open(tmp, "w") as f:
            json.dump(rows, f, indent=1)
    if args.store:
        from probscap.plugins.contours.unet.model import store_error_model

        em = store_error_model(
            args.weights, pooled, corr, measured_on=f"benchmarks/contour_error.py --data {args.data} --n {args.n}"
        )
        print(f"stored in {args.weights}: error_sd_px {em['sd_px']:.3f}, correlation {em['correlation_px']:.1f} px")
    return 0


def _at_truth(rows: list[dict], views: list[str], model: str) -> None:
    """Print the verdict's statistics at the true mesh: px, and in the detector's error SDs (median, 90th, 95th pct)."""
    for v in [*views, "all"]:
        sel = [r for r in rows if v == "all" or r["view"] == v]
        if not sel:
            continue
        for key in ("truth_mean_px", "truth_p95_px"):
            x = np.array([r[key] for r in sel])
            z = x / np.array([r["error_sd_px"] for r in sel])
            q = np.percentile(z, [50, 90, 95])
            print(
                f"{model} {v}: at the true mesh, {key[6:-3]} distance median {np.median(x):.2f} px, max "
                f"{x.max():.2f} px; in error SDs median {q[0]:.2f}, 90 % {q[1]:.2f}, 95 % {q[2]:.2f}, max {z.max():.2f}"
            )


if __name__ == "__main__":
    sys.exit(main())
