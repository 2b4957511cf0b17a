"""Robotiq EPick register map: encoding the command block and decoding the status block.

Command: FC16 write of 3 registers at 0x03E8. Status: FC04 read of 3 registers at 0x07D0.
Each register carries two bytes, high byte first:

    command  byte 0 action request (rACT bit 0, rMOD bits 1-2, rGTO bit 3, rATR bit 4)
             bytes 1-2 reserved, byte 3 rPR, byte 4 rSP, byte 5 rFR
    status   byte 0 gripper status (gACT bit 0, gMOD bits 1-2, gGTO bit 3, gSTA bits 4-5,
             gOBJ bits 6-7), byte 1 gVAS (bits 0-1), byte 2 gFLT (low nibble),
             byte 3 gPR (echo of rPR), byte 4 gPO (actual pressure), byte 5 reserved

Pressures are absolute kPa: 100 is atmosphere, below grips, above blows off.
"""

from __future__ import annotations

from dataclasses import dataclass

COMMAND_ADDRESS = 0x03E8
STATUS_ADDRESS = 0x07D0
REGISTER_COUNT = 3

ATMOSPHERE_KPA = 100
PASSIVE_RELEASE_KPA = 100  # vent to atmosphere
ACTIVE_RELEASE_KPA = 255  # blow off as hard as the gripper can

MODE_AUTOMATIC = 0
MODE_ADVANCED = 1  # rPR, rSP and rFR are honoured only in advanced mode

STA_READY = 3  # gSTA: activation finished, the gripper is operational

OBJ_REGULATING = 0
OBJ_AT_MIN_VACUUM = 1
OBJ_AT_MAX_VACUUM = 2
OBJ_NONE = 3  # no object, object lost, or grip timeout

# gFLT codes. Below 8 the gripper reports on the last request and keeps working ("minor");
# from 8 on it has stopped and needs a reset (rACT 0 -> 1) before it works again ("major").
FAULTS = {
    0x0: "no fault",
    0x3: "porous material detected: the pads cannot reach the requested vacuum",
    0x5: "action delayed: the activation must finish before a new request",
    0x6: "grip timeout: no object detected before the grip timeout ran out",
    0x7: "not activated: the activation bit is not set (call activate())",
    0x8: "over-temperature: the gripper is too hot and stopped; let it cool, then reset",
    0x9: "no communication for 1 s: the gripper stopped; reset it (activate())",
    0xA: "under-voltage: check the 24 V supply and the tool cable",
    0xB: "automatic release in progress (the gripper is venting on its own after a fault)",
    0xC: "internal fault: contact Robotiq support",
    0xF: "automatic release completed",
}
MAJOR_FAULT_MIN = 0x8


def fault_text(code: int) -> str:
    return FAULTS.get(code, f"unknown fault code 0x{code:X} (not in the EPick manual)")


def is_major_fault(code: int) -> bool:
    return code >= MAJOR_FAULT_MIN


@dataclass(frozen=True)
class Command:
    """One write of the command block."""

    activate: bool
    go: bool
    pressure_kpa: int = PASSIVE_RELEASE_KPA  # rPR
    timeout_100ms: int = 0  # rSP
    min_vacuum_kpa: int = 0  # rFR
    mode: int = MODE_ADVANCED
    auto_release: bool = False  # rATR

    @classmethod
    def reset(cls) -> "Command":
        """All zero: rACT 0 deactivates and clears faults."""
        return cls(activate=False, go=False, pressure_kpa=0, mode=MODE_AUTOMATIC)

    def registers(self) -> list[int]:
        for name in ("pressure_kpa", "timeout_100ms", "min_vacuum_kpa"):
            value = getattr(self, name)
            if not 0 <= value <= 255:
                raise ValueError(f"{name} must fit one byte (0..255), got {value}")
        action = int(self.activate) | (self.mode & 0b11) << 1 | int(self.go) << 3 | int(self.auto_release) << 4
        return [action << 8, self.pressure_kpa, self.timeout_100ms << 8 | self.min_vacuum_kpa]


@dataclass(frozen=True)
class RawStatus:
    """The status block, field by field, as the gripper sent it."""

    gACT: int
    gMOD: int
    gGTO: int
    gSTA: int
    gOBJ: int
    gVAS: int
    gFLT: int
    gPR: int
    gPO: int

    @classmethod
    def from_registers(cls, registers) -> "RawStatus":
        regs = list(registers)
        if len(regs) != REGISTER_COUNT or not all(0 <= r <= 0xFFFF for r in regs):
            raise ValueError(f"the status block is {REGISTER_COUNT} 16-bit registers, got {regs!r}")
        status, vas = regs[0] >> 8, regs[0] & 0xFF
        flt, echo = regs[1] >> 8, regs[1] & 0xFF
        actual = regs[2] >> 8
        return cls(
            gACT=status & 1,
            gMOD=(status >> 1) & 0b11,
            gGTO=(status >> 3) & 1,
            gSTA=(status >> 4) & 0b11,
            gOBJ=(status >> 6) & 0b11,
            gVAS=vas & 0b11,
            gFLT=flt & 0x0F,
            gPR=echo,
            gPO=actual,
        )

    @property
    def ready(self) -> bool:
        return bool(self.gACT) and self.gSTA == STA_READY

    @property
    def object_detected(self) -> bool:
        return self.gOBJ in (OBJ_AT_MIN_VACUUM, OBJ_AT_MAX_VACUUM)

    @property
    def pressure_kpa(self) -> int:
        """Actual pressure relative to atmosphere (negative = vacuum)."""
        return self.gPO - ATMOSPHERE_KPA
