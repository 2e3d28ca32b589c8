"""Projective geometry of bi-planar X-rays: views, calibration, triangulation, epipolar geometry."""

from probscap.core.geometry.view import View, load_views, rotation_about_superior, save_views

__all__ = ["View", "load_views", "save_views", "rotation_about_superior"]
