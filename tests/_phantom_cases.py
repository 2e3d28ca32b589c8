"""A rendered bead phantom shared by the calibration tests: the cylinder turned and moved, strays, quantum noise."""

import functools

import numpy as np
from _renderers import renderer
from _scene_helpers import box_mesh, sphere_mesh

from probscap.core.geometry import View
from probscap.core.geometry.markers import Phantom, load_phantom
from probscap.core.scene import Scene
from probscap.core.scene.materials import Material, material
from probscap.core.scene.scene import SceneObject

HIDDEN = (2, 9, 21)  # beads left out of the rendered phantom (lost, or hidden by metal)
# steel balls that are no bead
STRAYS = [(40.0, -20.0, 60.0), (-30.0, 30.0, -70.0), (0.0, 0.0, 95.0), (55.0, 10.0, -10.0)]


def _pose(yaw_deg, offset):
    a = np.radians(yaw_deg)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = offset
    return T


@functools.cache
def rendered():
    """The bead cylinder turned by 40 degrees and moved, around a water body with a bone, among stray steel balls,
    with quantum noise."""
    cyl = load_phantom("cylinder")
    world = cyl.transformed(_pose(40.0, (10.0, -15.0, 12.0)))
    keep = [k for k in range(len(cyl)) if k not in HIDDEN]
    shown = Phantom([world.ids[k] for k in keep], world.points[keep], world.radii[keep], name="shown")
    steel = Material.from_mu(0.9, 60.0, name="steel")
    objects = [
        SceneObject("body", box_mesh((-60, -50, -90), (60, 50, 90)), material("water")),
        SceneObject("bone", sphere_mesh((10, 5, -20), 25.0, subdivisions=3), material("bone")),
    ]
    objects += [SceneObject(f"stray{k}", sphere_mesh(c, 1.0, subdivisions=2), steel) for k, c in enumerate(STRAYS)]
    views = {
        n: View.from_angle(a, kind="perspective", image_shape=(720, 720), pixel_spacing=0.4, name=n)
        for n, a in (("AP", 0), ("LAT", 90))
    }
    out = Scene(objects, list(views.values()), effects=["noise"], phantom=shown).render(renderer("mesh"), rng=0)
    assert out["AP"].markers.keys() == set(shown.ids)
    # what the user knows beforehand: roughly the angles and distances, not the phantom's pose
    guesses = {
        n: View.from_angle(
            a,
            kind="perspective",
            image_shape=(720, 720),
            pixel_spacing=0.4,
            source_to_isocenter=950.0,
            source_to_detector=1200.0,
            name=n,
        )
        for n, a in (("AP", 2.0), ("LAT", 88.0))
    }
    return cyl, world, views, {n: rv.image for n, rv in out.items()}, guesses
