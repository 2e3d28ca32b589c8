"""Calibration from a rendered bead phantom: detection, matching under a rotation, hidden beads and stray ones,
accuracy."""

import json

import _phantom_cases
import numpy as np
import pytest
from _phantom_cases import HIDDEN, STRAYS

from probscap.core.geometry import load_views, triangulate
from probscap.core.geometry.markers import match_markers
from probscap.workflows.calibrate import bead_radius_px, calibrate_views, detect_beads, write_calibration


@pytest.fixture(scope="module")
def rendered():
    return _phantom_cases.rendered()


def test_detected_centres_are_sub_pixel(rendered):
    cyl, world, views, images, _ = rendered
    for name, view in views.items():
        det = detect_beads(images[name], radius_px=bead_radius_px(view, 1.0))
        truth = view.project(world.points)
        d = np.linalg.norm(det.centers[:, None, :] - truth[None, :, :], axis=2)
        near = d.min(axis=1)
        beads = near < 1.0
        # the quantum noise moves a centre by a few hundredths of a pixel
        assert np.sqrt(np.mean(near[beads] ** 2)) < 0.1
        assert np.count_nonzero(beads) >= len(cyl) - len(HIDDEN) - 6  # a few beads overlap in projection
        strays = view.project(np.array(STRAYS))
        # found, to be rejected
        assert (np.linalg.norm(det.centers[:, None] - strays[None], axis=2).min(axis=0) < 1.0).sum() >= 3


@pytest.fixture(scope="module")
def outcome(rendered):
    cyl, _, _, images, guesses = rendered
    return calibrate_views(images, cyl, guesses, report_trials=20)


def test_calibrate_views_matches_the_rotated_phantom_and_rejects_strays(rendered, outcome):
    cyl, world, views, images, guesses = rendered
    out = outcome
    for name, view in views.items():
        m = out.matches[name]
        assert {cyl.ids[k] for k in HIDDEN} <= set(m.hidden)
        assert m.ambiguous == 0 and m.n_matched >= len(cyl) - len(HIDDEN) - 6
        truth = view.project(world.points)
        np.testing.assert_allclose(m.blobs[m.blob_index], truth[m.bead_index], atol=0.3)  # every match is its bead
        err = np.linalg.norm(out.views[name].project(cyl.points) - truth, axis=1)
        assert np.sqrt(np.mean(err**2)) < 0.05
        assert out.views[name].meta["calibration"]["n_matched"] == m.n_matched
    assert 0.0 < out.noise_px < 0.1
    assert out.report is not None and out.report.row(0.5, "test")["E"] < 0.5


def test_half_a_pixel_of_noise_costs_under_a_third_of_a_pixel_and_a_third_of_a_millimetre(rendered):
    # the acceptance: bead centres with 0.5 px of Gaussian noise on top of the detection, hidden beads and
    # strays;
    # reprojection error = RMS over all 60 beads of calibrated minus true pixels; 3D error = beads triangulated from the
    # two calibrated views and their noisy pixels, against the phantom (mean Euclidean, mm). Expected at K matched
    # beads:
    # RMS sqrt(2 * 0.5^2 * 11 / (2K)) = 0.23 px for K = 52; 3D about 0.6 * 1.45 * 0.5 px * 0.33 mm/px = 0.15 mm.
    cyl, world, views, images, guesses = rendered
    gen = np.random.default_rng(7)
    matches = {}
    for name, view in views.items():
        det = detect_beads(images[name], radius_px=bead_radius_px(guesses[name], 1.0))
        noisy = det.centers + gen.normal(0.0, 0.5, det.centers.shape)
        m = match_markers(noisy, cyl, guesses[name])
        err = np.linalg.norm(m.view.project(cyl.points) - view.project(world.points), axis=1)
        assert np.sqrt(np.mean(err**2)) <= 0.3
        matches[name] = m
    common = sorted(set(matches["AP"].bead_index) & set(matches["LAT"].bead_index))
    pixels = [m.blobs[m.blob_index[np.searchsorted(m.bead_index, common)]] for m in matches.values()]
    rec = triangulate([m.view for m in matches.values()], pixels)
    assert np.linalg.norm(rec.points - cyl.points[common], axis=1).mean() <= 0.3


def test_write_calibration_files(outcome, tmp_path):
    out = outcome
    files = write_calibration(out, tmp_path / "cal" / "views.json")
    views = {v.name: v for v in load_views(files["views"])}
    assert set(views) == {"AP", "LAT"}
    np.testing.assert_allclose(views["AP"].P, out.views["AP"].P)
    meta = views["LAT"].meta["calibration"]
    assert len(meta["residuals_px"]) == meta["n_matched"] and meta["phantom"] == "bead cylinder"
    for name in ("views_markers_AP.png", "views_markers_LAT.png", "views_report.md", "views_report.json"):
        assert (tmp_path / "cal" / name).is_file(), name
    md = (tmp_path / "cal" / "views_report.md").read_text()
    assert "| AP |" in md and "Residuals in LAT" in md
    assert json.loads((tmp_path / "cal" / "views_report.json").read_text())["phantom"] == "bead cylinder"


def test_wires_and_large_structures_are_no_beads():
    yy, xx = np.mgrid[0:120, 0:120].astype(float)
    # a bone-like disk far wider than a bead, edge anti-aliased
    img = np.clip(20.0 - np.hypot(xx - 85, yy - 35), 0.0, 1.0)
    # a thin wire: bright, narrow, but long
    img += 1.5 * np.clip(1.5 - np.abs(yy - 0.3 * xx - 70), 0.0, 1.0) * (xx < 60)
    img += 2.0 * np.clip(1 - ((xx - 30.3) ** 2 + (yy - 40.6) ** 2) / 9.0, 0, None) ** 0.5  # one bead of radius 3 px
    det = detect_beads(img, radius_px=3.0)
    assert len(det) == 1
    np.testing.assert_allclose(det.centers[0], [30.3, 40.6], atol=0.05)
