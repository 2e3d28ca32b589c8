"""Synthetic images with analytically known silhouettes, for the contour tests.

A silhouette is a smooth random star-shaped polygon (dense, 720 vertices);
images are rendered area-averaged (16x16 supersampling), so the exact
boundary is the polygon itself to about 1/32 px.
"""

from __future__ import annotations

import numpy as np


def blob(rng, *, center=(32.0, 32.0), radius=18.0, harmonics=4, amplitude=0.12, n=720) -> np.ndarray:
    """A smooth star-shaped closed polygon (n, 2), (u, v) px, positively oriented."""
    rng = np.random.default_rng(rng)
    theta = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    r = np.ones_like(theta)
    for k in range(2, 2 + harmonics):
        r += amplitude * rng.uniform(0.3, 1.0) / (k - 1) * np.cos(k * theta + rng.uniform(0, 2 * np.pi))
    r *= radius
    # u = cu + r cos, v = cv + r sin: counter-clockwise in (u, v) maths axes = positive shoelace area
    return np.column_stack([center[0] + r * np.cos(theta), center[1] + r * np.sin(theta)])


def irregular_polylines(rng, *, integer: bool = False, min_vertices: int = 1) -> list[np.ndarray]:
    """1-3 closed polylines of 1-300 irregularly spaced vertices (min_vertices at least), (u, v) px in [-60, 260].

    Star-shaped about random centres, with a few lobes; ``integer`` rounds
    the vertices, so many points are equally far from several segments
    (ties). For comparing a fast distance or matching code with a slow one.
    """
    polys = []
    for _ in range(int(rng.integers(1, 4))):
        theta = np.sort(rng.uniform(0, 2 * np.pi, int(rng.integers(min_vertices, 300))))
        r = rng.uniform(3, 60) * (1 + 0.3 * np.sin(int(rng.integers(1, 8)) * theta))
        poly = rng.uniform(0, 200, 2) + np.column_stack([r * np.cos(theta), r * np.sin(theta)])
        polys.append(np.round(poly) if integer else poly)
    return polys


def render(polygons, shape, *, factor=16, inside=1.0, outside=0.0) -> np.ndarray:
    """Area-averaged image (rows, cols) float64 of filled polygons ((M, 2) (u, v) px each)."""
    import cv2

    rows, cols = shape
    fine = np.zeros((rows * factor, cols * factor), dtype=np.uint8)
    shift = 8
    for poly in polygons:
        pts = ((np.asarray(poly) + 0.5) * factor - 0.5) * (1 << shift)
        cv2.fillPoly(fine, [np.round(pts).astype(np.int32).reshape(-1, 1, 2)], 255, lineType=cv2.LINE_8, shift=shift)
    coverage = fine.reshape(rows, factor, cols, factor).mean(axis=(1, 3)) / 255.0
    return outside + (inside - outside) * coverage


def clutter(image, rng, *, ribs=4, rib_level=0.5, noise_sd=0.02, shading=0.3) -> np.ndarray:
    """Add rib-like bright bands, a smooth shading ramp and white noise to an image in [0, 1]."""
    rng = np.random.default_rng(rng)
    rows, cols = image.shape
    v, u = np.mgrid[0:rows, 0:cols].astype(np.float64)
    out = image.copy()
    for _ in range(ribs):
        c = rng.uniform(0, rows)
        curve = c + 0.004 * rows * ((u - cols / 2) / (cols / 8)) ** 2 * rng.uniform(-1, 1)
        width = rng.uniform(0.04, 0.08) * rows
        out += rib_level * np.exp(-0.5 * ((v - curve) / (width / 2)) ** 2)
    out += shading * (u / cols) + shading * 0.5 * (v / rows)
    out += rng.normal(0.0, noise_sd, size=image.shape)
    return out
