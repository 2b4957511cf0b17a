"""EPick driver against a real pymodbus server on 127.0.0.1 (RTU framing over TCP) that emulates
the gripper's registers and behaviour, reached through a proxy that can drop or corrupt answers."""

from __future__ import annotations

import time

import pytest

from ihvs.drivers import epick_registers as regs
from ihvs.drivers.base import VacuumState
from ihvs.drivers.epick import EPickConfig, EPickGripper
from ihvs.drivers.errors import (
    ConnectionLostError,
    CorruptFrameError,
    DeviceTimeoutError,
    GripError,
    GripperFaultError,
    GripTimeoutError,
    NotConnectedError,
    ObjectLostError,
    UnreachableError,
)


def config(port, **overrides) -> EPickConfig:
    values = dict(
        type="epick",
        transport="rtu_tcp",
        host="127.0.0.1",
        port=port,
        timeout_s=0.15,
        retries=0,
        activation_timeout_s=1.0,
        grip_timeout_s=0.3,
        release_timeout_s=0.5,
        poll_hz=10,
    )
    values.update(overrides)
    return EPickConfig(**values)


def wait_for(predicate, timeout_s=1.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


# ------------------------------------------------------------------ register map


def test_command_bytes_follow_the_register_map():
    grip = regs.Command(activate=True, go=True, pressure_kpa=22, timeout_100ms=10, min_vacuum_kpa=80)
    # byte 0: rACT (bit 0) | rMOD advanced (1 in bits 1-2) | rGTO (bit 3) = 0x0B; byte 3 rPR; bytes 4-5 rSP rFR
    assert grip.registers() == [0x0B00, 22, 0x0A50]
    assert regs.Command(activate=False, go=False, pressure_kpa=0, mode=regs.MODE_AUTOMATIC).registers() == [0, 0, 0]
    with pytest.raises(ValueError):
        regs.Command(activate=True, go=True, pressure_kpa=256).registers()


def test_status_bytes_decode_field_by_field():
    # gACT 1, gMOD 1, gGTO 1, gSTA 3, gOBJ 2 -> 0b10_11_1_01_1 = 0xBB; gVAS 1; gFLT 0x0; gPR 22; gPO 23
    raw = regs.RawStatus.from_registers([0xBB01, 0x0016, 0x1700])
    assert (raw.gACT, raw.gMOD, raw.gGTO, raw.gSTA, raw.gOBJ, raw.gVAS) == (1, 1, 1, 3, 2, 1)
    assert (raw.gFLT, raw.gPR, raw.gPO) == (0, 22, 23)
    assert raw.ready and raw.object_detected and raw.pressure_kpa == -77
    # the fault is the low nibble of byte 2 only
    assert regs.RawStatus.from_registers([0, 0xF900, 0]).gFLT == 0x9
    with pytest.raises(ValueError):
        regs.RawStatus.from_registers([0, 0])


@pytest.mark.parametrize(
    "code, words",
    [(0x3, "porous"), (0x5, "action delayed"), (0x6, "grip timeout"), (0x7, "not activated"), (0x8, "over-temperature"),
     (0x9, "no communication"), (0xA, "under-voltage"), (0xB, "automatic release in progress"), (0xC, "internal"),
     (0xF, "automatic release completed"), (0xD, "unknown fault code 0xD")],
)
def test_every_fault_code_has_its_meaning(code, words):
    assert words in regs.fault_text(code)


# ------------------------------------------------------------------ through the server


def test_activation_waits_for_gsta_3(epick):
    emulator, _server, link = epick
    emulator.activation_s = 0.2
    gripper = EPickGripper("gripper", config(link.port))
    with gripper:
        assert not gripper.status().activated
        start = time.monotonic()
        status = gripper.activate()
        assert time.monotonic() - start >= 0.2
        assert status.activated and status.fault == 0
        # reset (rACT 0, which clears faults), then rACT | rMOD advanced | rGTO with rPR 100 (no suction)
        assert emulator.commands() == [[0, 0, 0], [0x0B00, 100, 0]]
        # activating again while active sends nothing (a reset would drop a held product)
        gripper.activate()
        assert len(emulator.commands()) == 2


def test_activation_timeout_is_a_typed_error(epick):
    emulator, _server, link = epick
    emulator.activation_s = 10.0
    with EPickGripper("gripper", config(link.port, activation_timeout_s=0.3)) as gripper:
        start = time.monotonic()
        with pytest.raises(DeviceTimeoutError, match="activation"):
            gripper.activate()
        assert time.monotonic() - start < 0.8


def test_requests_land_on_the_exact_registers(epick):
    """The status is read with FC04 at 0x07D0 and the command written with FC16 at 0x03E8, three
    registers each; the server's blocks end right there, so a request one register off fails."""
    emulator, server, link = epick
    emulator.place_product()
    with EPickGripper("gripper", config(link.port)) as gripper:
        gripper.activate()
        assert gripper.grip().pressure_kpa <= 80 - regs.ATMOSPHERE_KPA  # detected at the minimum vacuum (rFR)
        # the vacuum keeps building to rPR: gPO 22 kPa absolute, decoded from byte 4 of the block
        assert wait_for(lambda: gripper.status().pressure_kpa == -78)
    assert {(fc, address, count) for fc, address, count in emulator.reads} == {(4, 0x07D0, 3)}
    assert {(fc, address, len(values)) for fc, address, values in emulator.writes} == {(16, 0x03E8, 3)}

    from pymodbus import FramerType
    from pymodbus.client import ModbusTcpClient

    client = ModbusTcpClient("127.0.0.1", port=server.port, framer=FramerType.RTU, timeout=0.3, retries=0)
    assert client.connect()
    try:
        assert client.read_input_registers(0x07CF, count=3, device_id=9).isError()
        assert client.read_input_registers(0x07D1, count=3, device_id=9).isError()
        assert not client.read_input_registers(0x07D0, count=3, device_id=9).isError()
    finally:
        client.close()


def test_grip_with_a_product_detects_it(epick):
    emulator, _server, link = epick
    emulator.place_product()
    with EPickGripper("gripper", config(link.port)) as gripper:
        gripper.activate()
        status = gripper.grip()
        assert status.object_detected and status.vacuum is VacuumState.GRIPPING and status.fault == 0
        # rPR, rSP and rFR from the config: 22 kPa, 0.3 s -> 3 x 100 ms, 80 kPa
        assert emulator.commands()[-1] == [0x0B00, 22, 3 << 8 | 80]
        # rGTO went 0 then 1, so the answer cannot be an earlier grip's
        assert emulator.commands()[-2] == [0x0300, 22, 3 << 8 | 80]
        assert gripper.require_object().object_detected


def test_grip_with_nothing_times_out_without_an_object(epick):
    _emulator, _server, link = epick
    with EPickGripper("gripper", config(link.port)) as gripper:
        gripper.activate()
        start = time.monotonic()
        with pytest.raises(GripTimeoutError) as caught:
            gripper.grip()
        assert 0.25 <= time.monotonic() - start < 1.0
        assert isinstance(caught.value, GripError) and isinstance(caught.value, GripperFaultError)
        assert caught.value.code == 6 and "nothing picked" in str(caught.value)
        status = gripper.status()
        assert not status.object_detected and status.fault == 6
        with pytest.raises(ObjectLostError):
            gripper.require_object()


def test_a_second_grip_after_a_timeout_is_a_fresh_one(epick):
    emulator, _server, link = epick
    with EPickGripper("gripper", config(link.port)) as gripper:
        gripper.activate()
        with pytest.raises(GripError):
            gripper.grip()
        emulator.place_product()
        assert gripper.grip().object_detected


def test_product_lost_while_held_is_reported(epick):
    emulator, _server, link = epick
    emulator.place_product()
    with EPickGripper("gripper", config(link.port, poll_hz=20)) as gripper:
        gripper.activate()
        gripper.grip()
        assert gripper.object_lost_at is None
        emulator.drop_product()
        assert wait_for(lambda: gripper.object_lost_at is not None), "the keep-alive poll did not notice"
        assert not gripper.last_status.object_detected  # what the poll read, without a request
        with pytest.raises(ObjectLostError, match="lost the product"):
            gripper.require_object()


@pytest.mark.parametrize("active, pressure, vacuum, state", [(False, 100, 0, VacuumState.PASSIVE_RELEASE), (True, 255, 15, VacuumState.ACTIVE_RELEASE)])
def test_release(epick, active, pressure, vacuum, state):
    emulator, _server, link = epick
    emulator.place_product()
    with EPickGripper("gripper", config(link.port)) as gripper:
        gripper.activate()
        gripper.grip()
        status = gripper.release(active=active)
        assert not status.object_detected and status.vacuum is state and status.pressure_kpa == vacuum
        assert emulator.commands()[-1] == [0x0B00, pressure, 80]


@pytest.mark.parametrize("code", [0x5, 0x7, 0x8, 0x9, 0xA, 0xB, 0xC, 0xF])
def test_a_fault_stops_the_grip_with_its_meaning(epick, code):
    emulator, _server, link = epick
    emulator.place_product()
    with EPickGripper("gripper", config(link.port)) as gripper:
        gripper.activate()
        emulator.inject_fault(code)
        with pytest.raises(GripperFaultError) as caught:
            gripper.grip()
        assert caught.value.code == code
        assert regs.fault_text(code) in str(caught.value)


@pytest.mark.parametrize("code", [0x8, 0x9, 0xA, 0xC])
def test_status_raises_a_major_fault_and_activate_clears_it(epick, code):
    emulator, _server, link = epick
    with EPickGripper("gripper", config(link.port)) as gripper:
        gripper.activate()
        emulator.inject_fault(code)
        with pytest.raises(GripperFaultError, match="reset with activate"):
            gripper.status()
        assert gripper.health()["faults"] == [f"fault 0x{code:X}: {regs.fault_text(code)}"]
        assert gripper.activate().fault == 0
        assert gripper.status().fault == 0


def test_keep_alive_prevents_the_silence_fault(epick):
    emulator, _server, link = epick
    emulator.silence_fault_s = 0.3
    with EPickGripper("gripper", config(link.port, poll_hz=10)) as gripper:
        gripper.activate()
        time.sleep(0.7)  # more than twice the silence the gripper tolerates
        assert gripper.status().fault == 0
    time.sleep(0.4)  # nobody polls now
    with EPickGripper("gripper", config(link.port)) as gripper:
        with pytest.raises(GripperFaultError, match="no communication for 1 s") as caught:
            gripper.status()
        assert caught.value.code == 9


def test_wrong_unit_id_on_a_silent_bus(epick):
    _emulator, _server, link = epick
    gripper = EPickGripper("gripper", config(link.port, unit_id=5))
    start = time.monotonic()
    with pytest.raises(UnreachableError, match="unit 5") as caught:
        gripper.connect()
    assert time.monotonic() - start < 0.15 + 0.5
    assert "gripper.unit_id" in str(caught.value) and "ships as 9" in str(caught.value)
    assert not gripper.is_connected


def test_wrong_unit_id_behind_a_gateway(gateway_epick):
    _emulator, server = gateway_epick
    with pytest.raises(UnreachableError, match="gateway target device failed to respond"):
        EPickGripper("gripper", config(server.port, unit_id=5)).connect()


def test_nothing_listening_is_unreachable(free_port):
    start = time.monotonic()
    with pytest.raises(UnreachableError, match=f"cannot open unit 9 on 127.0.0.1:{free_port}.*RS-485 URCap"):
        EPickGripper("gripper", config(free_port)).connect()
    assert time.monotonic() - start < 1.0


def test_dropped_answer_is_a_timeout_and_the_link_recovers(epick):
    _emulator, _server, link = epick
    with EPickGripper("gripper", config(link.port, poll_hz=2)) as gripper:
        gripper.activate()
        link.drop = 1
        start = time.monotonic()
        with pytest.raises(ConnectionLostError, match="no answer") as caught:
            gripper.status()
        assert not isinstance(caught.value, CorruptFrameError)
        assert time.monotonic() - start < 0.15 + 0.3
        assert gripper.status().activated


def test_dropped_answer_is_retried_when_configured(epick):
    emulator, _server, link = epick
    emulator.place_product()
    with EPickGripper("gripper", config(link.port, retries=1, poll_hz=2)) as gripper:
        gripper.activate()
        before = len(emulator.commands())
        link.drop = 1  # the answer to the stop request is lost; the write is sent again
        assert gripper.grip().object_detected
        assert len(emulator.commands()) - before == 3


def test_corrupted_frame_is_a_typed_error(epick):
    _emulator, _server, link = epick
    with EPickGripper("gripper", config(link.port, poll_hz=2)) as gripper:
        gripper.activate()
        link.corrupt = 1
        with pytest.raises(CorruptFrameError, match="CRC"):
            gripper.status()
        assert gripper.status().activated


def test_corrupted_frame_is_retried_when_configured(epick):
    _emulator, _server, link = epick
    with EPickGripper("gripper", config(link.port, retries=1, poll_hz=2)) as gripper:
        gripper.activate()
        link.corrupt = 1
        assert gripper.status().activated


def test_pulled_cable_is_connection_lost(epick):
    _emulator, _server, link = epick
    with EPickGripper("gripper", config(link.port, poll_hz=2)) as gripper:
        gripper.activate()
        link.cut()
        with pytest.raises(ConnectionLostError):
            gripper.status()


def test_serial_transport_through_pyserial(epick):
    """transport: serial builds a ModbusSerialClient; pyserial's socket:// URL stands for the adapter."""
    emulator, _server, link = epick
    emulator.place_product()
    # pyserial's socket:// reports one byte waiting at a time, so pymodbus reads the answer byte by
    # byte with a 1 ms pause each: a longer timeout than on a real port, where it reads it at once.
    cfg = config(link.port, transport="serial", device=f"socket://127.0.0.1:{link.port}", host=None, timeout_s=0.5, retries=1)
    with EPickGripper("gripper", cfg) as gripper:
        assert gripper.activate().activated
        assert gripper.grip().object_detected


def test_commands_need_a_connection_and_constructor_does_no_io(free_port):
    gripper = EPickGripper("gripper", config(free_port))
    with pytest.raises(NotConnectedError):
        gripper.grip()
    with pytest.raises(NotConnectedError):
        gripper.status()
