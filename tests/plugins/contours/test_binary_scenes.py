"""canny and sobel on 100 simulated binary AP/LAT pairs: within 1 px (mean) of the exact silhouette.

The binary images are the dissertation's silhouettes at its resolution
(207 x 207 px, 1 mm, parallel AP and LAT): pixel = 1 where the ``mesh``
renderer's chord length is positive (the ``binary`` effect of a scene).
The exact silhouette is the outline of the union of the mesh's projected
triangles (Clipper2 through manifold3d's CrossSection), which needs no
pixels at all. Shapes: the reference scapula under a random rotation
(±8°), anisotropic scale (±8 %) and a smooth random deformation (Gaussian
bumps of 40 mm width and 3 mm SD), 100 of them; the default shape model
would take 10 to 40 s to build here, which is more than the whole check.
"""

import numpy as np
import pytest

from probscap.core.geometry import polyline as _polyline
from probscap.core.geometry.view import View
from probscap.plugins import registry

pytest.importorskip("manifold3d")
pytest.importorskip("open3d")


def deformed(ref, rng):
    X = ref.vertices
    c = X.mean(axis=0)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(-8, 8))
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    Y = (X - c) * rng.uniform(0.92, 1.08, 3) @ R.T
    centres = X[rng.choice(len(X), 6, replace=False)]
    w = np.exp(-np.sum((X[:, None] - centres[None]) ** 2, axis=2) / (2 * 40.0**2))
    return ref.copy(vertices=Y + w @ rng.normal(0.0, 3.0, (6, 3)) + c)


def exact_outline(mesh, view, mask, band_px=2.0):
    """Outer boundary (M, 2) (u, v) px of the union of the projected triangles.

    Only triangles with a vertex within ``band_px`` of the silhouette's edge
    (judged on the pixel mask) can reach the outer boundary; the union of
    that band has the same outer boundary as the union of all triangles,
    about ten times faster.
    """
    from manifold3d import CrossSection, FillRule
    from scipy import ndimage

    uv = view.project(mesh.vertices)
    tri = uv[mesh.faces]
    area = 0.5 * (
        (tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1])
        - (tri[:, 2, 0] - tri[:, 0, 0]) * (tri[:, 1, 1] - tri[:, 0, 1])
    )
    depth = ndimage.distance_transform_edt(mask)
    r = np.clip(np.rint(uv[:, 1]).astype(int), 0, mask.shape[0] - 1)
    c = np.clip(np.rint(uv[:, 0]).astype(int), 0, mask.shape[1] - 1)
    keep = (np.abs(area) > 1e-12) & (depth[r, c] <= band_px)[mesh.faces].any(axis=1)
    tri = tri[keep].copy()
    flip = area[keep] < 0
    tri[flip] = tri[flip][:, ::-1]  # every triangle counter-clockwise: the Positive fill rule is then the union
    polys = [np.asarray(p) for p in CrossSection(list(tri), FillRule.Positive).to_polygons()]
    return max(polys, key=_polyline.signed_area)


@pytest.fixture(scope="module")
def scapula():
    from probscap.core.shape.reference import reference_scapula

    try:
        return reference_scapula()
    except Exception as exc:
        pytest.skip(f"no reference scapula: {exc}")


def test_the_band_union_is_the_full_union(scapula):
    from manifold3d import CrossSection, FillRule

    renderer = registry.select("renderers", "mesh")
    view = View.from_angle(90.0, image_shape=(207, 207), isocenter=scapula.vertices.mean(axis=0))
    mask = renderer.render(scapula, view) > 1e-6
    band = exact_outline(scapula, view, mask)
    tri = view.project(scapula.vertices)[scapula.faces]
    area = 0.5 * (
        (tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1])
        - (tri[:, 2, 0] - tri[:, 0, 0]) * (tri[:, 1, 1] - tri[:, 0, 1])
    )
    tri[area < 0] = tri[area < 0][:, ::-1]
    full = max(
        (np.asarray(p) for p in CrossSection(list(tri), FillRule.Positive).to_polygons()), key=_polyline.signed_area
    )
    assert _polyline.distances_to_polylines(band, [full]).max() < 1e-9
    assert _polyline.signed_area(band) == pytest.approx(_polyline.signed_area(full), rel=1e-12)
    # and the renderer's mask is the set of pixel centres inside it
    assert np.count_nonzero(_polyline.fill_polygons([full], view.image_shape) != mask) <= 2


@pytest.mark.slow
def test_100_binary_pairs_within_one_pixel_of_the_exact_silhouette(scapula):
    renderer = registry.select("renderers", "mesh")
    detectors = {name: registry.select("contours", name) for name in ("canny", "sobel")}
    rng = np.random.default_rng(2024)
    centre = scapula.vertices.mean(axis=0)
    views = [View.from_angle(a, image_shape=(207, 207), isocenter=centre) for a in (0.0, 90.0)]
    to_exact = {name: [] for name in detectors}
    from_exact = {name: [] for name in detectors}
    for _ in range(100):
        mesh = deformed(scapula, rng)
        for view in views:
            image = (renderer.render(mesh, view) > 1e-6).astype(np.float64)  # the binary effect
            exact = exact_outline(mesh, view, image > 0)
            for name, det in detectors.items():
                c = det.detect(image, view)
                assert len(c) >= 1
                to_exact[name].append(_polyline.distances_to_polylines(c.points, [exact]).mean())
                from_exact[name].append(_polyline.distances_to_polylines(exact, c.polylines).mean())
    for name in detectors:
        d, back = np.array(to_exact[name]), np.array(from_exact[name])
        # every detected contour within 1 px mean of the exact one (about 0.2 px: the ±0.5 px of pixel sampling)
        assert d.max() < 1.0 and d.mean() < 0.3, (name, d.mean(), d.max())
        # and the exact silhouette covered: thin tips narrower than a pixel are lost to sampling in a few images
        assert back.mean() < 1.0 and np.median(back) < 0.5, (name, back.mean(), np.median(back))
