"""The installed package and the ``ihvs`` command."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2


def test_installed_layout_keeps_generic_names_inside_the_ihvs_namespace(tmp_path):
    code = (
        "import importlib.util as u, ihvs.drivers.base, ihvs.sim.config, ihvs.calibration, ihvs.configs;"
        "print([n for n in ('sim', 'drivers', 'calibration', 'configs') if u.find_spec(n)])"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_help_lists_the_commands():
    out = subprocess.run([sys.executable, "-m", "ihvs", "--help"], capture_output=True, text=True, check=True)
    assert "snapshot" in out.stdout


def test_snapshot_writes_images_inputs_and_pose(tmp_path, sim_cell_path, product_path):
    from ihvs.cli import main
    from ihvs.yamlio import read_yaml, write_yaml

    product = read_yaml(product_path("led_package"))
    product["crops"] = {"hand": {"SIM-HAND-01@424x240": [150, 90, 160, 64]}}
    write_yaml(tmp_path / "product.yaml", product)
    out = tmp_path / "snap"
    assert main(["snapshot", "--cell", str(sim_cell_path), "--product", str(tmp_path / "product.yaml"), "--out", str(out)]) == 0
    report = json.loads((out / "snapshot.json").read_text())
    assert len(report["tcp_pose"]) == 6
    hand, inhand = report["cameras"]["hand"], report["cameras"]["inhand"]
    assert hand["serial"] == "SIM-HAND-01" and hand["crop"] == [150, 90, 160, 64]
    assert cv2.imread(str(out / "hand_full.png")).shape == (240, 424, 3)
    assert cv2.imread(str(out / "hand_input.png")).shape == (64, 64, 3)
    assert inhand["crop"] is None and "ihvs calibrate crop" in inhand["note"]
    assert cv2.imread(str(out / "inhand_full.png")).shape == (240, 424, 3)


def test_a_config_error_is_one_plain_message(tmp_path, capsys, product_path):
    from ihvs.cli import main

    bad = tmp_path / "cell.yaml"
    bad.write_text("name: x\narm: {type: sim}\n")
    code = main(["snapshot", "--cell", str(bad), "--product", str(product_path("led_package")), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("ihvs snapshot: error: ") and "Traceback" not in err
    assert "arm.limits: required key is missing" in err
