"""Triangle meshes in millimetres: the Mesh record, file I/O and Open3D conversion."""

from probscap.core.mesh.mesh import MESH_SUFFIXES, Mesh, read_mesh, write_mesh
from probscap.core.mesh.metrics import (
    SurfaceMetrics,
    corresponding_distances,
    point_to_surface_distance,
    surface_metrics,
    vertex_distances,
)
from probscap.core.mesh.quality import MeshQualityReport, QualityThresholds, check_mesh

__all__ = ["Mesh", "read_mesh", "write_mesh", "MESH_SUFFIXES"]
__all__ += [
    "SurfaceMetrics",
    "surface_metrics",
    "point_to_surface_distance",
    "vertex_distances",
    "corresponding_distances",
]
__all__ += ["QualityThresholds", "MeshQualityReport", "check_mesh"]
