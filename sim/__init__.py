"""The simulated cell (MuJoCo) and fakes of the device interfaces. Installed as ``ihvs.sim``."""

import os

# Offscreen rendering on machines without a display: EGL (Mesa llvmpipe on CPU-only machines).
# Set before mujoco is imported anywhere; a user's own MUJOCO_GL wins.
os.environ.setdefault("MUJOCO_GL", "egl")
