"""Phase correlation that finds the scene's shift although part of the image moves with the camera."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ihvs.calibration.shift import CLEAR_PEAK, fit_jacobian, scene_shift

H, W = 240, 424


def _texture(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 2.0)


def _shifted(image: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """``image`` with its content moved by (dx, dy) px, sub-pixel, by the Fourier shift theorem."""
    fy, fx = np.fft.fftfreq(H)[:, None], np.fft.fftfreq(W)[None, :]
    return np.real(np.fft.ifft2(np.fft.fft2(image) * np.exp(-2j * np.pi * (fx * dx + fy * dy)))).astype(np.float32)


@pytest.mark.parametrize("dx, dy", [(6.4, 0.0), (-3.3, 2.7), (0.0, -16.02), (9.5, -9.5)])
def test_the_scene_shift_is_found_to_a_twentieth_of_a_pixel(dx, dy):
    scene = _texture(1)
    found = scene_shift(scene, _shifted(scene, dx, dy))
    assert found.dx == pytest.approx(dx, abs=0.05) and found.dy == pytest.approx(dy, abs=0.05)
    assert found.peak > 0.5


def test_what_moves_with_the_camera_does_not_hide_the_scene_shift():
    scene, tool = _texture(1), _texture(2)
    fixed = np.zeros((H, W), bool)
    fixed[:, 280:] = True  # the tool and held product: a third of the image, never moving
    before = np.where(fixed, tool, scene)
    after = np.where(fixed, tool, _shifted(scene, -6.4, 0.3))
    # OpenCV's plain phase correlation answers with the camera-fixed peak at zero ...
    (plain_dx, plain_dy), _ = cv2.phaseCorrelate(before.astype(np.float64), after.astype(np.float64))
    assert abs(plain_dx) < 0.5 and abs(plain_dy) < 0.5
    # ... this one with the scene's (to within the bias of the window at the image border).
    found = scene_shift(before, after)
    assert found.dx == pytest.approx(-6.4, abs=0.1) and found.dy == pytest.approx(0.3, abs=0.1)


def test_unrelated_frames_give_no_clear_peak():
    assert scene_shift(_texture(1), _texture(3)).peak < CLEAR_PEAK


def test_the_jacobian_is_recovered_from_moves_and_shifts():
    truth = np.array([[-1.6, 0.2], [0.19, 1.58]])
    moves = np.array([[4.0, 0.01], [-4.02, 0.0], [0.03, 4.0], [0.0, -3.98]])
    assert np.allclose(fit_jacobian(moves, moves @ truth.T), truth)
