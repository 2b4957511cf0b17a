"""The OOD guard with a small model trained by 'ihvs train': calibrated on held-out frames and
stored in the model file; in the packing path it lets normal stages through and refuses the
wrong product, a bad grip and a moved box, with the product kept in the hand. And the fault
report of 'ihvs eval --faults' with the same model."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from ihvs.checkpoint import METADATA_KEY, read_checkpoint
from ihvs.cli import main
from ihvs.errors import CheckpointError, GuardError
from ihvs.packing import PackSettings, pack_stage

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def model(guarded_model):
    from ihvs.model import IhvsModel

    return IhvsModel.load(guarded_model[0])


def test_training_calibrates_the_guard_on_the_held_out_episodes(guarded_model, model):
    from ihvs.dataset import Dataset
    from ihvs.estimators import IhvsEstimator
    from ihvs.model_data import load_inputs

    _, info = read_checkpoint(guarded_model[0])
    calibration = info["guard"]
    held = info["dataset"]["heldout_episodes"]
    assert calibration["source"]["episodes"] == held and len(held) == 10  # 17 % of 60
    inputs = load_inputs(Dataset(guarded_model[1]), model.crops, held)
    hand = model.hand_signals(inputs.hand.reshape(-1, 64, 64, 3))
    inhand = model.inhand_signals(inputs.inhand)
    assert calibration["samples"] == {"hand": 10 * 21, "inhand": 10}
    assert calibration["limits"]["hand_recon"] == pytest.approx(1.5 * np.quantile(hand["hand_recon"], 0.99))
    assert calibration["limits"]["inhand_recon"] == pytest.approx(2.0 * np.quantile(inhand["inhand_recon"], 0.99))
    assert calibration["position_range_mm"] == pytest.approx(np.abs(hand["x_mm"]).max(axis=0).tolist())
    estimator = IhvsEstimator(model)
    assert estimator.guard is not None
    assert np.allclose(estimator.trust_region.goal_m, (np.array(calibration["goal_range_mm"]) * 1.5 + 3.0) / 1000.0)


def test_the_guard_passes_normal_stages_and_catches_abnormal_ones(guarded_model, sim_cell_config, led_config):
    from ihvs.evaluation import EvalSettings, evaluate

    settings = EvalSettings(trials=0, sequences=0, guard_trials=3, guard_yaw_deg=(5.0, 10.0), guard_box_mm=20.0, seed=1)
    guard = evaluate(sim_cell_config, led_config, guarded_model[0], settings)["guard"]
    scenarios = guard["scenarios"]
    assert guard["false_refusal_rate"] == 0.0 and scenarios["normal"]["placed_ok"] == 3
    assert guard["catch_rate"]["foreign"] == 1.0 and "inhand_recon" in scenarios["foreign"]["signals_fired"]
    assert guard["catch_rate"]["rotated_5deg"] == 1.0 and guard["catch_rate"]["rotated_10deg"] == 1.0
    # Unguarded, a product turned by 5 degrees goes into its slot turned: what the guard prevents.
    assert scenarios["rotated_5deg"]["unguarded_placed_bad"] + scenarios["rotated_5deg"]["unguarded_errors"] == 3
    # A moved box moves the previous product with it, which the hand view is relative to: the
    # servo may follow it. Each such stage is either refused or placed properly, never placed badly.
    for name in ("box_x_20mm", "box_y_20mm"):
        for result in scenarios[name]["results"]:
            assert result["refused"] or result["placed_ok"], (name, result)
    for name, scenario in scenarios.items():
        assert scenario["held_after_refusal"] == scenario["refused"], name
        assert scenario["placed_ok"] == scenario["placed"], f"{name}: a product the guard let through was placed badly"


def test_a_refusal_stops_the_arm_keeps_the_product_and_says_why(guarded_model, make_cell, sim_cell_config, led_config, model, stand_still):
    from ihvs.estimators import IhvsEstimator

    cell = make_cell(sim_cell_config, led_config)
    cell.connect()
    cell.gripper.activate()
    world = cell.simulation
    world.reset_scene(filled=2, next_foreign=True)
    watch = stand_still(world)
    with pytest.raises(GuardError, match=r"refuses to servo with this product: the in-hand image's reconstruction error .* right product") as info:
        pack_stage(cell, led_config, IhvsEstimator(model), sim_cell_config.control, PackSettings(stages=1, first_slot=2), 1, led_config.slot_xy(2))
    assert info.value.view == "inhand" and info.value.exceeded == ["inhand_recon"]
    refused_at = world.time
    world.advance_to(world.time + 0.5)
    assert watch.after(refused_at) is not None and not watch.moving_after(refused_at)
    assert world.held_product() is not None and [e[1] for e in world.vacuum.events] == []


def _rewrite_guard(source, target, change):
    from safetensors import safe_open
    from safetensors.torch import save_file

    with safe_open(str(source), "pt") as f:
        tensors = {k: f.get_tensor(k) for k in f.keys()}
        meta = json.loads(f.metadata()[METADATA_KEY])
    change(meta)
    save_file(tensors, str(target), metadata={METADATA_KEY: json.dumps(meta)})
    return target


def test_a_damaged_guard_calibration_is_a_checkpoint_error(tmp_path, guarded_model):
    from ihvs.model import IhvsModel

    path = _rewrite_guard(guarded_model[0], tmp_path / "m.safetensors", lambda m: m["guard"]["limits"].__setitem__("hand_recon", -1.0))
    with pytest.raises(CheckpointError, match="guard calibration in the model file is damaged"):
        IhvsModel.load(path)


def test_calibrate_guard_adds_the_calibration_to_an_older_model_and_refuses_other_data(tmp_path, guarded_model, capsys):
    model_path, data = guarded_model
    original = read_checkpoint(model_path)[1]["guard"]
    older = _rewrite_guard(model_path, tmp_path / "older.safetensors", lambda m: m.pop("guard"))
    assert "guard" not in read_checkpoint(older)[1]
    assert main(["calibrate", "guard", "--model", str(older), "--data", str(data)]) == 0
    assert read_checkpoint(older)[1]["guard"]["limits"] == pytest.approx(original["limits"])
    other = tmp_path / "other"
    shutil.copytree(data, other)
    meta = json.loads((other / "dataset.json").read_text())
    meta["uid"] = "another"
    (other / "dataset.json").write_text(json.dumps(meta))
    assert main(["calibrate", "guard", "--model", str(older), "--data", str(other)]) == 2
    assert "is not the data" in capsys.readouterr().err


def test_eval_reports_each_fault_detected_stopped_in_time_and_nothing_lost_by_ihvs(tmp_path, guarded_model, sim_cell_path, product_path, capsys):
    out = tmp_path / "faults.json"
    spec = "vacuum_loss@moves=3@s=1.5,camera_freeze:hand@reads=3@for=1,protective_stop@commands=2"
    argv = ["eval", "--cell", str(sim_cell_path), "--product", str(product_path("led_package")), "--model", str(guarded_model[0]),
            "--trials", "1", "--sequences", "1", "--stages", "1", "--json", str(out), "--faults", spec]
    assert main(argv) == 0
    assert "fault plan" in capsys.readouterr().out
    report = json.loads(out.read_text())["fault_report"]
    plans = report["plans"]
    assert list(plans) == spec.split(",")
    assert plans["vacuum_loss@moves=3@s=1.5"]["injected"] == 1, "the transfer happens in the packing stage only"
    assert plans["vacuum_loss@moves=3@s=1.5"]["lost_by_fault"] == 1
    assert plans["camera_freeze:hand@reads=3@for=1"]["recovered"] == 2
    for plan, row in plans.items():
        assert row["injected"] >= 1 and row["detected"] == row["injected"] == row["stopped_in_time"], plan
        assert row["stop_s_max"] <= report["control_period_s"]
        assert row["lost_by_ihvs"] == 0 and row["misplaced_by_ihvs"] == 0, plan
    assert plans["vacuum_loss@moves=3@s=1.5"]["success_without_fault"] == {"n": 1, "rate": 1.0}
