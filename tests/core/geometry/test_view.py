"""View: projection conventions, rays, DLT parameters, JSON, degenerate constructions."""

import json
import math

import numpy as np
import pytest

from probscap.core.geometry import View, as_view, load_views, save_views
from probscap.errors import DegenerateGeometryError, InputError

POINTS = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 20.0, 0.0], [0.0, 0.0, 30.0], [-12.5, 7.0, -40.0]])
CU = CV = 127.5  # centre of a 256 x 256 detector


def test_parallel_ap_maps_left_to_u_and_superior_to_minus_v():
    v = View.from_angle(0)
    assert v.name == "AP" and v.kind == "parallel"
    expected = np.stack([CU + POINTS[:, 0], CV - POINTS[:, 2]], axis=1)
    np.testing.assert_allclose(v.project(POINTS), expected, atol=1e-12)
    np.testing.assert_allclose(v.direction, [0, 1, 0], atol=1e-15)  # anterior -> posterior


def test_parallel_lat_maps_posterior_to_u():
    v = View.from_angle(90, pixel_spacing=0.5)
    assert v.name == "LAT"
    expected = np.stack([CU + 2 * POINTS[:, 1], CV - 2 * POINTS[:, 2]], axis=1)
    np.testing.assert_allclose(v.project(POINTS), expected, atol=1e-12)
    np.testing.assert_allclose(v.direction, [-1, 0, 0], atol=1e-15)


@pytest.mark.parametrize("angle", [30.0, 75.0, -120.0])
def test_parallel_oblique(angle):
    v = View.from_angle(angle)
    a = math.radians(angle)
    u = CU + math.cos(a) * POINTS[:, 0] + math.sin(a) * POINTS[:, 1]
    np.testing.assert_allclose(v.project(POINTS), np.stack([u, CV - POINTS[:, 2]], axis=1), atol=1e-12)
    assert v.name == f"view{angle:g}"


def test_perspective_ap_and_lat_follow_pinhole_formula():
    sid, sdd, s = 1000.0, 1200.0, 0.8
    f = sdd / s
    ap = View.from_angle(0, kind="perspective", pixel_spacing=s, source_to_isocenter=sid, source_to_detector=sdd)
    np.testing.assert_allclose(ap.source, [0, -sid, 0], atol=1e-9)
    depth = POINTS[:, 1] + sid
    expected = np.stack([CU + f * POINTS[:, 0] / depth, CV - f * POINTS[:, 2] / depth], axis=1)
    np.testing.assert_allclose(ap.project(POINTS), expected, rtol=1e-13, atol=1e-10)
    np.testing.assert_allclose(ap.depth(POINTS), depth, rtol=1e-13)
    lat = View.from_angle(90, kind="perspective", pixel_spacing=s, source_to_isocenter=sid, source_to_detector=sdd)
    np.testing.assert_allclose(lat.source, [sid, 0, 0], atol=1e-9)
    depth = sid - POINTS[:, 0]
    expected = np.stack([CU + f * POINTS[:, 1] / depth, CV - f * POINTS[:, 2] / depth], axis=1)
    np.testing.assert_allclose(lat.project(POINTS), expected, rtol=1e-13, atol=1e-10)


def test_isocenter_is_imaged_at_detector_centre():
    c = np.array([[5.0, -7.0, 12.0]])
    for kind in ("parallel", "perspective"):
        v = View.from_angle(33, kind=kind, isocenter=c[0], image_shape=(100, 300))
        np.testing.assert_allclose(v.project(c), [[149.5, 49.5]], atol=1e-10)


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
@pytest.mark.parametrize("angle", [0.0, 90.0, 47.0])
def test_rays_pass_through_their_pixel(kind, angle):
    v = View.from_angle(angle, kind=kind, image_shape=(40, 60), pixel_spacing=3.0)
    pixels = np.array([[0.0, 0.0], [59.0, 39.0], [12.25, 30.5], [29.5, 19.5]])
    origins, dirs = v.rays(pixels)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, rtol=1e-14)
    for t in (50.0, 400.0, 1100.0):
        np.testing.assert_allclose(v.project(origins + t * dirs), pixels, atol=1e-9)
    if kind == "parallel":
        np.testing.assert_allclose(dirs, np.broadcast_to(v.direction, dirs.shape), atol=1e-15)
        np.testing.assert_allclose(origins @ v.direction, 0.0, atol=1e-9)  # nearest the origin
    else:
        np.testing.assert_allclose(origins, np.broadcast_to(v.source, origins.shape), atol=1e-9)
        assert np.all(v.depth(origins + 10 * dirs) > 0)  # towards the detector


def test_rays_default_to_every_pixel_centre_row_major():
    v = View.from_angle(0, image_shape=(3, 4))
    origins, dirs = v.rays()
    assert origins.shape == dirs.shape == (12, 3)
    uv = v.project(origins)
    np.testing.assert_allclose(uv[:5], [[0, 0], [1, 0], [2, 0], [3, 0], [0, 1]], atol=1e-12)


def test_contains():
    v = View.from_angle(0, image_shape=(10, 20))
    inside = v.contains([[-0.5, -0.5], [19.5, 9.5], [19.6, 0], [0, -0.6]])
    assert inside.tolist() == [True, True, False, False]
    assert v.contains([[19.6, 0]], margin=0.2).tolist() == [True]


def test_point_behind_source_is_an_error():
    v = View.from_angle(0, kind="perspective")
    with pytest.raises(DegenerateGeometryError, match="behind the source of view 'AP'"):
        v.project([[0.0, -1500.0, 0.0]])


def test_sign_of_P_is_kept_so_minus_P_faces_away():
    v = View.from_angle(0, kind="perspective")
    flipped = View(-v.P, "perspective")
    np.testing.assert_allclose(flipped.source, v.source)
    np.testing.assert_allclose(flipped.direction, -v.direction)
    with pytest.raises(DegenerateGeometryError, match="behind the source"):
        flipped.project(POINTS)


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_dlt_parameters_round_trip(kind):
    v = View.from_angle(62, kind=kind, isocenter=(3.0, 4.0, -5.0))
    L = v.dlt_parameters()
    assert L.shape == (11,)
    if kind == "parallel":
        assert np.all(L[8:] == 0)
    back = View.from_dlt_parameters(L, image_shape=v.image_shape)
    assert back.kind == kind
    np.testing.assert_allclose(back.project(POINTS), v.project(POINTS), atol=1e-10)
    # the dissertation's equation (3.4)
    X, Y, Z = POINTS.T
    den = L[8] * X + L[9] * Y + L[10] * Z + 1
    u = (L[0] * X + L[1] * Y + L[2] * Z + L[3]) / den
    vv = (L[4] * X + L[5] * Y + L[6] * Z + L[7]) / den
    np.testing.assert_allclose(np.stack([u, vv], axis=1), v.project(POINTS), atol=1e-10)


def test_dlt_parameters_need_origin_off_the_source_plane():
    # source at y = -1000 for AP; put the isocentre 1000 mm behind the origin: origin on the source plane
    v = View.from_angle(0, kind="perspective", isocenter=(0.0, 1000.0, 0.0))
    with pytest.raises(DegenerateGeometryError, match="world origin lies in the source plane"):
        v.dlt_parameters()


def test_from_dlt_parameters_origin_behind_the_source():
    v = View.from_angle(0, kind="perspective", isocenter=(0.0, 1500.0, 0.0))  # source at y = 500: origin behind it
    L = v.dlt_parameters()
    with pytest.raises(DegenerateGeometryError, match="behind the source"):
        View.from_dlt_parameters(L).project([[0.0, 1500.0, 0.0]])
    back = View.from_dlt_parameters(L, origin_in_front=False)
    np.testing.assert_allclose(back.project([[0.0, 1500.0, 0.0]]), [[CU, CV]], atol=1e-9)


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_json_round_trip(tmp_path, kind):
    views = [View.from_angle(0, kind=kind), View.from_angle(75, kind=kind, image_shape=(100, 120), pixel_spacing=0.7)]
    path = save_views(tmp_path / "views.json", views)
    back = load_views(path)
    assert back == views
    assert back[1].meta == {"angle_deg": 75.0}
    assert back[1].source_to_detector == views[1].source_to_detector
    single = tmp_path / "one.json"
    single.write_text(json.dumps(views[0].to_dict()))
    assert load_views(single) == views[:1]


def test_load_views_errors(tmp_path):
    with pytest.raises(InputError, match="no such views file"):
        load_views(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="not a JSON views file"):
        load_views(bad)
    bad.write_text(json.dumps({"views": [{"name": "AP"}]}))
    with pytest.raises(InputError, match="needs a calibration"):
        load_views(bad)
    bad.write_text(json.dumps({"views": [{"P": np.eye(3, 4).tolist(), "colour": 1}]}))
    with pytest.raises(InputError, match="unknown view key"):
        load_views(bad)
    bad.write_text(json.dumps({"views": [{"P": [[1, 2], [3, 4]], "name": "AP", "image_shape": [8, 8]}]}))
    with pytest.raises(InputError, match=r"shape \(3, 4\)"):
        load_views(bad)


def test_degenerate_constructions():
    P = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0.001, 0, 0, 1.0]])
    with pytest.raises(InputError, match="use kind='perspective'"):
        View(P, "parallel")
    with pytest.raises(DegenerateGeometryError, match="collapses the image to a line"):
        View(np.array([[1.0, 0, 0, 0], [2.0, 0, 0, 0], [0, 0, 0, 1.0]]), "parallel")
    with pytest.raises(DegenerateGeometryError, match="use kind='parallel'"):
        View(View.from_angle(0).P, "perspective")
    with pytest.raises(DegenerateGeometryError, match="must exceed source_to_isocenter"):
        View.from_angle(0, kind="perspective", source_to_isocenter=1000, source_to_detector=900)
    with pytest.raises(InputError, match="right-handed orthonormal"):
        View.from_pose(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(InputError, match="must be 'parallel' or 'perspective'"):
        View(np.eye(3, 4), "fisheye")
    with pytest.raises(InputError, match="image_shape"):
        View.from_angle(0, image_shape=(0, 10))
    with pytest.raises(InputError, match="must be finite"):
        View(np.full((3, 4), np.nan))
    with pytest.raises(InputError, match="pixel_spacing"):
        View.from_angle(0, pixel_spacing=-1)


def test_as_view():
    v = View.from_angle(0, kind="perspective")
    assert as_view(v) is v
    assert as_view(v.P).kind == "perspective"
    assert as_view(View.from_angle(0).P).kind == "parallel"
    with pytest.raises(InputError, match=r"shape \(3, 4\)"):
        as_view(np.eye(3))


# ---------------------------------------------------------------- views files that used to fail unhelpfully (issue 17)
def _views_file(tmp_path, change):
    import json

    from probscap.core.geometry import save_views

    path = tmp_path / "views.json"
    save_views(path, [View.from_angle(a, name=n, image_shape=(64, 48)) for a, n in ((0.0, "AP"), (90.0, "LAT"))])
    data = json.loads(path.read_text())
    text = change(data)  # a new file text, or None after changing `data` in place
    path.write_text(text if isinstance(text, str) and text.startswith("{") else json.dumps(data))
    return path


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda d: json.dumps(d).replace("64", "6" * 5000, 1), r"views.json: not a JSON views file: Exceeds the limit"),
        (
            lambda d: d["views"][0].pop("image_shape"),
            r"views.json: view 'AP' has no 'image_shape'; give the detector's \[rows, cols\]",
        ),
        (lambda d: d["views"][1].pop("name"), r"views.json: view 2 has no 'name' \(got None\); name every view"),
        (
            lambda d: d["views"][0]["P"][0].__setitem__(3, 1e300),
            r"views.json: view 'AP': P has entries up to 1e\+300, beyond 1e\+12",
        ),
    ],
)
def test_a_bad_views_file_names_the_file_and_what_to_fix(tmp_path, change, match):
    from probscap.core.geometry import load_views
    from probscap.errors import ProbscapError

    with pytest.raises(ProbscapError, match=match):  # InputError, or DegenerateGeometryError for the matrix
        load_views(_views_file(tmp_path, change))


def test_a_views_folder_is_refused_by_name(tmp_path):
    from probscap.core.geometry import load_views
    from probscap.errors import InputError

    with pytest.raises(InputError, match=rf"{tmp_path}: is a folder; give the views JSON file"):
        load_views(tmp_path)


def test_a_badly_scaled_perspective_p_is_refused_at_once():
    from probscap.errors import DegenerateGeometryError

    v = View.from_angle(0.0, kind="perspective")
    with pytest.raises(DegenerateGeometryError, match=r"P has entries up to .*scaled by any factor"):
        View(np.asarray(v.P) * 1e300, "perspective", v.image_shape, "AP")
    ok = View(np.asarray(v.P) * 1e3, "perspective", v.image_shape, "AP")  # a scaled camera is the same camera
    X = np.array([[10.0, -20.0, 30.0]])
    assert np.abs(ok.project(X) - v.project(X)).max() < 1e-9


# ---------------------------------------------------------------------- pixel size at the object
@pytest.mark.parametrize("angle", [0.0, 90.0, 33.0])
def test_a_pixel_at_the_isocentre_is_the_detector_pixel_over_the_magnification(angle):
    """Radiography room: source-detector 1,100 mm, source-isocentre 800 mm, 0.25 mm pixels -> 0.25 * 800 / 1100 mm."""
    iso = np.array([3.0, -7.0, 12.0])
    v = View.from_angle(
        angle,
        kind="perspective",
        image_shape=(1000, 1000),
        pixel_spacing=0.25,
        isocenter=iso,
        source_to_isocenter=800.0,
        source_to_detector=1100.0,
    )
    np.testing.assert_allclose(v.isocenter, iso, atol=1e-9)
    assert v.mm_per_pixel() == pytest.approx(0.25 * 800.0 / 1100.0, rel=1e-12)
    # nearer the source a pixel covers less of the object: magnification (SDD / distance from the source)
    nearer = iso - 100.0 * v.direction
    assert v.mm_per_pixel(nearer) == pytest.approx(0.25 * 700.0 / 1100.0, rel=1e-9)
    par = View.from_angle(angle, image_shape=(64, 48), pixel_spacing=0.7, isocenter=iso)
    assert par.mm_per_pixel() == pytest.approx(0.7, rel=1e-12) and par.mm_per_pixel(iso + 50.0) == pytest.approx(
        0.7, rel=1e-12
    )


def test_a_calibrated_view_without_isocentre_takes_the_central_rays_point_nearest_the_origin():
    ref = View.from_angle(
        20.0,
        kind="perspective",
        image_shape=(300, 200),
        pixel_spacing=0.5,
        isocenter=(0.0, 0.0, 0.0),
        source_to_isocenter=900.0,
        source_to_detector=1200.0,
    )
    dlt = View.from_dlt_parameters(ref.dlt_parameters(), image_shape=(300, 200))  # forgets the distances
    assert dlt.source_to_isocenter is None
    np.testing.assert_allclose(dlt.isocenter, ref.isocenter, atol=1e-6)  # the isocentre is the origin here
    assert dlt.mm_per_pixel() == pytest.approx(0.5 * 900.0 / 1200.0, rel=1e-9)


@pytest.mark.parametrize("kind", ["parallel", "perspective"])
@pytest.mark.parametrize("factor", [1, 2, 3, 7])
def test_a_binned_view_projects_onto_the_binned_pixels(kind, factor):
    v = View.from_angle(
        30.0, kind=kind, image_shape=(101, 64), pixel_spacing=0.3, source_to_isocenter=800.0, source_to_detector=1100.0
    )
    b = v.binned(factor)
    # coarse pixel u' is the mean of fine pixels f u' ... f u' + f - 1, centred at f u' + (f - 1) / 2
    np.testing.assert_allclose(b.project(POINTS), (v.project(POINTS) - 0.5 * (factor - 1)) / factor, atol=1e-9)
    assert b.image_shape == (math.ceil(101 / factor), math.ceil(64 / factor)) and b.kind == kind and b.name == v.name
    assert b.mm_per_pixel() == pytest.approx(factor * v.mm_per_pixel(), rel=1e-6)
    with pytest.raises(InputError, match="positive integer"):
        v.binned(1.5)
