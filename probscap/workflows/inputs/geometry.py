"""Nominal perspective views from the geometry tags of DICOM radiographs, and what their uncertainty costs in 3D.

A radiograph's header says where its source and detector were, nominally:

- ``DistanceSourceToDetector`` (0018,1110): the source-to-detector distance;
- ``DistanceSourceToPatient`` (0018,1111): the source to the patient (the
  isocentre of a C-arm; the table or the patient's near side in DX), else
  ``DistanceSourceToDetector / EstimatedRadiographicMagnificationFactor``
  (0018,1114): where the imaged object sits;
- the detector pixel spacing (see :mod:`~probscap.workflows.inputs.dicom`;
  a spacing calibrated at the patient is multiplied by the magnification);
- the beam direction: an explicit angle (``--angle NAME=DEG``, probscap's
  convention: degrees about the superior axis, AP 0, LAT 90), else
  ``PositionerPrimaryAngle`` (0018,1510) and ``PositionerSecondaryAngle``
  (0018,1511) as DICOM defines them for a C-arm (the detector's direction
  from the isocentre, LAO positive, cranial positive: primary angle θ is
  probscap's θ + 180°), else ``ViewPosition`` (0018,5101): AP 0°, PA 180°,
  RL (right side to the detector, beam from left to right) 90°, LL 270°;
- the image axes: ``PatientOrientation`` (0020,0020), the patient
  directions of increasing column and row (L, R, A, P, H, F), which also say
  whether the image is mirrored relative to the beam's eye view; when it is
  absent, the radiological display convention is assumed (AP and PA ``L\\F``,
  LL ``P\\F``, RL ``A\\F``; an explicit angle: the beam's-eye view of
  :meth:`View.from_angle`).

The views share an isocentre at the world origin and their central rays meet
their detectors' centres (``((cols-1)/2, (rows-1)/2)``): nothing in a DX
header says otherwise. Such views are *nominal*: a patient who turned by
a few degrees between the exposures, a source-to-patient distance that is
the table's, not the scapula's, or a tube off the detector's centre all move
the true views away from them. :func:`nominal_geometry_cost` puts numbers on
that: it perturbs each view by assumed standard deviations, projects test
points with the perturbed views and triangulates them with the nominal ones,
with :func:`~probscap.workflows.studies.calibration_report.reconstruction_errors` and the
report's test scene, and compares with what a marker calibration of the
same views would give (:func:`~probscap.workflows.studies.calibration_report.calibration_report`).
"""

from __future__ import annotations

import math

import numpy as np

from probscap._util.validation import as_rng
from probscap.core.geometry.view import View, rotation_about_superior
from probscap.errors import DegenerateGeometryError, InputError
from probscap.workflows.inputs.dicom import Radiograph, tag_name

__all__ = [
    "nominal_view",
    "nominal_views",
    "nominal_geometry_cost",
    "geometry_markdown",
    "VIEW_POSITION_ANGLES",
    "NOMINAL_SD",
]

#: Angle about the superior axis (degrees, probscap's convention) of each ViewPosition value.
VIEW_POSITION_ANGLES = {"AP": 0.0, "PA": 180.0, "RL": 90.0, "LL": 270.0}

#: PatientOrientation assumed when the tag is absent (the radiological display convention).
DEFAULT_ORIENTATION = {"AP": ("L", "F"), "PA": ("L", "F"), "LL": ("P", "F"), "RL": ("A", "F")}

#: Assumed standard deviations of the nominal geometry's errors, per view.
NOMINAL_SD = {
    "angle_deg": 2.0,  # rotation about the superior axis: the patient turning between exposures
    "tilt_deg": 1.0,  # about the image's horizontal axis: a tilted tube or patient
    "source_to_isocenter_mm": 25.0,  # the tag's plane (table, skin) against the scapula's depth
    "source_to_detector_mm": 5.0,
    "isocenter_mm": 5.0,  # per axis: the central ray off the object / off the detector centre
}

_LETTERS = {
    "L": (1.0, 0.0, 0.0),
    "R": (-1.0, 0.0, 0.0),
    "P": (0.0, 1.0, 0.0),
    "A": (0.0, -1.0, 0.0),
    "H": (0.0, 0.0, 1.0),
    "F": (0.0, 0.0, -1.0),
}


def _direction(letters: str, where: str) -> np.ndarray:
    """A unit vector from PatientOrientation letters, the dominant direction first (``"PL"``: mostly posterior)."""
    text = str(letters).strip().upper()
    if not text or any(ch not in _LETTERS for ch in text):
        raise InputError(f"{where}: {tag_name('PatientOrientation')} value {letters!r} is not made of L, R, A, P, H, F")
    d = sum(0.5**k * np.array(_LETTERS[ch]) for k, ch in enumerate(text))
    n = np.linalg.norm(d)
    if n < 1e-9:
        raise InputError(f"{where}: {tag_name('PatientOrientation')} value {letters!r} names opposite directions")
    return d / n


def _axes(
    beam: np.ndarray, u_hint: np.ndarray, v_hint: np.ndarray, where: str, letters
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Image axes orthogonal to the beam nearest the hinted directions, and whether they are mirrored."""
    u = u_hint - (u_hint @ beam) * beam
    if np.linalg.norm(u) < 0.3:
        raise InputError(
            f"{where}: {tag_name('PatientOrientation')} {letters} puts the image rows along the beam; "
            "the orientation and the view's direction disagree: correct the tags or give --angle NAME=DEG"
        )
    u /= np.linalg.norm(u)
    v = v_hint - (v_hint @ beam) * beam - (v_hint @ u) * u
    if np.linalg.norm(v) < 0.3:
        raise InputError(
            f"{where}: {tag_name('PatientOrientation')} {letters} puts the image columns along the beam or the rows; "
            "correct the tags or give --angle NAME=DEG"
        )
    v /= np.linalg.norm(v)
    return u, v, bool(np.cross(u, v) @ beam < 0)


def build_view(
    name: str,
    image_shape,
    *,
    u,
    v,
    beam,
    spacing_mm,
    source_to_isocenter: float,
    source_to_detector: float,
    isocenter=(0.0, 0.0, 0.0),
    meta: dict | None = None,
) -> View:
    """A perspective view from its image axes, beam, detector spacing and distances (mm).

    Parameters
    ----------
    name : str
    image_shape : (rows, cols)
    u, v, beam : array_like of shape (3,)
        Unit directions (LPS) of increasing column, increasing row, and of
        the beam (source to detector), mutually orthogonal; ``(u, v, beam)``
        left-handed makes a mirrored image.
    spacing_mm : (row, col)
        Detector pixel spacing, mm.
    source_to_isocenter, source_to_detector : float, mm
    isocenter : array_like of shape (3,), mm
        The world point on the central ray, which meets the detector centre.
    """
    u, v, beam = (np.asarray(x, dtype=np.float64) for x in (u, v, beam))
    mirrored = bool(np.cross(u, v) @ beam < 0)
    rows, cols = (int(x) for x in image_shape)
    row_mm, col_mm = (float(x) for x in spacing_mm)
    R = np.stack([-u if mirrored else u, v, beam])
    base = View.from_pose(
        R,
        kind="perspective",
        image_shape=(rows, cols),
        pixel_spacing=col_mm,
        isocenter=isocenter,
        source_to_isocenter=source_to_isocenter,
        source_to_detector=source_to_detector,
        name=name,
    )
    A = np.eye(3)
    if mirrored:
        A = np.array([[-1.0, 0.0, cols - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    if not math.isclose(row_mm, col_mm, rel_tol=1e-12):
        k, cv = col_mm / row_mm, (rows - 1) / 2.0
        A = np.array([[1.0, 0.0, 0.0], [0.0, k, cv * (1.0 - k)], [0.0, 0.0, 1.0]]) @ A
    return View(
        A @ base.P,
        "perspective",
        (rows, cols),
        name,
        math.sqrt(row_mm * col_mm),
        base.source_to_detector,
        base.source_to_isocenter,
        dict(meta or {}),
    )


def nominal_view(radiograph: Radiograph, name: str, *, angle_deg: float | None = None) -> View:
    """The nominal perspective view of one radiograph, from its DICOM geometry tags.

    Parameters
    ----------
    radiograph : Radiograph
        From :func:`~probscap.workflows.inputs.dicom.read_radiograph`.
    name : str
        The view's name (``"AP"``, ``"LAT"``).
    angle_deg : float, optional
        The beam's angle about the superior axis (AP 0, LAT 90); overrides
        the positioner angles and ViewPosition.

    Returns
    -------
    View
        Perspective, isocentre at the origin; ``meta["nominal"]`` says which
        tag gave each quantity and what was assumed.

    Raises
    ------
    InputError
        A missing or contradictory tag (named in the message, with what to
        give instead).
    """
    m = radiograph.meta
    where = radiograph.name
    fix = "give the views' calibration instead (probscap calibrate ... --out views.json, then --views views.json)"
    sdd = m.get("source_to_detector_mm")
    if sdd is None:
        raise InputError(
            f"{where}: {tag_name('DistanceSourceToDetector')} is missing, so the view cannot be built "
            f"from the tags; {fix}"
        )
    magnification = m.get("magnification")
    if m.get("source_to_patient_mm") is not None:
        sid, sid_from = float(m["source_to_patient_mm"]), tag_name("DistanceSourceToPatient")
    elif magnification:
        sid, sid_from = (
            float(sdd) / float(magnification),
            (f"{tag_name('DistanceSourceToDetector')} / {tag_name('EstimatedRadiographicMagnificationFactor')}"),
        )
    else:
        raise InputError(
            f"{where}: {tag_name('DistanceSourceToPatient')} and "
            f"{tag_name('EstimatedRadiographicMagnificationFactor')} "
            f"are both missing, so the object's distance from the source is unknown; {fix}"
        )
    if not 0 < sid < sdd:
        raise InputError(
            f"{where}: the source-to-patient distance ({sid:g} mm, from {sid_from}) must lie between 0 "
            f"and "
            f"{tag_name('DistanceSourceToDetector')} ({sdd:g} mm); correct the tags or {fix}"
        )
    spacing = m.get("pixel_spacing")
    if spacing is None:
        raise InputError(
            f"{where}: neither {tag_name('ImagerPixelSpacing')} nor {tag_name('PixelSpacing')} is "
            f"present, "
            f"so the pixel size is unknown; {fix}"
        )
    row_mm, col_mm = float(spacing["row_mm"]), float(spacing["col_mm"])
    spacing_from = f"{spacing['tag']}, {spacing['note']}"
    if spacing["plane"] == "patient":
        factor = float(magnification) if magnification else float(sdd) / sid
        row_mm, col_mm = row_mm * factor, col_mm * factor
        spacing_from += f", times the magnification {factor:.6g} to the detector"
    tilt = 0.0
    position = (m.get("view_position") or "").upper() or None
    if angle_deg is not None:
        angle, angle_from = float(angle_deg), "--angle (given)"
    elif m.get("positioner_primary_angle_deg") is not None and (m.get("positioner_type") or "CARM").upper() == "CARM":
        angle = float(m["positioner_primary_angle_deg"]) + 180.0
        tilt = float(m.get("positioner_secondary_angle_deg") or 0.0)
        angle_from = f"{tag_name('PositionerPrimaryAngle')} + 180 (C-arm convention)"
        if tilt:
            angle_from += f", tilted {tilt:g} deg by {tag_name('PositionerSecondaryAngle')}"
    elif position in VIEW_POSITION_ANGLES:
        angle, angle_from = VIEW_POSITION_ANGLES[position], f"{tag_name('ViewPosition')} {position}"
    else:
        raise InputError(
            f"{where}: {tag_name('ViewPosition')} is {m.get('view_position')!r} and there is no "
            f"positioner angle, "
            f"so the beam's direction is unknown (known positions: {', '.join(VIEW_POSITION_ANGLES)}); "
            f"give it as --angle {name}=DEG (degrees about the superior axis: AP 0, LAT 90)"
        )
    R = rotation_about_superior(angle)
    horizontal = R @ np.array([0.0, 1.0, 0.0])
    t = math.radians(tilt)
    beam = math.cos(t) * horizontal + math.sin(t) * np.array([0.0, 0.0, 1.0])
    letters = m.get("patient_orientation")
    if letters is not None:
        if not isinstance(letters, list) or len(letters) != 2:
            raise InputError(
                f"{where}: {tag_name('PatientOrientation')} must hold two values (row and column "
                f"directions), got {letters!r}"
            )
        hints = (_direction(letters[0], where), _direction(letters[1], where))
        orientation_from = f"{tag_name('PatientOrientation')} {letters[0]}\\{letters[1]}"
    elif angle_deg is None and position in DEFAULT_ORIENTATION and not tilt and angle_from.startswith("ViewPosition"):
        letters = list(DEFAULT_ORIENTATION[position])
        hints = (_direction(letters[0], where), _direction(letters[1], where))
        orientation_from = (
            f"assumed {letters[0]}\\{letters[1]} (no {tag_name('PatientOrientation')}; the display "
            f"convention for {position})"
        )
    else:
        hints = (R @ np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0]))
        orientation_from = f"assumed the beam's-eye view (no {tag_name('PatientOrientation')})"
    u, v, mirrored = _axes(beam, hints[0], hints[1], where, letters)
    provenance = {
        "nominal": True,
        "file": m.get("file"),
        "angle_deg": angle,
        "tilt_deg": tilt,
        "angle_from": angle_from,
        "source_to_detector_mm": float(sdd),
        "source_to_detector_from": tag_name("DistanceSourceToDetector"),
        "source_to_isocenter_mm": sid,
        "source_to_isocenter_from": sid_from,
        "pixel_spacing_mm": [row_mm, col_mm],
        "pixel_spacing_from": spacing_from,
        "orientation_from": orientation_from,
        "mirrored": mirrored,
        "axes": {"u": u.tolist(), "v": v.tolist(), "beam": beam.tolist()},
        "assumed": "isocentre at the world origin; the central ray meets the detector centre",
    }
    return build_view(
        name,
        radiograph.shape,
        u=u,
        v=v,
        beam=beam,
        spacing_mm=(row_mm, col_mm),
        source_to_isocenter=sid,
        source_to_detector=float(sdd),
        meta={"angle_deg": angle, "nominal": provenance},
    )


def nominal_views(radiographs: dict, angles: dict | None = None) -> dict[str, View]:
    """Nominal views of several radiographs (view name -> Radiograph), ``angles`` (name -> degrees) overriding the tags.

    Raises :class:`InputError` for an angle of an unknown view, or two views
    whose beams are less than 1 degree apart (they could not triangulate).
    """
    angles = dict(angles or {})
    unknown = [k for k in angles if k not in radiographs]
    if unknown:
        raise InputError(
            f"--angle {unknown[0]}=...: there is no image of view {unknown[0]!r} (images: {', '.join(radiographs)})"
        )
    views = {name: nominal_view(r, name, angle_deg=angles.get(name)) for name, r in radiographs.items()}
    names = list(views)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            cos = float(np.clip(views[a].direction @ views[b].direction, -1.0, 1.0))
            if math.degrees(math.acos(abs(cos))) < 1.0:
                raise InputError(
                    f"views {a!r} and {b!r} look along the same line ({views[a].meta['nominal']['angle_from']}; "
                    f"{views[b].meta['nominal']['angle_from']}): give the second view's angle, e.g. --angle {b}=90"
                )
    return views


def _perturbed(view: View, gen: np.random.Generator, sd: dict) -> View:
    """``view`` moved by one draw of the nominal geometry's errors (see :data:`NOMINAL_SD`)."""
    n = view.meta["nominal"]
    axes = {k: np.asarray(x, dtype=np.float64) for k, x in n["axes"].items()}
    u_dir = axes["u"] if not n["mirrored"] else -axes["u"]
    tilt = math.radians(gen.normal(0.0, sd["tilt_deg"]))
    Q = rotation_about_superior(gen.normal(0.0, sd["angle_deg"])) @ _rotation(u_dir, tilt)
    sid = n["source_to_isocenter_mm"] + gen.normal(0.0, sd["source_to_isocenter_mm"])
    sdd = n["source_to_detector_mm"] + gen.normal(0.0, sd["source_to_detector_mm"])
    if not 0 < sid < sdd:
        raise DegenerateGeometryError(
            f"the assumed errors move view {view.name!r}'s source past its detector; use smaller standard deviations"
        )
    return build_view(
        view.name,
        view.image_shape,
        u=Q @ axes["u"],
        v=Q @ axes["v"],
        beam=Q @ axes["beam"],
        spacing_mm=n["pixel_spacing_mm"],
        source_to_isocenter=sid,
        source_to_detector=sdd,
        isocenter=gen.normal(0.0, sd["isocenter_mm"], 3),
    )


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotation (3, 3) by ``angle`` radians about unit ``axis``."""
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def nominal_geometry_cost(
    views, *, sd: dict | None = None, test_points=None, trials: int = 200, rng=0, marker_noise_px: float = 0.5
) -> dict:
    """What the nominal geometry's uncertainty costs the 3D points, by Monte Carlo.

    For each trial every view is moved by independent Gaussian errors of the
    standard deviations ``sd`` (keys of :data:`NOMINAL_SD`: angle about the
    superior axis, tilt, source-to-isocentre and source-to-detector
    distances, isocentre offset per axis), the test points are projected
    exactly with the moved views and triangulated with the nominal ones.
    One row varies everything, one row each quantity alone.

    Parameters
    ----------
    views : sequence of View
        Nominal views from :func:`nominal_view` (they carry ``meta["nominal"]``).
    sd : dict, optional
        Standard deviations overriding :data:`NOMINAL_SD` (degrees, mm).
    test_points : array_like of shape (T, 3), mm, optional
        Default: the calibration report's test points (the reference
        scapula's 6 landmarks), moved so that their centroid is the
        isocentre.
    trials : int
    rng : int or Generator
    marker_noise_px : float
        Pixel noise of the marker calibration compared with (px).

    Returns
    -------
    dict
        ``assumed_sd``, ``trials``, ``test_points``, ``rows`` (``varied``,
        its ``assumed_sd``, the errors of :func:`reconstruction_errors` and
        ``E_shape``, the mean error left after removing each trial's common
        shift of all test points, mm) and
        ``marker_calibration`` (test-point errors of calibrating the same
        views from the 8 corners of the test points' bounding box grown by
        20 mm, at ``marker_noise_px``; None when that box leaves a detector).
    """
    from probscap.core.geometry.frames import CalibrationFrame
    from probscap.core.geometry.triangulation import triangulate
    from probscap.workflows.studies.calibration_report import calibration_report, default_scene, reconstruction_errors

    views = list(views)
    sd = {**NOMINAL_SD, **(sd or {})}
    unknown = sorted(set(sd) - set(NOMINAL_SD))
    if unknown:
        raise InputError(f"unknown geometry uncertainty {unknown}; known: {sorted(NOMINAL_SD)}")
    for v in views:
        if "nominal" not in v.meta:
            raise InputError(f"view {v.name!r} is not a nominal view from DICOM tags (no meta['nominal'])")
    if test_points is None:
        _, test, labels, source = default_scene(0)
        test = test - test.mean(axis=0)
        source = (
            f"the 6 landmarks of the {'reference scapula' if 'reference' in source else 'report scene'}, centred "
            f"on the isocentre"
        )
    else:
        test = np.asarray(test_points, dtype=np.float64).reshape(-1, 3)
        labels, source = [f"T{i + 1}" for i in range(len(test))], "given test points"
    gen = as_rng(rng)
    rows = []
    for varied in ["all", *NOMINAL_SD]:
        use = dict(sd) if varied == "all" else {k: (sd[k] if k == varied else 0.0) for k in sd}
        est = np.empty((int(trials), len(test), 3))
        for t in range(int(trials)):
            true_views = [_perturbed(v, gen, use) for v in views]
            est[t] = triangulate(views, [tv.project(test) for tv in true_views]).points
        row = {"varied": varied, "assumed_sd": use[varied] if varied != "all" else None}
        row.update(reconstruction_errors(np.broadcast_to(test, est.shape), est))
        # what is left once the whole point set's common shift is taken away: the error of its shape and size
        err = est - test
        row["E_shape"] = float(np.linalg.norm(err - err.mean(axis=1, keepdims=True), axis=2).mean())
        rows.append(row)
    marker = None
    frame = CalibrationFrame.around(test, margin=20.0, name="bounding box of the test points + 20 mm")
    try:
        rep = calibration_report(
            views,
            frame=frame,
            test_points=test,
            test_labels=labels,
            noise_sd=(marker_noise_px,),
            trials=50,
            rng=int(gen.integers(2**31)),
        )
        marker = {
            "noise_px": marker_noise_px,
            "frame": frame.name,
            **{k: rep.row(marker_noise_px, "test")[k] for k in ("E", "sd", "predicted_E")},
        }
    except DegenerateGeometryError as exc:
        marker = {"skipped": str(exc)}
    return {"assumed_sd": sd, "trials": int(trials), "test_points": source, "rows": rows, "marker_calibration": marker}


_SD_LABEL = {
    "all": "all of them together",
    "angle_deg": "angle about the superior axis (deg)",
    "tilt_deg": "tilt about the image's horizontal axis (deg)",
    "source_to_isocenter_mm": "source-to-isocentre distance (mm)",
    "source_to_detector_mm": "source-to-detector distance (mm)",
    "isocenter_mm": "isocentre offset, per axis (mm)",
}


def geometry_markdown(views, cost: dict | None) -> str:
    """A markdown section: where each nominal view came from, and (when computed) what its uncertainty costs."""
    lines = [
        "## Geometry: nominal, from the DICOM tags",
        "",
        "The views were built from the radiographs' headers, not calibrated: treat the 3D scale and the "
        "uncertainty map as nominal.",
        "",
        "| view | angle (deg) | from | source-isocentre (mm) | from | source-detector (mm) | pixel (mm) | from | "
        "orientation |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for v in views:
        n = v.meta["nominal"]
        px = n["pixel_spacing_mm"]
        lines.append(
            f"| {v.name} | {n['angle_deg']:g} | {n['angle_from']} | {n['source_to_isocenter_mm']:g} | "
            f"{n['source_to_isocenter_from']} | "
            f"{n['source_to_detector_mm']:g} | {px[0]:.6g} x {px[1]:.6g} | {n['pixel_spacing_from']} | "
            f"{n['orientation_from']}{', mirrored' if n['mirrored'] else ''} |"
        )
    lines += ["", f"Assumed: {views[0].meta['nominal']['assumed']}.", ""]
    if cost:
        sd = cost["assumed_sd"]
        lines += [
            f"What the nominal geometry's uncertainty costs in 3D ({cost['trials']} trials; test points: "
            f"{cost['test_points']}): "
            "each view moved by independent Gaussian errors of the standard deviations below, the test points "
            "projected with the moved views and triangulated with the nominal ones. E: mean Euclidean error; "
            "E_x, E_y, E_z per axis (mean absolute); E shape: what is left once the points' common shift is "
            "removed (the error of the shape and its size, which the reconstruction's pose cannot absorb); mm.",
            "",
            "| varied | SD | E_x | E_y | E_z | E (SD) | E shape |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in cost["rows"]:
            s = ", ".join(f"{sd[k]:g}" for k in NOMINAL_SD) if r["varied"] == "all" else f"{r['assumed_sd']:g}"
            lines.append(
                f"| {_SD_LABEL[r['varied']]} | {s} | {r['E_x']:.3g} | {r['E_y']:.3g} | {r['E_z']:.3g} | "
                f"{r['E']:.3g} ({r['sd']:.2g}) | {r['E_shape']:.3g} |"
            )
        mk = cost.get("marker_calibration") or {}
        if "E" in mk:
            lines += [
                "",
                f"A marker calibration of the same views ({mk['frame']}, {mk['noise_px']:g} px noise) would "
                f"give "
                f"E = {mk['E']:.3g} mm ({mk['sd']:.2g}) on the same test points: `probscap calibrate` "
                "(docs/inputs.md).",
            ]
        elif mk:
            lines += ["", f"(No marker-calibration comparison: {mk['skipped']}.)"]
    return "\n".join(lines) + "\n"
