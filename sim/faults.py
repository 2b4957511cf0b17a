"""Faults injected into the simulated devices (and the model), to check that ihvs fails safe.

A fault plan is a list of faults, from the cell config (``sim.faults``) or a spec string
(``ihvs eval --faults``). Each fault has a kind, a target where the kind needs one, and a
trigger counted from when the plan was last armed: an event count, reads of its camera or of
the model (``after_reads``), speed commands to the arm (``after_commands``) or straight moves
(``after_moves``); and/or simulated seconds (``after_s``): alone, counted from arming; with an
event, counted from that event (``moves=3@s=1.5``: 1.5 s into the fourth move). The fakes ask
the injector what to do at each read, command and move; the world asks it at each physics step;
the model wrapper (``ihvs.model_faults``) at each estimate. Each injection is recorded, so a
report can compare what was injected with what was detected.

Spec strings: faults separated by commas, each ``kind[:camera][@setting=value]...``, settings
``s``, ``reads``, ``commands``, ``moves`` and, for camera and model faults, ``for`` (how many reads
the fault lasts once it fired; default: until the plan is armed again). E.g.
``camera_freeze:hand@reads=5,vacuum_loss@s=2.5,protective_stop@commands=3,model_nan@reads=4@for=1``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pydantic import Field, ValidationError, model_validator

from ihvs.errors import ConfigError
from ihvs.schema import StrictModel

CAMERA_KINDS = ("camera_freeze", "camera_drop", "camera_late", "camera_dead")
MODEL_KINDS = ("model_nan", "model_huge")
ARM_KINDS = ("protective_stop", "connection_lost")
FaultKind = Literal[
    "camera_freeze",  # the camera delivers the same frame again
    "camera_drop",  # frames go missing: every other one is skipped
    "camera_late",  # frames arrive late_s after they were taken
    "camera_dead",  # the camera stops answering
    "vacuum_loss",  # the product falls off the pads (a leak), suction stays on
    "protective_stop",  # the arm's safety system stops it
    "connection_lost",  # the arm stops answering (the controller's watchdog stops it)
    "model_nan",  # the model's estimate comes out NaN
    "model_huge",  # the model's estimate comes out finite but absurdly large
]
TRIGGERS = {"s": "after_s", "reads": "after_reads", "commands": "after_commands", "moves": "after_moves"}
EVENTS = ("after_reads", "after_commands", "after_moves")
# The controller's watchdog stops the arm this long after the client fell silent (the real
# driver's default watchdog_hz of 10).
WATCHDOG_S = 0.1
# These act once when they fire (the product falls, the arm stops); the others stay in force.
ONE_SHOT = ("vacuum_loss", "protective_stop")


class Fault(StrictModel):
    kind: FaultKind
    camera: Literal["hand", "inhand"] | None = None
    after_s: float | None = Field(None, ge=0)
    after_reads: int | None = Field(None, ge=0)
    after_commands: int | None = Field(None, ge=0)
    after_moves: int | None = Field(None, ge=0)
    count: int | None = Field(None, ge=1)  # camera and model faults: reads affected once fired
    late_s: float = Field(0.3, gt=0, le=10)  # camera_late: delay of each frame

    @model_validator(mode="after")
    def _check(self) -> "Fault":
        events = [name for name in EVENTS if getattr(self, name) is not None]
        if len(events) > 1:
            raise ValueError(f"{self.kind}: give one event trigger (reads, commands or moves), not several; s= may be added as a delay")
        if self.kind in CAMERA_KINDS and self.camera is None:
            raise ValueError(f"{self.kind} needs the camera it hits: hand or inhand")
        if self.kind not in CAMERA_KINDS and self.camera is not None:
            raise ValueError(f"{self.kind} does not act on a camera; drop ':{self.camera}'")
        if self.after_reads is not None and self.kind not in CAMERA_KINDS + MODEL_KINDS:
            raise ValueError(f"{self.kind} cannot count camera reads; use @s=, @commands= or @moves=")
        if self.count is not None and self.kind not in CAMERA_KINDS + MODEL_KINDS:
            raise ValueError(f"{self.kind} acts at once and cannot last for a number of reads; drop @for=")
        return self

    @property
    def target(self) -> str:
        return self.camera or _TARGET[self.kind]

    @property
    def spec(self) -> str:
        """The fault as a spec string (what ``parse_faults`` reads back)."""
        text = self.kind + (f":{self.camera}" if self.camera else "")
        for short, name in TRIGGERS.items():
            if name in EVENTS and getattr(self, name) is not None:
                text += f"@{short}={getattr(self, name)}"
        if self.after_s is not None:
            text += f"@s={self.after_s:g}"
        return text + (f"@for={self.count}" if self.count is not None else "")


def parse_faults(spec: str) -> list[Fault]:
    """Faults from a spec string (see the module docstring); ConfigError names what is wrong."""
    faults = []
    for item in filter(None, (part.strip() for part in spec.split(","))):
        head, *settings = item.split("@")
        kind, _, camera = head.partition(":")
        fields: dict = {"kind": kind}
        if camera:
            fields["camera"] = camera
        for setting in settings:
            name, _, value = setting.partition("=")
            if name == "for" and value:
                fields["count"] = value
                continue
            if name not in TRIGGERS or not value or TRIGGERS[name] in fields:
                raise ConfigError(f"fault {item!r}: the trigger must be @s=SECONDS, @reads=N, @commands=N or @moves=N (each once), optionally @for=N")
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
    """Decides, at each read, command, move and step, which armed fault fires. A fault without a
    trigger fires at once. Camera and model faults and a lost connection stay in force once
    fired (camera and model faults for ``count`` reads, if given), until the plan is re-armed; a
    vacuum loss or a protective stop happens once."""

    def __init__(self, faults: list[Fault] | tuple = ()):
        self.faults = list(faults)
        self.injections: list[Injection] = []
        self.arm(0.0)

    def arm(self, now: float, faults: list[Fault] | None = None) -> None:
        """Start counting again from ``now``; optionally replace the plan."""
        if faults is not None:
            self.faults = list(faults)
        self._start = now
        self._reads = {"hand": 0, "inhand": 0, "model": 0}
        self._commands = 0
        self._moves = 0
        self._fired: set[int] = set()
        self._events: dict[int, float] = {}
        self._uses: dict[int, int] = {}
        self.connection_lost_at: float | None = None

    @property
    def active(self) -> bool:
        return bool(self.faults)

    def _note_events(self, now: float) -> None:
        """After a count went up: remember when each fault's event happened."""
        for i, fault in enumerate(self.faults):
            if i in self._events:
                continue
            if fault.after_reads is not None:
                happened = self._reads[fault.camera or "model"] > fault.after_reads
            elif fault.after_commands is not None:
                happened = self._commands > fault.after_commands
            elif fault.after_moves is not None:
                happened = self._moves > fault.after_moves
            else:
                happened = False
            if happened:
                self._events[i] = now

    def _event_time(self, i: int, fault: Fault) -> float | None:
        """When the fault's event happened (arming, if it has none), or None if not yet."""
        if not any(getattr(fault, name) is not None for name in EVENTS):
            return self._start
        return self._events.get(i)

    def _due(self, i: int, fault: Fault, now: float) -> bool:
        if i in self._fired:
            if fault.kind in ONE_SHOT:
                return False
            return fault.count is None or self._uses.get(i, 0) < fault.count
        event = self._event_time(i, fault)
        if event is None or (fault.after_s is not None and now - event < fault.after_s - 1e-9):
            return False
        self._fired.add(i)
        self.injections.append(Injection(fault.kind, fault.target, now))
        if fault.kind == "connection_lost":
            self.connection_lost_at = now
        return True

    def _in_force(self, kinds, role: str | None, now: float) -> Fault | None:
        for i, fault in enumerate(self.faults):
            if fault.kind in kinds and fault.camera == role and self._due(i, fault, now):
                self._uses[i] = self._uses.get(i, 0) + 1
                return fault
        return None

    def camera_fault(self, role: str, now: float, has_frame: bool = True) -> Fault | None:
        """Called at every read of camera ``role``: the camera fault in force, if any. A camera
        that has delivered no frame yet (``has_frame`` False) has none to repeat: a freeze waits
        for the next read, whose frame is then the one that repeats."""
        self._reads[role] += 1
        self._note_events(now)
        kinds = CAMERA_KINDS if has_frame else tuple(k for k in CAMERA_KINDS if k != "camera_freeze")
        return self._in_force(kinds, role, now)

    def model_fault(self, now: float) -> Fault | None:
        """Called at every estimate of the model: the model fault in force, if any."""
        self._reads["model"] += 1
        self._note_events(now)
        return self._in_force(MODEL_KINDS, None, now)

    def command_fault(self, now: float) -> str | None:
        """Called at every speed command: 'protective_stop' or 'connection_lost' if due."""
        self._commands += 1
        self._note_events(now)
        return self.arm_fault(now)

    def move_started(self, now: float) -> str | None:
        """Called at every straight move: counts it; 'protective_stop' or 'connection_lost' if due."""
        self._moves += 1
        self._note_events(now)
        return self.arm_fault(now)

    def arm_fault(self, now: float) -> str | None:
        for i, fault in enumerate(self.faults):
            if fault.kind in ARM_KINDS and self._due(i, fault, now):
                return fault.kind
        return None

    def timed_faults(self, now: float) -> list[str]:
        """Called from the physics loop: kinds that act on the world by themselves."""
        kinds = ("vacuum_loss", "protective_stop", "connection_lost")
        return [f.kind for i, f in enumerate(self.faults) if f.kind in kinds and self._due(i, f, now)]


_TARGET = {"vacuum_loss": "gripper", "protective_stop": "arm", "connection_lost": "arm", "model_nan": "model", "model_huge": "model"}
