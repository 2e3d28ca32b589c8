"""Triangle meshes in millimetres: the Mesh record, file I/O and Open3D conversion."""

from probscap.core.mesh.mesh import MESH_SUFFIXES, Mesh, read_mesh, write_mesh

__all__ = ["Mesh", "read_mesh", "write_mesh", "MESH_SUFFIXES"]
