"""Checkpoints: exact round trip, clear errors for bad files, refusal of mismatched cells."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
import torch

from ihvs.checkpoint import METADATA_KEY, read_checkpoint
from ihvs.cli import main
from ihvs.config import load_product
from ihvs.errors import CheckpointError
from ihvs.model import IhvsModel
from ihvs.yamlio import read_yaml, write_yaml


@pytest.fixture(scope="module")
def images64():
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, (4, 64, 64, 3), dtype=np.uint8)


def outputs(model: IhvsModel, images) -> list[np.ndarray]:
    results = []
    for image in images:
        results += [*model.encode_hand(image), *model.goal_from_inhand(image)]
        results += [np.array([model.hand_reconstruction_error(image), model.inhand_reconstruction_error(image)])]
    return results


def test_round_trip_gives_identical_outputs(tmp_path, trained_tiny, images64):
    model = IhvsModel.load(trained_tiny.model_path)
    copy = IhvsModel.load(model.save(tmp_path / "copy.safetensors"))
    for a, b in zip(outputs(model, images64), outputs(copy, images64)):
        assert np.array_equal(a, b)
    assert copy.info["crops"] == model.info["crops"] and copy.product_name == model.product_name
    assert copy.config == model.config


def test_inference_api_speaks_metres(trained_tiny, images64):
    model = IhvsModel.load(trained_tiny.model_path)
    mean, std = model.encode_hand(images64[0])
    batch_mean, _ = model.encode_hand_batch(images64)
    assert mean.shape == std.shape == (2,)
    assert np.all(std >= model.config.std_floor_mm / 1000.0 - 1e-12)
    assert np.allclose(batch_mean[0], mean, atol=1e-7)
    goal, goal_std = model.goal_from_inhand(images64[1])
    assert goal.shape == goal_std.shape == (2,)
    with pytest.raises(ValueError, match="crop it first"):
        model.encode_hand(np.zeros((240, 424, 3), np.uint8))
    assert torch.get_num_threads() == 1


def test_checkpoint_holds_config_crops_cameras_product_and_version(trained_tiny, led_product):
    _, info = read_checkpoint(trained_tiny.model_path)
    assert info["format"] == "ihvs-model" and info["version"] == 1 and info["method"] == "ihvs"
    assert info["product_name"] == led_product.name and info["product"]["size"]["length_mm"] == led_product.size.length_mm
    assert set(info["crops"]) == {"hand", "inhand"} and set(info["cameras"]) == {"hand", "inhand"}
    assert info["model_config"]["sigma_g_mm"]["y"] is not None
    assert info["dataset"]["heldout_episodes"]


def _flip_byte(path, position):
    data = bytearray(path.read_bytes())
    data[position] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    "damage, message",
    [
        ("truncate", "truncated or corrupt"),
        ("flip_weights", "checksum"),
        ("flip_header", "not a readable model file|corrupt"),
        ("garbage", "not a readable model file"),
        ("pickle", "not a readable model file"),
        ("foreign", "not an ihvs model"),
        ("version", "version 99"),
        ("missing", "no such model file"),
    ],
)
def test_a_bad_model_file_is_a_checkpoint_error(tmp_path, trained_tiny, damage, message):
    path = tmp_path / "model.safetensors"
    path.write_bytes(trained_tiny.model_path.read_bytes())
    header_len = struct.unpack("<Q", path.read_bytes()[:8])[0]
    if damage == "truncate":
        path.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    elif damage == "flip_weights":
        _flip_byte(path, 8 + header_len + 100)
    elif damage == "flip_header":
        _flip_byte(path, 8 + header_len // 2)
    elif damage == "garbage":
        path.write_bytes(np.random.default_rng(0).bytes(5000))
    elif damage == "pickle":
        torch.save({"weight": torch.zeros(3)}, path)
    elif damage == "foreign":
        from safetensors.torch import save_file

        save_file({"weight": torch.zeros(3)}, str(path), metadata={"other": "tool"})
    elif damage == "version":
        from safetensors import safe_open
        from safetensors.torch import save_file

        with safe_open(str(path), "pt") as f:
            tensors = {k: f.get_tensor(k) for k in f.keys()}
            meta = json.loads(f.metadata()[METADATA_KEY])
        meta["version"] = 99
        save_file(tensors, str(path), metadata={METADATA_KEY: json.dumps(meta)})
    elif damage == "missing":
        path.unlink()
    with pytest.raises(CheckpointError, match=message):
        IhvsModel.load(path)


def test_the_cli_reports_a_corrupt_model_in_one_line(tmp_path, trained_tiny, plane_dataset, capsys):
    path = tmp_path / "model.safetensors"
    path.write_bytes(trained_tiny.model_path.read_bytes()[:1000])
    code = main(["latent-map", "--model", str(path), "--data", str(plane_dataset), "--out", str(tmp_path / "map.png")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("ihvs latent-map: error: ") and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_matching_cell_and_product_pass(trained_tiny, model_cell_config, led_product):
    IhvsModel.load(trained_tiny.model_path).check_compatible(model_cell_config, led_product)


def _product_variant(tmp_path, source, change):
    document = read_yaml(source)
    change(document)
    write_yaml(tmp_path / "variant.yaml", document)
    return load_product(tmp_path / "variant.yaml")


def test_a_changed_crop_is_refused_by_name(tmp_path, trained_tiny, model_cell_config, led_product_path):
    def move_hand_crop(document):
        table = document["crops"]["hand"]
        key = next(iter(table))
        table[key][0] = int(table[key][0]) + 4

    product = _product_variant(tmp_path, led_product_path, move_hand_crop)
    with pytest.raises(CheckpointError, match=r"hand crop \[112, 20, 200, 200\] -> \[116, 20, 200, 200\]"):
        IhvsModel.load(trained_tiny.model_path).check_compatible(model_cell_config, product)


def test_a_changed_colour_mode_is_refused_by_name(trained_tiny, model_cell_config, led_product):
    cameras = model_cell_config.cameras
    inhand = cameras.inhand.model_copy(update={"width": 640, "height": 480})
    cell = model_cell_config.model_copy(update={"cameras": cameras.model_copy(update={"inhand": inhand})})
    with pytest.raises(CheckpointError, match="inhand colour mode 424x240 -> 640x480"):
        IhvsModel.load(trained_tiny.model_path).check_compatible(cell, led_product)


def test_another_product_or_a_changed_label_is_refused(tmp_path, trained_tiny, model_cell_config, led_product_path):
    model = IhvsModel.load(trained_tiny.model_path)
    renamed = _product_variant(tmp_path, led_product_path, lambda d: d.__setitem__("name", "cable_package"))
    with pytest.raises(CheckpointError, match="trained for product 'led_package', not 'cable_package'"):
        model.check_compatible(model_cell_config, renamed)

    def recolour(document):
        document["label"]["ink_rgb"] = [200, 10, 10]

    with pytest.raises(CheckpointError, match="product label.ink_rgb changed"):
        model.check_compatible(model_cell_config, _product_variant(tmp_path, led_product_path, recolour))

    def move_supply(document):
        document["supply"]["xy_m"] = [0.24, 0.17]

    model.check_compatible(model_cell_config, _product_variant(tmp_path, led_product_path, move_supply))


def test_metadata_without_cameras_or_crops_is_a_checkpoint_error(trained_tiny, model_cell_config, led_product):
    from ihvs.checkpoint import check_compatible

    _, info = read_checkpoint(trained_tiny.model_path)
    del info["cameras"]["inhand"]
    with pytest.raises(CheckpointError, match="lacks cameras.inhand"):
        check_compatible(info, model_cell_config, led_product)
