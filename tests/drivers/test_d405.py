"""D405 driver through the real pyrealsense2 library with no camera attached: frames from an
``rs.software_device`` read through an ``rs.syncer``, and a recording made here with
``rs.recorder`` played back through a real ``rs.pipeline``."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from ihvs.drivers.d405 import D405Camera, D405Config, PipelineSource, missing_camera_message
from ihvs.drivers.errors import ConnectionLostError, DeviceError, FrameTimeoutError, StaleFrameError, UnreachableError

rs = pytest.importorskip("pyrealsense2", reason="pyrealsense2 is part of ihvs[hardware]; CI installs it")

SERIAL = "123456789012"
W, H = 64, 48


def config(**overrides) -> D405Config:
    values = dict(type="d405", serial=SERIAL, width=W, height=H, fps=30, timeout_s=0.2, reconnect_timeout_s=1.0)
    values.update(overrides)
    return D405Config(**values)


def camera_on(source, **overrides) -> D405Camera:
    return D405Camera("hand camera", config(format="bgr8" if source.format == rs.format.bgr8 else "rgb8", **overrides), lambda _rs, _cfg: source)


def pattern(number, h=H, w=W):
    image = np.zeros((h, w, 3), np.uint8)
    image[..., 0] = number % 256  # R
    image[..., 1] = 100  # G
    image[..., 2] = 200  # B
    image[0, 0] = (1, 2, 3)
    return image


# ------------------------------------------------------------------ software device


def test_options_are_locked_on_the_stereo_module(software_source):
    source = software_source()
    with camera_on(source, exposure=8500, gain=32, white_balance=5000):
        sensor = source.device.first_depth_sensor()
        assert sensor.get_option(rs.option.enable_auto_exposure) == 0
        assert sensor.get_option(rs.option.enable_auto_white_balance) == 0
        assert sensor.get_option(rs.option.exposure) == 8500
        assert sensor.get_option(rs.option.gain) == 32
        assert sensor.get_option(rs.option.white_balance) == 5000


def test_an_option_outside_the_camera_range_is_refused(software_source):
    source = software_source()
    camera = camera_on(source, gain=1000)
    with pytest.raises(DeviceError, match="gain 1000 is outside"):
        camera.connect()
    assert not camera.is_connected and source.stops == 1


def test_frames_carry_number_and_device_time(software_source):
    source = software_source()
    with camera_on(source) as camera:
        source.push(pattern(7), frame_number=7, timestamp_ms=12345.5)
        frame = camera.read()
        assert frame.frame_number == 7 and frame.timestamp_s == pytest.approx(12.3455)
        assert frame.serial == SERIAL and frame.image.shape == (H, W, 3) and frame.image.dtype == np.uint8
        np.testing.assert_array_equal(frame.image, pattern(7))
        source.push(pattern(8), frame_number=8)
        assert camera.read().frame_number == 8


def test_bgr8_frames_are_turned_to_rgb(software_source):
    source = software_source(fmt="bgr8")
    with camera_on(source) as camera:
        source.push(pattern(5)[..., ::-1])  # the camera sends B, G, R
        frame = camera.read()
        np.testing.assert_array_equal(frame.image, pattern(5))
        assert frame.image.flags["C_CONTIGUOUS"]


def test_the_image_is_a_copy_not_the_library_buffer(software_source):
    source = software_source()
    with camera_on(source) as camera:
        source.push(pattern(1))
        first = camera.read()
        source.push(pattern(2))
        camera.read()
        np.testing.assert_array_equal(first.image, pattern(1))


def test_no_frame_is_a_timeout(software_source):
    source = software_source()
    with camera_on(source) as camera:
        start = time.monotonic()
        with pytest.raises(FrameTimeoutError, match="no frame within 0.2 s"):
            camera.read(timeout_s=0.2)
        assert 0.15 < time.monotonic() - start < 1.0


def test_a_repeated_frame_is_refused_as_stale(software_source):
    source = software_source()
    with camera_on(source) as camera:
        source.push(pattern(3), frame_number=3)
        camera.read()
        source.push(pattern(3), frame_number=3)
        with pytest.raises(StaleFrameError, match="frame 3 again"):
            camera.read()


def test_a_usb_drop_is_reopened_once(software_source):
    source = software_source()
    source.feed(pattern)
    with camera_on(source) as camera:
        before = camera.read().frame_number
        assert camera.read().frame_number > before
        source.unplug()
        threading.Timer(0.3, source.plug).start()
        frame = camera.read(timeout_s=0.2)
        assert camera.reopens == 1 and source.starts == 2
        assert frame.frame_number <= 3  # numbering restarted, and the driver accepted it
        assert camera.read().frame_number > frame.frame_number


def test_a_camera_that_stays_away_is_connection_lost(software_source):
    source = software_source()
    source.feed(pattern)
    with camera_on(source, reconnect_timeout_s=0.3) as camera:
        camera.read()
        source.unplug()
        start = time.monotonic()
        with pytest.raises(ConnectionLostError, match="dropped off USB and did not come back within 0.3 s"):
            camera.read(timeout_s=0.1)
        assert time.monotonic() - start < 1.0


def test_a_device_with_another_serial_is_refused(software_source):
    source = software_source(serial="999999999999")
    camera = D405Camera("hand camera", config(), lambda _rs, _cfg: source)
    with pytest.raises(DeviceError, match="opened camera 999999999999"):
        camera.connect()


def test_health_reports_serial_mode_and_options(software_source):
    source = software_source()
    source.feed(pattern)
    with camera_on(source) as camera:
        health = camera.health()
        assert health["serial"] == SERIAL and health["mode"] == f"{W}x{H}@30 rgb8"
        assert health["exposure"] == 8500 and not health["auto_exposure"]
        assert health["frame_number"] >= 1 and health["faults"] == []


# ------------------------------------------------------------------ the real pipeline


def test_a_missing_serial_names_what_is_connected():
    """The real context on this machine has no camera."""
    camera = D405Camera("hand camera", config())
    assert len(rs.context().query_devices()) == 0, "a camera is attached: this test expects none"
    start = time.monotonic()
    with pytest.raises(UnreachableError, match=f"no RealSense camera is connected \\(looking for serial {SERIAL}\\)"):
        camera.connect()
    assert time.monotonic() - start < 2.0
    listing = missing_camera_message("hand camera", SERIAL, [("130322270001", "Intel RealSense D405")])
    assert "connected: 130322270001 (Intel RealSense D405)" in listing and SERIAL in listing


def _record(path, source, frames, exposure=8500.0):
    """Record ``frames`` pushed through the software device into ``path`` (rs.recorder)."""
    sensor = source.sensor
    for option, value in [(rs.option.enable_auto_exposure, 0), (rs.option.enable_auto_white_balance, 0),
                          (rs.option.exposure, exposure), (rs.option.gain, 16), (rs.option.white_balance, 4600)]:
        sensor.set_option(option, value)
    recorder = rs.recorder(str(path), source.device)
    recording_sensor = recorder.query_sensors()[0]
    queue = rs.frame_queue(len(frames) + 1)
    recording_sensor.open(recording_sensor.get_stream_profiles()[0])
    recording_sensor.start(queue)
    for number in frames:
        source.push(pattern(number)[..., ::-1] if source.format == rs.format.bgr8 else pattern(number), frame_number=number)
        queue.wait_for_frame(1000)
        time.sleep(0.05)  # playback is real time: space the frames as a camera would
    recording_sensor.stop()
    recording_sensor.close()
    del recorder  # closes the file


@pytest.fixture
def recording(tmp_path, software_source):
    path = tmp_path / "d405.db3"
    _record(path, software_source(fmt="bgr8"), frames=[1, 2, 3, 4, 5])
    return path


def test_a_recording_plays_back_through_the_pipeline_source(recording):
    camera = D405Camera("hand camera", config(format="bgr8"), lambda _rs, cfg: PipelineSource(_rs, cfg, "hand camera", file=recording))
    frames = []
    with camera:
        with pytest.raises(FrameTimeoutError):  # at the end of the file
            while len(frames) < 10:
                frames.append(camera.read(timeout_s=1.0))
    numbers = [f.frame_number for f in frames]
    # Playback runs in real time like the camera: a reader held up (a loaded CI machine) may miss a
    # frame, as it would on the cell; what it gets is in order and each frame is intact.
    assert numbers == sorted(set(numbers)) and set(numbers) <= {1, 2, 3, 4, 5} and len(numbers) >= 3, numbers
    for f in frames:
        np.testing.assert_array_equal(f.image, pattern(f.frame_number))  # recorded as BGR, read as RGB
        assert f.timestamp_s == pytest.approx(1.0 + f.frame_number / 30, abs=1e-6)
        assert f.serial == SERIAL


def test_a_recording_made_with_other_exposure_is_refused(tmp_path, software_source):
    path = tmp_path / "bright.db3"
    _record(path, software_source(), frames=[1, 2], exposure=20000)
    camera = D405Camera("hand camera", config(), lambda _rs, cfg: PipelineSource(_rs, cfg, "hand camera", file=path))
    with pytest.raises(DeviceError, match="exposure is fixed at 20000 on 123456789012, the config says 8500"):
        camera.connect()
