"""Detection, tracking with re-identification, depth pose, calibration, oracle."""
