"""Faults injected into the simulated devices, to check that ihvs fails safe.

A fault plan is a list of faults, from the cell config (``sim.faults``) or a spec string
(``ihvs eval --faults``). Each fault has a kind, a target where the kind needs one, and a
trigger counted from when the plan was last armed: simulated seconds (``after_s``), reads of its
camera (``after_reads``) or speed commands to the arm (``after_commands``). The fakes ask the
injector what to do at each read or command; the world asks it at each physics step. Each
injection is recorded, so a report can compare what was injected with what was detected.

Spec strings: faults separated by commas, each ``kind[:camera][@trigger=value]``, e.g.
``camera_freeze:hand@reads=5,vacuum_loss@s=2.5,protective_stop@commands=3``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pydantic import Field, ValidationError, model_validator

from ihvs.errors import ConfigError
from ihvs.schema import StrictModel

CAMERA_KINDS = ("camera_freeze", "camera_drop", "camera_late", "camera_dead")
FaultKind = Literal[
    "camera_freeze",  # the camera delivers the same frame again
    "camera_drop",  # frames go missing: every other one is skipped
    "camera_late",  # frames arrive late_s after they were taken
    "camera_dead",  # the camera stops answering
    "vacuum_loss",  # the product falls off the pads (a leak), suction stays on
    "protective_stop",  # the arm's safety system stops it
    "connection_lost",  # the arm stops answering (the controller's watchdog stops it)
]
TRIGGERS = {"s": "after_s", "reads": "after_reads", "commands": "after_commands"}
# These act once when they fire (the product falls, the arm stops); the others stay in force.
ONE_SHOT = ("vacuum_loss", "protective_stop")


class Fault(StrictModel):
    kind: FaultKind
    camera: Literal["hand", "inhand"] | None = None
    after_s: float | None = Field(None, ge=0)
    after_reads: int | None = Field(None, ge=0)
    after_commands: int | None = Field(None, ge=0)
    late_s: float = Field(0.3, gt=0, le=10)  # camera_late: delay of each frame

    @model_validator(mode="after")
    def _check(self) -> "Fault":
        triggers = [t for t in (self.after_s, self.after_reads, self.after_commands) if t is not None]
        if len(triggers) > 1:
            raise ValueError(f"{self.kind}: give one trigger (after_s, after_reads or after_commands), not several")
        if self.kind in CAMERA_KINDS and self.camera is None:
            raise ValueError(f"{self.kind} needs the camera it hits: hand or inhand")
        if self.kind not in CAMERA_KINDS and self.camera is not None:
            raise ValueError(f"{self.kind} does not act on a camera; drop ':{self.camera}'")
        if self.after_reads is not None and self.kind not in CAMERA_KINDS:
            raise ValueError(f"{self.kind} cannot count camera reads; use @s= or @commands=")
        return self


def parse_faults(spec: str) -> list[Fault]:
    """Faults from a spec string (see the module docstring); ConfigError names what is wrong."""
    faults = []
    for item in filter(None, (part.strip() for part in spec.split(","))):
        head, _, trigger = item.partition("@")
        kind, _, camera = head.partition(":")
        fields: dict = {"kind": kind}
        if camera:
            fields["camera"] = camera
        if trigger:
            name, _, value = trigger.partition("=")
            if name not in TRIGGERS or not value:
                raise ConfigError(f"fault {item!r}: the trigger must be @s=SECONDS, @reads=N or @commands=N")
            fields[TRIGGERS[name]] = value
        try:
            faults.append(Fault.model_validate(fields))
        except ValidationError as exc:
            reasons = "; ".join(e["msg"] for e in exc.errors())
            raise ConfigError(f"fault {item!r}: {reasons}") from None
    return faults


@dataclass
class Injection:
    kind: str
    target: str
    time_s: float


class FaultInjector:
    """Decides, at each read, command and step, which armed fault fires. A fault without a
    trigger fires at once. Camera faults and a lost connection stay in force once fired, until
    the plan is re-armed; a vacuum loss or a protective stop happens once."""

    def __init__(self, faults: list[Fault] | tuple = ()):
        self.faults = list(faults)
        self.injections: list[Injection] = []
        self.arm(0.0)

    @property
    def faults(self) -> list[Fault]:
        return self._faults

    @faults.setter
    def faults(self, faults) -> None:
        self._faults = list(faults)
        self.active = bool(self._faults)  # read at every physics step: a plain attribute

    def arm(self, now: float, faults: list[Fault] | None = None) -> None:
        """Start counting again from ``now``; optionally replace the plan."""
        if faults is not None:
            self.faults = faults
        self._start = now
        self._reads = {"hand": 0, "inhand": 0}
        self._commands = 0
        self._fired: set[int] = set()

    def _due(self, i: int, fault: Fault, now: float) -> bool:
        if i in self._fired:
            return fault.kind not in ONE_SHOT
        if fault.after_s is not None:
            due = now - self._start >= fault.after_s
        elif fault.after_reads is not None:
            due = self._reads[fault.camera] > fault.after_reads
        elif fault.after_commands is not None:
            due = self._commands > fault.after_commands
        else:
            due = True
        if due:
            self._fired.add(i)
            self.injections.append(Injection(fault.kind, fault.camera or _TARGET[fault.kind], now))
        return due

    def camera_fault(self, role: str, now: float) -> Fault | None:
        """Called at every read of camera ``role``: the camera fault in force, if any."""
        self._reads[role] += 1
        for i, fault in enumerate(self.faults):
            if fault.camera == role and self._due(i, fault, now):
                return fault
        return None

    def command_fault(self, now: float) -> str | None:
        """Called at every speed command: 'protective_stop' or 'connection_lost' if due."""
        self._commands += 1
        return self.arm_fault(now)

    def arm_fault(self, now: float) -> str | None:
        for i, fault in enumerate(self.faults):
            if fault.kind in ("protective_stop", "connection_lost") and self._due(i, fault, now):
                return fault.kind
        return None

    def timed_faults(self, now: float) -> list[str]:
        """Called from the physics loop: kinds that act on the world by themselves."""
        return [f.kind for i, f in enumerate(self.faults) if f.kind in ("vacuum_loss", "protective_stop") and self._due(i, f, now)]


_TARGET = {"vacuum_loss": "gripper", "protective_stop": "arm", "connection_lost": "arm"}
