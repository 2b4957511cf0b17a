"""UR3e driver against fakes of the ``rtde_control`` / ``rtde_receive`` objects (no fake RTDE
server exists and URSim is not reachable here), asserting the exact calls; the fakes are checked
against the installed ``ur_rtde`` classes in test_ur3e_rtde_library.py."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ihvs.drivers.errors import (
    ConnectionLostError,
    EmergencyStopError,
    LimitError,
    NotConnectedError,
    ObjectLostError,
    ProtectiveStopError,
    UnreachableError,
)
from ihvs.drivers.ur3e_rtde import UR3eRTDEArm, UR3eRTDEConfig
from ihvs.errors import ConfigError

HERE = Path(__file__).resolve().parent
CONFIG = {
    "type": "ur3e_rtde",
    "host": "192.0.2.10",
    "watchdog_hz": 50,
    "receive_timeout_s": 0.05,
    "connect_timeout_s": 1.0,
    "limits": {"workspace": {"min_m": [-0.25, 0.08, 0.03], "max_m": [0.30, 0.36, 0.30]}},
}


def config(**overrides) -> UR3eRTDEConfig:
    return UR3eRTDEConfig.model_validate({**CONFIG, **overrides})


def make_arm(fake, **overrides) -> UR3eRTDEArm:
    return UR3eRTDEArm("arm", config(**overrides), control_factory=fake.control_factory, receive_factory=fake.receive_factory)


def wait_for(predicate, timeout_s=1.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


# ------------------------------------------------------------------ life cycle


def test_constructor_does_no_io_and_commands_need_connect(fake_rtde):
    arm = make_arm(fake_rtde)
    assert fake_rtde.log.calls == []
    with pytest.raises(NotConnectedError):
        arm.speed_l([0.01, 0, 0, 0, 0, 0])
    with pytest.raises(NotConnectedError):
        arm.tcp_pose()
    arm.stop()  # safe when not connected: sends nothing
    assert fake_rtde.log.calls == []


def test_connect_sets_the_watchdog_and_the_monitor_kicks_it(fake_rtde):
    with make_arm(fake_rtde, watchdog_hz=50) as arm:
        names = fake_rtde.log.names()
        assert names[:2] == ["__init__", "__init__"]
        assert fake_rtde.log.calls[0][:3] == ("receive", "__init__", ("192.0.2.10", 500.0))
        assert fake_rtde.log.calls[1][:3] == ("control", "__init__", ("192.0.2.10", 500.0))
        assert fake_rtde.log.of("setWatchdog") == [((50.0,), {})]
        start = fake_rtde.log.count("kickWatchdog")
        time.sleep(0.3)
        names = fake_rtde.log.names()
        assert names.index("setWatchdog") < names.index("kickWatchdog")
        kicks = fake_rtde.log.count("kickWatchdog") - start
        # kicked at twice the watchdog's minimum rate (100 Hz here); allow for a loaded machine
        assert kicks >= 0.3 * 50 * 0.8, kicks
        assert arm.is_connected


def test_disconnect_stops_then_ends_the_script_then_closes(fake_rtde):
    arm = make_arm(fake_rtde)
    arm.connect()
    arm.disconnect()
    tail = [n for n in fake_rtde.log.names() if n not in ("kickWatchdog", "getTimestamp", "isConnected", "isEmergencyStopped", "isProtectiveStopped", "getActualTCPPose")]
    assert tail[-4:] == ["speedStop", "stopScript", "disconnect", "disconnect"]
    assert [w for w, n, _a, _k in fake_rtde.log.calls if n == "disconnect"] == ["control", "receive"]
    kicks = fake_rtde.log.count("kickWatchdog")
    time.sleep(0.1)
    assert fake_rtde.log.count("kickWatchdog") == kicks, "the monitor kept running after disconnect"
    arm.disconnect()  # twice is harmless
    assert fake_rtde.log.names().count("stopScript") == 1


def test_an_exception_in_the_with_block_stops_the_arm(fake_rtde):
    with pytest.raises(ValueError):
        with make_arm(fake_rtde) as arm:
            arm.speed_l([0.01, 0, 0, 0, 0, 0])
            raise ValueError("control loop bug")
    names = fake_rtde.log.names()
    assert names.index("speedStop") > names.index("speedL")
    assert "stopScript" in names


# ------------------------------------------------------------------ commands


def test_speed_l_sends_the_clipped_command(fake_rtde):
    with make_arm(fake_rtde) as arm:
        sent = arm.speed_l([1.0, 0, 0, 0, 0, 0.5], acceleration=5.0)
        assert sent.clipped_by == ("speed", "angular speed", "acceleration")
        np.testing.assert_allclose(sent.velocity, [0.05, 0, 0, 0, 0, 0.2])
        assert fake_rtde.log.of("speedL") == [(([0.05, 0.0, 0.0, 0.0, 0.0, 0.2], 0.25, 0.0), {})]


def test_speed_l_is_clipped_at_the_workspace_box(fake_rtde):
    fake_rtde.prepare_receive = lambda r: setattr(r, "pose", [0.295, 0.2, 0.1, 3.14159, 0, 0])
    with make_arm(fake_rtde) as arm:
        sent = arm.speed_l([0.05, 0, 0, 0, 0, 0])
        # 5 mm to the wall over the 0.5 s horizon: at most 0.01 m/s
        assert "workspace" in sent.clipped_by
        args, _ = fake_rtde.log.of("speedL")[0]
        assert args[0][0] == pytest.approx(0.01)


def test_stop_sends_speed_stop(fake_rtde):
    with make_arm(fake_rtde) as arm:
        arm.speed_l([0.01, 0, 0, 0, 0, 0])
        arm.stop()
        assert fake_rtde.log.names().count("speedStop") == 1


def test_move_l_blocks_until_done_and_the_watchdog_is_kicked_meanwhile(fake_rtde):
    fake_rtde.prepare_control = lambda c: setattr(c, "move_duration_s", 0.2)
    target = [0.1, 0.25, 0.2, 3.14159, 0, 0]
    with make_arm(fake_rtde) as arm:
        kicks = fake_rtde.log.count("kickWatchdog")
        start = time.monotonic()
        arm.move_l(target, speed=1.0, acceleration=9.0)
        assert time.monotonic() - start >= 0.2
        assert fake_rtde.log.count("kickWatchdog") - kicks >= 5
        # speed and acceleration capped at the limits' move_speed / move_acceleration; started
        # asynchronously on the controller (see UR3eRTDEArm._move_l)
        assert fake_rtde.log.of("moveL") == [((target, 0.10, 0.5, True), {})]
        np.testing.assert_allclose(arm.tcp_pose(), target)


def test_move_l_refuses_a_target_outside_the_workspace(fake_rtde):
    with make_arm(fake_rtde) as arm:
        with pytest.raises(LimitError, match="outside the workspace"):
            arm.move_l([0.1, 0.25, 0.5, 3.14159, 0, 0])
        assert fake_rtde.log.count("moveL") == 0


def test_an_interrupted_move_is_stopped(fake_rtde):
    fake_rtde.prepare_control = lambda c: setattr(c, "move_duration_s", 5.0)
    with make_arm(fake_rtde) as arm:
        timer = threading.Timer(0.1, lambda: setattr(fake_rtde.receive, "protective", True))
        timer.start()
        with pytest.raises(ProtectiveStopError):
            arm.move_l([0.1, 0.25, 0.2, 3.14159, 0, 0])
        names = fake_rtde.log.names()
        assert "stopL" in names[names.index("moveL"):]


def test_a_move_whose_watch_raises_is_stopped_at_once_and_the_error_propagates(fake_rtde):
    fake_rtde.prepare_control = lambda c: setattr(c, "move_duration_s", 5.0)
    polls = []

    def product_lost():
        polls.append(time.monotonic())
        if len(polls) == 3:
            raise ObjectLostError("gripper lost the product", "gripper")

    with make_arm(fake_rtde) as arm:
        start = time.monotonic()
        with pytest.raises(ObjectLostError):
            arm.move_l([0.1, 0.25, 0.2, 3.14159, 0, 0], watch=product_lost)
        assert time.monotonic() - start < 0.5, "the watch runs while the move goes on, not after it"
        names = fake_rtde.log.names()
        assert {"stopL", "speedStop"} <= set(names[names.index("moveL"):])
        assert arm._move_watch is None  # a later move does not run this watch


def test_a_failing_speed_l_stops_the_arm_and_is_typed(fake_rtde):
    def broken(control):
        control.fail["speedL"] = RuntimeError("RTDEControlInterface: Lost connection to robot")

    fake_rtde.prepare_control = broken
    with make_arm(fake_rtde) as arm:
        fake_rtde.control.program_running = False
        with pytest.raises(ConnectionLostError, match="control script is not running"):
            arm.speed_l([0.01, 0, 0, 0, 0, 0])
        names = fake_rtde.log.names()
        assert "speedStop" in names[names.index("speedL"):]


def test_a_refused_speed_l_in_protective_stop_is_a_protective_stop(fake_rtde):
    fake_rtde.prepare_control = lambda c: c.returns.update(speedL=False)
    with make_arm(fake_rtde) as arm:
        fake_rtde.receive.protective = True
        with pytest.raises(ProtectiveStopError):
            arm.speed_l([0.01, 0, 0, 0, 0, 0])


# ------------------------------------------------------------------ the monitor


def test_stale_receive_timestamp_is_connection_lost(fake_rtde):
    with make_arm(fake_rtde, receive_timeout_s=0.05) as arm:
        arm.speed_l([0.01, 0, 0, 0, 0, 0])
        fake_rtde.receive.frozen = True
        assert wait_for(lambda: fake_rtde.log.count("speedStop") >= 1), "the monitor did not stop the arm"
        with pytest.raises(ConnectionLostError, match="stale"):
            arm.speed_l([0.01, 0, 0, 0, 0, 0])
        with pytest.raises(ConnectionLostError):
            arm.tcp_pose()
        # the monitor no longer kicks, so the controller's own watchdog stops the program
        kicks = fake_rtde.log.count("kickWatchdog")
        time.sleep(0.1)
        assert fake_rtde.log.count("kickWatchdog") == kicks
        assert fake_rtde.log.count("speedL") == 1


@pytest.mark.parametrize("flag, error", [("protective", ProtectiveStopError), ("emergency", EmergencyStopError)])
def test_safety_stops_are_raised_on_the_next_call(fake_rtde, flag, error):
    with make_arm(fake_rtde) as arm:
        setattr(fake_rtde.receive, flag, True)
        fake_rtde.receive.safety_mode = 3 if flag == "protective" else 7
        assert wait_for(lambda: arm._fault is not None)
        with pytest.raises(error) as caught:
            arm.speed_l([0.01, 0, 0, 0, 0, 0])
        assert "teach pendant" in str(caught.value)
        assert fake_rtde.log.count("speedL") == 0
        assert arm.health()["faults"]
        # stopped once when it was seen, not again on every monitor tick; and no more kicks
        stops, kicks = fake_rtde.log.count("speedStop"), fake_rtde.log.count("kickWatchdog")
        time.sleep(0.1)
        assert stops == 1 and fake_rtde.log.count("speedStop") == stops
        assert fake_rtde.log.count("kickWatchdog") == kicks


def test_leaving_the_box_under_a_speed_command_stops_the_arm(fake_rtde):
    with make_arm(fake_rtde) as arm:
        arm.speed_l([0.0, 0.01, 0, 0, 0, 0])
        assert fake_rtde.log.count("speedStop") == 0
        fake_rtde.receive.pose = [0.0, 0.37, 0.1, 3.14159, 0, 0]  # past max_m y = 0.36
        assert wait_for(lambda: arm.workspace_stops == 1)
        assert fake_rtde.log.count("speedStop") == 1
        # back inside, speed commands work again (only motion back inwards while outside)
        fake_rtde.receive.pose = [0.0, 0.3, 0.1, 3.14159, 0, 0]
        arm.speed_l([0.0, -0.01, 0, 0, 0, 0])


# ------------------------------------------------------------------ signals and exit


def test_sigint_stops_the_arm_then_raises_keyboard_interrupt(fake_rtde):
    original = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        with make_arm(fake_rtde) as arm:
            arm.speed_l([0.01, 0, 0, 0, 0, 0])
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)  # the handler runs here
    names = fake_rtde.log.names()
    first_stop = names.index("speedStop")
    assert names.index("speedL") < first_stop < names.index("stopScript")
    assert signal.getsignal(signal.SIGINT) is original


def test_sigterm_stops_the_arm_and_chains_to_the_previous_handler(fake_rtde):
    seen = []
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: seen.append(fake_rtde.log.count("speedStop")))
    try:
        with make_arm(fake_rtde) as arm:
            arm.speed_l([0.01, 0, 0, 0, 0, 0])
            os.kill(os.getpid(), signal.SIGTERM)
            assert wait_for(lambda: seen)
            assert seen == [1]  # our stop came before the handler we chained to
            assert arm.is_connected
        assert signal.getsignal(signal.SIGTERM) is not arm._exit_guard.on_signal
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_handlers_are_only_installed_while_connected(fake_rtde):
    arm = make_arm(fake_rtde)
    before = signal.getsignal(signal.SIGINT)
    arm.connect()
    assert signal.getsignal(signal.SIGINT) == arm._exit_guard.on_signal
    arm.disconnect()
    assert signal.getsignal(signal.SIGINT) is before


_CHILD = """
import json, os, signal, sys, time
sys.path.insert(0, {here!r})
from conftest import FakeRTDE
from ihvs.drivers.ur3e_rtde import UR3eRTDEArm, UR3eRTDEConfig

fake = FakeRTDE()
fake.log.echo = sys.stdout
arm = UR3eRTDEArm("arm", UR3eRTDEConfig.model_validate(json.loads({config!r})), fake.control_factory, fake.receive_factory)
arm.connect()
arm.speed_l([0.01, 0, 0, 0, 0, 0])
print("connected", flush=True)
if {mode!r} == "sigterm":
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(5)
    print("survived", flush=True)
else:
    sys.exit(0)  # no disconnect: atexit must stop the arm
"""


def _run_child(mode):
    code = _CHILD.format(here=str(HERE), config=json.dumps({**CONFIG, "watchdog_hz": 10}), mode=mode)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30, cwd=HERE.parents[1])


def test_sigterm_with_the_default_handler_stops_the_arm_then_terminates():
    result = _run_child("sigterm")
    lines = result.stdout.splitlines()
    assert result.returncode == -signal.SIGTERM, result.stderr
    assert "survived" not in lines
    assert "control.speedStop" in lines[lines.index("connected"):]


def test_interpreter_exit_stops_the_arm_and_ends_the_script():
    result = _run_child("exit")
    assert result.returncode == 0, result.stderr
    tail = [line for line in result.stdout.splitlines() if line.split(".")[-1] in ("speedStop", "stopScript", "disconnect")]
    assert tail == ["control.speedStop", "control.stopScript", "control.disconnect", "receive.disconnect"]


# ------------------------------------------------------------------ connecting


def test_nothing_answering_is_unreachable_naming_what_to_check(fake_rtde):
    fake_rtde.receive_error = RuntimeError("Error: Could not connect to: 192.0.2.10 at 30004, verify the IP")
    with pytest.raises(UnreachableError) as caught:
        make_arm(fake_rtde).connect()
    message = str(caught.value)
    assert "192.0.2.10" in message and "network cable" in message and "verify the IP" in message


def test_control_refused_names_remote_control_and_the_robot_state(fake_rtde):
    fake_rtde.control_error = RuntimeError("ur_rtde: Please enable remote control on the robot!")
    fake_rtde.prepare_receive = lambda r: setattr(r, "robot_mode", 3)
    arm = make_arm(fake_rtde)
    with pytest.raises(UnreachableError, match="Remote Control mode") as caught:
        arm.connect()
    assert "robot mode 3 POWER_OFF" in str(caught.value)
    assert not arm.is_connected
    assert [w for w, n, _a, _k in fake_rtde.log.calls if n == "disconnect"] == ["receive"]  # not left open


def test_script_not_running_at_connect_is_unreachable_and_cleans_up(fake_rtde):
    fake_rtde.prepare_control = lambda c: setattr(c, "program_running", False)
    arm = make_arm(fake_rtde)
    with pytest.raises(UnreachableError, match="control script is not running"):
        arm.connect()
    assert not arm.is_connected
    assert [w for w, n, _a, _k in fake_rtde.log.calls if n == "disconnect"] == ["control", "receive"]
    assert signal.getsignal(signal.SIGINT) != arm._exit_guard.on_signal


def test_connect_gives_up_after_its_timeout_and_closes_a_late_answer(fake_rtde):
    fake_rtde.construct_delay_s = 0.4
    arm = make_arm(fake_rtde, connect_timeout_s=0.1)
    start = time.monotonic()
    with pytest.raises(UnreachableError, match="within 0.1 s"):
        arm.connect()
    assert time.monotonic() - start < 0.3
    assert wait_for(lambda: fake_rtde.log.count("disconnect") == 2, timeout_s=2.0)


def test_the_real_library_reports_a_closed_port_as_unreachable():
    """The installed ur_rtde, asked to connect where nothing listens (no factories injected)."""
    start = time.monotonic()
    with pytest.raises(UnreachableError, match="127.0.0.1"):
        UR3eRTDEArm("arm", config(host="127.0.0.1")).connect()
    assert time.monotonic() - start < 1.5


def test_a_missing_library_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "rtde_control", None)
    with pytest.raises(ConfigError, match=r"pip install 'ihvs\[hardware\]'"):
        UR3eRTDEArm("arm", config()).connect()


def test_health_reports_modes_and_faults(fake_rtde):
    with make_arm(fake_rtde) as arm:
        health = arm.health()
        assert health["robot_mode"] == "7 RUNNING" and health["safety_mode"] == "1 NORMAL"
        assert health["program_running"] and health["faults"] == []
        fake_rtde.receive.robot_mode = 5
        assert "robot mode 5 IDLE" in arm.health()["faults"][0]
        assert fake_rtde.log.count("speedL") == fake_rtde.log.count("moveL") == 0  # health never moves
