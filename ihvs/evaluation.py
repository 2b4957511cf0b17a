"""Evaluation in the simulated cell, the way the paper measured (DESIGN.md section 5).

    report = evaluate(cell_config, product, "models/led.safetensors", EvalSettings(trials=30, sequences=10))

- Positioning accuracy, per trial: reset the scene with slots 0 and 1 filled; pick the product
  out of slot 1 as data collection does, with a random suction offset; keep that pose as the
  true place pose; lift; move to a random start within the trained region (uniform in a square
  of +-``start_radius_mm`` about the true pose, the collection's walk bound); estimate the goal
  from ``I_z``, servo (and, for the baseline, correct); the error is the XY distance in mm
  between the final TCP and the true place pose.
- Sequential packing, per sequence: one product pre-placed, four placed with the packing code
  (``ihvs.packing``), each picked at the supply with a random offset along its long axis (the
  products' positions vary at a real supply). Physics judges each stage: every product placed
  so far rests on the floor, upright, inside its slot within the clearance (|error| <=
  clearance / 2 per axis), touching no wall and no neighbour. A sequence stops at its first
  failure; the success rate after stage k is the share of sequences whose first k stages all
  succeeded.

- Faults (``faults``, or the cell config's ``sim.faults``): each fault of the plan gets its own
  positioning trials and sequences, armed anew before each trial's ``position`` and at the start
  of each stage (before the pick), and disarmed after; ``ihvs.fault_report`` says per fault what
  was injected, detected, whether the arm stood still within one control period, and what
  happened to the products.
- Guard (``guard_trials``): single packing stages in normal and abnormal scenes
  (``ihvs.guard_report``): the OOD guard's false refusals and catches.

Evaluation may read the simulator's ground truth; the loop it evaluates never does. The same
seed gives the same trials, offsets and starts.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ihvs.config import CellConfig, ProductConfig, pose
from ihvs.control import write_tick_log
from ihvs.drivers.errors import DeviceError
from ihvs.errors import ConfigError, ControlError
from ihvs.packing import START_RULES, PackSettings, StageResult, pack_sequence, position

SETTLE_S = 0.5  # after the lift, before physics judges a placement: the product comes to rest
ON_FLOOR_MM = 1.0  # a product's bottom this close to the floor rests on it
UPRIGHT_DEG = 2.0  # tilted more: it rests on an edge (a wall, a neighbour); turned more: it blocks the next slot


@dataclass(frozen=True)
class EvalSettings:
    trials: int = 30
    sequences: int = 10
    stages: int = 4
    seed: int = 0
    start_radius_mm: float | None = None  # None: the walk bound of the model's training data
    start_rule: str = "step"
    tick_log: Path | None = None  # one JSON line per control tick, when given
    # Sim faults (``ihvs.sim.faults`` spec string), each run in its own trials, armed anew before
    # each trial's positioning and at the start of each stage: does every failure stop the arm
    # and keep the product?
    faults: str | None = None
    guard_trials: int = 0  # per guard scenario (ihvs.guard_report)
    guard_yaw_deg: tuple[float, ...] = (10.0,)
    guard_box_mm: float = 20.0

    def check(self) -> None:
        if self.trials < 0 or self.sequences < 0 or self.guard_trials < 0 or (self.trials == 0 and self.sequences == 0 and self.guard_trials == 0):
            raise ConfigError("evaluation needs --trials, --sequences or --guard-trials above 0 (and none below 0)")
        if self.start_rule not in START_RULES:
            raise ConfigError(f"start rule {self.start_rule!r} is not one of {', '.join(START_RULES)}")
        if self.faults:
            from ihvs.sim.faults import parse_faults

            parse_faults(self.faults)  # a bad spec stops before anything moves


def trained_start_radius(model_info: dict) -> tuple[float, str]:
    """The walk bound of the data the model was trained on, and where the figure came from."""
    try:
        meta = json.loads((Path(model_info["dataset"]["path"]) / "dataset.json").read_text())
        return float(meta["collect"]["walk_bound_mm"]), "the training data's walk bound"
    except (KeyError, OSError, ValueError, TypeError):
        from ihvs.collect import CollectSettings

        return CollectSettings().walk_bound_mm, "the collection's default walk bound (the training data was not found)"


def _stats(values) -> dict:
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(values.mean()), "std": float(values.std()), "n": int(values.size)}


def _percentiles_ms(values) -> dict:
    values = np.asarray(values, dtype=float) * 1000.0
    if values.size == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)), "max": float(values.max()), "n": int(values.size)}


def fault_plans(settings: EvalSettings, cell_config: CellConfig) -> list:
    """The faults to run, each in its own trials: ``settings.faults``, else the cell config's."""
    from ihvs.sim.faults import parse_faults

    return parse_faults(settings.faults) if settings.faults else list(cell_config.sim_world.faults)


class _Run:
    """State shared by the parts of one evaluation: cell, estimator, logs, timings, the fault
    plan in force (one fault, or None) and the fault records of the trials."""

    def __init__(self, cell, product: ProductConfig, estimator, settings: EvalSettings, radius_mm: float):
        self.cell, self.world, self.product = cell, cell.simulation, product
        self.estimator, self.settings, self.radius_m = estimator, settings, radius_mm / 1000.0
        self.control = cell.config.control
        self.latencies, self.slips, self.ticks, self.stage_seconds = [], [], [], []
        self.plan = None
        self.records: list[dict] = []
        self.watch = None
        self.world.faults.arm(self.world.time, [])  # faults act only inside the trials armed for them

    def begin(self):
        """Arm the plan in force now and mark where this trial's logs start."""
        from ihvs.fault_report import StopWatch, begin

        if self.plan is None:
            return None
        if self.watch is None:
            self.watch = StopWatch(self.world)
        self.world.faults.arm(self.world.time, [self.plan])
        return begin(self.world, self.cell, self.watch)

    def close(self, mark, error, placed_ok, ok) -> dict | None:
        """The fault record of the trial that started at ``mark``; disarms the plan."""
        from ihvs.fault_report import record

        if mark is None:
            return None
        period = 1.0 / self.control.rate_hz
        self.world.advance_to(self.world.time + period)  # what the arm did after the trial ended counts too
        entry = record(self.world, self.cell, self.watch, mark, self.plan.spec, period, error, placed_ok, ok)
        self.world.faults.arm(self.world.time, [])
        self.records.append(entry)
        return entry

    def injected_since(self, mark) -> list[str]:
        return [f"{i.kind}:{i.target}@{i.time_s:.2f}s" for i in self.world.faults.injections[mark.injections:]] if mark else []

    def after_failure(self) -> dict:
        """What the simulator says about the cell after a failure (ground truth)."""
        return {"arm_stopped": not self.world.controller.target.any(), "product_held": self.world.held_product() is not None}

    def record(self, servo_result, **context) -> None:
        self.latencies += servo_result.latencies_s.tolist()
        self.slips += servo_result.slips_s.tolist()
        self.ticks.append(servo_result.ticks)
        if self.settings.tick_log is not None:
            write_tick_log(self.settings.tick_log, servo_result.log, {"method": self.estimator.method, "product": self.product.name, **context})

    def positioning_trial(self, trial: int) -> dict:
        product, arm = self.product, self.cell.arm
        rng = np.random.default_rng(np.random.SeedSequence([self.settings.seed, 0, trial]))
        offset_mm = float(rng.uniform(-product.suction_offset_range_mm, product.suction_offset_range_mm))
        start_offset = rng.uniform(-self.radius_m, self.radius_m, 2)
        self.world.reset_scene(filled=2)
        goal_xy = product.slot_xy(1) + (0.0, offset_mm / 1000.0)
        arm.move_l(pose(goal_xy, product.servo_z_m))
        arm.move_l(pose(goal_xy, product.box_pick_z_m))
        self.cell.gripper.grip()
        arm.move_l(pose(goal_xy, product.servo_z_m))
        true_xy = arm.tcp_pose()[:2].copy()
        entry = {"trial": trial, "suction_offset_mm": offset_mm, "start_offset_mm": (start_offset * 1000).tolist(), "fault": None}
        mark, failure = self.begin(), None
        try:
            result = position(self.cell, product, self.estimator, self.control, true_xy + start_offset)
        except (ControlError, DeviceError) as exc:
            # Where the arm stopped is where this trial ended: its error counts, with the reason.
            failure = exc
            entry.update(fault=f"{type(exc).__name__}: {exc}", converged=False, ticks=None, estimated_error_mm=None, **self.after_failure())
            final_xy = self.world.tcp_pose()[:2]
        else:
            self.record(result.servo, part="positioning", trial=trial)
            entry.update(converged=result.servo.converged, ticks=result.servo.ticks,
                         estimated_error_mm=float(np.linalg.norm(result.servo.error_m) * 1000.0))
            final_xy = result.final_xy
        error = final_xy - true_xy
        error_mm = float(np.linalg.norm(error) * 1000.0)
        if mark is not None:
            entry["injected"] = self.injected_since(mark)
            ok = failure is None and entry["converged"] and error_mm <= product.box.clearance_mm / 2.0
            entry["fault_record"] = self.close(mark, failure, None, ok)
        return {**entry, "error_mm": error_mm, "error_xy_mm": (error * 1000).tolist()}

    def problems(self, p) -> list[str]:
        """Why one placement (a ``Placement``) is not a proper one."""
        problems = []
        half = self.product.box.clearance_mm / 2.0
        if abs(p.height_above_floor_mm) > ON_FLOOR_MM:
            problems.append(f"slot {p.slot}: {p.height_above_floor_mm:.1f} mm above the floor")
        if p.tilt_deg > UPRIGHT_DEG:
            problems.append(f"slot {p.slot}: tilted {p.tilt_deg:.1f} deg")
        if abs(p.yaw_deg) > UPRIGHT_DEG:
            problems.append(f"slot {p.slot}: turned {p.yaw_deg:+.1f} deg in its slot")
        if max(abs(e) for e in p.error_xy_mm) > half:
            problems.append(f"slot {p.slot}: {p.error_xy_mm[0]:+.2f}, {p.error_xy_mm[1]:+.2f} mm off centre (play +-{half:g} mm)")
        if p.touching:
            problems.append(f"slot {p.slot}: touching {', '.join(p.touching)}")
        return problems

    def judge(self, placed: dict[int, int]) -> list[str]:
        """Why the products placed so far (slot -> product index) are not properly packed."""
        return [problem for slot, index in sorted(placed.items()) for problem in self.problems(self.world.placement(index, slot))]

    def sequence(self, index: int) -> dict:
        product, settings = self.product, self.settings
        rng = np.random.default_rng(np.random.SeedSequence([settings.seed, 1, index]))
        offsets_mm = rng.uniform(-product.suction_offset_range_mm, product.suction_offset_range_mm, settings.stages)
        self.world.reset_scene(filled=1)
        placed = {0: self._product_in(0)}
        held: dict[int, int] = {}
        stages: list[dict] = []
        marks = [self.begin()]  # the stage under way; re-armed at the start of each stage
        first = marks[0]

        def picked(stage: int) -> None:
            held[stage] = self.world.held_product()

        def judged(result: StageResult) -> bool:
            self.record(result.positioning.servo, part="sequential", sequence=index, stage=result.stage)
            self.stage_seconds.append(result.seconds)
            self.cell.clock.sleep_until(self.cell.clock.now() + SETTLE_S)
            placed[result.slot] = held[result.stage]
            problems = self.judge(placed)
            p = self.world.placement(held[result.stage], result.slot)
            stage = {**result.summary(), "ok": not problems, "problems": problems,
                     "placement_error_xy_mm": list(p.error_xy_mm), "suction_offset_mm": float(offsets_mm[result.stage - 1])}
            if marks[-1] is not None:
                own = not self.problems(p)
                stage["fault_record"] = self.close(marks[-1], None, own, own and not problems)
                marks.append(self.begin())
            stages.append(stage)
            return not problems

        pack = PackSettings(stages=settings.stages, start_rule=settings.start_rule)
        failure = None
        try:
            pack_sequence(self.cell, product, self.estimator, self.control, pack, offsets_mm / 1000.0, judged, picked)
        except (ControlError, DeviceError) as exc:
            failure = {"stage": len(stages) + 1, "reason": f"{type(exc).__name__}: {exc}", **self.after_failure()}
            if marks[-1] is not None:
                failure["fault_record"] = self.close(marks[-1], exc, self._released_ok(marks[-1], held.get(len(stages) + 1), len(stages) + 1), False)
        if failure is None and stages and not stages[-1]["ok"]:
            failure = {"stage": stages[-1]["stage"], "reason": "; ".join(stages[-1]["problems"])}
        succeeded = sum(1 for s in stages if s["ok"]) if failure is None else failure["stage"] - 1
        result = {"sequence": index, "stages_succeeded": succeeded, "failure": failure, "stages": stages}
        if first is not None:
            result["injected"] = self.injected_since(first)
            self.world.faults.arm(self.world.time, [])
        return result

    def _released_ok(self, mark, product: int | None, slot: int) -> bool | None:
        """After a stage aborted: the judge's verdict on its product if it was released (None if not)."""
        if product is None or not any(e[1] == "release" for e in self.world.vacuum.events[mark.vacuum_events:]):
            return None
        self.cell.clock.sleep_until(self.cell.clock.now() + SETTLE_S)
        return not self.problems(self.world.placement(product, slot))

    def _product_in(self, slot: int) -> int:
        """The product standing in ``slot`` after a reset (ground truth)."""
        centre = self.world.slot_xy(slot)
        distances = [np.linalg.norm(self.world.product_pose(i)[0][:2] - centre) for i in range(self.product.box.slots)]
        return int(np.argmin(distances))


def evaluate(
    cell_config: CellConfig, product: ProductConfig, model_path: Path, settings: EvalSettings, method: str | None = None,
    cfil_approach: str | None = None,
) -> dict:
    """Both measurements with the model in ``model_path``; returns the report ``ihvs eval`` writes."""
    from ihvs.checkpoint import read_checkpoint
    from ihvs.estimators import load_estimator

    settings.check()
    estimator = load_estimator(model_path, cell_config, product, method, cfil_approach=cfil_approach)
    if settings.start_radius_mm is not None:
        radius, source = settings.start_radius_mm, "--start-radius-mm"
    else:
        radius, source = trained_start_radius(read_checkpoint(model_path)[1])
    report = evaluate_estimator(cell_config, product, estimator, settings, radius)
    report["positioning_mm"]["start_radius_from"] = source
    report["model"] = str(model_path)
    report["approach"] = getattr(estimator, "approach", "servo")
    return report


def evaluate_estimator(
    cell_config: CellConfig, product: ProductConfig, estimator, settings: EvalSettings, start_radius_mm: float, cell=None,
) -> dict:
    """Both measurements with any ``Estimator``, on ``cell`` (built, not connected) or a newly
    opened simulated cell; the cell is released (and its renderers closed) at the end."""
    from ihvs.cell import open_cell
    from ihvs.model_faults import with_model_faults

    settings.check()
    if not cell_config.is_sim:
        raise ConfigError(f"cell {cell_config.name!r} is not simulated: evaluation judges placements by the simulator's physics")
    PackSettings(stages=settings.stages, start_rule=settings.start_rule).check(product)
    plans = fault_plans(settings, cell_config)
    started = time.perf_counter()
    cell = cell or open_cell(cell_config, product)
    trials, sequences, guard = [], [], None
    try:
        with cell:
            cell.gripper.activate()
            run = _Run(cell, product, with_model_faults(estimator, cell) if plans else estimator, settings, start_radius_mm)
            for plan in plans or [None]:
                run.plan = plan
                tag = {"fault_plan": plan.spec} if plan is not None else {}
                trials += [{**run.positioning_trial(i), **tag} for i in range(settings.trials)]
            positioning_s = time.perf_counter() - started
            for plan in plans or [None]:
                run.plan = plan
                tag = {"fault_plan": plan.spec} if plan is not None else {}
                sequences += [{**run.sequence(j), **tag} for j in range(settings.sequences)]
            run.plan = None
            if settings.guard_trials:
                from ihvs.guard_report import run_guard_trials

                guard = run_guard_trials(run, settings.guard_trials, settings.guard_yaw_deg, settings.guard_box_mm)
    finally:
        cell.simulation.close()  # its renderers hold GL contexts
    total_s = time.perf_counter() - started
    errors = [t["error_mm"] for t in trials]
    # Empty when no sequence was run (--sequences 0).
    rates = [float(np.mean([s["stages_succeeded"] >= k for s in sequences])) for k in range(1, settings.stages + 1)] if sequences else []
    return {
        "product": product.name,
        "method": estimator.method,
        "positioning_mm": {**_stats(errors), "errors": errors, "start_radius_mm": start_radius_mm, "trials": trials},
        "sequential": {
            "sequences": settings.sequences, "stages": settings.stages, "success_rate_by_stage": rates,
            "start_rule": settings.start_rule, "results": sequences,
        },
        "timing": {
            "wall_s": total_s, "positioning_wall_s": positioning_s, "sequential_wall_s": total_s - positioning_s,
            "tick_latency_ms": _percentiles_ms(run.latencies), "deadline_slip_ms": _percentiles_ms(run.slips),
            "servo_ticks": _stats(run.ticks), "stage_sim_s": _stats(run.stage_seconds),
        },
        "seed": settings.seed,
        **({"faults": settings.faults} if settings.faults else {}),
        **({"fault_report": _fault_summary(run.records, cell_config)} if plans else {}),
        **({"guard": guard} if guard is not None else {}),
    }


def _fault_summary(records: list[dict], cell_config: CellConfig) -> dict:
    from ihvs.fault_report import summarise

    return summarise(records, 1.0 / cell_config.control.rate_hz)


def summary_line(report: dict) -> str:
    p, s = report["positioning_mm"], report["sequential"]
    positioning = f"{p['mean']:.2f} +- {p['std']:.2f} mm (n={p['n']})" if p["n"] else "not measured"
    rates = ", ".join(f"{100 * r:.0f}%" for r in s["success_rate_by_stage"]) if s["sequences"] else "not measured"
    return f"{report['product']} {report['method']}: positioning {positioning}; success by stage {rates} over {s['sequences']} sequences"
