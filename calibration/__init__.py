"""Per-camera crop calibration and the camera-to-robot check. Installed as ``ihvs.calibration``."""
