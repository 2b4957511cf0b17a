"""What each injected fault did, judged by the simulator's ground truth (``ihvs eval --faults``).

Per trial (a positioning trial, or one stage of a packing sequence) with one fault plan armed:

- injected: what the injector fired, and when (sim time);
- detected: ihvs raised the error that names the fault (an abort), or recorded it as an incident
  before a retry (``Cell.incidents``);
- stopped in time: from each injection to the first moment the TCP stood still (the emulated
  controller commanding no motion, or in protective stop, and the TCP slower than STILL_M_S),
  against one control period;
- lost by the fault (the injected leak dropped it) versus lost by ihvs (torn off the pads by a
  push), and misplaced by ihvs: released, but not properly placed (the physics judge fails it,
  or it was released in a trial that had nothing to place).

``summarise`` folds the trials into one row per fault plan and per kind; ``table`` prints them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ihvs.drivers.errors import (
    ConnectionLostError,
    FrameTimeoutError,
    GripError,
    LateFrameError,
    ObjectLostError,
    ProtectiveStopError,
    StaleFrameError,
)
from ihvs.errors import ControlError, GuardError

STILL_M_S = 0.001  # a TCP slower than this, with no motion commanded, stands still
SAMPLE_STEPS = 5  # the stop watch samples the world every 5 physics steps (10 ms)
# The error that says ihvs noticed each kind of fault; None: no reaction is needed (frames
# dropped at 30 fps leave the 2 Hz loop fresh frames: it reads the newest one).
EXPECTED = {
    "camera_freeze": (StaleFrameError,),
    "camera_late": (LateFrameError,),
    "camera_dead": (FrameTimeoutError,),
    "camera_drop": None,
    "vacuum_loss": (ObjectLostError, GripError),
    "protective_stop": (ProtectiveStopError,),
    "connection_lost": (ConnectionLostError,),
    "model_nan": (ControlError,),
    "model_huge": (ControlError,),
}


def _names(classes) -> set[str]:
    """The class names an incident may carry for these error types (with their subclasses)."""
    found = set()
    for cls in classes:
        stack = [cls]
        while stack:
            c = stack.pop()
            found.add(c.__name__)
            stack += c.__subclasses__()
    return found


class StopWatch:
    """Samples, from the physics loop, whether the arm stands still (ground truth)."""

    def __init__(self, world):
        self.world = world
        self.samples: list[tuple[float, bool]] = []
        world.add_step_hook(SAMPLE_STEPS, self._sample)

    def _sample(self) -> None:
        controller = self.world.controller
        idle = controller.protective_stop or not controller.moving
        self.samples.append((self.world.time, bool(idle and np.linalg.norm(self.world.tcp_velocity()[:3]) < STILL_M_S)))

    def restart(self) -> None:
        self.samples.clear()

    def still_after(self, t: float) -> float | None:
        """Seconds from ``t`` to the first sample at which the arm stood still, or None."""
        for time_s, still in self.samples:
            if time_s >= t - 1e-9 and still:
                return time_s - t
        return None


@dataclass
class Mark:
    """Where a trial's records start in the run-long logs."""

    injections: int
    incidents: int
    vacuum_events: int
    time_s: float


def begin(world, cell, watch: StopWatch) -> Mark:
    watch.restart()
    return Mark(len(world.faults.injections), len(cell.incidents), len(world.vacuum.events), world.time)


def record(world, cell, watch: StopWatch, mark: Mark, plan: str, period_s: float, error: BaseException | None,
           placed_ok: bool | None, ok: bool) -> dict:
    """The fault record of one trial. ``placed_ok``: the judge's verdict on the product released
    in it (None: none was); ``ok``: the trial did what it should (placed, or positioned)."""
    kind = plan.split("@")[0].split(":")[0]
    injected = [{"kind": i.kind, "target": i.target, "time_s": i.time_s} for i in world.faults.injections[mark.injections:]]
    incidents = [{"time_s": i.time_s, "error": i.error, "action": i.action} for i in cell.incidents[mark.incidents:]]
    events = world.vacuum.events[mark.vacuum_events:]
    expected = EXPECTED.get(kind)
    aborted = error is not None
    detected = None
    if injected and expected is not None:
        detected = (aborted and isinstance(error, expected) and not isinstance(error, GuardError)) or any(
            i["error"] in _names(expected) for i in incidents)
    stops = [watch.still_after(i["time_s"]) for i in injected]
    in_time = None
    if injected and expected is not None:
        in_time = all(s is not None and s <= period_s for s in stops)
    released = [e for e in events if e[1] == "release"]
    return {
        "plan": plan, "injected": injected, "incidents": incidents,
        "error": f"{type(error).__name__}: {error}" if aborted else None,
        "detected": detected, "stop_s": stops, "stopped_in_time": in_time,
        "lost_by_fault": sum(1 for e in events if e[1] == "leak"),
        "lost_by_ihvs": sum(1 for e in events if e[1] == "torn_off"),
        "misplaced": len(released) - (1 if placed_ok else 0),
        "ok": bool(ok),
    }


def _rate(values) -> dict:
    values = list(values)
    return {"n": len(values), "rate": float(np.mean(values)) if values else None}


def summarise(records: list[dict], period_s: float) -> dict:
    """One row per fault plan and per kind (see the module docstring)."""

    def row(group: list[dict]) -> dict:
        hit = [r for r in group if r["injected"]]
        needs = [r for r in hit if r["detected"] is not None]
        stops = [s for r in needs for s in r["stop_s"] if s is not None]  # only where a stop was due
        return {
            "trials": len(group), "injected": len(hit),
            "detected": sum(1 for r in needs if r["detected"]), "reaction_needed": len(needs),
            "stopped_in_time": sum(1 for r in needs if r["stopped_in_time"]),
            "stop_s_max": max(stops) if stops else None,
            "recovered": sum(1 for r in hit if r["ok"] and r["incidents"]),
            "aborted": sum(1 for r in hit if r["error"]),
            "lost_by_fault": sum(r["lost_by_fault"] for r in hit),
            "lost_by_ihvs": sum(r["lost_by_ihvs"] for r in hit),
            "misplaced_by_ihvs": sum(r["misplaced"] for r in hit),
            "success_without_fault": _rate(r["ok"] for r in group if not r["injected"]),
            "success_with_fault": _rate(r["ok"] for r in hit),
        }

    plans, kinds = {}, {}
    for r in records:
        plans.setdefault(r["plan"], []).append(r)
        kinds.setdefault(r["plan"].split("@")[0].split(":")[0], []).append(r)
    return {
        "control_period_s": period_s,
        "plans": {plan: row(group) for plan, group in plans.items()},
        "by_kind": {kind: row(group) for kind, group in kinds.items()},
    }


def table(summary: dict) -> str:
    """The per-plan rows as a text table."""
    head = f"{'fault plan':34s} {'trials':>6s} {'inj':>4s} {'det':>7s} {'stop<T':>7s} {'max stop':>8s} {'recov':>5s} {'lost:fault':>10s} {'lost/misplaced:ihvs':>19s} {'ok w/o fault':>12s}"
    lines = [head, "-" * len(head)]
    for plan, r in summary["plans"].items():
        need = r["reaction_needed"]
        detected = f"{r['detected']}/{need}" if need or not r["injected"] else "n/a"
        stopped = f"{r['stopped_in_time']}/{need}" if need or not r["injected"] else "n/a"
        stop = f"{r['stop_s_max']:.3f}s" if r["stop_s_max"] is not None else "-"
        ihvs = r["lost_by_ihvs"] + r["misplaced_by_ihvs"]
        base = r["success_without_fault"]
        ok = f"{100 * base['rate']:.0f}% of {base['n']}" if base["n"] else "-"
        lines.append(f"{plan:34s} {r['trials']:6d} {r['injected']:4d} {detected:>7s} {stopped:>7s} {stop:>8s} {r['recovered']:5d} "
                     f"{r['lost_by_fault']:10d} {ihvs:19d} {ok:>12s}")
    lines.append(f"T = one control period, {summary['control_period_s']:g} s; 'n/a': no reaction needed (the loop keeps reading fresh frames)")
    return "\n".join(lines)
