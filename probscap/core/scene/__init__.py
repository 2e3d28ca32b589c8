"""What is imaged: objects with materials, views, effects; voxel volumes.

``Scene.render(renderer)`` renders with any renderer object (the
``probscap.renderers`` plugins); ``probscap simulate``
(:mod:`probscap.workflows.simulate`) makes data sets of scenes and
:func:`probscap.core.dataset.open_dataset` reads them.
"""

from probscap.core.scene.materials import MATERIALS, Material, kvp_spectrum
from probscap.core.scene.scene import RenderedView, Scene, SceneObject, model_box
from probscap.core.scene.volume import Volume
from probscap.core.scene.volume_io import read_volume, write_volume
from probscap.core.scene.voxelize import occupancy_to_hu, voxelize_meshes

__all__ = [
    "Scene",
    "SceneObject",
    "RenderedView",
    "Volume",
    "Material",
    "MATERIALS",
    "kvp_spectrum",
    "model_box",
    "read_volume",
    "write_volume",
    "voxelize_meshes",
    "occupancy_to_hu",
]
