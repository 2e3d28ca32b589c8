"""What is imaged: objects with materials, views, effects; voxel volumes; the simulated data sets.

``Scene`` renders through any ``probscap.renderers`` plugin; ``simulate`` and
``open_dataset`` (in :mod:`probscap.core.scene.dataset`) make and read the
data sets of ``probscap simulate``.
"""

from probscap.core.scene.dataset import open_dataset, simulate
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
    "simulate",
    "open_dataset",
]
