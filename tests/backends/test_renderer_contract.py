"""The contract every installed renderer meets: analytic line integrals, parallel and perspective, any angle.

Parametrised over ``registry.names("renderers")``, so a new renderer is tested
by installing it. Mesh renderers get closed meshes, voxel renderers volumes:

- sphere, radius 40 mm: the analytic chord ``2 sqrt(r^2 - d^2)``. The mesh is
  a subdivided icosahedron (40962 vertices; its chords fall short of the
  sphere's by ~1e-4 relative). The volume holds an anti-aliased sphere at
  0.4 mm (values fall from 1 to 0 across one voxel), whose line integrals
  differ from the sphere's by about 0.3-0.45 % relative L2 (the smoothing
  at the rim; it shrinks with the spacing), so the issue's bound of 0.5 %
  holds for both kinds at their default settings.
- box: the analytic slab chord. The volume holds exact partial-volume
  fractions; where the box's faces project onto pixel centres the voxel
  renderers smear the step over a voxel, so the aligned views put faces on
  pixel boundaries and the others are tilted. Mesh renderers are exact
  (float32 hit distances: ~1e-6 relative).
"""

from __future__ import annotations

import numpy as np
import pytest
from _scene_helpers import box_chords, box_mesh, box_volume, sphere_chords, sphere_mesh, sphere_volume, tilted_view

from probscap.core.geometry.view import View
from probscap.plugins import registry

RENDERERS = registry.names("renderers")
CENTER = np.array([2.3, -1.1, 0.7])
RADIUS = 40.0
PX = 1.5  # mm per pixel
SHAPE = (64, 64)


def _rel(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.fixture(scope="module")
def sphere():
    return {"mesh": sphere_mesh(CENTER, RADIUS, subdivisions=6), "volume": sphere_volume(CENTER, RADIUS, 0.4)}


# box faces on pixel boundaries of the views centred on CENTER (pixel centres lie at CENTER + PX * (k + 1/2))
BOX_LO = CENTER + PX * np.array([-20.0, -13.0, -17.0])
BOX_HI = CENTER + PX * np.array([17.0, 10.0, 20.0])


@pytest.fixture(scope="module")
def box():
    return {"mesh": box_mesh(BOX_LO, BOX_HI), "volume": box_volume(BOX_LO, BOX_HI, 0.5)}


def _subject(renderer, solids):
    return solids["mesh"] if "mesh" in renderer.accepts else solids["volume"]


def _views(kind):
    if kind == "parallel":
        return [
            View.from_angle(0.0, image_shape=SHAPE, pixel_spacing=PX, isocenter=CENTER),
            View.from_angle(37.0, image_shape=SHAPE, pixel_spacing=PX, isocenter=CENTER),
            tilted_view("parallel", shape=SHAPE, spacing=PX, center=CENTER),
        ]
    return [
        View.from_angle(
            90.0,
            kind="perspective",
            image_shape=SHAPE,
            pixel_spacing=PX,
            isocenter=CENTER,
            source_to_isocenter=600.0,
            source_to_detector=900.0,
        ),
        tilted_view("perspective", shape=SHAPE, spacing=PX, center=CENTER),
    ]


@pytest.mark.parametrize("name", RENDERERS)
@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_sphere_matches_the_analytic_line_integrals(name, kind, sphere):
    r = registry.select("renderers", name)
    for view in _views(kind):
        img = r.render(_subject(r, sphere), view)
        exact = sphere_chords(view, CENTER, RADIUS)
        assert img.shape == view.image_shape and img.dtype == np.float64
        err = _rel(img, exact)
        print(f"{name:8s} {kind:11s} {view.name:8s} sphere rel. L2 {err:.5f}")
        assert err < 0.005, (name, view.name, err)


@pytest.mark.parametrize("name", RENDERERS)
@pytest.mark.parametrize("kind", ["parallel", "perspective"])
def test_box_matches_the_analytic_line_integrals(name, kind, box):
    r = registry.select("renderers", name)
    # an aligned perspective view magnifies faces onto pixel centres
    views = _views(kind) if kind == "parallel" else _views(kind)[1:]
    for view in views:
        img = r.render(_subject(r, box), view)
        exact = box_chords(view, BOX_LO, BOX_HI)
        err = _rel(img, exact)
        print(f"{name:8s} {kind:11s} {view.name:8s} box rel. L2 {err:.6f}")
        bound = 1e-5 if "mesh" in r.accepts else 0.005
        assert err < bound, (name, view.name, err)


@pytest.mark.parametrize("name", RENDERERS)
def test_nothing_in_view_gives_zeros_and_weights_scale(name, sphere):
    r = registry.select("renderers", name)
    far = View.from_angle(0.0, image_shape=(8, 8), pixel_spacing=1.0, isocenter=CENTER + [500.0, 0, 0])
    assert np.all(r.render(_subject(r, sphere), far) == 0.0)
    if "mesh" in r.accepts:
        view = _views("parallel")[1]
        one = r.render(sphere["mesh"], view)
        assert np.allclose(r.render([(sphere["mesh"], 0.25)], view), 0.25 * one)


def test_renderers_agree_on_the_same_scene():
    """Every pair of installed renderers on one scene (a bone sphere and a water box, voxelized at 0.5 mm for voxel
    renderers)."""
    from probscap.core.scene import MATERIALS, Scene, SceneObject

    ball = sphere_mesh(CENTER, 25.0, subdivisions=5)
    rod = box_mesh(CENTER + [10.0, -8.0, -30.0], CENTER + [22.0, 8.0, 30.0])
    scene = Scene(
        [SceneObject("ball", ball, MATERIALS["bone"]), SceneObject("rod", rod, MATERIALS["water"])],
        [
            tilted_view("parallel", shape=(48, 48), spacing=1.5, center=CENTER),
            tilted_view("perspective", shape=(48, 48), spacing=1.5, center=CENTER, name="persp"),
        ],
        spacing=0.5,
        supersample=2,
    )
    images = {n: scene.render(registry.select("renderers", n)) for n in RENDERERS}
    for i, a in enumerate(RENDERERS):
        for b in RENDERERS[i + 1 :]:
            for view in ("tilted", "persp"):
                d = _rel(images[a][view].image, images[b][view].image)
                print(f"relative L2 {a} vs {b} ({view}): {d:.5f}")
                voxel_pair = (
                    "mesh" not in registry.select("renderers", a).accepts
                    and "mesh" not in registry.select("renderers", b).accepts
                )
                # same algorithm on the same voxels: float32 rounding only; mesh vs voxels: the voxelization
                assert d < (1e-4 if voxel_pair else 0.02), (a, b, view, d)
