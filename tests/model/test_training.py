"""Training: the loss falls, runs are reproducible, the split is by episode, files are written."""

from __future__ import annotations

import json
import math

import pytest
import torch
from ruamel.yaml import YAML

from ihvs.dataset import Dataset
from ihvs.errors import ConfigError, DataError
from ihvs.methods import DEFAULT_METHOD, METHODS, train
from ihvs.model_data import split_episodes
from ihvs.training import TrainRequest, kl_weight, sidecar_paths


def _log(result) -> list[dict]:
    return [json.loads(line) for line in result.log_path.read_text().splitlines()]


def test_loss_falls_on_a_tiny_dataset(tmp_path, plane_dataset, make_tiny_config):
    # No KL warm-up, so the objective is the same in every epoch. The held-out loss is computed
    # with the same noise every epoch: its changes are the model's, not the sampling's.
    config = make_tiny_config(tmp_path / "tiny.yaml", kl_warmup_epochs=0)
    result = train("ihvs", TrainRequest(data=plane_dataset, out=tmp_path / "m.safetensors", epochs=15, model_config=config, progress=False))
    log = _log(result)
    assert [entry["epoch"] for entry in log] == list(range(1, 16))
    held = [entry["heldout"]["loss"] for entry in log]
    assert all(math.isfinite(v) for v in held)
    assert held[-1] < held[0] - 0.02 * abs(held[0])
    assert sum(b < a for a, b in zip(held, held[1:])) >= 12, held
    assert log[-1]["train"]["rec_x"] < log[0]["train"]["rec_x"]


def test_training_is_deterministic_for_a_seed(tmp_path, plane_dataset, tiny_config_path):
    def weights(name, seed):
        result = train("ihvs", TrainRequest(data=plane_dataset, out=tmp_path / name, epochs=2, seed=seed, model_config=tiny_config_path, progress=False))
        from safetensors.torch import load_file

        return load_file(str(result.model_path))

    a, b, c = weights("a.safetensors", 1), weights("b.safetensors", 1), weights("c.safetensors", 2)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_split_is_by_whole_episodes_and_seeded():
    train_ids, held_ids = split_episodes(range(60), 0.17, seed=0)
    assert len(held_ids) == 10 and len(train_ids) == 50
    assert not set(train_ids) & set(held_ids) and set(train_ids) | set(held_ids) == set(range(60))
    assert split_episodes(range(60), 0.17, seed=0) == (train_ids, held_ids)
    assert split_episodes(range(60), 0.17, seed=1)[1] != held_ids
    assert split_episodes(range(3), 0.01, seed=0)[1] != [], "a requested held-out set is never empty"


def test_resolved_config_and_log_sit_next_to_the_model(trained_tiny, plane_dataset, led_product):
    config_path, log_path = sidecar_paths(trained_tiny.model_path)
    assert config_path == trained_tiny.config_path and config_path.name == "tiny.config.yaml"
    assert log_path == trained_tiny.log_path and log_path.name == "tiny.log.jsonl"
    resolved = YAML(typ="safe").load(config_path.read_text())
    assert resolved["method"] == "ihvs" and resolved["product"] == led_product.name
    assert resolved["model"]["sigma_g_mm"]["y"] == pytest.approx(led_product.suction_offset_range_mm / math.sqrt(3))
    assert resolved["model"]["training"]["epochs"] == 3
    split = resolved["split"]
    assert sorted(split["train_episodes"] + split["heldout_episodes"]) == Dataset(plane_dataset).indices
    assert split["uid"] == Dataset(plane_dataset).uid
    assert len(_log(trained_tiny)) == 3


def test_kl_warmup_ramps_to_one(tiny_config_path):
    from ihvs.model_config import load_model_config

    config = load_model_config(tiny_config_path).with_training(kl_warmup_epochs=4, kl_warmup_start=0.2)
    assert kl_weight(config, 0.0) == pytest.approx(0.2)
    assert kl_weight(config, 2.0) == pytest.approx(0.6)
    assert kl_weight(config, 4.0) == kl_weight(config, 10.0) == 1.0


def test_methods_are_a_registry_with_ihvs_as_the_default(tmp_path, plane_dataset):
    from ihvs.cli import build_parser

    assert DEFAULT_METHOD == "ihvs" and METHODS["ihvs"] == "ihvs.training:train_ihvs"
    args = build_parser().parse_args(["train", "--data", "d", "--out", "m"])
    assert args.method == "ihvs"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--data", "d", "--out", "m", "--method", "nope"])
    with pytest.raises(ConfigError, match="unknown training method 'nope'; known: ihvs"):
        train("nope", TrainRequest(data=plane_dataset, out=tmp_path / "m.safetensors"))


def test_training_refuses_data_without_crops(tmp_path, plane_dataset, tiny_config_path):
    import shutil

    out = tmp_path / "nocrop"
    shutil.copytree(plane_dataset, out)
    meta = json.loads((out / "dataset.json").read_text())
    meta["crops"] = {"hand": None, "inhand": None}
    (out / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match="pass --product"):
        train("ihvs", TrainRequest(data=out, out=tmp_path / "m.safetensors", model_config=tiny_config_path, progress=False))


def test_step_mean_velocity_follows_the_speedl_ramp():
    import numpy as np

    from ihvs.model_data import step_mean_velocity

    sent = np.zeros((3, 6))
    sent[0, 0], sent[1, 0], sent[2, 0] = 0.01, 0.01, -0.01
    mean = step_mean_velocity(sent, np.full(3, 0.25), 0.5)
    # From rest to 0.01 m/s at 0.25 m/s^2: a 0.04 s ramp, so the step averages 0.01 * (1 - 0.04 s / 1 s).
    assert mean[0, 0] == pytest.approx(0.01 * (1 - 0.04 / 1.0))
    assert mean[1, 0] == pytest.approx(0.01)
    # -0.02 m/s of change takes 0.08 s: the mean lags by half of it.
    assert mean[2, 0] == pytest.approx(-0.01 + 0.02 * 0.08 / 1.0)
    slow = step_mean_velocity(sent[:1], np.full(1, 0.01), 0.5)
    # A ramp longer than the step (1 s at 0.01 m/s^2): the velocity reaches half, its mean a quarter.
    assert slow[0, 0] == pytest.approx(0.0025)


def test_learning_rate_starts_at_the_papers_and_decays_to_the_final_fraction(tiny_config_path):
    from ihvs.model_config import load_model_config
    from ihvs.training import learning_rate

    config = load_model_config(tiny_config_path).with_training(epochs=10, learning_rate=3e-4, final_lr_fraction=0.1)
    assert learning_rate(config, 0.0) == pytest.approx(3e-4)
    assert learning_rate(config, 5.0) == pytest.approx(3e-4 * 0.55)
    assert learning_rate(config, 10.0) == pytest.approx(3e-5)
    constant = config.with_training(final_lr_fraction=1.0)
    assert learning_rate(constant, 7.0) == pytest.approx(3e-4)


def test_a_recalibrated_crop_trains_from_the_stored_full_images(tmp_path, plane_dataset, tiny_config_path, write_product, synthetic_crops):
    from ihvs.checkpoint import read_checkpoint
    from ihvs.config import load_product

    moved = {role: [region[0] + 8, *region[1:]] for role, region in synthetic_crops.items()}
    product = load_product(write_product("led_package", tmp_path / "recalibrated.yaml", moved))
    result = train("ihvs", TrainRequest(data=plane_dataset, out=tmp_path / "m.safetensors", epochs=1, product=product, model_config=tiny_config_path, progress=False))
    assert read_checkpoint(result.model_path)[1]["crops"] == moved
