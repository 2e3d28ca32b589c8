"""Projective geometry of bi-planar X-rays: views, calibration, triangulation, epipolar geometry, pose search."""

from probscap.core.geometry.calibration import CalibrationResult, dlt_calibrate
from probscap.core.geometry.epipolar import (
    epipolar_distances,
    epipolar_lines,
    epipoles,
    fundamental_8point,
    fundamental_affine,
    fundamental_from_views,
    is_affine_fundamental,
    point_line_distance,
)
from probscap.core.geometry.frames import DEFAULT_BOX_SIZE, CalibrationFrame, box_corners
from probscap.core.geometry.pose_search import PoseSearchResult, search_pose
from probscap.core.geometry.triangulation import (
    Triangulation,
    point_covariance,
    projection_jacobians,
    reprojection_errors,
    triangulate,
)
from probscap.core.geometry.view import View, as_view, load_views, rotation_about_superior, save_views

__all__ = [
    "View",
    "as_view",
    "load_views",
    "save_views",
    "rotation_about_superior",
    "CalibrationResult",
    "dlt_calibrate",
    "CalibrationFrame",
    "box_corners",
    "DEFAULT_BOX_SIZE",
    "Triangulation",
    "triangulate",
    "reprojection_errors",
    "point_covariance",
    "projection_jacobians",
    "fundamental_from_views",
    "fundamental_8point",
    "fundamental_affine",
    "is_affine_fundamental",
    "epipolar_lines",
    "point_line_distance",
    "epipolar_distances",
    "epipoles",
    "search_pose",
    "PoseSearchResult",
]
