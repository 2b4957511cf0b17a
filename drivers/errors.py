"""Typed device errors. Each message says what happened and what to do about it."""

from ihvs.errors import IhvsError


class DeviceError(IhvsError):
    """A device failed or refused; ``device`` names which one."""

    def __init__(self, message: str, device: str = ""):
        super().__init__(message)
        self.device = device


class NotConnectedError(DeviceError):
    """A command was given to a device that is not connected."""


class UnreachableError(DeviceError):
    """Nothing answered when connecting (wrong address, cable, power, serial number)."""


class ConnectionLostError(DeviceError):
    """A connected device stopped answering, or answers with data that no longer advances."""


class LimitError(DeviceError):
    """A requested pose or motion lies outside the configured limits; nothing was sent."""


class ProtectiveStopError(DeviceError):
    """The arm is in protective stop (collision, force limit, tracking error)."""


class EmergencyStopError(ProtectiveStopError):
    """The emergency stop is pressed."""


class StaleFrameError(DeviceError):
    """The camera delivered a frame that is not newer than the last one read."""


class LateFrameError(StaleFrameError):
    """The camera delivered a frame that arrived too long after it was taken (a congested bus)."""


class FrameTimeoutError(DeviceError):
    """No frame arrived within the timeout."""


class ObjectLostError(DeviceError):
    """The gripper no longer holds the product it was holding."""


class GripError(DeviceError):
    """The gripper did not detect an object within the grip timeout."""


class GripperFaultError(DeviceError):
    """The gripper reports a fault; ``code`` is the device's fault code."""

    def __init__(self, message: str, device: str = "", code: int = 0):
        super().__init__(message, device)
        self.code = code


class CorruptFrameError(ConnectionLostError):
    """Bytes came back but no valid frame (CRC or framing error): wiring, termination, baud rate."""


class DeviceTimeoutError(DeviceError):
    """The device answers but did not reach the requested state within its timeout."""


class GripTimeoutError(GripError, GripperFaultError):
    """The gripper itself reported its grip timeout (no object before rSP ran out): both a failed
    grip and a device fault code, so either ``except`` clause catches it."""
