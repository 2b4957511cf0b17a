"""How well the OOD guard tells abnormal scenes from normal ones (``ihvs eval --guard-trials N``).

Each trial is one packing stage through ``ihvs.packing.pack_stage``, the same path as on the
cell: the box holds ``k - 1`` products (k drawn from the stages 1-4), the next product waits at
the supply; it is picked with a random offset along its long axis, moved to the nominal start
above slot k, its goal estimated, servoed to, lowered and released, unless something refuses.
Scenarios (``SimWorld.reset_scene`` options):

- ``normal``: as in packing;
- ``foreign``: the product at the supply wears another product's label (the wrong product);
- ``rotated_<deg>``: it lies turned by that many degrees, so the pick makes a bad grip;
- ``box_x_<mm>``, ``box_y_<mm>``: the box (with what is in it) stands that far off its
  configured pose along X or Y.

Per scenario: refusals by the guard (GuardError, with the signals that fired), other errors, and
what the physics says of the products that were placed. On ``normal`` a refusal is a false
refusal; on the others a refusal is a catch, and a placement the judge accepts is no harm done.
Each abnormal trial is run a second time, the same, with the guard off: what the guard saved.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from ihvs.drivers.errors import DeviceError
from ihvs.errors import ControlError, GuardError
from ihvs.packing import PackSettings, pack_stage

SETTLE_S = 0.5  # after the lift, before the physics judges the placement


def scenarios(yaw_deg=(10.0,), box_mm: float = 20.0) -> dict[str, dict]:
    found = {"normal": {}, "foreign": {"next_foreign": True}}
    for yaw in yaw_deg:
        found[f"rotated_{yaw:g}deg"] = {"next_yaw_deg": float(yaw)}
    found[f"box_x_{box_mm:g}mm"] = {"box_offset_mm": (box_mm, 0.0)}
    found[f"box_y_{box_mm:g}mm"] = {"box_offset_mm": (0.0, box_mm)}
    return found


def guard_trial(run, scene: dict, rng: np.random.Generator, guard: bool = True) -> dict:
    """One stage in the given scene; ``run`` is the evaluation's ``_Run`` (cell, world, judge)."""
    cell, world, product = run.cell, run.world, run.product
    slot = int(rng.integers(1, product.box.slots))
    offset_m = float(rng.uniform(-1, 1) * product.suction_offset_range_mm / 1000.0)
    world.reset_scene(filled=slot, **scene)
    settings = PackSettings(stages=1, first_slot=slot, start_rule=run.settings.start_rule, guard=guard)
    held = {}
    entry = {"slot": slot, "pick_offset_mm": offset_m * 1000.0, "refused": False, "error": None, "signals": None}
    try:
        pack_stage(cell, product, run.estimator, run.control, settings, 1, product.slot_xy(slot), offset_m,
                   on_picked=lambda stage: held.update(product=world.held_product()))
    except GuardError as exc:
        entry.update(refused=True, view=exc.view, exceeded=exc.exceeded, signals=exc.signals, error=str(exc))
    except (ControlError, DeviceError) as exc:
        entry["error"] = f"{type(exc).__name__}: {exc}"
    entry["product_held"] = world.held_product() is not None
    released = "product" in held and world.held_product() is None and not entry["refused"] and entry["error"] is None
    if released:
        cell.clock.sleep_until(cell.clock.now() + SETTLE_S)
        problems = run.problems(world.placement(held["product"], slot))
        entry.update(placed=True, placed_ok=not problems, problems=problems)
    else:
        entry.update(placed=False, placed_ok=None, problems=[])
    return entry


def run_guard_trials(run, trials: int, yaw_deg=(10.0,), box_mm: float = 20.0) -> dict:
    """``trials`` stages per scenario; the report section ``guard``."""
    report = {}
    for index, (name, scene) in enumerate(scenarios(yaw_deg, box_mm).items()):
        results = []
        for trial in range(trials):
            seed = np.random.SeedSequence([run.settings.seed, 2, index, trial])
            result = guard_trial(run, scene, np.random.default_rng(seed))
            if name != "normal":
                bare = guard_trial(run, scene, np.random.default_rng(seed), guard=False)
                result["unguarded"] = {k: bare[k] for k in ("error", "placed", "placed_ok", "problems")}
            results.append(result)
        refused = sum(r["refused"] for r in results)
        fired = Counter(name for r in results for name in r.get("exceeded", []))
        report[name] = {
            "trials": trials, "refused": refused, "refusal_rate": refused / trials if trials else None,
            "signals_fired": dict(fired), "other_errors": sum(1 for r in results if r["error"] and not r["refused"]),
            "placed": sum(r["placed"] for r in results), "placed_ok": sum(1 for r in results if r["placed_ok"]),
            "held_after_refusal": sum(1 for r in results if r["refused"] and r["product_held"]),
            "unguarded_placed_bad": sum(1 for r in results if r.get("unguarded", {}).get("placed_ok") is False),
            "unguarded_errors": sum(1 for r in results if r.get("unguarded", {}).get("error")),
            "results": results,
        }
    normal = report.get("normal", {})
    abnormal = [v for k, v in report.items() if k != "normal"]
    return {
        "scenarios": report,
        "false_refusal_rate": normal.get("refusal_rate"),
        "catch_rate": {k: v["refusal_rate"] for k, v in report.items() if k != "normal"},
        "catch_rate_all": (sum(v["refused"] for v in abnormal) / sum(v["trials"] for v in abnormal)) if abnormal and trials else None,
    }


def guard_table(section: dict) -> str:
    head = (f"{'scenario':18s} {'trials':>6s} {'refused':>7s} {'rate':>6s} {'placed ok':>9s} {'placed bad':>10s} {'other err':>9s} "
            f"{'unguarded: bad/err':>18s}  signals")
    lines = [head]
    for name, r in section["scenarios"].items():
        rate = f"{100 * r['refusal_rate']:.0f}%" if r["refusal_rate"] is not None else "-"
        bad = r["placed"] - r["placed_ok"]
        signals = ", ".join(f"{k} {v}" for k, v in r["signals_fired"].items()) or "-"
        bare = "-" if name == "normal" else f"{r['unguarded_placed_bad']}/{r['unguarded_errors']}"
        lines.append(f"{name:18s} {r['trials']:6d} {r['refused']:7d} {rate:>6s} {r['placed_ok']:9d} {bad:10d} {r['other_errors']:9d} {bare:>18s}  {signals}")
    return "\n".join(lines)
