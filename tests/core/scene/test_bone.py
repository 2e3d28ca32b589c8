"""The layered bone model: cortical shell + trabecular interior, along rays and on voxels, against closed forms."""

import numpy as np
import pytest
from _renderers import renderer
from _scene_helpers import box_chords, box_mesh, sphere_chords, sphere_mesh

from probscap.core.geometry import View
from probscap.core.scene import Scene, SceneObject
from probscap.core.scene.bone import CORTICAL_HU, LayeredBone, layered_volume, shell_fractions
from probscap.core.scene.materials import MATERIALS, Material, mu_to_hu, mu_water
from probscap.core.scene.volume import Volume
from probscap.plugins import registry


def test_cortical_hu_is_icru_cortical_bone_at_60_kev():
    assert float(mu_to_hu(MATERIALS["bone"].mu(60.0), 60.0)) == pytest.approx(CORTICAL_HU, abs=1.0)
    b = LayeredBone.from_hu(density_scale=0.5)
    assert b.cortical.hu(60.0) == pytest.approx(0.5 * CORTICAL_HU, rel=1e-9) and b.trabecular.hu(60.0) == pytest.approx(
        125.0, rel=1e-9
    )


@pytest.mark.parametrize("angle", [0.0, 35.0])
def test_shell_along_rays_is_exact_for_a_slab(angle):
    r = registry.select("renderers", "mesh")
    t = 1.0
    view = View.from_angle(angle, image_shape=(9, 9), isocenter=(0.0, 0.0, 0.0))
    c = np.cos(np.radians(angle))
    for T in (6.0, 1.5):  # thicker and thinner than the two shells together
        slab = box_mesh((-60.0, -T / 2, -60.0), (60.0, T / 2, 60.0))
        chord, shell = r.shell_chords([slab], view, t)
        assert chord[0, 4, 4] == pytest.approx(T / c, rel=1e-5)
        # planar faces: t / cos at entry and at exit, or all of the chord where the slab is thinner than 2 t
        assert shell[0, 4, 4] == pytest.approx(min(T, 2 * t) / c, rel=1e-5)


def test_shell_along_rays_of_a_sphere_integrates_to_its_closed_form():
    # rays at impact b: chord 2w (w = sqrt(R^2 - b^2)), shell min(2w, 2 t R / w); integrated over the disc:
    # 4 pi t R^2 - (8 pi / 3) (t R)^1.5 (the sphere's shell volume, 4 pi (t R^2 - t^2 R + t^3 / 3), is 10 % more)
    R, t, px = 20.0, 1.0, 0.15
    view = View.from_angle(0.0, image_shape=(300, 300), pixel_spacing=px, isocenter=(0.0, 0.0, 0.0))
    _, shell = registry.select("renderers", "mesh").shell_chords([sphere_mesh((0, 0, 0), R, 6)], view, t)
    want = 4 * np.pi * t * R**2 - 8 * np.pi / 3 * (t * R) ** 1.5
    # the icosphere (subdivision 6) lies within 0.02 % of the sphere's radius; pixel sampling of the rim: 0.3 %
    assert shell.sum() * px**2 == pytest.approx(want, rel=5e-3)


def test_shell_fractions_of_a_grid_aligned_box_are_exact():
    b = box_mesh((-10.0, -10.0, -10.0), (10.0, 10.0, 10.0))  # faces on voxel boundaries
    inside, shell = shell_fractions(
        b, origin=np.full(3, -11.5), shape=(24, 24, 24), spacing=(1.0, 1.0, 1.0), thickness_mm=1.0, fine_mm=0.5
    )
    assert inside.sum() == 20**3 and shell.sum() == 20**3 - 18**3
    assert set(np.unique(shell)) == {0.0, 1.0} and np.all(shell <= inside)
    thin = box_mesh((-10.0, -0.75, -10.0), (10.0, 0.75, 10.0))  # 1.5 mm: cortical through and through
    inside, shell = shell_fractions(
        thin, origin=(-11.5, -2.875, -11.5), shape=(24, 24, 24), spacing=(1.0, 0.25, 1.0), thickness_mm=1.0
    )
    assert np.array_equal(inside, shell) and inside.sum() * 0.25 == pytest.approx(20 * 20 * 1.5)


def test_shell_fractions_of_a_sphere_hold_its_shell_volume():
    R, t = 20.0, 1.0
    inside, shell = shell_fractions(
        sphere_mesh((0.1, 0.2, 0.3), R, 6),
        origin=np.full(3, -22.5),
        shape=(46, 46, 46),
        spacing=(1.0, 1.0, 1.0),
        thickness_mm=t,
        fine_mm=0.25,
    )
    assert inside.sum() == pytest.approx(4 / 3 * np.pi * R**3, rel=1e-3)  # parity voxelization at 0.25 mm
    # depths to the nearest exact surface point; shell membership sampled every 0.25 mm across a 1 mm shell: ~1 %
    assert shell.sum() == pytest.approx(4 * np.pi * (t * R**2 - t**2 * R + t**3 / 3), rel=0.02)


def test_layered_box_looks_the_same_to_the_mesh_and_the_voxel_renderers():
    lo, hi = (-12.0, -6.0, -15.0), (12.0, 6.0, 15.0)
    bone = LayeredBone.from_hu(thickness_mm=1.0)
    obj = SceneObject("bone", box_mesh(lo, hi), MATERIALS["bone"], mask=True, layers=bone)
    view = View.from_angle(0.0, image_shape=(40, 40), isocenter=(0.2, 0.0, 0.3))
    box = np.array([[-16.0, -10.0, -19.0], [16.0, 10.0, 19.0]])
    a = Scene([obj], [view], box=box, spacing=1.0).render(renderer("mesh"))["AP"].image
    b = Scene([obj], [view], box=box, spacing=1.0).render(renderer("numpy"))["AP"].image
    chord = box_chords(view, lo, hi)
    mu_c, mu_t = bone.cortical.mu(60.0), bone.trabecular.mu(60.0)
    exact = np.where(chord > 0, mu_c * 2.0 + mu_t * (chord - 2.0), 0.0)  # 12 mm deep: two 1 mm shells
    inner = (np.abs(np.arange(40) - 19.5)[:, None] < 13) & (np.abs(np.arange(40) - 19.5)[None, :] < 10)
    assert np.allclose(a[inner], exact[inner], rtol=1e-5)
    assert np.allclose(b[inner], exact[inner], rtol=1e-5)


def test_a_bone_put_into_a_ct_takes_the_place_of_its_tissue():
    # a water CT (0 HU) with a solid-bone sphere put into it: the image is the water, less the water the sphere
    # displaces, plus the sphere's bone; integrated over the AP image that is sum_voxels delta_mu * voxel volume
    n, sp = 40, 1.0
    ct = Volume(np.zeros((n, n, n), dtype=np.float32), (sp, sp, sp), np.full(3, -19.5), unit="HU")
    R = 8.0
    ball = SceneObject("ball", sphere_mesh((0.3, -0.2, 0.1), R, 5), MATERIALS["bone"], mask=True)
    view = View.from_angle(0.0, image_shape=(n, n), isocenter=(0.0, 0.0, 0.0))
    scene = Scene([SceneObject("ct", ct, None, role="ct"), ball], [view])
    rv = scene.render(renderer("numpy"))["AP"]
    mw, mb = float(mu_water(60.0)), float(MATERIALS["bone"].mu(60.0))
    vol = 4 / 3 * np.pi * R**3
    water = mw * n**3 * sp**3
    # parity voxelization with 2 sub-voxels per axis on the 1 mm grid: the sphere's volume to about 1 %
    assert rv.image.sum() * sp**2 == pytest.approx(water + (mb - mw) * vol, rel=0.01 * (mb - mw) * vol / water)
    # the mask is the inserted mesh's exact silhouette, whichever renderer made the image
    assert np.array_equal(rv.masks["ball"], registry.select("renderers", "mesh").chords([ball.geometry], view)[0] > 0)
    assert np.count_nonzero(rv.masks["ball"]) == pytest.approx(
        np.count_nonzero(sphere_chords(view, (0.3, -0.2, 0.1), R) > 0), abs=4
    )


def test_layered_volume_mixes_bone_and_tissue_by_partial_volume():
    bone = LayeredBone.from_hu(thickness_mm=1.0)
    ct = Volume(np.full((24, 24, 24), 40.0, dtype=np.float32), (1.0, 1.0, 1.0), np.full(3, -11.5), unit="HU")
    out = layered_volume(box_mesh((-10.0, -10.0, -10.0), (10.0, 10.0, 10.0)), bone, ct)
    hc, ht = bone.cortical.hu(60.0), bone.trabecular.hu(60.0)
    # voxel volumes: 18^3 trabecular, 20^3 - 18^3 cortical, the rest tissue
    assert out.data.astype(np.float64).sum() == pytest.approx(
        18**3 * ht + (20**3 - 18**3) * hc + (24**3 - 20**3) * 40.0, rel=1e-5
    )
    assert out.data[0, 0, 0] == 40.0 and out.data[12, 12, 12] == pytest.approx(ht, rel=1e-5)


def test_scene_bone_model_layers_every_bone():
    view = View.from_angle(0.0, image_shape=(30, 30), isocenter=(0.0, 0.0, 0.0))
    objs = [
        SceneObject("bone", box_mesh((-5, -5, -5), (5, 5, 5)), MATERIALS["bone"], mask=True),
        SceneObject("soft", box_mesh((6, -5, -5), (12, 5, 5)), Material("soft", {"water": 1.0})),
    ]
    solid = Scene(objs, [view]).render(renderer("mesh"))["AP"].image
    layered = Scene(objs, [view], bone_model="layered").render(renderer("mesh"))["AP"].image
    assert np.allclose(solid[:, 22:], layered[:, 22:])  # not bone: untouched
    b = LayeredBone.from_hu()
    assert layered[15, 15] == pytest.approx(float(b.cortical.mu(60.0)) * 2 + float(b.trabecular.mu(60.0)) * 8, rel=1e-5)
    assert solid[15, 15] == pytest.approx(float(MATERIALS["bone"].mu(60.0)) * 10, rel=1e-5)
