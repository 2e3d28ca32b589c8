"""Landmarks: Scalismo landmark JSON I/O and the six scapula landmarks of the dissertation."""

from probscap.core.landmarks.io import SCAPULA_LANDMARKS, Landmark, landmarks_to_array, read_landmarks, write_landmarks

__all__ = ["Landmark", "SCAPULA_LANDMARKS", "read_landmarks", "write_landmarks", "landmarks_to_array"]
