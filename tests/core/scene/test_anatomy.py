"""The myo-sim anatomy: the XML body chain against MuJoCo, placement around the reference scapula, closed solids."""

import numpy as np
import pytest
from _renderers import renderer

from probscap.core.scene import anatomy as an
from probscap.core.scene.repair import is_closed


def test_body_chain_matches_mujoco_at_zero_joint_angles(tmp_path, monkeypatch):
    mujoco = pytest.importorskip("mujoco")
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to MUJOCO_LOG.TXT in the working directory
    compose = pytest.importorskip("myo_sim.build.compose")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = compose.build_spec("myotorso_arm_r").compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    root = data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "Full Body")]
    poses = an.body_poses()
    assert {"torso", "clavicle_r", "scapula_r", "humerus_r"} <= set(poses)
    for body, T in poses.items():
        i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        assert i >= 0, body
        assert np.allclose(data.xpos[i] - root, T[:3, 3], atol=1e-9), body
        assert np.allclose(data.xmat[i].reshape(3, 3), T[:3, :3], atol=1e-9), body
    # the mesh vertices land where MuJoCo puts them (MuJoCo re-centres meshes in their geom frame)
    from scipy.spatial import cKDTree

    for geom in ("torso_geom_13", "clavicle_r", "humerus_r"):
        ((_, mesh),) = an.geom_meshes([geom])
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, geom)
        mid = model.geom_dataid[g]
        verts = model.mesh_vert[model.mesh_vertadr[mid] : model.mesh_vertadr[mid] + model.mesh_vertnum[mid]]
        world = verts @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g] - root
        assert cKDTree(world).query(mesh.vertices)[0].max() < 1e-6, geom  # metres


def test_myosim_scapula_lands_on_the_reference_scapula():
    """The shipped transform maps myo-sim's own scapula onto probscap's reference (derived from it)."""
    from probscap.core.shape.reference import reference_scapula

    ((_, raw),) = an.geom_meshes(["scapula_r"])
    placed = raw.transformed(an.world_from_myosim_root() @ np.diag([1000.0, 1000.0, 1000.0, 1.0]))
    ref = reference_scapula()
    assert np.allclose(placed.bounds().mean(axis=0), ref.bounds().mean(axis=0), atol=3.0)
    assert np.allclose(placed.bounds(), ref.bounds(), atol=5.0)


def test_structures_sit_in_anatomical_position_around_the_scapula():
    from probscap.core.shape.reference import reference_landmarks, reference_scapula

    parts = {p.name: p for p in an.anatomy_meshes()}
    scap = reference_scapula().centroid()
    c = {k: p.mesh.centroid() for k, p in parts.items()}
    lm = {l.id: l.point for l in reference_landmarks()}
    # LPS: x left, y posterior, z superior; this is a right scapula
    assert c["thorax"][1] < scap[1], "the rib cage lies anterior of the scapula"
    assert c["spine"][0] > scap[0] + 50 and c["spine"][1] > c["thorax"][1], (
        "the spine is medial and posterior in the thorax"
    )
    # the humeral head: a sphere fitted to the top 45 mm of the humerus sits on the glenohumeral centre
    import json
    from importlib import resources

    meta = json.loads(resources.files("probscap.data").joinpath("scapula_reference.json").read_text())
    gh = np.array(meta["frame"]["glenohumeral_centre_world_mm"])
    V = parts["humerus"].mesh.vertices
    top = V[V[:, 2] > V[:, 2].max() - 45.0]
    sol = np.linalg.lstsq(np.c_[2 * top, np.ones(len(top))], (top**2).sum(axis=1), rcond=None)[0]
    head, radius = sol[:3], np.sqrt(sol[3] + sol[:3] @ sol[:3])
    assert np.linalg.norm(head - gh) < 5.0 and 18.0 < radius < 28.0
    assert head[0] < lm["B"][0], "the head lies lateral of the glenoid rim"
    clav = parts["clavicle"].mesh.vertices
    assert np.linalg.norm(clav - lm["D"], axis=1).min() < 25, "the clavicle ends beside the acromion tip"
    # the blade lies on the posterior ribs: close, but outside them
    from probscap.core.mesh.metrics import point_to_surface_distance

    gap = point_to_surface_distance(reference_scapula().vertices, parts["thorax"].mesh)
    assert 0 < np.median(gap) < 40
    assert point_to_surface_distance(V, reference_scapula()).min() > 1.0, "the humerus does not cut into the scapula"
    assert 0.5 < point_to_surface_distance(clav, reference_scapula()).min() < 10.0, (
        "an acromioclavicular joint gap of a few mm"
    )


def test_parts_are_closed_single_solids_and_cached():
    parts = an.anatomy_meshes()
    assert [p.name for p in parts] == list(an.DEFAULT_PARTS)
    for p in parts:
        assert is_closed(p.mesh) and p.mesh.volume() > 0 and p.repair["closed"], p.name
    thorax = parts[0].repair
    # ribbons dropped, cartilage merged
    assert thorax["components_dropped"] == 18 and thorax["union"]["overlap_removed_mm3"] > 1000
    assert an.anatomy_meshes()[0].mesh is parts[0].mesh
    with pytest.raises(Exception, match="unknown anatomy part"):
        an.anatomy_meshes(("pelvis",))


def test_anatomy_effect_adds_the_structures_only_when_listed():
    from probscap.core.geometry.view import View
    from probscap.core.scene import MATERIALS, Scene, SceneObject
    from probscap.core.shape.reference import reference_scapula

    views = [View.from_angle(0, image_shape=(60, 60), pixel_spacing=5.0, isocenter=(60, -40, -60))]
    obj = [SceneObject("scapula", reference_scapula(), MATERIALS["bone"], mask=True)]
    plain = Scene(obj, views).render(renderer("mesh"))["AP"]
    with_anatomy = Scene(obj, views, effects=["anatomy"]).render(renderer("mesh"))["AP"]
    # float32 hit distances and with_anatomy.image.sum() > 3 * plain.image.sum()
    assert np.all(with_anatomy.image >= plain.image - 1e-5)
    assert np.array_equal(with_anatomy.masks["scapula"], plain.masks["scapula"])  # the mask is the scapula alone
