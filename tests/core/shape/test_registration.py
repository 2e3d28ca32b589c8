"""GP registration recovers known deformations; pre-alignment recovers similarities and tells the sides apart."""

import functools

import numpy as np
import pytest
from _bones import bumpy, normal_warp, small_scapula
from scipy.spatial.transform import Rotation

from probscap.core.mesh import Mesh, surface_metrics
from probscap.core.shape.alignment import similarity_matrix
from probscap.core.shape.registration import (
    default_levels,
    handedness,
    prealign,
    register,
    registration_models,
)
from probscap.errors import InputError


@functools.cache
def _setup():
    ref = bumpy(3)
    levels = default_levels(ref)
    return ref, levels, registration_models(ref, levels)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_registration_recovers_a_known_smooth_deformation(seed):
    """The target: a finer tessellation (2,562 vertices) of the same surface moved by a smooth field along its normals.

    Vertex by vertex the registered reference may differ from the truth by
    (a) the part of the field the levels' low-rank kernels cannot express
    (its residual after projection on all levels' bases) and (b) the
    discretisation: the coarse reference's flat triangles must pass through
    the fine target, which moves a vertex by at most the Hausdorff distance
    H between the two tessellations of the undeformed surface (on average
    by less than half of it). So the RMS error must stay within residual +
    H/2, and the largest within residual + 2 H (a vertex on a crease of
    the coarse mesh can be pulled from both sides).
    """
    ref, levels, models = _setup()
    fine = bumpy(4)
    H = surface_metrics(ref, fine).hausdorff
    u = normal_warp(ref, seed=seed, amplitude=2.5)
    target = fine.copy(vertices=fine.vertices + normal_warp(fine, seed=seed, amplitude=2.5))
    Q, _ = np.linalg.qr(np.hstack([m.basis for m in models]))
    r = (u.reshape(-1) - Q @ (Q.T @ u.reshape(-1))).reshape(-1, 3)
    res = register(ref, target, levels=levels, models=models)
    err = np.linalg.norm(res.mesh.vertices - (ref.vertices + u), axis=1)
    assert np.sqrt(np.mean(np.sum(u**2, axis=1))) > 3 * H  # the field is much larger than the tolerance
    assert np.sqrt(np.mean(err**2)) <= np.sqrt(np.mean(np.sum(r**2, axis=1))) + 0.5 * H
    assert err.max() <= np.linalg.norm(r, axis=1).max() + 2 * H
    assert res.mean_distance <= H and np.array_equal(res.mesh.faces, ref.faces)


def test_identical_layout_registers_exactly_to_itself():
    ref, levels, models = _setup()
    res = register(ref, ref, levels=levels, models=models, symmetric=False)
    assert np.abs(res.mesh.vertices - ref.vertices).max() < 1e-9


def test_outliers_beyond_max_distance_are_rejected():
    """A target far away (100 mm) gives no pair within 5 mm: a clear error, not a wild fit."""
    ref, levels, models = _setup()
    far = ref.transformed(similarity_matrix(np.eye(3), [100.0, 0, 0]))
    with pytest.raises(Exception, match="closest-point pairs within 5 mm"):
        register(ref, far, levels=levels, models=models, max_distance=5.0)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_prealign_recovers_a_known_similarity(seed):
    """The reference scapula posed and scaled, decimated to another layout: the similarity comes back.

    Tolerances: the decimated surface lies within about 0.3 mm of the
    original, which on a bone of 50 mm RMS radius allows rotations of a few
    milliradians and scale errors of a few parts per thousand.
    """
    ref = small_scapula(1600)
    R = Rotation.random(random_state=seed).as_matrix()
    s = [0.85, 1.2][seed]
    T = similarity_matrix(R, np.random.default_rng(seed).normal(0, 80.0, 3), s)
    moved = small_scapula(1000).transformed(T)  # another layout of the same bone, posed
    pa = prealign(ref, moved, mirror="check", rng=seed)
    back = pa.transform @ T  # should be the identity
    scale = np.cbrt(np.linalg.det(back[:3, :3]))
    angle = Rotation.from_matrix(back[:3, :3] / scale).magnitude()
    assert not pa.mirrored
    assert abs(scale - 1) < 0.01 and angle < 0.01 and np.linalg.norm(back[:3, 3]) < 1.0
    assert pa.size_ratio == pytest.approx(s, rel=0.02) and pa.distance < 0.5


def test_handedness_flips_under_a_mirror_and_not_under_a_rotation():
    from probscap.core.mesh.metrics import sample_surface

    pts = sample_surface(small_scapula(1000), 4000, rng=0)
    s0, c0 = handedness(pts)
    s1, c1 = handedness(pts * [-1.0, 1.0, 1.0])
    s2, _ = handedness(pts @ Rotation.from_euler("xyz", [30, 50, -70], degrees=True).as_matrix().T)
    assert s1 == -s0 and s2 == s0 and c0 == pytest.approx(c1) and c0 > 0.1


@pytest.mark.slow
def test_a_bone_of_the_other_side_is_refused_or_mirrored():
    ref = small_scapula(1000)
    bone = small_scapula(1600)
    other = Mesh(bone.vertices * [-1.0, 1.0, 1.0], bone.faces[:, ::-1])  # a left scapula
    with pytest.raises(InputError, match=r"left\.stl: .*other side.*--mirror auto"):
        prealign(ref, other, mirror="check", name="left.stl")
    pa = prealign(ref, other, mirror="auto")
    assert pa.mirrored and pa.distance < 0.5
    assert np.linalg.det(pa.transform[:3, :3]) < 0  # the mirror is part of the transform


def test_a_wildly_different_size_is_refused_with_the_unit_hint():
    ref = bumpy(3)
    in_metres = bumpy(3).copy(vertices=bumpy(3).vertices / 1000.0)
    with pytest.raises(InputError, match=r"bone\.stl: .*0\.000997 times the reference.*units='m'"):
        prealign(ref, in_metres, name="bone.stl")
