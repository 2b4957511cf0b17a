"""How far the scene moved between two frames of a tool camera, by phase correlation.

A camera on the tool also sees things that move with it (the tool, a held product). They stay
put in the image while the scene moves, and put a second correlation peak at zero shift; plain
``cv2.phaseCorrelate`` returns whichever peak is higher. This module removes the zero peak and
finds the strongest one away from zero, so the arm must move far enough to shift the scene by a
few pixels (4 mm gives about 6 px on the sim's hand camera).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

ZERO_PEAK_RADIUS_PX = 1.5  # the camera-fixed peak's spread; scene shifts must be larger
NOISE_DAMPING_PX = 1.0  # whitened spectra weigh pixel noise as much as edges: damp the finest detail
CLEAR_PEAK = 0.05  # a peak lower than this is noise: the scene showed no clear shift


@dataclass(frozen=True)
class Shift:
    """The scene's image motion from frame ``a`` to frame ``b`` in pixels (x right, y down), and
    how clearly it stood out: ``peak`` is the correlation peak's height (1 for a perfect shift of
    the whole image, a few hundredths for noise)."""

    dx: float
    dy: float
    peak: float

    @property
    def vector(self) -> np.ndarray:
        return np.array([self.dx, self.dy])


def grey(image: np.ndarray) -> np.ndarray:
    """A float grey image from RGB uint8 (or grey already)."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return image.astype(np.float32)


def scene_shift(a: np.ndarray, b: np.ndarray, zero_radius_px: float = ZERO_PEAK_RADIUS_PX) -> Shift:
    """The image shift of the scene from ``a`` to ``b``, ignoring content that did not move."""
    ga, gb = grey(a), grey(b)
    if ga.shape != gb.shape:
        raise ValueError(f"frames of different sizes {ga.shape} and {gb.shape}")
    h, w = ga.shape
    window = cv2.createHanningWindow((w, h), cv2.CV_32F)
    fa = np.fft.fft2((ga - ga.mean()) * window)
    fb = np.fft.fft2((gb - gb.mean()) * window)
    cross = np.conj(fa) * fb
    fy, fx = np.fft.fftfreq(h)[:, None], np.fft.fftfreq(w)[None, :]
    # Whitened, then damped at the highest frequencies, where there is more noise than edge;
    # scaled so that a perfect shift peaks at 1.
    damping = np.exp(-2 * (np.pi * NOISE_DAMPING_PX) ** 2 * (fx**2 + fy**2))
    kernel = damping / damping.mean()
    spectrum = cross / (np.abs(cross) + 1e-9) * kernel
    # What stayed put in the image correlates perfectly at zero shift: a copy of the damping
    # kernel there, whose flanks would hide a small scene shift. Take it out, at its height.
    spectrum = spectrum - np.real(np.fft.ifft2(spectrum)[0, 0]) * kernel
    surface = np.fft.fftshift(np.real(np.fft.ifft2(spectrum)))
    cy, cx = h // 2, w // 2
    yy, xx = np.mgrid[0:h, 0:w]
    search = surface.copy()
    search[(yy - cy) ** 2 + (xx - cx) ** 2 <= zero_radius_px**2] = -np.inf
    py, px = np.unravel_index(int(np.argmax(search)), search.shape)
    dx, dy, peak = _refine(spectrum, float(px - cx), float(py - cy))
    return Shift(dx=dx, dy=dy, peak=peak)


def _refine(spectrum: np.ndarray, x0: float, y0: float) -> tuple[float, float, float]:
    """The correlation peak near (x0, y0) to 1/250 px, from the surface's band-limited
    interpolation evaluated on a fine grid (a DFT at chosen points). A parabola through whole
    pixels is biased toward them by up to a tenth of a pixel, a few percent of a small step."""
    h, w = spectrum.shape
    fy, fx = np.fft.fftfreq(h), np.fft.fftfreq(w)
    peak = 0.0
    for span, step in ((0.6, 0.1), (0.1, 0.02), (0.02, 0.004)):
        offsets = np.arange(-span, span + 1e-9, step)
        ey = np.exp(2j * np.pi * np.outer(y0 + offsets, fy))
        ex = np.exp(2j * np.pi * np.outer(x0 + offsets, fx))
        values = np.real(ey @ spectrum @ ex.T) / (h * w)
        iy, ix = np.unravel_index(int(np.argmax(values)), values.shape)
        x0, y0, peak = x0 + offsets[ix], y0 + offsets[iy], float(values[iy, ix])
    return float(x0), float(y0), peak


def fit_jacobian(moves_mm: np.ndarray, shifts_px: np.ndarray) -> np.ndarray:
    """The 2 x 2 matrix J with ``shift_px = J @ move_mm`` (robot X/Y in, image x/y out), by least
    squares over all moves."""
    moves_mm = np.asarray(moves_mm, float).reshape(-1, 2)
    shifts_px = np.asarray(shifts_px, float).reshape(-1, 2)
    solution, *_ = np.linalg.lstsq(moves_mm, shifts_px, rcond=None)
    return solution.T
