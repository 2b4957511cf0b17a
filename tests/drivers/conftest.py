"""Shared test doubles for the driver tests, handed out as fixtures.

- An EPick emulator behind a real pymodbus server (RTU framing over TCP on 127.0.0.1), and a
  small TCP proxy standing for the RS-485 line, which can drop or corrupt answers.
- Fakes of the ``rtde_control`` / ``rtde_receive`` objects that record every call.
- A colour source built from ``rs.software_device`` (read through an ``rs.syncer``).
"""

from __future__ import annotations

import asyncio
import logging
import socket
import threading
import time

import numpy as np
import pytest

# ============================================================================ EPick emulator


class EPickEmulator:
    """Register-level model of an EPick, written from the register map independently of the driver
    (a shared codec would hide a byte-order mistake made on both sides).

    Commands take ``latency_s`` to be taken; activation takes ``activation_s``; with a product
    under the pads the pressure falls to rPR over ``evacuate_s``; without one the grip times out
    after rSP x 100 ms with fault 6; more than ``silence_fault_s`` between requests once active
    latches fault 9, as the real gripper does.
    """

    def __init__(self, activation_s=0.05, latency_s=0.01, evacuate_s=0.04, silence_fault_s=1.0):
        self.activation_s = activation_s
        self.latency_s = latency_s
        self.evacuate_s = evacuate_s
        self.silence_fault_s = silence_fault_s
        self.lock = threading.Lock()
        self.product = False  # a product under the pads
        self.fault = 0
        self.rACT = self.rMOD = self.rGTO = 0
        self.rPR = self.rSP = self.rFR = 0
        self.activated_at = None
        self.action = None  # (kind, started_at) with kind in grip / passive / active
        self.lost = False
        self.pending = []  # (apply_at, registers)
        self.last_request = None
        self.writes = []  # (function code, address, values) as the server saw them
        self.reads = []  # (function code, address, count)

    # -------------------------------------------------------------- test controls
    def place_product(self, present=True):
        with self.lock:
            self.product = present

    def drop_product(self):
        """The product falls off the pads while held."""
        with self.lock:
            self.product = False
            self.lost = True

    def inject_fault(self, code):
        with self.lock:
            self.fault = code

    def commands(self):
        with self.lock:
            return [values for fc, address, values in self.writes if address == 0x03E8]

    # -------------------------------------------------------------- the model
    def _apply(self, values, t):
        b0 = values[0] >> 8
        act, mod, gto = b0 & 1, (b0 >> 1) & 3, (b0 >> 3) & 1
        pr, sp, fr = values[1] & 0xFF, values[2] >> 8, values[2] & 0xFF
        new_action = gto and (not self.rGTO or pr != self.rPR)
        if not act:
            self.activated_at = None
            self.fault = 0  # rACT 0 is the reset that clears faults
            self.action = None
        elif not self.rACT:
            self.activated_at = t
        self.rACT, self.rMOD, self.rGTO, self.rPR, self.rSP, self.rFR = act, mod, gto, pr, sp, fr
        if not gto:
            self.action = None
        elif not act:
            self.fault = 7
        elif not self._ready(t):
            if pr < 100:
                self.fault = 5
        elif new_action:
            if self.fault < 8:
                self.fault = 0
            kind = "grip" if pr < 100 else ("passive" if pr == 100 else "active")
            self.action = (kind, t)
            self.lost = False

    def _ready(self, t):
        return self.activated_at is not None and t - self.activated_at >= self.activation_s

    def _status(self, t):
        pressure, obj, vas = 100.0, 3, 0
        if self.fault >= 8:
            self.action = None  # a major fault stops the vacuum generator
        kind, started = self.action or (None, t)
        elapsed = t - started
        if kind == "grip":
            vas = 1
            if self.product and not self.lost:
                pressure = max(self.rPR, 100 - (100 - self.rPR) * elapsed / self.evacuate_s)
                obj = 2 if pressure <= self.rPR else (1 if pressure <= self.rFR else 0)
            elif self.lost:
                obj = 3
            elif elapsed >= self.rSP * 0.1:
                self.fault, self.action, vas = 6, None, 0
            else:
                pressure, obj = 98.0, 0
        elif kind in ("passive", "active"):
            vas = 2 if kind == "passive" else 3
            self.product = False  # it falls off the pads
            pressure = 100.0 if kind == "passive" else float(min(self.rPR, 115))
        sta = 3 if self._ready(t) else 0
        status = self.rACT | self.rMOD << 1 | self.rGTO << 3 | sta << 4 | obj << 6
        return [status << 8 | vas, (self.fault & 0x0F) << 8 | self.rPR, int(round(pressure)) << 8]

    async def modbus_action(self, function_code, start_address, address, count, registers, set_values):
        """pymodbus SimDevice action: runs before the server reads or writes its registers."""
        from pymodbus.constants import ExcCodes

        t = time.monotonic()
        with self.lock:
            if self.rACT and self.last_request is not None and t - self.last_request > self.silence_fault_s:
                self.fault = 9
            self.last_request = t
            if set_values is not None:
                self.writes.append((function_code, address, list(set_values)))
                if address != 0x03E8 or count != 3:
                    return ExcCodes.ILLEGAL_ADDRESS  # only the command block is writable
                self.pending.append((t + self.latency_s, list(set_values)))
                return None
            self.reads.append((function_code, address, count))
            while self.pending and self.pending[0][0] <= t:
                self._apply(self.pending.pop(0)[1], t)
            if address == 0x07D0:
                offset = address - start_address
                registers[offset : offset + 3] = self._status(t)
        return None


async def _gateway_no_response(*_args):
    from pymodbus.constants import ExcCodes

    return ExcCodes.GATEWAY_NO_RESPONSE


class ModbusServerThread:
    """A real pymodbus ``ModbusTcpServer`` with RTU framing on 127.0.0.1, in its own event loop."""

    def __init__(self, emulator: EPickEmulator, unit_id=9, gateway=False):
        from pymodbus import FramerType
        from pymodbus.server import ModbusTcpServer
        from pymodbus.simulator import DataType, SimData, SimDevice

        def blocks():
            return [
                SimData(0x03E8, count=3, datatype=DataType.REGISTERS),
                SimData(0x07D0, count=3, datatype=DataType.REGISTERS),
            ]

        devices = [SimDevice(id=unit_id, simdata=blocks(), action=emulator.modbus_action)]
        if gateway:
            # id 0 answers for every other unit: the way a gateway reports a silent unit.
            devices.append(SimDevice(id=0, simdata=blocks(), action=_gateway_no_response))
        self.loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(ModbusTcpServer, devices, FramerType.RTU), daemon=True)
        self._thread.start()
        if not self._ready.wait(5):
            raise RuntimeError("the pymodbus server did not start")
        self.port = self.server.transport.sockets[0].getsockname()[1]

    def _run(self, server_class, devices, framer):
        asyncio.set_event_loop(self.loop)

        async def start():
            self.server = server_class(devices, framer=framer, address=("127.0.0.1", 0))
            await self.server.serve_forever(background=True)
            self._ready.set()

        self.loop.run_until_complete(start())
        self.loop.run_forever()

    def close(self):
        asyncio.run_coroutine_threadsafe(self.server.shutdown(), self.loop).result(5)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(5)


class FaultyLink:
    """A TCP proxy standing for the RS-485 line between driver and gripper.

    ``bus_unit`` set: requests to any other unit get no answer (on a bus, a unit that does not
    exist is silent). ``drop`` / ``corrupt`` swallow or damage the next N answers.
    """

    def __init__(self, upstream_port: int, bus_unit: int | None = None):
        self.upstream_port = upstream_port
        self.bus_unit = bus_unit
        self.drop = 0
        self.corrupt = 0
        self.answers = 0
        self._lock = threading.Lock()
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = self._listener.getsockname()[1]
        self._sockets: list[socket.socket] = []
        self._closed = False
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while not self._closed:
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            upstream = socket.create_connection(("127.0.0.1", self.upstream_port))
            self._sockets += [client, upstream]
            threading.Thread(target=self._pump, args=(client, upstream, True), daemon=True).start()
            threading.Thread(target=self._pump, args=(upstream, client, False), daemon=True).start()

    def _pump(self, source, sink, request):
        while True:
            try:
                data = source.recv(4096)
            except OSError:
                return
            if not data:
                try:
                    sink.shutdown(socket.SHUT_WR)
                except OSError:
                    pass
                return
            with self._lock:
                if request and self.bus_unit is not None and data[0] != self.bus_unit:
                    continue
                if not request:
                    self.answers += 1
                    if self.drop:
                        self.drop -= 1
                        continue
                    if self.corrupt:
                        self.corrupt -= 1
                        data = data[:-1] + bytes([data[-1] ^ 0xFF])  # break the CRC
            try:
                sink.sendall(data)
            except OSError:
                return

    def cut(self):
        """Break every open connection (the cable is pulled)."""
        for s in self._sockets:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()
        self._sockets.clear()

    def close(self):
        self._closed = True
        self._listener.close()
        self.cut()


@pytest.fixture
def epick():
    """An emulated EPick (unit 9) behind a real pymodbus server and a faulty-link proxy that also
    keeps requests to other units unanswered. Yields (emulator, server, link)."""
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)  # the server logs every refused frame
    emulator = EPickEmulator()
    server = ModbusServerThread(emulator)
    link = FaultyLink(server.port, bus_unit=9)
    yield emulator, server, link
    link.close()
    server.close()


@pytest.fixture
def gateway_epick():
    """The same EPick behind a server that answers other units like a gateway (exception 0x0B)."""
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
    emulator = EPickEmulator()
    server = ModbusServerThread(emulator, gateway=True)
    yield emulator, server
    server.close()


@pytest.fixture
def free_port():
    """A TCP port on 127.0.0.1 that nothing listens on."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ============================================================================ ur_rtde fakes


class CallLog:
    """Every call made on the fakes, in order, as (object, method, args, kwargs)."""

    def __init__(self):
        self.calls: list[tuple[str, str, tuple, dict]] = []
        self._lock = threading.Lock()
        self.echo = None  # a file to write each call name to (for subprocess tests)

    def add(self, who, name, args, kwargs):
        with self._lock:
            self.calls.append((who, name, args, kwargs))
        if self.echo is not None:
            self.echo.write(f"{who}.{name}\n")
            self.echo.flush()

    def names(self, who=None):
        with self._lock:
            return [n for w, n, _a, _k in self.calls if who is None or w == who]

    def of(self, name):
        with self._lock:
            return [(a, k) for _w, n, a, k in self.calls if n == name]

    def count(self, name):
        return len(self.of(name))


class FakeAsyncStatus:
    """Stands for ``rtde_control.AsyncOperationStatus``."""

    def __init__(self, operation_id, running, progress=-1):
        self._id, self._running, self._progress = operation_id, running, progress

    def isAsyncOperationRunning(self):
        return self._running

    def operationId(self):
        return self._id

    def progress(self):
        return self._progress


class FakeRTDEControl:
    """Fake ``rtde_control.RTDEControlInterface``: records calls with the library's parameter
    names; a move takes ``move_duration_s`` and then lands the fake receive's pose on the target."""

    def __init__(self, log: CallLog, receive: "FakeRTDEReceive"):
        self._log, self._receive = log, receive
        self.connected = True
        self.program_running = True
        self.move_duration_s = 0.05
        self.fail = {}  # method name -> exception to raise
        self.returns = {}  # method name -> return value
        self._operation = (0, None)  # (id, finishes_at)
        self._target = None

    def _call(self, name, *args, **kwargs):
        self._log.add("control", name, args, kwargs)
        if name in self.fail:
            raise self.fail[name]
        return self.returns.get(name, True)

    def setWatchdog(self, min_frequency=10.0):
        return self._call("setWatchdog", min_frequency)

    def kickWatchdog(self):
        return self._call("kickWatchdog")

    def speedL(self, xd, acceleration=0.25, time=0.0):
        return self._call("speedL", list(xd), acceleration, time)

    def speedStop(self, a=10.0):
        return self._call("speedStop", a)

    def stopL(self, a=10.0, asynchronous=False):
        return self._call("stopL", a, asynchronous)

    def moveL(self, pose, speed=0.25, acceleration=1.2, asynchronous=False):
        result = self._call("moveL", list(pose), speed, acceleration, asynchronous)
        operation_id = self._operation[0] + 1
        self._operation = (operation_id, time.monotonic() + self.move_duration_s)
        self._target = list(pose)
        return result

    def getAsyncOperationProgressEx(self):
        self._log.add("control", "getAsyncOperationProgressEx", (), {})
        operation_id, finishes_at = self._operation
        running = finishes_at is not None and time.monotonic() < finishes_at
        if finishes_at is not None and not running:
            self._receive.pose = list(self._target)
        return FakeAsyncStatus(operation_id, running, 0 if running else -1)

    def isProgramRunning(self):
        self._call("isProgramRunning")
        return self.program_running

    def isConnected(self):
        self._call("isConnected")
        return self.connected

    def stopScript(self):
        self._call("stopScript")

    def disconnect(self):
        self._call("disconnect")
        self.connected = False


class FakeRTDEReceive:
    """Fake ``rtde_receive.RTDEReceiveInterface``: the controller clock advances with wall time
    unless ``frozen`` (a dead receive socket keeps returning its last values)."""

    def __init__(self, log: CallLog):
        self._log = log
        self.pose = [0.0, 0.2, 0.1, 3.14159, 0.0, 0.0]
        self.frozen = False
        self.protective = False
        self.emergency = False
        self.safety_mode = 1
        self.robot_mode = 7
        self.connected = True
        self._t0 = time.monotonic()
        self._frozen_at = None

    def _call(self, name, *args):
        self._log.add("receive", name, args, {})

    def getTimestamp(self):
        self._call("getTimestamp")
        if self.frozen:
            if self._frozen_at is None:
                self._frozen_at = time.monotonic() - self._t0
            return self._frozen_at
        return time.monotonic() - self._t0

    def getActualTCPPose(self):
        self._call("getActualTCPPose")
        return list(self.pose)

    def getActualTCPSpeed(self):
        self._call("getActualTCPSpeed")
        return [0.0] * 6

    def isProtectiveStopped(self):
        self._call("isProtectiveStopped")
        return self.protective

    def isEmergencyStopped(self):
        self._call("isEmergencyStopped")
        return self.emergency

    def getSafetyMode(self):
        self._call("getSafetyMode")
        return self.safety_mode

    def getRobotMode(self):
        self._call("getRobotMode")
        return self.robot_mode

    def isConnected(self):
        self._call("isConnected")
        return self.connected

    def disconnect(self):
        self._call("disconnect")
        self.connected = False


class FakeRTDE:
    """A pair of fakes plus the factories the driver takes."""

    def __init__(self):
        self.log = CallLog()
        self.receive: FakeRTDEReceive | None = None
        self.control: FakeRTDEControl | None = None
        self.control_error: Exception | None = None
        self.receive_error: Exception | None = None
        self.construct_delay_s = 0.0
        self.prepare_receive = lambda r: None  # adjust the fake before the driver sees it
        self.prepare_control = lambda c: None

    def receive_factory(self, *args, **kwargs):
        """Stands for ``RTDEReceiveInterface(...)``; records the arguments exactly as passed."""
        self.log.add("receive", "__init__", args, kwargs)
        time.sleep(self.construct_delay_s)
        if self.receive_error:
            raise self.receive_error
        self.receive = FakeRTDEReceive(self.log)
        self.prepare_receive(self.receive)
        return self.receive

    def control_factory(self, *args, **kwargs):
        """Stands for ``RTDEControlInterface(...)``."""
        self.log.add("control", "__init__", args, kwargs)
        if self.control_error:
            raise self.control_error
        self.control = FakeRTDEControl(self.log, self.receive)
        self.prepare_control(self.control)
        return self.control


@pytest.fixture
def fake_rtde():
    return FakeRTDE()


@pytest.fixture
def fake_rtde_classes():
    """The fake classes themselves, for the drift check against the installed library."""
    return {"control": FakeRTDEControl, "receive": FakeRTDEReceive, "async_status": FakeAsyncStatus}


# ============================================================================ RealSense


class SoftwareColorSource:
    """A colour source over ``rs.software_device``: the driver's own frame handling runs on it.

    Frames are pushed by the test (``push``) or by a feeder thread at ``fps`` (``feed``).
    ``unplug`` stops the frames and makes the device absent; ``plug`` brings it back, and frame
    numbers start again from 1, as after a real USB re-enumeration.
    """

    def __init__(self, serial="123456789012", width=64, height=48, fps=30, fmt="rgb8"):
        import pyrealsense2 as rs

        self.rs = rs
        self.serial, self.width, self.height, self.fps = serial, width, height, fps
        self.format = getattr(rs.format, fmt)
        self.present = True
        self.starts = 0
        self.stops = 0
        self._next_number = 1
        self._feeding = threading.Event()
        self._lock = threading.Lock()
        self._build()

    def _build(self):
        rs = self.rs
        self.device = rs.software_device()
        self.device.register_info(rs.camera_info.serial_number, self.serial)
        self.device.register_info(rs.camera_info.name, "Intel RealSense D405 (software device)")
        self.sensor = self.device.add_sensor("Stereo Module")
        intrinsics = rs.intrinsics()
        intrinsics.width, intrinsics.height = self.width, self.height
        intrinsics.fx = intrinsics.fy = float(self.width)
        intrinsics.ppx, intrinsics.ppy = self.width / 2, self.height / 2
        intrinsics.model = rs.distortion.none
        stream = rs.video_stream()
        stream.type, stream.index, stream.uid = rs.stream.color, 0, 0
        stream.width, stream.height, stream.fps, stream.bpp = self.width, self.height, self.fps, 3
        stream.fmt, stream.intrinsics = self.format, intrinsics
        self.profile = self.sensor.add_video_stream(stream)
        # The options the D405 stereo module has, with its ranges; depth_units makes the sensor a
        # depth sensor, so first_depth_sensor() finds it as on the real camera.
        for option, low, high, default in [
            (rs.option.enable_auto_exposure, 0, 1, 1),
            (rs.option.enable_auto_white_balance, 0, 1, 1),
            (rs.option.exposure, 1, 200000, 33000),
            (rs.option.gain, 16, 248, 16),
            (rs.option.white_balance, 2800, 6500, 4600),
        ]:
            limits = rs.option_range()  # by field: the positional constructor's order is not what its docstring says
            limits.min, limits.max, limits.step, limits.default = low, high, 1, default
            self.sensor.add_option(option, limits, True)
        self.sensor.add_read_only_option(rs.option.depth_units, 0.0001)

    # -------------------------------------------------------------- what the driver calls
    def start(self):
        if not self.present:
            raise RuntimeError("No device connected")
        self.starts += 1
        self.syncer = self.rs.syncer()
        self.sensor.open(self.profile)
        self.sensor.start(self.syncer)
        return self.device

    def wait_for_frames(self, timeout_ms):
        return self.syncer.wait_for_frames(timeout_ms)

    def is_present(self):
        return self.present

    def stop(self):
        self.stops += 1
        try:
            self.sensor.stop()
            self.sensor.close()
        except RuntimeError:
            pass

    # -------------------------------------------------------------- test controls
    def push(self, image: np.ndarray, frame_number=None, timestamp_ms=None):
        rs = self.rs
        with self._lock:
            if frame_number is None:
                frame_number = self._next_number
            self._next_number = frame_number + 1
        frame = rs.software_video_frame()
        frame.pixels = np.ascontiguousarray(image, dtype=np.uint8)
        frame.stride, frame.bpp = self.width * 3, 3
        frame.timestamp = float(timestamp_ms if timestamp_ms is not None else 1000.0 + 1000.0 * frame_number / self.fps)
        frame.domain = rs.timestamp_domain.hardware_clock
        frame.frame_number = frame_number
        frame.profile = self.profile.as_video_stream_profile()
        self.sensor.on_video_frame(frame)

    def feed(self, pattern=lambda n, h, w: np.full((h, w, 3), n % 256, np.uint8)):
        """Push frames at fps from a thread until unplugged or stop_feeding()."""
        self._feeding.set()

        def run():
            while self._feeding.is_set():
                if self.present and self.starts > self.stops:
                    number = self._next_number
                    self.push(pattern(number, self.height, self.width))
                time.sleep(1.0 / self.fps)

        self._feeder = threading.Thread(target=run, daemon=True)
        self._feeder.start()

    def stop_feeding(self):
        self._feeding.clear()

    def unplug(self):
        self.present = False

    def plug(self):
        with self._lock:
            self._next_number = 1
        self.present = True


@pytest.fixture
def software_source():
    sources = []

    def make(**kwargs):
        source = SoftwareColorSource(**kwargs)
        sources.append(source)
        return source

    yield make
    for source in sources:
        source.stop_feeding()
