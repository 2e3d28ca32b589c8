"""The domain: meshes, shape models, geometry, scenes and inference. No plugin code, no image I/O."""
