"""The scene computes only what it lists: spies on the voxelizer, the effects, the random generator and the renderer."""

from __future__ import annotations

from unittest import mock

import numpy as np
import pytest
from _renderers import renderer
from _scene_helpers import box_mesh, sphere_mesh

from probscap.core.geometry.view import View
from probscap.core.scene import MATERIALS, Scene, SceneObject
from probscap.core.scene import effects as fx
from probscap.core.scene import voxelize as vox
from probscap.core.scene.settings import EFFECTS
from probscap.errors import ConfigError, InputError
from probscap.workflows.config import scene_from_config

# effects that need no myo-sim anatomy (anatomy and soft_tissue are covered with an explicit body below)
SOFT_BODY = {"semi_axes_mm": (60.0, 40.0), "center_mm": (0.0, 0.0), "z_range_mm": (-50.0, 50.0)}


def _objects():
    return [
        SceneObject("ball", sphere_mesh((0, 0, 0), 15.0, subdivisions=3), MATERIALS["bone"], mask=True),
        SceneObject("rod", box_mesh((18, -5, -30), (26, 5, 30)), MATERIALS["water"]),
    ]


def _views():
    return [
        View.from_angle(0, image_shape=(24, 28), pixel_spacing=2.5),
        View.from_angle(90, image_shape=(24, 28), pixel_spacing=2.5),
    ]


def _scene(effects=(), **kw):
    return Scene(_objects(), _views(), effects=effects, **kw)


class SpyRenderer:
    """Wraps a renderer and records which views it was asked for."""

    def __init__(self, inner):
        self.inner = inner
        self.accepts = inner.accepts
        self.name = inner.name
        self.views = []

    def render(self, subject, view):
        self.views.append(view.name)
        return self.inner.render(subject, view)

    def chords(self, meshes, view):
        self.views.append(view.name)
        return self.inner.chords(meshes, view)


def test_homogeneous_meshes_never_voxelize_with_the_mesh_renderer(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("voxelized")

    monkeypatch.setattr(vox, "voxelize_meshes", boom)
    monkeypatch.setattr(vox, "voxelize_mesh", boom)
    out = _scene().render(renderer("mesh"))
    assert set(out) == {"AP", "LAT"} and out["AP"].image.max() > 0


def test_voxel_renderers_voxelize_once_per_scene(monkeypatch):
    calls = []
    real = vox.voxelize_meshes

    def spy(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(vox, "voxelize_meshes", spy)
    scene = _scene(spacing=2.0)
    scene.render(renderer("numpy"))
    scene.render(renderer("numpy"))
    assert len(calls) == 2  # one per mesh object, cached for the second render and both views


def test_no_random_numbers_unless_noise_is_listed():
    rng = mock.Mock(spec=np.random.Generator)
    for effects in ([], ["blur"], ["scatter", "blur"], ["polyenergetic", "scatter", "blur"], ["binary"]):
        _scene(effects).render(renderer("mesh"), rng=rng)
    assert rng.method_calls == [] and rng.mock_calls == []
    # with noise listed the same generator is used
    rng.poisson.side_effect = lambda lam: np.rint(lam).astype(np.int64)
    rng.normal.side_effect = lambda loc, scale, size: np.zeros(size)
    _scene(["noise"]).render(renderer("mesh"), rng=rng)
    assert rng.poisson.call_count == 2 and rng.normal.call_count == 2  # once per view


def test_an_unlisted_view_is_never_rendered():
    from probscap.plugins import registry

    spy = SpyRenderer(registry.select("renderers", "numpy"))
    out = _scene(spacing=2.0).render(spy, views=["LAT"])
    assert list(out) == ["LAT"] and set(spy.views) == {"LAT"}
    with pytest.raises(InputError, match="no view named 'PA'"):
        _scene().render(renderer("mesh"), views=["PA"])


# those two: test_anatomy.py, test_chest.py
@pytest.mark.parametrize("effect", [e for e in EFFECTS if e not in ("anatomy", "chest")])
def test_each_effect_changes_the_image_only_when_listed(effect, monkeypatch):
    params = {"soft_tissue": SOFT_BODY, "blur": {"sigma_mm": 3.0}}
    base = _scene().render(renderer("mesh"), rng=1)["AP"].image
    effects = {effect: params[effect]} if effect in params else [effect]
    listed = _scene(effects).render(renderer("mesh"), rng=1)["AP"].image
    assert not np.allclose(listed, base), effect
    # the effect's function is called only when listed
    names = {
        "soft_tissue": "soft_tissue_chords",
        "polyenergetic": "polyenergetic",
        "scatter": "scatter",
        "blur": "blur",
        "noise": "noise",
        "binary": "binary",
    }
    calls = []
    real = getattr(fx, names[effect])
    monkeypatch.setattr(fx, names[effect], lambda *a, **k: calls.append(1) or real(*a, **k))
    others = [e for e in ("polyenergetic", "scatter", "blur", "noise") if e != effect and not (effect == "binary")]
    _scene(others).render(renderer("mesh"), rng=1)
    assert calls == []
    _scene(effects).render(renderer("mesh"), rng=1)
    assert calls


def test_no_effect_image_is_the_monoenergetic_line_integral():
    from probscap.core.scene.materials import MATERIALS as M

    objs = _objects()
    view = _views()[0]
    out = Scene(objs, [view], energy_kev=50.0).render(renderer("mesh"))["AP"]
    from probscap.plugins import registry

    chords = registry.select("renderers", "mesh").chords([o.geometry for o in objs], view)
    expected = M["bone"].mu(50.0) * chords[0] + M["water"].mu(50.0) * chords[1]
    assert np.allclose(out.image, expected, rtol=1e-12, atol=1e-12)
    assert np.array_equal(out.masks["ball"], chords[0] > 0) and "rod" not in out.masks


def test_binary_gives_the_silhouette_and_masks_are_exact_for_voxel_renderers():
    scene = _scene(["binary"], spacing=1.0)
    mesh_out = scene.render(renderer("mesh"))["AP"]
    assert set(np.unique(mesh_out.image)) == {0.0, 1.0}
    np_out = scene.render(renderer("numpy"), mask_renderer=renderer("mesh"))["AP"]
    # masks by ray casting, whatever renders the image
    assert np.array_equal(np_out.masks["ball"], mesh_out.masks["ball"])


def test_without_a_mask_renderer_a_voxel_scene_tests_pixel_centres_against_the_projected_faces():
    """A pixel centre inside a projected face is a ray that hits the closed mesh: the same mask as ray casting,
    for parallel and perspective views (up to centres exactly on an outline, which these views do not have)."""
    scene = _scene(["binary"], spacing=1.0)
    exact = scene.render(renderer("mesh"))
    fallback = scene.render(renderer("numpy"))
    for name in ("AP", "LAT"):
        assert exact[name].masks["ball"].sum() > 50
        assert np.array_equal(fallback[name].masks["ball"], exact[name].masks["ball"])
    persp = View.from_angle(
        30, kind="perspective", image_shape=(40, 44), pixel_spacing=1.3, isocenter=(0.0, 0.0, 0.0), name="P"
    )
    scene = Scene(_objects(), [persp], effects=["binary"])
    assert np.array_equal(
        scene.render(renderer("numpy"))["P"].masks["ball"], scene.render(renderer("mesh"))["P"].masks["ball"]
    )


def test_a_renderer_without_the_hooks_is_refused_with_what_is_missing():
    class VolumeOnly:
        name, accepts = "half", ("mesh",)

        def render(self, subject, view):
            return np.zeros(view.image_shape)

    with pytest.raises(InputError, match="no `chords` method"):
        _scene().render(VolumeOnly())
    with pytest.raises(InputError, match="renderer object, not 'mesh'"):
        _scene().render("mesh")


def test_soft_tissue_replaces_tissue_with_bone():
    scene = _scene({"soft_tissue": SOFT_BODY})
    out = scene.render(renderer("mesh"))["AP"]
    view = _views()[0]
    body = fx.soft_tissue_body(scene.effects["soft_tissue"])
    tissue = fx.soft_tissue_chords(view, body)
    from probscap.plugins import registry

    chords = registry.select("renderers", "mesh").chords([o.geometry for o in _objects()], view)
    mu_b, mu_w = MATERIALS["bone"].mu(60.0), MATERIALS["water"].mu(60.0)
    expected = mu_b * chords[0] + mu_w * chords[1] + mu_w * np.clip(tissue - chords[0] - chords[1], 0, None)
    assert np.allclose(out.image, expected, rtol=1e-12)


def test_landmarks_are_projected_and_fiducials_rendered():
    lm = {"A": np.array([0.0, 0.0, -14.0]), "B": np.array([5.0, 0.0, 5.0])}
    out = _scene().render(renderer("mesh"), landmarks=lm)["AP"]
    view = _views()[0]
    assert np.allclose(out.landmarks["A"], view.project(lm["A"][None])[0])
    with_fid = Scene(_objects(), _views(), fiducials=True, fiducial_radius_mm=3.0).render(
        renderer("mesh"), landmarks=lm
    )["AP"]
    assert with_fid.image.max() > 20 * out.image.max()


def test_bad_scenes_fail_before_any_work(monkeypatch):
    monkeypatch.setattr(vox, "voxelize_meshes", lambda *a, **k: pytest.fail("worked before failing"))
    with pytest.raises(InputError, match="unknown effect"):
        _scene(["haze"])
    with pytest.raises(InputError, match="misses object 'ball'"):
        Scene(_objects(), [View.from_angle(0, image_shape=(8, 8), pixel_spacing=1.0, isocenter=(0, 0, 400))])
    with pytest.raises(InputError, match="coarser voxel spacing"):
        _scene(spacing=0.05, memory_limit_bytes=2**20).render(renderer("numpy"))
    with pytest.raises(InputError, match="binary"):
        _scene(["binary", "noise"])


def test_with_mesh_replaces_only_that_object():
    scene = _scene()
    bigger = sphere_mesh((0, 0, 0), 20.0, subdivisions=3)
    other = scene.with_mesh("ball", bigger)
    assert other.objects[0].geometry is bigger and scene.objects[0].geometry is not bigger
    assert (
        other.render(renderer("mesh"))["AP"].masks["ball"].sum()
        > scene.render(renderer("mesh"))["AP"].masks["ball"].sum()
    )


TOML = """
[[scene.objects]]
name = "ball"
source = "mesh"
path = "ball.stl"
{extra}

[[scene.views]]
name = "AP"
image_shape = [16, 16]
pixel_spacing = 3.0

[scene]
effects = {effects}
"""


def _write(tmp_path, effects='["blur"]', extra='material = "bone"'):
    sphere_mesh((0, 0, 0), 12.0, subdivisions=2).write(tmp_path / "ball.stl")
    p = tmp_path / "scene.toml"
    p.write_text(TOML.format(effects=effects, extra=extra))
    return p


def test_scene_from_toml(tmp_path):
    scene = scene_from_config(_write(tmp_path))
    assert [v.name for v in scene.views] == ["AP"] and list(scene.effects) == ["blur"]
    img = scene.render(renderer("mesh"))["AP"].image
    assert img.shape == (16, 16) and img.max() > 0
    hu = scene_from_config(_write(tmp_path, extra="hu = 1000.0")).objects[0].material
    assert abs(hu.hu(60.0) - 1000.0) < 1e-9


@pytest.mark.parametrize(
    "effects, extra, match",
    [
        ('["blur", "glare"]', 'material = "bone"', "unknown effect"),
        ('["blur"]', 'material = "unobtainium"', "unknown material"),
        ('["blur"]', 'material = "bone"\nhu = 500.0', "only one of"),
        ('["blur"]', 'colour = "red"', "unknown key"),
    ],
)
def test_bad_toml_names_the_key(tmp_path, effects, extra, match):
    with pytest.raises(ConfigError, match=match):
        scene_from_config(_write(tmp_path, effects=effects, extra=extra))


def test_a_nifti_ct_object_renders_like_the_mesh_it_came_from(tmp_path):
    """A HU volume (a bone block in air) and the same block as a mesh of that CT number agree."""
    from _scene_helpers import box_volume

    from probscap.core.scene.volume_io import write_volume

    lo, hi = np.array([-10.0, -6.0, -8.0]), np.array([12.0, 6.0, 9.0])
    frac = box_volume(lo, hi, 0.5)
    write_volume(frac.with_data(-1000.0 + 2000.0 * frac.data, unit="HU"), tmp_path / "ct.nii.gz")
    box_mesh(lo, hi).write(tmp_path / "block.stl")
    text = (
        '[scene]\neffects = []\n\n'  # plain line integrals (the [scene] default is the binary silhouette)
        '[[scene.objects]]\nname = "ct"\nsource = "volume"\npath = "ct.nii.gz"\n\n'
        '[[scene.views]]\nname = "OBL"\nangle_deg = 30\nimage_shape = [20, 20]\npixel_spacing = 2.0\n'
    )
    (tmp_path / "ct.toml").write_text(text)
    (tmp_path / "mesh.toml").write_text(
        text.replace('source = "volume"\npath = "ct.nii.gz"', 'source = "mesh"\npath = "block.stl"\nhu = 1000.0')
    )
    from_ct = scene_from_config(tmp_path / "ct.toml")
    with pytest.raises(InputError, match="voxel volume.*accepts. lists .volume"):
        from_ct.render(renderer("mesh"))
    a = from_ct.render(renderer("numpy"))["OBL"].image
    # HU -> water/bone split -> line integrals: mu is linear in HU, so this is mu(1000 HU) times the occupancy's
    # integral
    from probscap.core.scene.materials import Material
    from probscap.plugins import registry

    direct = Material.from_hu(1000.0).mu(60.0) * registry.select("renderers", "numpy").render(frac, from_ct.views[0])
    assert np.allclose(a, direct, rtol=1e-6, atol=1e-9)
    b = scene_from_config(tmp_path / "mesh.toml").render(renderer("mesh"))["OBL"].image
    # the block's edges smeared over a 0.5 mm voxel, on 2 mm pixels
    assert np.linalg.norm(a - b) / np.linalg.norm(b) < 0.05
    poly = ["polyenergetic"]
    pa = Scene(from_ct.objects, from_ct.views, effects=poly).render(renderer("numpy"))["OBL"].image
    pb = (
        Scene(scene_from_config(tmp_path / "mesh.toml").objects, from_ct.views, effects=poly)
        .render(renderer("mesh"))["OBL"]
        .image
    )
    assert np.linalg.norm(pa - pb) / np.linalg.norm(pb) < 0.05
