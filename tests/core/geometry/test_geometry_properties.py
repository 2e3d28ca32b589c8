"""Property tests over random geometries: a finite answer within tolerance, or DegenerateGeometryError; never NaN."""

import warnings

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, assume, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from probscap.core.geometry import (  # noqa: E402
    View,
    dlt_calibrate,
    epipolar_lines,
    fundamental_8point,
    fundamental_from_views,
    triangulate,
)
from probscap.core.geometry.checks import IllConditionedWarning  # noqa: E402
from probscap.errors import DegenerateGeometryError  # noqa: E402

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])

kinds = st.sampled_from(["parallel", "perspective"])
angles = st.floats(-180.0, 180.0, allow_nan=False)
seeds = st.integers(0, 2**32 - 1)
degeneracies = st.sampled_from(["none", "none", "coplanar", "collinear", "duplicate", "nan", "inf", "thin", "few"])


def _view(kind, angle, sid, name):
    return View.from_angle(angle, kind=kind, source_to_isocenter=sid, source_to_detector=1.3 * sid, name=name)


def _points(seed, n, degeneracy):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-100.0, 100.0, (n, 3))
    if degeneracy == "coplanar":
        normal = rng.normal(size=3)
        X -= np.outer(X @ normal / (normal @ normal), normal)
    elif degeneracy == "collinear":
        X = np.outer(rng.uniform(-1, 1, n), rng.normal(size=3) * 50) + rng.normal(size=3)
    elif degeneracy == "duplicate":
        X[-1] = X[0]
    elif degeneracy == "thin":
        X[:, int(rng.integers(3))] *= 10.0 ** -rng.uniform(3, 12)
    elif degeneracy == "few":
        X = X[: int(rng.integers(1, 6))]
    return X


def _inject(uv, degeneracy):
    if degeneracy in ("nan", "inf") and len(uv):
        uv = uv.copy()
        uv[len(uv) // 2, 0] = np.nan if degeneracy == "nan" else np.inf
    return uv


@SETTINGS
@given(kind=kinds, a1=angles, a2=angles, sid=st.floats(400.0, 3000.0), seed=seeds, degeneracy=degeneracies)
def test_triangulate_finite_or_degenerate(kind, a1, a2, sid, seed, degeneracy):
    v1, v2 = _view(kind, a1, sid, "one"), _view(kind, a2, sid, "two")
    X = _points(seed, 5, "none")
    uv1, uv2 = v1.project(X), v2.project(X)
    uv2 = _inject(uv2, degeneracy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IllConditionedWarning)
        try:
            t = triangulate([v1, v2], [uv1, uv2], refine=kind == "perspective", pixel_sd=0.5)
        except DegenerateGeometryError as exc:
            assert str(exc)
            return
    assert degeneracy not in ("nan", "inf")
    assert np.all(np.isfinite(t.points)) and np.all(np.isfinite(t.covariance))
    # exact pixels: the error is rounding (~1e-13 relative) amplified by the condition number
    assert np.abs(t.points - X).max() <= 1e-11 * t.condition_number.max() * 200.0 + 1e-9


@SETTINGS
@given(
    kind=kinds,
    angle=angles,
    n=st.integers(4, 14),
    seed=seeds,
    degeneracy=degeneracies,
    fit=st.sampled_from(["auto", "parallel"]),
)
def test_calibrate_finite_or_degenerate(kind, angle, n, seed, degeneracy, fit):
    view = _view(kind, angle, 800.0, "v")
    X = _points(seed, n, degeneracy)
    uv = _inject(view.project(X), degeneracy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IllConditionedWarning)
        try:
            res = dlt_calibrate(X, uv, kind=fit)
        except DegenerateGeometryError as exc:
            assert str(exc)
            return
    assert degeneracy not in ("nan", "inf", "coplanar", "collinear", "duplicate")
    assert np.all(np.isfinite(res.P)) and np.isfinite(res.rms) and np.isfinite(res.condition_number)
    if fit == "auto" or kind == "parallel":
        # exact data: the fit reproduces its control points to rounding error amplified by the conditioning
        assert res.rms <= 1e-11 * res.condition_number * (1.0 + np.abs(uv).max())


@SETTINGS
@given(kind=kinds, a1=angles, a2=angles, n=st.integers(6, 16), seed=seeds, degeneracy=degeneracies)
def test_fundamental_finite_or_degenerate(kind, a1, a2, n, seed, degeneracy):
    v1, v2 = _view(kind, a1, 900.0, "one"), _view(kind, a2, 900.0, "two")
    X = _points(seed, n, degeneracy)
    uv1, uv2 = v1.project(X), _inject(v2.project(X), degeneracy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IllConditionedWarning)
        try:
            F = fundamental_8point(uv1, uv2)
        except DegenerateGeometryError as exc:
            assert str(exc)
            return
        assert np.all(np.isfinite(F)) and np.linalg.norm(F) == pytest.approx(1.0)
        lines = epipolar_lines(F, uv1)
    assert np.all(np.isfinite(lines))
    d = np.abs(np.sum(lines[:, :2] * uv2, axis=1) + lines[:, 2])
    assert d.max() < 1e-3  # px, exact correspondences


@SETTINGS
@given(kind=kinds, a1=angles, a2=angles, seed=seeds)
def test_exact_fundamental_finite_or_degenerate(kind, a1, a2, seed):
    v1, v2 = _view(kind, a1, 900.0, "one"), _view(kind, a2, 900.0, "two")
    try:
        F = fundamental_from_views(v1, v2)
    except DegenerateGeometryError:
        assume(False)
        return
    X = _points(seed, 6, "none")
    uv1, uv2 = v1.project(X), v2.project(X)
    assert np.all(np.isfinite(F))
    try:
        lines = epipolar_lines(F, uv1)
    except DegenerateGeometryError:
        return
    d = np.abs(np.sum(lines[:, :2] * uv2, axis=1) + lines[:, 2])
    assert d.max() < 1e-6 * (1 + np.abs(uv2).max())
