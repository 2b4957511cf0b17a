"""Collection through the device interfaces (on the synthetic cell) and the dataset files."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from ihvs.collect import CollectSettings, collect, plan_episode, reflect
from ihvs.dataset import META_FILE, Dataset, episode_name
from ihvs.drivers.base import FrameTimeoutError
from ihvs.errors import DataError


def test_every_episode_reads_back_with_its_frames_commands_and_poses(plane_dataset, model_cell_config):
    dataset = Dataset(plane_dataset)
    assert dataset.indices == list(range(6))
    hand_cfg = model_cell_config.cameras.hand
    for index in dataset.indices:
        episode = dataset.episode(index)
        assert episode.steps == 8
        assert episode.hand.images.shape == (9, hand_cfg.height, hand_cfg.width, 3)
        assert episode.inhand.images.shape[0] == 1
        assert np.all(np.diff(episode.hand.frame_number) > 0)
        assert np.all(np.diff(episode.hand.clock_s) > 0)
        assert episode.attrs["hand_serial"] == hand_cfg.serial
        assert np.allclose(episode.velocity_sent[:, 2:], 0.0)


def test_dataset_json_records_configs_cameras_crops_and_seed(plane_dataset, model_cell_config, led_product, synthetic_crops):
    meta = json.loads((plane_dataset / META_FILE).read_text())
    assert meta["seed"] == 3 and meta["episodes"] == 6
    assert meta["product"]["name"] == led_product.name
    assert meta["cell"]["name"] == model_cell_config.name
    assert meta["cameras"]["hand"]["serial"] == model_cell_config.cameras.hand.serial
    assert meta["crops"] == synthetic_crops
    assert meta["collect"]["steps"] == 8


def test_u_t_acts_between_frame_t_and_frame_t_plus_1(plane_dataset):
    """The synthetic arm moves exactly as commanded: the TCP step between hand frames t and t+1
    is dt times the velocity stored at t (an off-by-one would pair it with t-1 or t+1)."""
    dataset = Dataset(plane_dataset)
    for index in dataset.indices:
        episode = dataset.episode(index, images=False)
        steps = np.diff(episode.hand.tcp_pose[:, :2], axis=0)
        assert np.allclose(steps, episode.dt_s * episode.velocity_sent[:, :2], atol=1e-9)
        assert not np.allclose(steps[1:], episode.dt_s * episode.velocity_sent[:-1, :2], atol=1e-5)


def test_goal_pose_is_the_pick_pose_with_the_planned_offset(plane_dataset, led_product):
    dataset = Dataset(plane_dataset)
    for index in dataset.indices:
        episode = dataset.episode(index, images=False)
        plan = plan_episode(3, index, CollectSettings(steps=8), led_product.suction_offset_range_mm)
        assert episode.suction_offset_mm == plan.suction_offset_mm
        assert abs(plan.suction_offset_mm) <= led_product.suction_offset_range_mm
        expected = led_product.slot_xy(1) + (0.0, plan.suction_offset_mm / 1000.0)
        assert np.allclose(episode.goal_pose[:2], expected)
        assert episode.goal_pose[2] == pytest.approx(led_product.servo_z_m)
        assert np.allclose(episode.hand.tcp_pose[0, :2], expected)
        # The walk's raw draws are the plan's, up to the sign flips of the reflection.
        assert np.allclose(np.abs(episode.velocity_requested[:, :2]), np.abs(plan.velocities_m_s))


def test_plans_are_fixed_by_seed_and_index():
    settings = CollectSettings()
    a, b = plan_episode(0, 5, settings, 10.0), plan_episode(0, 5, settings, 10.0)
    assert a.suction_offset_mm == b.suction_offset_mm and np.array_equal(a.velocities_m_s, b.velocities_m_s)
    assert plan_episode(0, 6, settings, 10.0).suction_offset_mm != a.suction_offset_mm
    assert plan_episode(1, 5, settings, 10.0).suction_offset_mm != a.suction_offset_mm
    assert np.all(np.abs(a.velocities_m_s) <= settings.max_speed_m_s)


def test_reflection_flips_only_the_axis_that_would_leave_the_bound():
    velocity, flipped = reflect([0.0245, 0.0], [0.0, 0.0], [0.01, 0.01], 0.5, 0.025)
    assert flipped.tolist() == [True, False]
    assert velocity.tolist() == [-0.01, 0.01]


def test_the_walk_stays_within_its_bound(tmp_path, model_cell_config, led_product, make_plane_cell):
    settings = CollectSettings(steps=30, walk_bound_mm=6.0)
    collect(make_plane_cell(model_cell_config, led_product), led_product, tmp_path / "d", 3, seed=1, settings=settings, progress=False)
    dataset = Dataset(tmp_path / "d")
    reflected = 0
    for index in dataset.indices:
        episode = dataset.episode(index, images=False)
        offset = episode.hand.tcp_pose[:, :2] - episode.goal_pose[:2]
        assert np.all(np.abs(offset) <= 0.006 + 1e-9)
        reflected += int(episode.reflected.sum())
    assert reflected > 0


def test_an_existing_dataset_needs_resume_and_the_same_settings(tmp_path, plane_dataset, model_cell_config, led_product, make_plane_cell):
    out = tmp_path / "copy"
    shutil.copytree(plane_dataset, out)
    cell = make_plane_cell(model_cell_config, led_product)
    with pytest.raises(DataError, match="--resume"):
        collect(cell, led_product, out, 6, seed=3, settings=CollectSettings(steps=8), progress=False)
    with pytest.raises(DataError, match="seed"):
        collect(cell, led_product, out, 8, seed=4, resume=True, settings=CollectSettings(steps=8), progress=False)
    with pytest.raises(DataError, match="collect.steps"):
        collect(cell, led_product, out, 8, seed=3, resume=True, settings=CollectSettings(steps=9), progress=False)
    recalibrated = led_product.model_copy(update={"crops": {}})
    written = collect(cell, recalibrated, out, 8, seed=3, resume=True, settings=CollectSettings(steps=8), progress=False)
    assert written == [6, 7]
    assert Dataset(out).indices == list(range(8))
    assert json.loads((out / META_FILE).read_text())["episodes"] == 8


def test_a_partial_episode_is_invisible_and_a_broken_one_is_a_data_error(tmp_path, plane_dataset):
    out = tmp_path / "copy"
    shutil.copytree(plane_dataset, out)
    (out / f".{episode_name(6)}.partial").write_bytes(b"\x89HDF half an episode")
    assert Dataset(out).indices == list(range(6))
    path = out / episode_name(2)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(DataError, match=r"episode_00002.h5: unreadable episode file.*--resume"):
        Dataset(out).episode(2)
    (out / META_FILE).write_text("{not json")
    with pytest.raises(DataError, match="unreadable"):
        Dataset(out)


def test_a_directory_that_is_not_a_dataset_is_refused(tmp_path):
    with pytest.raises(DataError, match="not an ihvs dataset"):
        Dataset(tmp_path)


class _FailingCamera:
    """Wraps a camera so that its n-th read times out (the camera stopped answering)."""

    def __init__(self, camera, fail_at: int):
        self.camera, self.fail_at, self.reads = camera, fail_at, 0

    def __getattr__(self, name):
        return getattr(self.camera, name)

    def read(self, timeout_s: float = 1.0):
        self.reads += 1
        if self.reads == self.fail_at:
            raise FrameTimeoutError("hand camera: no frame within the timeout", "hand camera")
        return self.camera.read(timeout_s)


def test_a_failure_mid_walk_stops_the_arm_and_keeps_finished_episodes(tmp_path, model_cell_config, led_product, make_plane_cell):
    cell = make_plane_cell(model_cell_config, led_product)
    # Episode 0 reads 1 + 8 hand frames; fail in the middle of episode 1's walk.
    cell.cameras["hand"] = _FailingCamera(cell.cameras["hand"], fail_at=9 + 5)
    with pytest.raises(FrameTimeoutError):
        collect(cell, led_product, tmp_path / "d", 3, seed=0, settings=CollectSettings(steps=8), progress=False)
    assert cell.arm.stops >= 2 and np.allclose(cell.arm.world.velocity, 0.0)
    assert cell.gripper.world.held_offset_mm is not None, "the product must stay in the hand, not be dropped"
    assert Dataset(tmp_path / "d").indices == [0]
    assert Dataset(tmp_path / "d").episode(0).steps == 8
