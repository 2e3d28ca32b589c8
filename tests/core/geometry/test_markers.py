"""Phantoms and matching their beads to blobs: unknown rotation, hidden beads, false blobs, symmetric phantoms."""

import json

import numpy as np
import pytest

from probscap.core.geometry import View
from probscap.core.geometry.markers import Phantom, load_phantom, match_markers, pose_grid
from probscap.errors import DegenerateGeometryError, InputError


def _pose(yaw, tilt_x=0.0, offset=(0.0, 0.0, 0.0)):
    a, b = np.radians(yaw), np.radians(tilt_x)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
    Rx = np.array([[1.0, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Rx
    T[:3, 3] = offset
    return T


def _views(kind="perspective"):
    kw = dict(kind=kind, image_shape=(900, 900), pixel_spacing=0.4 if kind == "perspective" else 0.35)
    return {"AP": View.from_angle(0, name="AP", **kw), "OBL": View.from_angle(75, name="OBL", **kw)}


def _blobs(view, world, *, hide=(), spurious=0, rng=0):
    """Exact pixels of the visible beads plus random false blobs, shuffled; returns (blobs, bead index of each or
    -1)."""
    gen = np.random.default_rng(rng)
    uv = view.project(world.points)
    keep = np.array([k for k in range(len(world)) if k not in set(hide) and view.contains(uv[k : k + 1])[0]])
    extra = gen.uniform(50, 850, (spurious, 2))
    blobs = np.vstack([uv[keep], extra])
    label = np.concatenate([keep, -np.ones(spurious, dtype=int)])
    order = gen.permutation(len(blobs))
    return blobs[order], label[order]


def test_shipped_phantoms_and_json_round_trip(tmp_path):
    box = load_phantom("box")
    assert len(box) == 8 and box.ids == tuple("12345678")
    np.testing.assert_allclose(np.ptp(box.points, axis=0), [207.0, 89.0, 135.0])  # the dissertation's box
    np.testing.assert_allclose(box.points[0], [-103.5, -44.5, -67.5])  # Table 6.2's point 1: the lower corner
    cyl = load_phantom("cylinder")
    assert len(cyl) == 60 and np.allclose(np.hypot(cyl.points[:, 0], cyl.points[:, 1]), 100.0, atol=1e-3)
    d = np.linalg.norm(cyl.points[:, None] - cyl.points[None], axis=2) + np.eye(len(cyl)) * 1e9
    assert d.min() >= 25.0 - 1e-3
    path = tmp_path / "p.json"
    path.write_text(json.dumps(cyl.to_dict()))
    back = load_phantom(path)
    assert back.ids == cyl.ids and np.array_equal(back.points, cyl.points) and np.array_equal(back.radii, cyl.radii)


@pytest.mark.parametrize(
    "data, message",
    [
        ({"beads": [{"id": "a", "x": 0, "y": 0, "z": 0, "radius_mm": 1}]}, "needs at least 6"),
        ({"beads": [{"id": "a", "x": 0, "y": 0, "z": k, "radius_mm": 1} for k in range(7)]}, "must be distinct"),
        ({"beads": [{"id": str(k), "x": 0, "y": 0, "z": k} for k in range(7)]}, "bead '0' has no radius"),
        ({"units": "cm", "beads": []}, "units must be 'mm'"),
        ({"points": []}, "needs a list 'beads'"),
    ],
)
def test_bad_phantom_files_say_what_is_wrong(tmp_path, data, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=message):
        load_phantom(path)
    with pytest.raises(InputError, match="no such phantom file; give a phantom JSON file or one of box, cylinder"):
        load_phantom(tmp_path / "none.json")


def test_only_rigid_moves():
    with pytest.raises(InputError, match="rigidly"):
        load_phantom("box").transformed(np.diag([2.0, 1.0, 1.0, 1.0]))


def test_pose_grid_starts_at_the_guessed_orientation():
    R = pose_grid(yaw_range_deg=180, tilt_range_deg=5, step_deg=5)
    assert len(R) == 72 * 9
    np.testing.assert_allclose(R[0], np.eye(3))
    np.testing.assert_allclose(np.einsum("hij,hkj->hik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)


@pytest.mark.parametrize("kind", ["perspective", "parallel"])
def test_unknown_rotation_hidden_beads_and_false_blobs(kind):
    cyl = load_phantom("cylinder")
    T = _pose(yaw=-130.0, tilt_x=3.0, offset=(12.0, -25.0, 18.0))
    world = cyl.transformed(T)
    for name, view in _views(kind).items():
        blobs, label = _blobs(view, world, hide=(0, 5, 11, 17, 30), spurious=7, rng=len(name))
        m = match_markers(blobs, cyl, view)
        truth = label[m.blob_index]
        np.testing.assert_array_equal(m.bead_index, truth)  # every match is the right bead
        assert m.n_matched == np.count_nonzero(label >= 0) and len(m.unmatched_blobs) == 7
        assert {"C01", "C06", "C12", "C18", "C31"} <= set(m.hidden)
        # the view maps the phantom's frame onto the image: every bead, hidden ones included, lands where it was imaged
        np.testing.assert_allclose(m.view.project(cyl.points), view.project(world.points), atol=1e-6)
        assert m.ambiguous == 0 and m.calibration.kind == kind
        assert abs(m.pose_rotation_deg - 130.0) < 10.0


def test_a_symmetric_box_keeps_the_labelling_nearest_the_guess():
    box = load_phantom("box")
    world = box.transformed(_pose(yaw=3.0, offset=(5.0, -10.0, 8.0)))
    view = View.from_angle(0, kind="perspective", image_shape=(900, 900), pixel_spacing=0.4, name="AP")
    blobs, label = _blobs(view, world, spurious=3, rng=2)
    m = match_markers(blobs, box, view)
    np.testing.assert_array_equal(m.bead_index, label[m.blob_index])
    assert m.ambiguous >= 1  # turned by 180 degrees about z the box fits as well
    assert m.pose_rotation_deg < 10.0


def test_blobs_of_another_object_do_not_match():
    cyl = load_phantom("cylinder")
    view = _views()["AP"]
    blobs = np.random.default_rng(4).uniform(100, 800, (30, 2))
    with pytest.raises(DegenerateGeometryError, match="no pose of phantom 'bead cylinder' puts 30 of its 60 beads"):
        match_markers(blobs, cyl, view, yaw_range_deg=30)
    with pytest.raises(DegenerateGeometryError, match="3 blob"):
        match_markers(blobs[:3], cyl, view)


def test_a_phantom_made_in_code():
    pts = np.array([[x, y, z] for x in (-50, 50) for y in (-30, 30) for z in (-40, 40)], dtype=float)
    pts[0] += [10.0, 5.0, 0.0]  # break the box's symmetry
    ph = Phantom([f"b{k}" for k in range(8)], pts, 1.0, name="mine")
    view = View.from_angle(20, kind="perspective", image_shape=(600, 600), pixel_spacing=0.5, name="V")
    m = match_markers(view.project(pts)[::-1], ph, view, yaw_range_deg=20)
    np.testing.assert_array_equal(m.bead_index, 7 - m.blob_index)
    assert m.ambiguous == 0
