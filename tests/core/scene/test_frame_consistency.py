"""The reference scapula's world frame and the anatomy placement agree.

scripts/derive_reference_scapula.py composed the myo-sim body chain with its
own small parser when it placed the reference in the world; the anatomy
effect composes the same chain with probscap.core.scene.anatomy (tested
against MuJoCo). The two must give the same scapula pose, or the thorax,
clavicle and humerus would be misplaced around the scapula.
"""

import numpy as np

from probscap.core.scene.anatomy import body_poses
from probscap.core.shape.reference import reference_metadata


def test_scapula_body_pose_matches_the_anatomy_chain():
    frame = reference_metadata()["frame"]
    stored = np.asarray(frame["T_myosim_root_from_scapula_body_m"], dtype=float)
    composed = body_poses()["scapula_r"]
    # both compose the same XML numbers: agreement to rounding
    assert np.max(np.abs(stored - composed)) < 1e-12
