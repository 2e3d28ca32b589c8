"""Clinical inputs: DICOM radiographs, views from their geometry tags, and images of any format for reconstruction."""

from probscap.workflows.inputs.dicom import ACCEPTED_MODALITIES, Radiograph, is_dicom, read_radiograph, tag_name
from probscap.workflows.inputs.geometry import (
    NOMINAL_SD,
    geometry_markdown,
    nominal_geometry_cost,
    nominal_view,
    nominal_views,
)
from probscap.workflows.inputs.reconstruction import (
    ReconstructionInputs,
    read_image,
    read_inputs,
    write_geometry_report,
)

__all__ = [
    "Radiograph",
    "read_radiograph",
    "is_dicom",
    "tag_name",
    "ACCEPTED_MODALITIES",
    "nominal_view",
    "nominal_views",
    "nominal_geometry_cost",
    "geometry_markdown",
    "NOMINAL_SD",
    "read_image",
    "read_inputs",
    "ReconstructionInputs",
    "write_geometry_report",
]
