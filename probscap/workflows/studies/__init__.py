"""Studies: evaluation tables, uncertainty calibration, landmark reliability, calibration reports."""
