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
    obs = EpipolarCorrespondence(max_points=16).observe(contours, vs, model)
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
