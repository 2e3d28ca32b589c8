"""Landmarks: Scalismo landmark JSON I/O and the six scapula landmarks of the dissertation."""

from probscap.core.landmarks.io import SCAPULA_LANDMARKS, Landmark, landmarks_to_array, read_landmarks, write_landmarks
from probscap.core.landmarks.reliability import ReliabilityResult, intraclass_correlation, landmark_reliability, precision_level

__all__ = ["Landmark", "SCAPULA_LANDMARKS", "read_landmarks", "write_landmarks", "landmarks_to_array"]
__all__ += ["landmark_reliability", "ReliabilityResult", "intraclass_correlation", "precision_level"]
