"""The chest phantom: families that do not overlap, closed parts in place, arms turned, a field of view that cuts."""

import numpy as np
import pytest
from _renderers import renderer

from probscap.core.scene.chest import FAMILIES, _rot_y, chest_parts, draw_member
from probscap.core.scene.repair import is_closed
from probscap.errors import ConfigError, InputError
from probscap.workflows.config import scene_from_config

RANGED = [k for k, v in FAMILIES["train"].items() if isinstance(v, tuple)]


def test_the_held_out_family_never_overlaps_the_training_family():
    for key in RANGED:
        a, b = FAMILIES["train"][key], FAMILIES["heldout"][key]
        if key in ("density", "fov_diameter_mm"):
            # density: held-out bones vary one by one (train: all together); the field of view: always cut there
            continue
        assert a[1] < b[0] or b[1] < a[0], key
    assert FAMILIES["heldout"]["density_per_bone"] and not FAMILIES["train"]["density_per_bone"]


def test_members_are_drawn_from_the_generator_within_their_ranges():
    a, b = draw_member("train", 7), draw_member("train", 7)
    assert a == b and draw_member("train", 8) != a
    for fam in FAMILIES:
        for seed in range(20):
            m = draw_member(fam, seed)
            lo, hi = FAMILIES[fam]["abduction_deg"]
            assert all(lo <= x <= hi for x in m.abduction_deg)
            lo, hi = FAMILIES[fam]["density"]
            assert all(lo <= k <= hi for k in m.density.values())
            if not FAMILIES[fam]["density_per_bone"]:
                assert len(set(m.density.values())) == 1
    with pytest.raises(InputError, match="known: train, heldout"):
        draw_member("other", 0)


@pytest.fixture(scope="module")
def parts():
    from dataclasses import replace

    m = replace(draw_member("train", 3), abduction_deg=(30.0, 10.0), other_shoulder=True, fov_diameter_mm=None)
    return m, {p.name: p for p in chest_parts(m)}


def test_parts_are_closed_and_lungs_lie_in_the_body(parts):
    member, p = parts
    assert {
        "body",
        "lung_r",
        "lung_l",
        "thorax",
        "spine",
        "clavicle",
        "humerus",
        "clavicle_l",
        "humerus_l",
        "scapula_l",
    } <= set(p)
    for part in p.values():
        assert is_closed(part.mesh) and part.mesh.volume() > 0, part.name
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(p["body"].mesh.vertices.astype(np.float32)),
        o3d.core.Tensor(p["body"].mesh.faces.astype(np.uint32)),
    )
    for lung in ("lung_r", "lung_l"):
        inside = scene.compute_occupancy(o3d.core.Tensor(p[lung].mesh.vertices.astype(np.float32))).numpy()
        assert np.all(inside > 0.5), lung


def test_arms_turn_about_the_glenohumeral_centre(parts):
    from probscap.core.scene.anatomy import anatomy_meshes
    from probscap.core.shape.reference import reference_metadata

    member, p = parts
    gh = np.asarray(reference_metadata()["frame"]["glenohumeral_centre_world_mm"])
    hanging = next(a.mesh for a in anatomy_meshes(("humerus",)))
    # every vertex turned by the abduction about the coronal axis through the glenohumeral centre
    assert np.allclose(p["humerus"].mesh.vertices, (hanging.vertices - gh) @ _rot_y(30.0).T + gh)
    # the distal end moves laterally (to -x on the right) and up
    low = hanging.vertices[:, 2].argmin()
    assert (
        p["humerus"].mesh.vertices[low, 0] < hanging.vertices[low, 0]
        and p["humerus"].mesh.vertices[low, 2] > hanging.vertices[low, 2]
    )


def test_the_left_shoulder_mirrors_the_right(parts):
    member, p = parts
    spine = p["spine"].mesh.bounds()
    x_mid = 0.5 * (spine[0][0] + spine[1][0])
    r, l = p["clavicle"].mesh.vertices, p["clavicle_l"].mesh.vertices
    assert np.allclose(l[:, 1:], r[:, 1:]) and np.allclose(l[:, 0], 2 * x_mid - r[:, 0])
    assert p["clavicle_l"].mesh.volume() == pytest.approx(p["clavicle"].mesh.volume())  # outward still


def test_a_field_of_view_cuts_what_lies_outside_it():
    from dataclasses import replace

    m = replace(draw_member("heldout", 1), fov_diameter_mm=380.0)
    p = {q.name: q for q in chest_parts(m)}
    spine = p["spine"].mesh.bounds()
    ribs = p["thorax"].mesh.bounds()
    centre = np.array([0.5 * (spine[0][0] + spine[1][0]), 0.5 * (ribs[0][1] + ribs[1][1])])
    for name in ("body", "humerus", "humerus_l"):
        r = np.hypot(*(p[name].mesh.vertices[:, :2] - centre).T)
        assert r.max() <= 190.0 + 1e-3, name  # the cylinder is a 192-gon inscribed in the circle


def test_a_field_of_view_is_widened_to_hold_the_target():
    from dataclasses import replace

    m = replace(draw_member("heldout", 1), fov_diameter_mm=100.0)
    tb = np.array([[-57.0, -60.0, -70.0], [57.0, 60.0, 70.0]])
    body = next(q for q in chest_parts(m, target_bounds=tb) if q.name == "body").mesh
    assert body.bounds()[0][0] < tb[0][0] and body.bounds()[1][1] > tb[1][1]


def test_a_phantom_scene_images_its_parts_and_returns_the_bones():
    from probscap.plugins import registry

    scene = scene_from_config(
        {
            "scene": {
                "effects": ["chest"],
                "views": [{"name": "AP", "angle_deg": 0, "image_shape": [64, 64], "pixel_spacing": 3.0}],
            }
        }
    )
    a = scene.render(renderer("mesh"), rng=5, components=("bone",))["AP"]
    b = scene.render(renderer("mesh"), rng=5, components=("bone",))["AP"]
    assert np.array_equal(a.image, b.image) and not np.array_equal(
        a.image, scene.render(renderer("mesh"), rng=6)["AP"].image
    )
    # the bones are part of the line integral; the rest (tissue, lungs, collimator) is not negative
    assert np.all(a.components["bone"] >= 0) and np.all(a.image - a.components["bone"] >= -1e-9)
    member = draw_member("train", 5)
    inner = scene.with_chest(member)
    target = next(o for o in inner.objects if o.name == "scapula")
    assert target.layers == member.bone("scapula")
    exact = registry.select("renderers", "mesh").chords([target.geometry], a.view)[0] > 0
    assert np.array_equal(a.masks["scapula"], exact)


def test_phantom_config_errors():
    with pytest.raises(ConfigError, match="brings its own skeleton"):
        scene_from_config({"scene": {"effects": ["chest", "anatomy"]}})
    with pytest.raises(InputError, match="`mesh` renderer"):
        scene_from_config(
            {"scene": {"effects": ["chest"], "views": [{"name": "AP", "image_shape": [16, 16], "pixel_spacing": 12.0}]}}
        ).render(renderer("numpy"), rng=0)
