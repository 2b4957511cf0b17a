"""What the simulated cameras see: the suction offset shows in the in-hand image, a 1 mm move
shows in the hand image, and a seed reproduces every pixel."""

from __future__ import annotations

import numpy as np
import pytest


def _diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.mean(np.abs(a.astype(np.int16) - b.astype(np.int16))))


def test_inhand_image_shows_the_suction_offset(sim_cell_config, product_config, make_world):
    world = make_world(sim_cell_config, product_config)
    images = {}
    for offset in (-10.0, 0.0, 10.0):
        world.reset_scene(filled=1, held=True, held_offset_mm=offset)
        images[offset] = world.render("inhand")
    world.reset_scene(filled=1, held=True, held_offset_mm=0.0)
    assert _diff(world.render("inhand"), images[0.0]) == 0.0  # same scene, same image
    for a, b in ((-10.0, 0.0), (0.0, 10.0), (-10.0, 10.0)):
        assert _diff(images[a], images[b]) > 3.0, (a, b)


@pytest.mark.parametrize("axis", [0, 1])
def test_hand_image_changes_when_the_arm_moves_1mm(sim_cell_config, product_config, make_world, axis):
    world = make_world(sim_cell_config, product_config)
    slot = product_config.slot_xy(1)
    world.reset_scene(filled=1, held=True, tcp_xy=slot)
    before = world.render("hand")
    shifted = slot.copy()
    shifted[axis] += 0.001
    world.reset_scene(filled=1, held=True, tcp_xy=shifted)
    after = world.render("hand")
    world.reset_scene(filled=1, held=True, tcp_xy=slot)
    assert _diff(world.render("hand"), before) == 0.0
    assert _diff(after, before) > 0.5


def test_the_same_seed_gives_identical_images_and_another_seed_does_not(sim_cell_config, led_config, make_world):
    noisy = dict(variation=sim_cell_config.sim_world.variation.model_copy(update={"camera_noise_std": 3.0}))
    runs = []
    for seed in (5, 5, 6):
        world = make_world(sim_cell_config, led_config, seed=seed, **noisy)
        world.controller.speed(np.array([0.004, -0.003, 0, 0, 0, 0]), 0.25)
        world.advance_to(world.time + 0.5)
        runs.append((world.render("hand"), world.render("inhand"), world.tcp_pose()))
    assert all(np.array_equal(x, y) for x, y in zip(runs[0], runs[1]))
    assert not np.array_equal(runs[0][0], runs[2][0])


def test_camera_reads_wait_for_a_newer_frame(sim_cell_config, led_config, make_cell):
    cell = make_cell(sim_cell_config, led_config)
    cell.connect()
    camera = cell.cameras["hand"]
    first = camera.read()
    second = camera.read()  # no new frame yet: the read waits for the next one (simulated time)
    assert second.frame_number == first.frame_number + 1
    assert second.timestamp_s - first.timestamp_s == pytest.approx(1 / camera.color_mode.fps)
    assert cell.clock.now() >= second.timestamp_s
    assert first.image.shape == (camera.color_mode.height, camera.color_mode.width, 3) and first.serial == camera.serial


def test_camera_read_times_out_when_no_frame_comes_in_time(sim_cell_config, led_config, make_cell):
    from ihvs.drivers.base import FrameTimeoutError

    cell = make_cell(sim_cell_config, led_config)
    cell.connect()
    camera = cell.cameras["inhand"]
    camera.read()
    with pytest.raises(FrameTimeoutError, match="no frame within"):
        camera.read(timeout_s=0.2 / camera.color_mode.fps)
