"""The commands of the learning core, end to end on the synthetic data, and the latent fit."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ihvs.cli import build_parser, main
from ihvs.latent_map import axis_fit


def test_help_lists_the_commands(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--help"])
    out = capsys.readouterr().out
    for name in ("collect", "train", "latent-map"):
        assert name in out


def test_collect_and_train_flags_are_the_documented_ones():
    parser = build_parser()
    args = parser.parse_args(["collect", "--cell", "c.yaml", "--product", "p.yaml", "--out", "d"])
    assert (args.episodes, args.seed, args.resume, args.steps) == (60, 0, False, 20)
    args = parser.parse_args(["collect", "--cell", "c", "--product", "p", "--episodes", "7", "--out", "d", "--seed", "3", "--resume"])
    assert (args.episodes, args.seed, args.resume) == (7, 3, True)
    args = parser.parse_args(["train", "--data", "d", "--out", "m", "--epochs", "5", "--seed", "2", "--method", "ihvs"])
    assert (args.epochs, args.seed, args.method) == (5, 2, "ihvs")
    args = parser.parse_args(["latent-map", "--model", "m", "--data", "d", "--out", "p.png", "--json", "j.json"])
    assert str(args.json) == "j.json"


def test_axis_fit_recovers_scale_and_r2():
    true = np.linspace(-0.02, 0.02, 50)
    fit = axis_fit(true, 0.9 * true + 0.003)
    assert fit["r2"] == pytest.approx(1.0) and fit["scale"] == pytest.approx(0.9) and fit["offset_mm"] == pytest.approx(3.0)
    noisy = axis_fit(true, true + np.random.default_rng(0).normal(0, 0.01, 50))
    assert noisy["r2"] < 0.8


def test_train_then_latent_map_through_the_cli(tmp_path, plane_dataset, tiny_config_path, capsys):
    model = tmp_path / "m.safetensors"
    code = main(["train", "--data", str(plane_dataset), "--out", str(model), "--epochs", "2", "--seed", "1", "--model-config", str(tiny_config_path)])
    out = capsys.readouterr().out
    assert code == 0 and model.is_file() and "held-out:" in out
    assert (tmp_path / "m.config.yaml").is_file() and len((tmp_path / "m.log.jsonl").read_text().splitlines()) == 2

    png, report = tmp_path / "map.png", tmp_path / "map.json"
    assert main(["latent-map", "--model", str(model), "--data", str(plane_dataset), "--out", str(png), "--json", str(report)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads(report.read_text())
    assert set(data["latent_fit"]) == {"x", "y"}
    for axis in ("x", "y"):
        assert {"r2", "scale"} <= set(data["latent_fit"][axis])
    assert set(data["goal_error_mm"]) == {"mean", "std", "n"}
    from ihvs.checkpoint import read_checkpoint

    heldout = read_checkpoint(model)[1]["dataset"]["heldout_episodes"]
    assert data["episodes_used"] == "heldout" and data["episodes"] == heldout
    assert data["goal_error_mm"]["n"] == len(heldout) >= 1


def test_latent_map_refuses_data_of_another_product(tmp_path, trained_tiny, plane_dataset):
    import shutil

    other = tmp_path / "other"
    shutil.copytree(plane_dataset, other)
    meta = json.loads((other / "dataset.json").read_text())
    meta["product"]["name"] = "cable_package"
    (other / "dataset.json").write_text(json.dumps(meta))
    assert main(["latent-map", "--model", str(trained_tiny.model_path), "--data", str(other), "--out", str(tmp_path / "x.png")]) == 2
