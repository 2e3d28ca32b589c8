"""Landmarks: Scalismo landmark JSON I/O, the six scapula landmarks of the dissertation, reliability maths."""

from probscap.core.landmarks.io import SCAPULA_LANDMARKS, Landmark, landmarks_to_array, read_landmarks, write_landmarks
from probscap.core.landmarks.reliability import (
    ReliabilityResult,
    assess_reliability,
    intraclass_correlation,
    precision_level,
)

__all__ = ["Landmark", "SCAPULA_LANDMARKS", "read_landmarks", "write_landmarks", "landmarks_to_array"]
__all__ += ["assess_reliability", "ReliabilityResult", "intraclass_correlation", "precision_level"]
