"""Camera intrinsics and poses: calibration files, pose files, COLMAP."""
