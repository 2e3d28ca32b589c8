"""Calibrating views from the beads of a phantom in the images: detection, matching, DLT, the files of ``probscap
calibrate``.

1. :func:`detect_beads` finds bright round blobs of about a bead's size:
   a morphological white top-hat (OpenCV) takes away everything wider than
   a bead (anatomy, soft tissue, a slowly varying background), the residual
   is smoothed at the bead's scale (a matched filter) and thresholded at a
   multiple of the local noise (quantum noise grows with attenuation), and
   every connected piece of the right area and roundness is a bead
   candidate; its centre is the weighted centroid of the top-hat residual
   above its noise floor in a window around it (sub-pixel: exact for a
   symmetric blob), recentred once.
2. :func:`~probscap.core.geometry.markers.match_markers` pairs the blobs
   with the phantom's beads under an unknown rotation, hidden beads and false
   blobs, and calibrates the view by the DLT.
3. :func:`calibrate_views` does both for every view and puts a calibration
   report beside them (:func:`~probscap.workflows.studies.calibration_report.calibration_report`
   for these views and this phantom, at the measured pixel noise);
   :func:`write_calibration` writes the views file (with each view's
   residuals in its ``meta``), one picture per view of detected and
   reprojected beads, and the report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from probscap._util.validation import as_array, check_positive
from probscap.core.geometry.markers import Phantom, match_markers
from probscap.core.geometry.view import View
from probscap.errors import DegenerateGeometryError, InputError

__all__ = [
    "BeadDetections",
    "detect_beads",
    "bead_radius_px",
    "CalibrationOutcome",
    "calibrate_views",
    "write_calibration",
]


@dataclass(frozen=True, eq=False)
class BeadDetections:
    """Blobs found by :func:`detect_beads`.

    Attributes
    ----------
    centers : ndarray of shape (N, 2), float64, (u, v) px
    peaks : ndarray of shape (N,), float64
        Top-hat height of each blob (image units).
    areas : ndarray of shape (N,), int
        Pixels above the threshold.
    threshold : float
        The lowest height of the matched-filtered top-hat accepted (image units).
    radius_px : float
        The bead radius the detection was sized for, px.
    """

    centers: np.ndarray
    peaks: np.ndarray
    areas: np.ndarray
    threshold: float
    radius_px: float

    def __len__(self) -> int:
        return len(self.centers)


def bead_radius_px(view: View, radius_mm: float) -> float:
    """Radius in pixels of a bead of ``radius_mm`` at the view's isocentre (or centre of its central ray)."""
    from probscap.core.geometry.markers import _central_point

    c = _central_point(view)
    d = view.direction
    across = np.cross(d, [0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.cross(d, [1.0, 0.0, 0.0])
    across /= np.linalg.norm(across)
    uv = view.project(np.stack([c, c + radius_mm * across]))
    return float(np.linalg.norm(uv[1] - uv[0]))


def detect_beads(
    image,
    *,
    radius_px: float,
    threshold_sd: float = 6.0,
    min_relative_peak: float = 0.25,
    max_elongation: float = 2.0,
    expected: int | None = None,
) -> BeadDetections:
    """Bright, round blobs of about a bead's size, with sub-pixel centres.

    Parameters
    ----------
    image : ndarray of shape (rows, cols)
        Bright where attenuating (a :class:`~probscap.workflows.inputs.Radiograph`'s
        image, a rendered line-integral image), any scale.
    radius_px : float
        Expected bead radius in the image, px (:func:`bead_radius_px`).
    threshold_sd : float
        Threshold of the top-hat residual, smoothed at the bead's scale, in
        SDs of the local noise (estimated from what a 3 x 3 median filter
        removes, averaged over a few bead radii); at least 5 % of its maximum.
    min_relative_peak : float
        Blobs fainter than this fraction of the typical bead's peak are
        dropped: the median peak of the ``expected`` brightest blobs (of all
        blobs when ``expected`` is not given).
    max_elongation : float
        Largest ratio of a blob's principal widths (beads are round; edges of
        bone are long).
    expected : int, optional
        How many beads there are (the phantom's count).

    Returns
    -------
    BeadDetections
    """
    import cv2

    img = as_array(image, "image", ndim=2)
    r = check_positive(radius_px, "radius_px")
    size = 2 * int(math.ceil(2.5 * r + 2.0)) + 1
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    img32 = img.astype(np.float32)
    top = cv2.morphologyEx(img32, cv2.MORPH_TOPHAT, kernel).astype(np.float64)
    # the noise, locally (quantum noise grows with attenuation): what a 3 x 3 median takes away, averaged around
    resid = (img32 - cv2.medianBlur(img32, 3)).astype(np.float64)
    local_sd = np.sqrt(cv2.GaussianBlur(resid * resid, (0, 0), 3.0 * r + 8.0))
    # a matched filter at the bead's scale, and its noise (white noise through a Gaussian of SD s: / (2 s sqrt(pi)))
    # (the top-hat of noise is positive on average: its local mean is taken away first)
    s_f = max(0.5 * r, 0.7)
    score = cv2.GaussianBlur(top, (0, 0), s_f)
    score = score - cv2.GaussianBlur(top, (0, 0), 3.0 * r + 8.0)
    floor = float(threshold_sd) * local_sd / (2.0 * s_f * math.sqrt(math.pi))
    threshold = 0.05 * float(score.max())
    if not threshold > 0:
        return BeadDetections(np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=int), threshold, r)
    mask = (score > floor) & (score > threshold)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    weight = np.clip(top - 3.0 * local_sd, 0.0, None)  # the blob above its noise floor
    area0 = math.pi * (r + s_f) ** 2
    half = int(math.ceil(1.5 * r + 2.0))
    rows, cols = img.shape
    centers, peaks, areas = [], [], []
    for k in range(1, n):
        area = int(stats[k, cv2.CC_STAT_AREA])
        if area > 6.0 * area0 + 9.0 or area < 0.3 * area0:
            continue  # far larger than a bead, or a speck of noise
        vv, uu = np.nonzero(labels == k)
        w = score[vv, uu]
        peak = float(w.max())
        if len(w) >= 3:
            cov = np.cov(np.stack([uu, vv]).astype(float), aweights=w)
            ev = np.linalg.eigvalsh(cov)
            if ev[0] <= 0 or math.sqrt(ev[1] / ev[0]) > max_elongation:
                if ev[1] > 0.5:  # a one- or two-pixel blob has no shape to judge
                    continue
        u0, v0 = float(uu[np.argmax(w)]), float(vv[np.argmax(w)])
        ok = True
        for _ in range(2):
            iu, iv = int(round(u0)), int(round(v0))
            if iu - half < 0 or iv - half < 0 or iu + half >= cols or iv + half >= rows:
                ok = False  # a bead cut by the image border has a biased centre
                break
            win = weight[iv - half : iv + half + 1, iu - half : iu + half + 1]
            lab = labels[iv - half : iv + half + 1, iu - half : iu + half + 1]
            # this blob's pixels and the faint ring around them; a neighbouring blob's own pixels stay out
            wts = np.where((lab == 0) | (lab == k), win, 0.0)
            if wts.sum() <= 0:
                ok = False
                break
            gv, gu = np.mgrid[iv - half : iv + half + 1, iu - half : iu + half + 1]
            u0, v0 = float((wts * gu).sum() / wts.sum()), float((wts * gv).sum() / wts.sum())
        if ok:
            centers.append((u0, v0))
            peaks.append(peak)
            areas.append(area)
    c = np.array(centers, dtype=np.float64).reshape(-1, 2)
    p = np.array(peaks, dtype=np.float64)
    a = np.array(areas, dtype=int)
    if len(p):
        top_peaks = np.sort(p)[::-1][: int(expected)] if expected else p
        keep = p >= float(min_relative_peak) * float(np.median(top_peaks))
        c, p, a = c[keep], p[keep], a[keep]
    return BeadDetections(c, p, a, threshold, r)


@dataclass
class CalibrationOutcome:
    """Views calibrated from a phantom's beads.

    Attributes
    ----------
    views : dict of str to View
        Calibrated, in the phantom's frame; each ``meta["calibration"]``
        holds the match (beads, residuals in px, hidden beads, false blobs).
    matches : dict of str to MarkerMatch
    detections : dict of str to BeadDetections
    guesses : dict of str to View
        The rough views the matching started from.
    report : CalibrationReport or None
        What pixel error costs in 3D with these views and beads.
    noise_px : float
        Pixel noise estimated from the residuals, px per coordinate
        (``sqrt(sum |r|^2 / (2K - 11))`` over the views).
    images : dict of str to ndarray
        The images, for the pictures.
    """

    views: dict
    matches: dict
    detections: dict
    guesses: dict
    phantom: Phantom
    report: object = None
    noise_px: float = float("nan")
    sources: dict = field(default_factory=dict)
    images: dict = field(default_factory=dict)

    def summary(self) -> dict:
        return {
            "phantom": self.phantom.name,
            "noise_px": self.noise_px,
            "views": {name: m.to_dict() for name, m in self.matches.items()},
            "guesses": {name: g.to_dict() for name, g in self.guesses.items()},
            "sources": dict(self.sources),
        }


def calibrate_views(
    images: dict,
    phantom: Phantom,
    guesses: dict,
    *,
    threshold_sd: float = 6.0,
    yaw_range_deg: float = 180.0,
    tilt_range_deg: float = 5.0,
    depth_range_mm: float = 200.0,
    kind: str = "auto",
    report: bool = True,
    report_trials: int = 100,
    rng=0,
    sources: dict | None = None,
) -> CalibrationOutcome:
    """Detect the phantom's beads in every image, match them, calibrate each view by the DLT, and report.

    Parameters
    ----------
    images : dict of str to ndarray of shape (rows, cols)
        View name -> image (bright where attenuating).
    phantom : Phantom
    guesses : dict of str to View
        View name -> rough view (nominal DICOM geometry or ``View.from_angle``).
    threshold_sd, yaw_range_deg, tilt_range_deg, depth_range_mm, kind
        See :func:`detect_beads` and :func:`~probscap.core.geometry.markers.match_markers`.
    report : bool
        Also make the calibration report (control points: the beads matched
        in every view; test points: 6 seeded points in the phantom's box).
    report_trials : int
    rng : int
        Seed of the report.
    sources : dict, optional
        View name -> file, recorded in the views' meta.
    """
    missing = [n for n in images if n not in guesses]
    if missing:
        raise InputError(
            f"view {missing[0]!r} has no rough geometry to start from: give a DICOM file or a --guess "
            f"views file with it"
        )
    views, matches, detections = {}, {}, {}
    for name, image in images.items():
        guess = guesses[name]
        if tuple(np.shape(image)) != tuple(guess.image_shape):
            raise InputError(
                f"view {name!r}: the image is {np.shape(image)} px, its guessed view {tuple(guess.image_shape)}"
            )
        det = detect_beads(
            image,
            radius_px=bead_radius_px(guess, float(np.median(phantom.radii))),
            threshold_sd=threshold_sd,
            expected=len(phantom),
        )
        detections[name] = det
        match = match_markers(
            det.centers,
            phantom,
            guess,
            yaw_range_deg=yaw_range_deg,
            tilt_range_deg=tilt_range_deg,
            depth_range_mm=depth_range_mm,
            kind=kind,
        )
        matches[name] = match
        meta = {
            "calibration": {
                "method": "phantom beads (probscap calibrate)",
                "source": (sources or {}).get(name),
                **match.to_dict(),
            }
        }
        v = match.view
        views[name] = View(v.P, v.kind, v.image_shape, name, v.pixel_spacing, meta=meta)
    dof = sum(2 * m.n_matched - (11 if m.calibration.kind == "perspective" else 8) for m in matches.values())
    ss = sum(float(np.sum(m.residuals**2)) for m in matches.values())
    noise = math.sqrt(ss / dof) if dof > 0 else float("nan")
    rep = None
    if report and len(views) >= 2:
        rep = _report(views, matches, phantom, noise, report_trials, rng)
    return CalibrationOutcome(
        views, matches, detections, dict(guesses), phantom, rep, noise, dict(sources or {}), dict(images)
    )


def _report(views: dict, matches: dict, phantom: Phantom, noise: float, trials: int, rng):
    from probscap.core.geometry.frames import CalibrationFrame
    from probscap.workflows.studies.calibration_report import calibration_report

    common = set.intersection(*(set(m.bead_index.tolist()) for m in matches.values()))
    idx = sorted(common)
    if len(idx) < 6:
        return None
    frame = CalibrationFrame(phantom.points[idx], name=f"{len(idx)} beads of {phantom.name} matched in every view")
    gen = np.random.default_rng(rng)
    lo, hi = phantom.points.min(axis=0), phantom.points.max(axis=0)
    test = lo + gen.uniform(0.2, 0.8, (6, 3)) * (hi - lo)
    levels = sorted({0.0, 0.5, 1.0, round(float(noise), 3)} if np.isfinite(noise) else {0.0, 0.5, 1.0})
    try:
        return calibration_report(
            list(views.values()),
            frame=frame,
            test_points=test,
            noise_sd=levels,
            trials=int(trials),
            rng=int(rng),
            fit="auto",
        )
    except DegenerateGeometryError:
        return None


def write_calibration(outcome: CalibrationOutcome, views_path, *, folder=None) -> dict:
    """Write the views file, a picture per view (``<stem>_markers_<VIEW>.png``) and the report
    (``<stem>_report.md/json``).

    Parameters
    ----------
    outcome : CalibrationOutcome
    views_path : path
        The views JSON file (``{"views": [...]}``), readable by ``probscap reconstruct --views``.
    folder : path, optional
        Where the pictures and the report go (default: beside the views file).

    Returns
    -------
    dict of str to Path
    """
    from probscap._util.atomic import json_safe, write_json, write_text
    from probscap.core.geometry.view import save_views
    from probscap.workflows.reports.pictures import save_contour_overlay

    views_path = Path(views_path)
    folder = Path(folder) if folder is not None else views_path.parent
    folder.mkdir(parents=True, exist_ok=True)
    views_path.parent.mkdir(parents=True, exist_ok=True)
    stem = views_path.stem
    files = {"views": save_views(views_path, list(outcome.views.values()))}
    for name, match in outcome.matches.items():
        view = outcome.views[name]
        image = outcome.images.get(name, np.zeros(view.image_shape))
        hidden = match.hidden
        title = (
            f"{name}: {match.n_matched} of {len(outcome.phantom)} beads matched, RMS {match.calibration.rms:.2f} "
            f"px" + (f"; hidden {', '.join(hidden[:6])}{'...' if len(hidden) > 6 else ''}" if hidden else "")
        )
        ring = max(3.0, 2.5 * outcome.detections[name].radius_px)
        t = np.linspace(0.0, 2.0 * np.pi, 24, endpoint=False)
        circle = ring * np.stack([np.cos(t), np.sin(t)], axis=1)
        circles = {f"detected, matched ({match.n_matched})": [c + circle for c in match.blobs[match.blob_index]]}
        if len(match.unmatched_blobs):
            circles[f"blobs matched to no bead ({len(match.unmatched_blobs)})"] = [
                c + circle for c in match.blobs[match.unmatched_blobs]
            ]
        points = {"beads reprojected by the calibrated view": _project_inside(view, outcome.phantom.points)}
        files[f"markers_{name}"] = save_contour_overlay(
            folder / f"{stem}_markers_{name}.png", image, circles, points=points, title=title
        )
    summary = json_safe(
        {**outcome.summary(), "report": outcome.report.to_dict() if outcome.report is not None else None}
    )
    files["report_json"] = write_json(folder / f"{stem}_report.json", summary)
    files["report_md"] = write_text(folder / f"{stem}_report.md", calibration_markdown(outcome))
    return files


def _project_inside(view: View, points: np.ndarray) -> np.ndarray:
    uv = view.project(points)
    return uv[view.contains(uv)]


def calibration_markdown(outcome: CalibrationOutcome) -> str:
    """The calibration as a markdown page: matches per view, residuals, and what pixel error costs in 3D."""
    p = outcome.phantom
    lines = [
        "# Calibration from phantom beads",
        "",
        f"Phantom: {p.name} ({len(p)} beads; {p.description})."
        if p.description
        else f"Phantom: {p.name} ({len(p)} beads).",
        "",
        "| view | beads matched | hidden | false blobs | model | RMS (px) | max (px) | condition number | ambiguous |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, m in outcome.matches.items():
        hidden = ", ".join(m.hidden) or "–"
        lines.append(
            f"| {name} | {m.n_matched} of {len(p)} | {hidden} | {len(m.unmatched_blobs)} | "
            f"{m.calibration.kind} | "
            f"{m.calibration.rms:.3f} | {m.calibration.max_error:.3f} | {m.calibration.condition_number:.3g} "
            f"| "
            f"{m.ambiguous or 'no'} |"
        )
    lines += [
        "",
        f"Pixel noise estimated from the residuals: {outcome.noise_px:.3f} px per coordinate "
        "(sqrt of the residual sum of squares over 2K - 11 per perspective view).",
        "",
    ]
    if any(m.ambiguous for m in outcome.matches.values()):
        lines += [
            "Ambiguous: the phantom is symmetric, and other labellings of its beads fit as well; the one nearest "
            "the guessed orientation was kept (set the phantom up with its axes along the patient's).",
            "",
        ]
    for name, m in outcome.matches.items():
        lines += [f"Residuals in {name} (reprojected minus detected, px):", "", "| bead | du | dv |", "|---|---|---|"]
        for k, r in zip(m.bead_index, m.residuals):
            lines.append(f"| {p.ids[k]} | {r[0]:+.3f} | {r[1]:+.3f} |")
        lines.append("")
    if outcome.report is not None:
        lines += [
            "What pixel error costs in 3D with these views (control points: the beads; test points: 6 seeded "
            "points inside the phantom):",
            "",
        ]
        body = outcome.report.to_markdown(per_point=False).splitlines()
        lines += [ln for ln in body if not ln.startswith("# ")]
    return "\n".join(lines).rstrip("\n") + "\n"
