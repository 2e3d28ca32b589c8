"""A calibration phantom in a scene: its beads rendered exactly, before the intensity effects, and written by
simulate."""

import json

import numpy as np
import pytest
from _renderers import renderer
from _scene_helpers import box_mesh, dataset_config, sphere_mesh

from probscap.cli import main
from probscap.core.geometry import View
from probscap.core.geometry.markers import load_phantom
from probscap.core.scene import Scene
from probscap.core.scene.materials import material
from probscap.core.scene.projection import sphere_line_integrals
from probscap.core.scene.scene import SceneObject
from probscap.errors import InputError
from probscap.workflows.config import load_config


def _scene(phantom=None, effects=(), **kw):
    objects = [
        SceneObject("ball", sphere_mesh((0, 0, 0), 30.0, subdivisions=3), material("bone"), mask=True),
        SceneObject("body", box_mesh((-70, -60, -90), (70, 60, 90)), material("water")),
    ]
    views = [
        View.from_angle(a, kind="perspective", image_shape=(80, 90), pixel_spacing=4.0, name=n)
        for n, a in (("AP", 0), ("LAT", 90))
    ]
    return Scene(objects, views, effects=effects, phantom=phantom, **kw)


def test_beads_add_their_exact_line_integrals():
    cyl = load_phantom("cylinder")
    plain = _scene().render(renderer("mesh"))
    with_beads = _scene(cyl, phantom_mu_per_mm=0.7).render(renderer("mesh"))
    for name, rv in with_beads.items():
        expected = sphere_line_integrals(rv.view, cyl.points, 1.0, np.full(len(cyl), 0.7))
        np.testing.assert_allclose(rv.image - plain[name].image, expected, atol=1e-12)
        np.testing.assert_allclose(np.array([rv.markers[i] for i in cyl.ids]), rv.view.project(cyl.points), atol=1e-12)
        assert not plain[name].markers


def test_beads_are_attenuated_before_the_noise():
    box = load_phantom("box")
    a = _scene(box, effects=["noise"]).render(renderer("mesh"), rng=1)["AP"].image
    b = _scene(box, effects=["noise"]).render(renderer("mesh"), rng=1)["AP"].image
    np.testing.assert_array_equal(a, b)  # seeded
    clean = _scene(box).render(renderer("mesh"))["AP"].image
    assert 0 < np.abs(a - clean).max() < 1.0  # noisy, beads included, but the same exposure


def test_a_phantom_from_the_config_table_placed_by_its_transform(tmp_path):
    T = np.eye(4)
    T[:3, 3] = [5.0, -3.0, 2.0]
    cfg = load_config(
        {
            "scene": {
                "phantom": "box",
                "phantom_transform": T.ravel().tolist(),
                "objects": [{"name": "body", "source": "mesh", "path": str(tmp_path / "m.ply"), "material": "water"}],
            }
        }
    )
    box_mesh((-10, -10, -10), (10, 10, 10)).write(tmp_path / "m.ply")
    scene = Scene.from_settings(cfg.scene)
    np.testing.assert_allclose(scene.phantom.points, load_phantom("box").points + T[:3, 3])
    with pytest.raises(InputError, match="no such phantom file"):
        Scene.from_settings(
            load_config({"scene": {"phantom": "nothing.json", "objects": cfg.to_mapping()["scene"]["objects"]}}).scene
        )


def test_simulate_writes_the_phantoms_pixels(tmp_path, capsys):
    cfg = dataset_config(tmp_path, effects=["noise"], extra='phantom = "cylinder"\n')
    assert (
        main(
            [
                "simulate",
                "--config",
                str(cfg),
                "--n",
                "1",
                "--out",
                str(tmp_path / "out"),
                "--workers",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    cal = json.loads((tmp_path / "out" / "calibration.json").read_text())
    cyl = load_phantom("cylinder")
    assert [b["id"] for b in cal["phantom"]["beads"]] == list(cyl.ids)
    view = View.from_dict(cal["views"]["AP"]["view"])
    np.testing.assert_allclose(
        np.array([cal["phantom"]["beads_px"]["AP"][i] for i in cyl.ids]), view.project(cyl.points), atol=1e-9
    )
