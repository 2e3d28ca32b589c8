"""Truths from outside a model: the bump field, the synthetic families, and the held-out OpenSim scapula."""

import _reconstruction_cases as rc
import numpy as np
import pytest

from probscap.core.shape.out_of_model import FAMILIES, bump_field, opensim_scapula, out_of_model_shape, rigid_icp
from probscap.errors import InputError


def test_bump_field_closed_form():
    X = np.array([[0.0, 0, 0], [10.0, 0, 0], [0, 20.0, 0]])
    u = bump_field(X, [[0.0, 0, 0]], [[0.0, 0, 5.0]], [10.0])
    assert np.allclose(u[:, 2], 5.0 * np.exp([0.0, -0.5, -2.0]), rtol=1e-14) and np.all(u[:, :2] == 0)
    with pytest.raises(InputError, match="positive widths"):
        bump_field(X, [[0.0, 0, 0]], [[0.0, 0, 5.0]], [0.0])


@pytest.mark.parametrize("family", ["kernel", "bumps", "proportions"])
def test_synthetic_families_are_reproducible_out_of_model_and_in_correspondence(family):
    model = rc.small_model()
    a, b = out_of_model_shape(family, model, 3), out_of_model_shape(family, model, 3)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices) and a.info == b.info
    assert not np.array_equal(a.mesh.vertices, out_of_model_shape(family, model, 4).mesh.vertices)
    assert np.array_equal(a.mesh.faces, model.reference.faces)
    assert sorted(a.landmarks) == sorted(model.landmark_ids)
    assert all(np.array_equal(p, a.mesh.vertices[model.landmark_ids[k]]) for k, p in a.landmarks.items())
    # out of the model: its best fit by the model (least-squares coefficients) leaves a residual (this small model has
    # stretches, so part of a proportion change is in it; the default scapula model's are 3.5 %, the family's 8-15 %)
    fit = model.instance_points(model.coefficients(a.mesh))
    assert np.sqrt(np.mean(np.sum((fit - a.mesh.vertices) ** 2, axis=1))) > 0.3


def test_bumps_sit_at_the_processes_and_superior_angle():
    model = rc.small_model()
    s = out_of_model_shape("bumps", model, 0)
    assert set(s.info["sites"]) <= {"C", "D", "E"} and all(3.0 <= a <= 10.0 for a in s.info["amplitude_mm"])
    assert all(8.0 <= w <= 14.0 for w in s.info["width_mm"])
    # the largest strain of a bump stays below 1: the surface cannot fold
    assert max(a / (w * np.sqrt(np.e)) for a, w in zip(s.info["amplitude_mm"], s.info["width_mm"])) < 1.0


def test_unknown_family_is_named():
    with pytest.raises(InputError, match="kernel, bumps, proportions, opensim"):
        out_of_model_shape("femur", rc.small_model(), 0)
    assert FAMILIES == ("kernel", "bumps", "proportions", "opensim")


def test_rigid_icp_recovers_a_rigid_motion():
    from scipy.spatial.transform import Rotation

    from probscap.core.shape import similarity_matrix

    mesh = rc.tilted_ellipsoid(2)
    T = similarity_matrix(Rotation.from_rotvec([0.1, -0.2, 0.15]).as_matrix(), [3.0, -2.0, 5.0])
    moved = mesh.transformed(T)
    T_hat, err = rigid_icp(mesh, moved, starts=2, iterations=80)
    assert err < 1e-6 and np.abs(T_hat - T).max() < 1e-5


@pytest.mark.slow
def test_the_opensim_scapula_is_a_closed_right_scapula_near_the_reference():
    from probscap.core.mesh.metrics import surface_metrics
    from probscap.core.scene.repair import is_closed
    from probscap.core.shape.reference import reference_scapula

    ref = reference_scapula()
    bone = opensim_scapula(ref)
    assert bone.n_vertices == 799 and is_closed(bone) and bone.volume() > 0
    asd = surface_metrics(bone, ref).average_surface_distance
    assert 2.0 < asd < 5.0  # another person's scapula, aligned: millimetres apart, not centimetres
    extent = np.ptp(bone.vertices, axis=0)
    assert np.all((80.0 < extent) & (extent < 180.0))  # mm, not m
    # the reference's handedness: its mirror image fits the reference worse
    mirrored = type(bone)(bone.vertices * [-1.0, 1.0, 1.0], bone.faces[:, ::-1])
    T, _ = rigid_icp(mirrored, ref, starts=4, iterations=40)
    assert surface_metrics(mirrored.transformed(T), ref).average_surface_distance > asd + 0.5
