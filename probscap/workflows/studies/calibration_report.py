"""The dissertation's Tables 6.1 to 6.4 for our scenes: control- and test-point errors of DLT reconstruction.

Procedure (dissertation section 6.1): calibrate every view by the DLT from
the 8 corners of a bounding box and their pixels; reconstruct the control
points from the same pixels that calibrated the views (Tables 6.1 and 6.2)
and test points, not used in the calibration, from their own pixels
(Tables 6.3 and 6.4); compare with the known 3D points.

Errors (dissertation equations 3.31 to 3.35): ``E_x``, ``E_y``, ``E_z`` are
mean absolute errors per axis and ``E`` the mean Euclidean error, in mm,
over the points (and here also over the noise trials); each comes with its
standard deviation over the same.

Where ours differ from the dissertation: its pixels came from projecting
landmarked box corners and detecting fiducials in rendered images, so its
errors mixed localisation and rendering effects in unknown amounts; here
the pixels are the exact projections plus independent Gaussian noise of
standard deviation ``noise_sd`` px on u and v (fresh for every trial, on
both control and test pixels), optionally rounded to the nearest pixel
centre. Its test points were the 6 landmarks of 30 predicted images; ours
are the 6 landmarks of the reference scapula (or seeded random points in
the box) over ``trials`` noise draws. Each row also gives the first-order
prediction of its errors, from the Jacobian of the whole pipeline
(calibration and triangulation) with respect to every pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from probscap._util.validation import as_array, as_rng, check_positive
from probscap.core.geometry.frames import DEFAULT_BOX_SIZE, CalibrationFrame
from probscap.core.geometry.triangulation import triangulate
from probscap.core.geometry.view import View
from probscap.errors import DegenerateGeometryError, InputError

__all__ = [
    "CalibrationReport",
    "calibration_report",
    "default_views",
    "default_scene",
    "reconstruction_errors",
    "NOISE_LEVELS",
]

#: Pixel noise levels (standard deviation, px) of the report.
NOISE_LEVELS = (0.0, 0.5, 1.0, 2.0)
_AXES = ("x", "y", "z")


def default_views(
    kind: str = "parallel", angles=(0.0, 90.0), *, image_shape=(256, 256), pixel_spacing: float | None = None
) -> list[View]:
    """AP (0 degrees) and LAT (90 degrees) views, or any angles, centred on the origin.

    Perspective views use :meth:`View.from_angle`'s 1000 mm
    source-to-isocentre and 1200 mm source-to-detector distances
    (magnification 1.2 at the isocentre). ``pixel_spacing`` (mm per pixel at
    the detector) defaults to 1 mm per pixel at the isocentre in both kinds:
    1.0 mm for parallel and 1.2 mm for perspective views.
    """
    if pixel_spacing is None:
        pixel_spacing = 1.2 if kind == "perspective" else 1.0
    return [View.from_angle(float(a), kind=kind, image_shape=image_shape, pixel_spacing=pixel_spacing) for a in angles]


def default_scene(rng=0) -> tuple[CalibrationFrame, np.ndarray, list[str], str]:
    """The calibration frame and test points of the report.

    The 8 corners of the reference scapula's bounding box and its 6
    landmarks when ``probscap.core.shape.reference`` and its data files are
    installed; otherwise the corners of a 207 x 89 x 135 mm box centred on
    the origin (the dissertation's volume size) and 6 points drawn
    uniformly inside it with ``rng``.

    Returns
    -------
    frame : CalibrationFrame
    test_points : ndarray of shape (T, 3), float64, mm
    test_labels : list of str
    source : str
        Where the scene came from, in words.
    """
    try:
        from probscap.core.shape.reference import reference_landmark_ids, reference_scapula

        mesh = reference_scapula()
        ids = reference_landmark_ids()
        labels = sorted(ids)
        points = np.asarray(mesh.vertices, dtype=np.float64)
        return (
            CalibrationFrame.around(points, name="reference scapula bounding box"),
            points[[int(ids[k]) for k in labels]],
            labels,
            "bounding box and landmarks of the reference scapula",
        )
    except (ImportError, InputError, OSError, KeyError):
        pass
    frame = CalibrationFrame.centred_box(DEFAULT_BOX_SIZE, name="207 x 89 x 135 mm box")
    gen = as_rng(rng)
    test = frame.lower + gen.uniform(0.0, 1.0, (6, 3)) * (frame.upper - frame.lower)
    return (
        frame,
        test,
        [f"T{i + 1}" for i in range(6)],
        ("207 x 89 x 135 mm box centred on the origin; 6 seeded random test points inside it"),
    )


def reconstruction_errors(truth, estimate) -> dict:
    """The dissertation's reconstruction errors (equations 3.31 to 3.35).

    Parameters
    ----------
    truth, estimate : array_like of shape (..., 3), mm
        Known and reconstructed points (any leading shape, e.g. trials x points).

    Returns
    -------
    dict
        ``E_x``, ``E_y``, ``E_z``: mean absolute error per axis; ``E``: mean
        Euclidean error; ``sd_x``, ``sd_y``, ``sd_z``, ``sd``: their standard
        deviations; all mm, over every point given.
    """
    d = np.abs(np.asarray(estimate, dtype=np.float64) - np.asarray(truth, dtype=np.float64)).reshape(-1, 3)
    e = np.linalg.norm(d, axis=1)
    out = {f"E_{a}": float(d[:, i].mean()) for i, a in enumerate(_AXES)}
    out["E"] = float(e.mean())
    out.update({f"sd_{a}": float(d[:, i].std()) for i, a in enumerate(_AXES)})
    out["sd"] = float(e.std())
    return out


def _per_point(truth: np.ndarray, estimates: np.ndarray) -> list[dict]:
    """Mean errors per point over trials: estimates (T, K, 3)."""
    return [reconstruction_errors(truth[k], estimates[:, k]) for k in range(len(truth))]


@dataclass(frozen=True, eq=False)
class CalibrationReport:
    """Control- and test-point errors of DLT calibration and triangulation at several pixel noise levels.

    Attributes
    ----------
    rows : list of dict
        One per noise level and point set (``"control"``, ``"test"``):
        ``noise_px``, ``set``, ``n_points``, ``trials``, the errors of
        :func:`reconstruction_errors` (mm) and ``predicted_E_x`` ... ``predicted_E``
        (first order, mm).
    per_point : dict
        ``{noise_px: {"control": [...], "test": [...]}}``: the errors of each
        point over the trials (Tables 6.1, 6.3 and 6.4).
    control_table : list of dict
        Known and reconstructed control points at the first noise level
        (Table 6.2).
    calibration : list of dict
        Each view's calibration at the first noise level: fitted kind,
        reprojection RMS (px), condition number, DLT parameters.
    """

    views: list
    control_points: np.ndarray
    test_points: np.ndarray
    test_labels: list
    noise_levels: tuple
    trials: int
    fit: str
    refine: bool
    round_to_pixel: bool
    rows: list
    per_point: dict
    control_table: list
    calibration: list
    source: str = ""
    seed: object = None
    meta: dict = field(default_factory=dict)

    def row(self, noise_px: float, which: str = "control") -> dict:
        """The row of one noise level and point set."""
        for r in self.rows:
            if r["set"] == which and math.isclose(r["noise_px"], float(noise_px)):
                return r
        raise InputError(
            f"the report has no row for noise {noise_px} px and set {which!r}; levels: {list(self.noise_levels)}"
        )

    def to_dict(self) -> dict:
        return {
            "views": [v.to_dict() for v in self.views],
            "control_points": self.control_points.tolist(),
            "test_points": self.test_points.tolist(),
            "test_labels": list(self.test_labels),
            "noise_levels_px": list(self.noise_levels),
            "trials": self.trials,
            "fit": self.fit,
            "refine": self.refine,
            "round_to_pixel": self.round_to_pixel,
            "source": self.source,
            "seed": self.seed,
            "rows": self.rows,
            "per_point": {str(k): v for k, v in self.per_point.items()},
            "control_table": self.control_table,
            "calibration": self.calibration,
            "meta": self.meta,
        }

    def to_markdown(self, *, per_point: bool = True) -> str:
        """The report as markdown tables."""
        names = " / ".join(f"{v.name} ({v.kind}, {v.meta.get('angle_deg', '?')} deg)" for v in self.views)
        lines = [
            "# DLT calibration report",
            "",
            f"Views: {names}. Calibration: {len(self.control_points)} control points ({self.source}); "
            f"fit `{self.fit}`{', refined' if self.refine else ''}; {len(self.test_points)} test points. "
            f"Noise: Gaussian, sd per pixel "
            f"coordinate{', then rounded to pixel centres' if self.round_to_pixel else ''}; "
            f"{self.trials} trials per noise level (1 without noise), seed {self.seed}.",
            "",
            "E_x, E_y, E_z: mean absolute error per axis; E: mean Euclidean error (dissertation eq. 3.31-3.35), "
            "mean (SD) over points and trials, mm. Predicted: first-order E from the pipeline's Jacobian.",
            "",
            "| noise (px) | points | E_x (mm) | E_y (mm) | E_z (mm) | E (mm) | predicted E (mm) |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in self.rows:
            cells = [f"{r[f'E_{a}']:.4g} ({r[f'sd_{a}']:.2g})" for a in _AXES] + [f"{r['E']:.4g} ({r['sd']:.2g})"]
            lines.append(
                f"| {r['noise_px']:g} | {r['set']} ({r['n_points']}) | "
                + " | ".join(cells)
                + f" | {r['predicted_E']:.4g} |"
            )
        lines += [
            "",
            "Calibration at the first noise level:",
            "",
            "| view | fitted model | reprojection RMS (px) | condition number |",
            "|---|---|---|---|",
        ]
        for c in self.calibration:
            lines.append(f"| {c['view']['name']} | {c['kind']} | {c['rms_px']:.3g} | {c['condition_number']:.3g} |")
        if per_point:
            level = 1.0 if 1.0 in self.noise_levels else self.noise_levels[-1]
            for which, labels in (
                ("control", [str(i + 1) for i in range(len(self.control_points))]),
                ("test", self.test_labels),
            ):
                lines += [
                    "",
                    f"Per {which} point at {level:g} px (cf. Table {'6.1' if which == 'control' else '6.3/6.4'}):",
                    "",
                    "| point | E_x | E_y | E_z | E_i |",
                    "|---|---|---|---|---|",
                ]
                for lab, r in zip(labels, self.per_point[level][which]):
                    lines.append(
                        f"| {lab} | "
                        + " | ".join(f"{r[f'E_{a}']:.3g} ({r[f'sd_{a}']:.2g})" for a in _AXES)
                        + f" | {r['E']:.3g} |"
                    )
            lines += [
                "",
                f"Control points and their reconstruction at {self.noise_levels[0]:g} px (cf. Table 6.2), mm:",
                "",
                "| point | X | Y | Z | X_r | Y_r | Z_r |",
                "|---|---|---|---|---|---|---|",
            ]
            for i, r in enumerate(self.control_table):
                lines.append(f"| {i + 1} | " + " | ".join(f"{x:.4f}" for x in r["known"] + r["reconstructed"]) + " |")
        return "\n".join(lines) + "\n"


def calibration_report(
    views=None,
    *,
    frame: CalibrationFrame | None = None,
    test_points=None,
    test_labels=None,
    noise_sd=NOISE_LEVELS,
    trials: int = 100,
    rng: int | None = 0,
    fit: str = "auto",
    refine: bool = False,
    round_to_pixel: bool = False,
) -> CalibrationReport:
    """Control- and test-point reconstruction errors, the dissertation's Tables 6.1 to 6.4.

    Parameters
    ----------
    views : sequence of View, optional
        The true views (default: :func:`default_views`, parallel AP and LAT).
    frame : CalibrationFrame, optional
        The calibration frame (default: from :func:`default_scene`).
    test_points : array_like of shape (T, 3), mm, optional
        Points not used in the calibration (default: from :func:`default_scene`).
    test_labels : sequence of str, optional
    noise_sd : sequence of float, px
        Pixel noise levels (standard deviation per coordinate).
    trials : int, default 100
        Noise draws per level > 0 (a level of 0 px runs once unless rounding).
    rng : int or None, default 0
        Seed of all noise draws (an int keeps the report reproducible).
    fit : {"auto", "parallel", "perspective"}
        Camera model of the DLT (see :func:`dlt_calibrate`).
    refine : bool
        Refine calibration and triangulation by minimising reprojection error.
    round_to_pixel : bool
        Round measured pixels to the nearest pixel centre after the noise.

    Returns
    -------
    CalibrationReport

    Raises
    ------
    DegenerateGeometryError
        When a control point falls outside a view's detector (it could not
        be measured there), or for any degenerate calibration.
    """
    views = default_views() if views is None else list(views)
    if len(views) < 2:
        raise DegenerateGeometryError(f"the report needs at least 2 views to triangulate, got {len(views)}")
    source = frame.name if frame is not None else ""
    if frame is None or test_points is None:
        d_frame, d_test, d_labels, d_source = default_scene(rng if isinstance(rng, int) else 0)
        source = source or d_source
        frame = d_frame if frame is None else frame
        if test_points is None:
            test_points, test_labels = d_test, d_labels
    test = as_array(test_points, "test_points", shape=(None, 3))
    labels = [str(x) for x in (test_labels if test_labels is not None else [f"T{i + 1}" for i in range(len(test))])]
    if len(labels) != len(test):
        raise InputError(f"parameter `test_labels` has {len(labels)} labels for {len(test)} test points")
    levels = tuple(check_positive(s, "noise_sd", strict=False) for s in noise_sd)
    for v in views:
        too_big = [sd for sd in levels if sd > max(v.image_shape)]
        if too_big:
            raise InputError(
                f"parameter `noise_sd` (pixels) lists {too_big[0]:g} px, more than the "
                f"{max(v.image_shape)} px across view {v.name!r}: the measured points would say "
                "nothing; give noise levels of a few pixels"
            )
    if not levels:
        raise InputError("parameter `noise_sd` must list at least one noise level (px)")
    trials = int(trials)
    if trials < 1:
        raise InputError(f"parameter `trials` must be >= 1, got {trials}")
    for view in views:
        outside = np.flatnonzero(~view.contains(view.project(frame.points)))
        if len(outside):
            raise DegenerateGeometryError(
                f"control point(s) {outside.tolist()} fall outside the detector of view {view.name!r} "
                f"({view.rows} x {view.cols} px): they could not be measured; enlarge `image_shape` or `pixel_spacing`"
            )
    gen = as_rng(rng)
    C = frame.points
    exact_test = [v.project(test) for v in views]
    rows, per_point, control_table, calibration = [], {}, [], []
    jac_control, jac_test = _pipeline_jacobians(views, frame, test, fit, refine)
    for li, sd in enumerate(levels):
        n = trials if sd > 0 else 1  # without noise (rounding included) every trial is the same
        rec_c = np.empty((n, len(C), 3))
        rec_t = np.empty((n, len(test), 3))
        for t in range(n):
            pixels = frame.observe(views, noise_sd=sd, round_to_pixel=round_to_pixel, rng=gen)
            cal = frame.calibrate(views, pixels=pixels, kind=fit, refine=refine)
            cviews = [c.view for c in cal]
            rec_c[t] = triangulate(cviews, pixels, refine=refine).points
            tpix = [uv + gen.normal(0.0, sd, uv.shape) if sd > 0 else uv.copy() for uv in exact_test]
            if round_to_pixel:
                tpix = [np.round(uv) for uv in tpix]
            rec_t[t] = triangulate(cviews, tpix, refine=refine).points
            if li == 0 and t == 0:
                calibration = [c.to_dict() for c in cal]
                control_table = [{"known": C[k].tolist(), "reconstructed": rec_c[0, k].tolist()} for k in range(len(C))]
        var = sd**2 + (1.0 / 12.0 if round_to_pixel else 0.0)
        for which, truth, rec, jac in (("control", C, rec_c, jac_control), ("test", test, rec_t, jac_test)):
            row = {"noise_px": sd, "set": which, "n_points": len(truth), "trials": n}
            row.update(reconstruction_errors(np.broadcast_to(truth, rec.shape), rec))
            row.update(_predicted(jac, var))
            rows.append(row)
        per_point[sd] = {
            "control": _per_point(C, rec_c),
            "test": _per_point(test, rec_t),
        }
    return CalibrationReport(
        views=views,
        control_points=np.array(C),
        test_points=test,
        test_labels=labels,
        noise_levels=levels,
        trials=trials,
        fit=fit,
        refine=refine,
        round_to_pixel=round_to_pixel,
        rows=rows,
        per_point=per_point,
        control_table=control_table,
        calibration=calibration,
        source=source,
        seed=rng if isinstance(rng, int) else None,
    )


def _pipeline_jacobians(views, frame: CalibrationFrame, test: np.ndarray, fit: str, refine: bool, step: float = 1e-3):
    """Jacobians of the reconstructed control (Kc, 3, N) and test (Kt, 3, N) points w.r.t. all N measured pixels.

    Central differences of the whole pipeline (calibrate every view from
    the frame's pixels, triangulate control and test points) at the exact
    pixels, along the N columns of a random orthogonal matrix Z, so that
    every probe moves the pixels of every view: ``J = D Z^T``. Probing one
    pixel at a time would leave the other views exactly affine, and with
    ``fit="auto"`` those would get the affine fit that noisy pixels never
    get, whose derivative differs. ``step`` px keeps the probes in the
    linear regime and rounding error below 1e-8 mm/px.
    """
    control_uv = frame.project(views)
    test_uv = [v.project(test) for v in views]
    base = np.concatenate([np.concatenate([c.ravel(), t.ravel()]) for c, t in zip(control_uv, test_uv)])
    Kc, Kt, V = len(frame.points), len(test), len(views)

    def run(vector):
        parts = np.split(vector, V)
        cp = [p[: 2 * Kc].reshape(Kc, 2) for p in parts]
        tp = [p[2 * Kc :].reshape(Kt, 2) for p in parts]
        cviews = [c.view for c in frame.calibrate(views, pixels=cp, kind=fit, refine=refine)]
        return triangulate(cviews, cp, refine=refine).points, triangulate(cviews, tp, refine=refine).points

    import warnings

    from probscap.errors import IllConditionedWarning

    N = len(base)
    Z, _ = np.linalg.qr(np.random.default_rng(2024).standard_normal((N, N)))
    dc = np.zeros((Kc, 3, N))
    dt = np.zeros((Kt, 3, N))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IllConditionedWarning)
        for i in range(N):
            (cp, tp), (cm, tm) = run(base + step * Z[:, i]), run(base - step * Z[:, i])
            dc[:, :, i] = (cp - cm) / (2 * step)
            dt[:, :, i] = (tp - tm) / (2 * step)
    return dc @ Z.T, dt @ Z.T


def _predicted(jac: np.ndarray, variance: float, samples: int = 20000) -> dict:
    """First-order E_x, E_y, E_z, E (mm) for independent pixel noise of ``variance`` px^2.

    Each point's error is Gaussian with covariance ``variance J J^T``; the
    mean absolute error per axis is ``sd sqrt(2 / pi)`` and the mean
    Euclidean error is integrated by a fixed-seed Monte-Carlo sample.
    """
    cov = variance * np.einsum("kin,kjn->kij", jac, jac)
    sd = np.sqrt(np.einsum("kii->ki", cov))
    out = {f"predicted_E_{a}": float(sd[:, i].mean() * math.sqrt(2.0 / math.pi)) for i, a in enumerate(_AXES)}
    if variance == 0:
        out["predicted_E"] = 0.0
        return out
    z = np.random.default_rng(12345).standard_normal((samples, 3))
    vals, vecs = np.linalg.eigh(cov)
    roots = vecs * np.sqrt(np.clip(vals, 0.0, None))[:, None, :]
    out["predicted_E"] = float(np.mean([np.linalg.norm(z @ r.T, axis=1).mean() for r in roots]))
    return out
