"""The one table that maps a config's ``type:`` string to its config class and device class.

Device classes are named by dotted path and imported only when a device of that type is built,
so validating a real-cell config needs no MuJoCo and a sim run needs no hardware SDK.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Annotated, Union

from pydantic import Field

from ihvs.drivers.d405 import D405Config
from ihvs.drivers.epick import EPickConfig
from ihvs.drivers.ur3e_rtde import UR3eRTDEConfig
from ihvs.errors import ConfigError
from ihvs.sim.config import SimArmConfig, SimCameraConfig, SimGripperConfig


@dataclass(frozen=True)
class DeviceType:
    config: type
    device: str  # "module:Class"; the class has from_config(config, name, context)


ARMS = {
    "sim": DeviceType(SimArmConfig, "ihvs.sim.fakes:SimArm"),
    "ur3e_rtde": DeviceType(UR3eRTDEConfig, "ihvs.drivers.ur3e_rtde:UR3eRTDEArm"),
}
GRIPPERS = {
    "sim": DeviceType(SimGripperConfig, "ihvs.sim.fakes:SimVacuumGripper"),
    "epick": DeviceType(EPickConfig, "ihvs.drivers.epick:EPickGripper"),
}
CAMERAS = {
    "sim": DeviceType(SimCameraConfig, "ihvs.sim.fakes:SimCamera"),
    "d405": DeviceType(D405Config, "ihvs.drivers.d405:D405Camera"),
}
TYPE_NAMES = frozenset(ARMS) | frozenset(GRIPPERS) | frozenset(CAMERAS)


def _union(table: dict[str, DeviceType]):
    return Annotated[Union[tuple(t.config for t in table.values())], Field(discriminator="type")]


ArmConfig = _union(ARMS)
GripperConfig = _union(GRIPPERS)
CameraConfig = _union(CAMERAS)


def device_class(table: dict[str, DeviceType], type_name: str):
    entry = table[type_name]
    module_name, _, class_name = entry.device.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(
            f"device type '{type_name}' needs {exc.name!r}, which is not installed: "
            "pip install 'ihvs[hardware]' (or use type: sim)"
        ) from None
    return getattr(module, class_name)
