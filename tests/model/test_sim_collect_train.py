"""Collection and training in the MuJoCo cell: a killed collection loses at most the episode in
flight and resumes with the same draws; a short training gives a latent that follows the TCP."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ihvs.collect import CollectSettings, collect, plan_episode
from ihvs.dataset import Dataset
from ihvs.model_data import step_mean_velocity

IHVS = str(Path(sys.executable).with_name("ihvs"))


@pytest.fixture(scope="module")
def sim_led_path(tmp_path_factory, sim_crops, write_product) -> Path:
    out = tmp_path_factory.mktemp("sim_products") / "led_package.yaml"
    return write_product("led_package", out, sim_crops["led_package"])


def _finished(out: Path) -> int:
    return len(list(out.glob("episode_*.h5")))


def test_a_killed_collection_keeps_every_finished_episode_and_resume_completes_it(tmp_path, sim_cell_path, sim_led_path):
    out = tmp_path / "data"
    command = [IHVS, "collect", "--cell", str(sim_cell_path), "--product", str(sim_led_path), "--episodes", "6", "--out", str(out), "--seed", "5"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 180
    while _finished(out) < 2 and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    process.send_signal(signal.SIGKILL)
    _, stderr = process.communicate(timeout=30)
    assert process.returncode == -signal.SIGKILL, stderr.decode()[-2000:]

    dataset = Dataset(out)
    assert 2 <= len(dataset) < 6, "the kill must land mid-collection"
    assert dataset.indices == list(range(len(dataset)))
    for index in dataset.indices:
        episode = dataset.episode(index)
        assert episode.steps == 20 and episode.hand.images.shape[0] == 21
    killed_at = len(dataset)

    resumed = subprocess.run([*command, "--resume"], capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"collected {6 - killed_at} episodes" in resumed.stdout
    dataset = Dataset(out)
    assert dataset.indices == list(range(6))
    assert not list(out.glob(".*.partial"))
    product_range = json.loads((out / "dataset.json").read_text())["product"]["suction_offset_range_mm"]
    step_errors = {"sent": [], "step_mean": []}
    for index in dataset.indices:
        episode = dataset.episode(index)
        plan = plan_episode(5, index, CollectSettings(), product_range)
        assert episode.suction_offset_mm == plan.suction_offset_mm
        assert np.allclose(np.abs(episode.velocity_requested[:, :2]), np.abs(plan.velocities_m_s))
        steps = np.diff(episode.hand.tcp_pose[:, :2], axis=0)
        mean = step_mean_velocity(episode.velocity_sent, episode.acceleration_m_s2, episode.dt_s)[:, :2]
        step_errors["sent"].append(steps - episode.dt_s * episode.velocity_sent[:, :2])
        step_errors["step_mean"].append(steps - episode.dt_s * mean)
    # The transition prior's u_t: the commanded speedL profile predicts each TCP step of the
    # simulated controller to well under 0.1 mm; the bare sent velocity misses by ~0.2 mm.
    rms = {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) * 1000.0 for k, v in step_errors.items()}
    assert rms["step_mean"] < 0.08 and rms["step_mean"] < 0.5 * rms["sent"], rms


@pytest.mark.slow
def test_short_training_on_sim_data_gives_a_latent_that_follows_the_tcp(tmp_path, sim_cell_config, sim_led_path, make_cell, make_tiny_config):
    from ihvs.config import load_product
    from ihvs.latent_map import latent_map
    from ihvs.methods import train
    from ihvs.training import TrainRequest

    product = load_product(sim_led_path)
    data = tmp_path / "data"
    collect(make_cell(sim_cell_config, product), product, data, episodes=16, seed=11, progress=False)
    config = make_tiny_config(tmp_path / "short.yaml", epochs=20, batch_size=16, goal_batch_size=8, kl_warmup_epochs=5, holdout_fraction=0.25)
    result = train("ihvs", TrainRequest(data=data, out=tmp_path / "led.safetensors", model_config=config, progress=False))
    report = latent_map(result.model_path, data, tmp_path / "map.png", tmp_path / "map.json")
    fit = report["latent_fit"]
    assert report["episodes_used"] == "heldout" and report["frames"] == 4 * 20
    assert fit["x"]["r2"] > 0.9 and fit["y"]["r2"] > 0.9, fit
    assert 0.7 < fit["x"]["scale"] < 1.3 and 0.7 < fit["y"]["scale"] < 1.3, fit
    # The goals sit around the origin, within their spread (sigma_g is 1 x 5.8 mm).
    assert all(abs(v) < 8.0 for v in report["goal_latent_mm"]["mean"]), report["goal_latent_mm"]
    saved = json.loads((tmp_path / "map.json").read_text())
    assert saved["latent_fit"]["x"]["r2"] == fit["x"]["r2"]
    assert set(saved["goal_error_mm"]) == {"mean", "std", "n"} and saved["goal_error_mm"]["n"] == 4
    assert (tmp_path / "map.png").stat().st_size > 10_000
