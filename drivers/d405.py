"""Intel RealSense D405 colour stream (``pyrealsense2``): the cell's two cameras.

    camera = D405Camera.from_config(cell.cameras.hand, "hand camera", context)
    with camera:
        frame = camera.read(timeout_s=0.5)   # RGB, H x W x 3; FrameTimeoutError if none arrives

The D405 has no RGB sensor: colour comes from the stereo module, so auto exposure and auto white
balance are switched off and exposure, gain and white balance set on ``first_depth_sensor()``,
for training and run time alike (the latent would drift with the light otherwise).

Frames come from a *colour source*: by default a ``PipelineSource`` (an ``rs.pipeline`` opened
by serial, or on a recording); anything with the same four methods works, which is how the
tests feed the driver from an ``rs.software_device``.
"""

from __future__ import annotations

import logging
import time
from typing import Callable, Literal, Protocol

import numpy as np
from pydantic import Field

from ihvs.drivers.base import Camera, ColorMode, Frame
from ihvs.drivers.errors import ConnectionLostError, DeviceError, FrameTimeoutError, UnreachableError
from ihvs.drivers.sdk import require
from ihvs.schema import StrictModel

log = logging.getLogger(__name__)

_PRESENCE_POLL_S = 0.1


class D405Config(StrictModel):
    """``cameras.<role>: {type: d405, serial: ...}``: which camera, its colour mode, locked exposure."""

    type: Literal["d405"]
    serial: str = Field(min_length=1)
    width: int = Field(1280, gt=0)
    height: int = Field(720, gt=0)
    fps: int = Field(30, gt=0, le=90)
    format: Literal["rgb8", "bgr8"] = "rgb8"
    # Locked for training and run time alike: auto exposure would drift the latent with the light.
    exposure: float = Field(8500.0, gt=0)
    gain: float = Field(16.0, ge=0)
    white_balance: float = Field(4600.0, gt=0)
    timeout_s: float = Field(1.0, gt=0, le=10.0)
    # After a USB drop the camera re-enumerates within a few seconds; wait this long for it.
    reconnect_timeout_s: float = Field(5.0, gt=0, le=30.0)


class ColorSource(Protocol):
    """Where frames come from. ``start`` returns the ``rs.device`` that streams."""

    def start(self): ...

    def wait_for_frames(self, timeout_ms: int): ...

    def is_present(self) -> bool: ...

    def stop(self) -> None: ...


def connected_cameras(rs, context=None) -> list[tuple[str, str]]:
    """(serial, name) of every RealSense device on the bus now."""
    context = context or rs.context()
    found = []
    for device in context.query_devices():
        try:
            found.append((device.get_info(rs.camera_info.serial_number), device.get_info(rs.camera_info.name)))
        except RuntimeError:
            continue  # a device that vanished while we asked
    return found


def missing_camera_message(name: str, serial: str, connected: list[tuple[str, str]]) -> str:
    if not connected:
        return (
            f"{name}: no RealSense camera is connected (looking for serial {serial}): check the USB cable and "
            "that it is in a USB 3 port; if lsusb shows the camera, install librealsense's udev rules"
        )
    listing = ", ".join(f"{s} ({n})" for s, n in connected)
    return f"{name}: no RealSense camera with serial {serial}; connected: {listing}. Set its serial in the cell config"


class PipelineSource:
    """The real source: an ``rs.pipeline`` on the camera with the configured serial, or on a
    recording (``file``, a .bag/.db3 made with ``rs.recorder``), streaming the configured mode."""

    def __init__(self, rs, config: D405Config, name: str, file: str | None = None):
        self.rs, self.config, self.name, self.file = rs, config, name, file
        self._context = rs.context()
        self._pipeline = None

    def start(self):
        rs, c = self.rs, self.config
        stream_config = rs.config()
        if self.file is not None:
            stream_config.enable_device_from_file(str(self.file), repeat_playback=False)
        else:
            connected = connected_cameras(rs, self._context)
            if c.serial not in {s for s, _n in connected}:
                raise UnreachableError(missing_camera_message(self.name, c.serial, connected), self.name)
            stream_config.enable_device(c.serial)
        stream_config.enable_stream(rs.stream.color, c.width, c.height, getattr(rs.format, c.format), c.fps)
        pipeline = rs.pipeline(self._context)
        try:
            profile = pipeline.start(stream_config)
        except RuntimeError as exc:
            raise UnreachableError(
                f"{self.name}: camera {c.serial} cannot stream colour {c.width}x{c.height} {c.format} at {c.fps} fps "
                f"({exc}); it offers: {', '.join(self._color_modes()) or 'nothing'}",
                self.name,
            ) from None
        self._pipeline = pipeline
        return profile.get_device()

    def _color_modes(self) -> list[str]:
        rs, modes = self.rs, set()
        for device in self._context.query_devices():
            if device.get_info(rs.camera_info.serial_number) != self.config.serial:
                continue
            for sensor in device.query_sensors():
                for profile in sensor.get_stream_profiles():
                    if profile.stream_type() == rs.stream.color:
                        v = profile.as_video_stream_profile()
                        modes.add(f"{v.width()}x{v.height()}@{v.fps()} {str(v.format()).split('.')[-1]}")
        return sorted(modes)

    def wait_for_frames(self, timeout_ms: int):
        return self._pipeline.wait_for_frames(timeout_ms)

    def is_present(self) -> bool:
        if self.file is not None:
            return True
        return self.config.serial in {s for s, _n in connected_cameras(self.rs, self._context)}

    def stop(self) -> None:
        pipeline, self._pipeline = self._pipeline, None
        if pipeline is not None:
            try:
                pipeline.stop()
            except RuntimeError:
                pass  # already gone with the device


class D405Camera(Camera):
    """A D405 colour stream with locked exposure. Reads block with a timeout; after a USB drop a
    read tries one reopen before it gives up with ``ConnectionLostError``.

    ``source_factory(rs, config)`` returns the ``ColorSource``; by default a ``PipelineSource``.
    """

    def __init__(self, name: str, config: D405Config, source_factory: Callable | None = None):
        super().__init__(name, config.serial, ColorMode(config.width, config.height, config.fps))
        self.config = config
        self._source_factory = source_factory
        self._rs = None
        self._source: ColorSource | None = None
        self._device = None
        self.reopens = 0

    @classmethod
    def from_config(cls, config: D405Config, name: str, context) -> "D405Camera":
        return cls(name, config)

    # ----------------------------------------------------------------- life cycle
    def _connect(self) -> None:
        self._rs = require("pyrealsense2", self.name, "pyrealsense2")
        factory = self._source_factory or (lambda rs, config: PipelineSource(rs, config, self.name))
        self._source = factory(self._rs, self.config)
        self._start()

    def _start(self) -> None:
        device = self._source.start()
        try:
            actual = device.get_info(self._rs.camera_info.serial_number)
            if actual != self.config.serial:
                raise DeviceError(f"{self.name}: opened camera {actual}, but the config asks for {self.config.serial}", self.name)
            self._lock_options(device)
        except BaseException:
            self._source.stop()
            raise
        self._device = device

    def _disconnect(self) -> None:
        if self._source is not None:
            self._source.stop()
        self._source = self._device = None

    def _lock_options(self, device) -> None:
        rs, c = self._rs, self.config
        try:
            sensor = device.first_depth_sensor()
        except RuntimeError:
            raise DeviceError(f"{self.name}: camera {c.serial} has no stereo module: is it a D405?", self.name) from None
        # Auto modes off first: a manual exposure is refused while auto exposure is on.
        wanted = [  # (name as in the config and librealsense's Python API, option, value)
            ("enable_auto_exposure", rs.option.enable_auto_exposure, 0.0),
            ("enable_auto_white_balance", rs.option.enable_auto_white_balance, 0.0),
            ("exposure", rs.option.exposure, c.exposure),
            ("gain", rs.option.gain, c.gain),
            ("white_balance", rs.option.white_balance, c.white_balance),
        ]
        for label, option, value in wanted:
            if not sensor.supports(option):
                raise DeviceError(f"{self.name}: the stereo module of {c.serial} has no {label} option: is it a D405?", self.name)
            if sensor.is_option_read_only(option):
                # A recording replays the values it was made with: they must be the configured ones.
                actual = sensor.get_option(option)
                if actual != value:
                    raise DeviceError(f"{self.name}: {label} is fixed at {actual:g} on {c.serial}, the config says {value:g}", self.name)
                continue
            limits = sensor.get_option_range(option)
            if not limits.min <= value <= limits.max:
                raise DeviceError(
                    f"{self.name}: {label} {value:g} is outside the camera's range {limits.min:g}..{limits.max:g}", self.name
                )
            sensor.set_option(option, value)
            actual = sensor.get_option(option)
            if abs(actual - value) > max(limits.step, 1e-6):
                raise DeviceError(f"{self.name}: {label} set to {value:g} but the camera reports {actual:g}", self.name)

    # ----------------------------------------------------------------- frames
    def _read(self, timeout_s: float) -> Frame:
        try:
            color = self._wait(timeout_s)
        except FrameTimeoutError:
            if self._source.is_present():
                raise
            self._reopen()
            color = self._wait(timeout_s)
        return self._to_frame(color)

    def _wait(self, timeout_s: float):
        try:
            frames = self._source.wait_for_frames(max(1, int(round(timeout_s * 1000))))
        except RuntimeError as exc:
            raise FrameTimeoutError(f"{self.name} (serial {self.serial}): no frame within {timeout_s:g} s ({exc})", self.name) from None
        color = frames.as_frameset().get_color_frame() if frames.is_frameset() else frames
        if not color:
            raise FrameTimeoutError(f"{self.name} (serial {self.serial}): a frame set without colour", self.name)
        return color

    def _to_frame(self, color) -> Frame:
        rs, c = self._rs, self.config
        video = color.as_video_frame()
        if (video.get_width(), video.get_height()) != (c.width, c.height):
            raise DeviceError(
                f"{self.name}: got a {video.get_width()}x{video.get_height()} frame, configured {c.width}x{c.height}", self.name
            )
        fmt = video.get_profile().format()
        pixels = np.asanyarray(video.get_data())  # a view of librealsense's buffer: copy it out
        if fmt == rs.format.bgr8:
            image = np.ascontiguousarray(pixels[..., ::-1])
        elif fmt == rs.format.rgb8:
            image = pixels.copy()
        else:
            raise DeviceError(f"{self.name}: frames arrive as {fmt}, not rgb8/bgr8", self.name)
        return Frame(
            image=image,
            timestamp_s=video.get_timestamp() / 1000.0,  # librealsense gives milliseconds
            frame_number=int(video.get_frame_number()),
            serial=self.serial,
        )

    def _reopen(self) -> None:
        """The camera left the bus: wait for it to come back, then open it once more."""
        log.warning("%s (serial %s) dropped off USB: reopening", self.name, self.serial)
        self._source.stop()
        deadline = time.monotonic() + self.config.reconnect_timeout_s
        while not self._source.is_present():
            if time.monotonic() >= deadline:
                raise ConnectionLostError(
                    f"{self.name}: camera {self.serial} dropped off USB and did not come back within "
                    f"{self.config.reconnect_timeout_s:g} s: check the cable, the port (USB 3) and the hub's power",
                    self.name,
                )
            time.sleep(_PRESENCE_POLL_S)
        try:
            self._start()
        except (DeviceError, RuntimeError) as exc:
            raise ConnectionLostError(f"{self.name}: camera {self.serial} came back but could not be reopened: {exc}", self.name) from None
        self.reopens += 1
        self._last_frame_number = None  # frame numbers start again after re-enumeration

    # ----------------------------------------------------------------- health
    def _health(self) -> dict:
        rs, device = self._rs, self._device

        def info(key):
            return device.get_info(key) if device.supports(key) else "n/a"

        sensor = device.first_depth_sensor()
        faults = []
        try:
            frame = self._to_frame(self._wait(self.config.timeout_s))
            last = {"frame_number": frame.frame_number, "timestamp_s": round(frame.timestamp_s, 3)}
        except DeviceError as exc:
            faults.append(str(exc))
            last = {}
        c = self.config
        return {
            "serial": info(rs.camera_info.serial_number),
            "name": info(rs.camera_info.name),
            "firmware": info(rs.camera_info.firmware_version),
            "usb": info(rs.camera_info.usb_type_descriptor),
            "mode": f"{c.width}x{c.height}@{c.fps} {c.format}",
            "exposure": sensor.get_option(rs.option.exposure),
            "gain": sensor.get_option(rs.option.gain),
            "white_balance": sensor.get_option(rs.option.white_balance),
            "auto_exposure": bool(sensor.get_option(rs.option.enable_auto_exposure)),
            "connected_serials": [s for s, _n in connected_cameras(rs)],
            **last,
            "faults": faults,
        }
