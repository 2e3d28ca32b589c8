"""The ``epipolar`` correspondence: silhouette matches with ray-degenerate precisions, subsets, and bad input."""

import _reconstruction_cases as rc
import numpy as np
import pytest

from probscap.core.contours import Contours
from probscap.errors import InputError
from probscap.plugins import registry
from probscap.plugins.correspondence.epipolar import EpipolarCorrespondence


def test_it_is_registered_and_iterative():
    plug = registry.select("correspondence", "epipolar")
    assert isinstance(plug, EpipolarCorrespondence) and plug.iterative and plug.needs_contours
    with pytest.raises(InputError, match="both `frontier` and `rim` are off"):
        EpipolarCorrespondence(frontier=False, rim=False)


def test_rim_matches_put_model_vertices_on_the_rays_of_contour_points():
    model, truth, vs, _, _, _ = rc.case()
    contours = rc.analytic_contours(vs, rc.ellipsoid_matrix() * 0.97)  # a slightly larger ellipsoid than the mean
    obs = EpipolarCorrespondence(frontier=False).observe(contours, vs, model)
    assert set(obs.kinds) == {"rim"} and obs.ray_degenerate.all()
    for name, view in vs.items():
        sel = np.array([lab == f"{name}:rim" for lab in obs.labels])
        assert sel.sum() >= 20
        # each target is on the ray of its matched pixel, which lies on the detected contour
        assert np.allclose(view.project(obs.targets[sel]), obs.pixels[name][sel], atol=1e-9)
        assert contours[name].distance_to(obs.pixels[name][sel]).max() < 1e-6
        # the unobserved axis is the beam
        k = np.argmax(obs.variances[sel], axis=1)
        axes = obs.axes[sel][np.arange(sel.sum()), :, k]
        assert np.allclose(np.abs(axes @ view.direction), 1.0, atol=1e-9)
    prov = obs.provenance["rim"]
    assert set(prov) == {"AP", "LAT"} and all(p["inliers"] <= p["matched"] <= p["rim_vertices"] for p in prov.values())


def test_max_points_bounds_the_silhouette_matches():
    model, _, vs, _, _, _ = rc.case()
    contours = rc.analytic_contours(vs, rc.ellipsoid_matrix())
    for reverse in (False, True):  # reverse matches count in the bound
        obs = EpipolarCorrespondence(max_points=16, reverse=reverse).observe(contours, vs, model)
        assert obs.count()["rim"] <= 16 and obs.count()["frontier"] == 2


def test_an_outlier_contour_blob_is_rejected():
    model, _, vs, _, _, _ = rc.case()
    contours = rc.analytic_contours(vs, rc.ellipsoid_matrix())
    ap = contours["AP"].outer.copy()
    top = ap[np.argmin(ap[:, 1])]
    bump = np.linalg.norm(ap - top, axis=1) < 12  # push a stretch of the top outwards by 9 px
    ap[bump] += 9.0 * contours["AP"].normals[0][bump]
    contours["AP"] = Contours.from_polylines([ap], vs["AP"].image_shape)
    obs = EpipolarCorrespondence(frontier=False, search_mm=12.0).observe(contours, vs, model)
    sel = np.array([lab == "AP:rim" for lab in obs.labels])
    matched = obs.pixels["AP"][sel]
    dist_to_bump = np.linalg.norm(matched[:, None] - ap[bump][None], axis=2).min(axis=1)
    assert bump.sum() > 10 and np.all(dist_to_bump > 2.0)  # no match kept on the displaced stretch
    assert sel.sum() >= 20  # the rest of the contour still matches


def test_a_model_far_from_the_contours_is_an_error_naming_the_view():
    model, _, vs, _, _, _ = rc.case()
    far = model.transformed(np.array([[1, 0, 0, 40.0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]))
    contours = rc.analytic_contours(vs, rc.ellipsoid_matrix())
    with pytest.raises(InputError, match=r"in view 'AP' match the detected contour"):
        EpipolarCorrespondence(frontier=False, search_mm=5.0).observe(contours, vs, far)


def test_an_empty_contour_is_an_error_naming_the_view():
    model, _, vs, _, _, _ = rc.case()
    contours = rc.analytic_contours(vs, rc.ellipsoid_matrix())
    contours["LAT"] = Contours.empty(vs["LAT"].image_shape)
    with pytest.raises(InputError, match=r"no contour of the bone was found in view 'LAT'"):
        EpipolarCorrespondence().observe(contours, vs, model)


def test_contour_beyond_the_search_is_matched_back_to_the_rim():
    """An ellipsoid 25 mm longer at each end than the model's mean: the ends of its outline lie beyond search_mm of
    every rim vertex's normal, so only reverse matches reach them."""
    model, _, vs, _, _, _ = rc.case()
    long = rc.TILT @ np.diag(1.0 / np.array([75.0, 30.0, 20.0]) ** 2) @ rc.TILT.T
    contours = rc.analytic_contours(vs, long)
    obs = EpipolarCorrespondence(frontier=False, reverse=True).observe(contours, vs, model)
    off = EpipolarCorrespondence(frontier=False).observe(contours, vs, model)  # off by default
    mean = np.asarray(model.mean)
    assert not any(lab.endswith(":reverse") for lab in off.labels)
    # the long axis lies across the AP beam (nearly along the LAT one): the AP outline is the one that grows
    assert sum(lab == "AP:reverse" for lab in obs.labels) >= 5, obs.provenance["rim"]
    for name, view in vs.items():
        rev = np.array([lab == f"{name}:reverse" for lab in obs.labels])
        if not rev.any():
            continue
        px = obs.pixels[name][rev]
        # each is a sample of the detected contour, on the ray of which the target lies
        assert contours[name].distance_to(px).max() < 1e-6
        assert np.allclose(view.project(obs.targets[rev]), px, atol=1e-9)
        # ... farther than reverse_gap_mm (3 mm, 1 mm pixels) from every forward match's landing point
        landed = obs.pixels[name][np.array([lab == f"{name}:rim" for lab in obs.labels])]
        assert np.linalg.norm(px[:, None] - landed[None], axis=2).min() > 3.0
        # most of them beyond search_mm (12 mm) of the mean's silhouette: the ends, 25 mm beyond it
        from probscap.core.geometry.silhouette import silhouette_contours

        sil = silhouette_contours(model.mean_instance(), view)
        assert np.mean(sil.distance_to(px) > 12.0) > 0.5
        # and matched to a rim vertex within reverse_search_mm (25 mm) of it in the image
        assert np.linalg.norm(view.project(mean[obs.point_ids[rev]]) - px, axis=1).max() <= 25.0
