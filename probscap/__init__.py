"""probscap: posterior 3D scapula shapes from bi-planar X-rays.

``import probscap`` loads numpy and scipy only. The names below are imported
on first use, and torch, OpenCV, Open3D, pyopencl and matplotlib load only
inside the plugins and functions that need them.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: Public name -> "module:attribute", imported on first access.
_LAZY = {
    "load_config": "probscap.workflows.config:load_config",
    "Config": "probscap.workflows.config:Config",
    "View": "probscap.core.geometry:View",
    "Scene": "probscap.core.scene:Scene",
    "open_dataset": "probscap.core.dataset:open_dataset",
    "load_model": "probscap.plugins.models:load_model",
    "build_model": "probscap.workflows.build_model:build_model",
    "LowRankGP": "probscap.core.shape:LowRankGP",
    "reconstruct": "probscap.workflows.reconstruct:reconstruct",
    "Reconstruction": "probscap.core.pipeline:Reconstruction",
    "read_radiograph": "probscap.workflows.inputs.dicom:read_radiograph",
    "Radiograph": "probscap.workflows.inputs.dicom:Radiograph",
    "nominal_views": "probscap.workflows.inputs.geometry:nominal_views",
    "load_reconstruction": "probscap.workflows.reports.reconstruction:load_reconstruction",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str):
    target = _LAZY.get(name)
    if target is None:
        raise AttributeError(f"module 'probscap' has no attribute {name!r}")
    module_name, attr = target.split(":")
    value = getattr(importlib.import_module(module_name), attr)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
