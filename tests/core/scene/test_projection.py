"""Exact projections against fiducials found in rendered images (the dissertation's detectLandmarks)."""

import numpy as np
import pytest
from _renderers import renderer
from _scene_helpers import sphere_mesh

from probscap.core.geometry.view import View
from probscap.core.scene import MATERIALS, Scene, SceneObject
from probscap.core.scene.projection import (
    box_corners,
    check_view_sees,
    detect_fiducials,
    detector_footprint,
    fiducial_line_integrals,
    project_landmarks,
)
from probscap.errors import InputError

LANDMARKS = {
    "A": np.array([3.3, 1.0, -42.7]),
    "B": np.array([-21.4, 4.0, -6.2]),
    "C": np.array([17.9, -6.0, 21.3]),
    "D": np.array([-8.6, 9.0, 33.1]),
    "E": np.array([30.2, 2.0, 8.8]),
    "F": np.array([-33.7, -3.0, -25.5]),
}


@pytest.mark.parametrize(
    "view",
    [
        View.from_angle(0, image_shape=(128, 128), pixel_spacing=1.0, name="AP"),
        View.from_angle(75, image_shape=(128, 128), pixel_spacing=1.0, name="view75"),
        View.from_angle(90, kind="perspective", image_shape=(128, 128), pixel_spacing=1.2, name="LAT"),
    ],
)
def test_detected_fiducials_agree_with_the_exact_projections(view):
    """Markers rendered over a bone get found where the landmarks project, to a tenth of a pixel."""
    bone = SceneObject("bone", sphere_mesh((0, 0, 0), 45.0, subdivisions=4), MATERIALS["bone"])
    scene = Scene([bone], [view], fiducials=True, fiducial_radius_mm=2.5)
    out = scene.render(renderer("mesh"), landmarks=LANDMARKS)[view.name]
    exact = project_landmarks(view, LANDMARKS)
    assert all(np.allclose(out.landmarks[k], exact[k]) for k in LANDMARKS)
    mag = 1.0 if view.kind == "parallel" else view.source_to_detector / view.source_to_isocenter
    found = detect_fiducials(
        out.image, list(LANDMARKS), radius_mm=2.5, pixel_spacing=view.pixel_spacing, magnification=mag
    )
    assert set(found) == set(LANDMARKS)
    err = max(np.linalg.norm(found[k] - exact[k]) for k in LANDMARKS)
    print(f"{view.name}: largest detection error {err:.3f} px")
    assert err < 0.1


def test_overlapping_markers_are_left_out_not_misnamed():
    view = View.from_angle(0, image_shape=(64, 64), pixel_spacing=1.0)
    # A and B overlap in AP
    lm = {"A": np.array([0.0, 0.0, 0.0]), "B": np.array([1.0, 30.0, 0.5]), "C": np.array([15.0, 0.0, 10.0])}
    img = fiducial_line_integrals(view, lm, radius_mm=2.5)
    found = detect_fiducials(img, list(lm), radius_mm=2.5, pixel_spacing=1.0)
    assert "C" in found and "A" not in found
    assert np.allclose(found["C"], project_landmarks(view, lm)["C"], atol=0.1)


def test_calibration_frame_corners_and_footprint():
    box = np.array([[-103.5, -44.5, -67.5], [103.5, 44.5, 67.5]])  # the dissertation's 207 x 89 x 135 mm box
    c = box_corners(box)
    assert c.shape == (8, 3) and np.allclose(c.min(axis=0), box[0]) and np.allclose(c.max(axis=0), box[1])
    ap = View.from_angle(0, image_shape=(207, 207), pixel_spacing=1.0)
    uv = ap.project(c)
    # the box spans the 207 px detector edge to edge: u from -0.5 to 206.5 (pixel centres at 0..206)
    assert np.allclose([uv[:, 0].min(), uv[:, 0].max()], [-0.5, 206.5])
    rs, cs = detector_footprint(ap, box[0], box[1])
    assert (rs.start, rs.stop, cs.start, cs.stop) == (34, 173, 0, 207)
    with pytest.raises(InputError, match="misses"):
        check_view_sees(ap, box[0] + [500, 0, 0], box[1] + [500, 0, 0], what="the box")
