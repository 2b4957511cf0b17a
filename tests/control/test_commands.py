"""``ihvs eval``, ``ihvs train --method cfil`` and ``ihvs pack`` through the command line."""

from __future__ import annotations

import json

import pytest

from ihvs.cli import main

pytestmark = pytest.mark.slow


def _eval(tmp_path, sim_cell_path, product_path, model, *extra):
    out = tmp_path / "report.json"
    ticks = tmp_path / "ticks.jsonl"
    argv = ["eval", "--cell", str(sim_cell_path), "--product", str(product_path("led_package")), "--model", str(model),
            "--trials", "2", "--sequences", "1", "--stages", "2", "--json", str(out), "--tick-log", str(ticks), *extra]
    return main(argv), out, ticks


def _check_schema(report: dict, method: str, trials: int, sequences: int, stages: int) -> None:
    assert isinstance(report["product"], str) and report["product"] == "led_package"
    assert report["method"] == method
    positioning = report["positioning_mm"]
    assert {"mean", "std", "n", "errors"} <= set(positioning)
    assert positioning["n"] == trials == len(positioning["errors"])
    assert all(isinstance(e, float) and e >= 0 for e in positioning["errors"])
    assert positioning["mean"] == pytest.approx(sum(positioning["errors"]) / trials)
    sequential = report["sequential"]
    assert sequential["sequences"] == sequences and sequential["stages"] == stages
    rates = sequential["success_rate_by_stage"]
    assert len(rates) == (stages if sequences else 0) and all(0.0 <= r <= 1.0 for r in rates)
    assert all(a >= b for a, b in zip(rates, rates[1:])), "a sequence stops at its first failure"
    timing = report["timing"]
    assert isinstance(timing, dict) and timing["wall_s"] > 0
    assert {"p50", "p99"} <= set(timing["tick_latency_ms"]) and {"p99"} <= set(timing["deadline_slip_ms"])


def test_eval_writes_the_report_in_the_agreed_schema(tmp_path, sim_cell_path, product_path, small_ihvs_model, sim_led_dataset):
    code, out, ticks = _eval(tmp_path, sim_cell_path, product_path, small_ihvs_model, "--seed", "3")
    assert code == 0
    report = json.loads(out.read_text())
    _check_schema(report, "ihvs", trials=2, sequences=1, stages=2)
    assert report["seed"] == 3
    # Starts lie inside the region the training walk covered.
    bound = json.loads((sim_led_dataset / "dataset.json").read_text())["collect"]["walk_bound_mm"]
    assert report["positioning_mm"]["start_radius_mm"] == bound
    assert all(abs(v) <= bound for trial in report["positioning_mm"]["trials"] for v in trial["start_offset_mm"])
    lines = [json.loads(line) for line in ticks.read_text().splitlines()]
    assert lines and {"x_m", "x_std_m", "goal_m", "sent", "latency_s", "slip_s", "part"} <= set(lines[0])
    assert {line["part"] for line in lines} <= {"positioning", "sequential"}


def test_the_same_seed_repeats_the_trials(tmp_path, sim_cell_path, product_path, small_ihvs_model):
    reports = []
    for run in ("a", "b"):
        (tmp_path / run).mkdir()
        code, out, _ = _eval(tmp_path / run, sim_cell_path, product_path, small_ihvs_model, "--sequences", "0")
        assert code == 0
        reports.append(json.loads(out.read_text())["positioning_mm"])
    assert reports[0]["errors"] == reports[1]["errors"]
    assert [t["start_offset_mm"] for t in reports[0]["trials"]] == [t["start_offset_mm"] for t in reports[1]["trials"]]


def test_the_baseline_trains_and_evaluates_through_the_commands(tmp_path, sim_cell_path, product_path, sim_led_dataset):
    model = tmp_path / "cfil.safetensors"
    assert main(["train", "--method", "cfil", "--data", str(sim_led_dataset), "--out", str(model), "--epochs", "2"]) == 0
    assert (tmp_path / "cfil.config.yaml").is_file() and len((tmp_path / "cfil.log.jsonl").read_text().splitlines()) == 2
    code, out, _ = _eval(tmp_path, sim_cell_path, product_path, model, "--method", "cfil", "--sequences", "0")
    assert code == 0
    _check_schema(json.loads(out.read_text()), "cfil", trials=2, sequences=0, stages=2)


def test_eval_refuses_a_model_of_the_other_method(tmp_path, capsys, sim_cell_path, product_path, small_cfil_model):
    code, _, _ = _eval(tmp_path, sim_cell_path, product_path, small_cfil_model)  # --method defaults to ihvs
    err = capsys.readouterr().err
    assert code == 2 and "holds a 'cfil' model" in err and "Traceback" not in err


def test_eval_refuses_a_model_for_another_product(tmp_path, capsys, sim_cell_path, product_path, small_ihvs_model):
    out = tmp_path / "r.json"
    code = main(["eval", "--cell", str(sim_cell_path), "--product", str(product_path("cable_package")), "--model", str(small_ihvs_model),
                 "--trials", "1", "--sequences", "0", "--json", str(out)])
    assert code == 2 and "led_package" in capsys.readouterr().err and not out.exists()


def test_pack_refuses_more_stages_than_slots_before_moving(tmp_path, capsys, sim_cell_path, product_path, small_ihvs_model):
    code = main(["pack", "--cell", str(sim_cell_path), "--product", str(product_path("led_package")), "--model", str(small_ihvs_model),
                 "--stages", "5"])
    assert code == 2 and "at most 4 stages" in capsys.readouterr().err


def test_a_corrupt_baseline_file_is_a_plain_error(tmp_path, small_cfil_model):
    from ihvs.cfil import CfilModel
    from ihvs.errors import CheckpointError

    data = bytearray(small_cfil_model.read_bytes())
    data[-20] ^= 0xFF  # a flipped bit inside the weights
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="checksum"):
        CfilModel.load(broken)
