"""Contour detectors, correspondence methods and the registry that finds every plugin."""

__all__ = ["registry"]
