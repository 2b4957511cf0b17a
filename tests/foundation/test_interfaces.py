"""The checks every device makes the same way: life cycle, clipping, stale frames."""

from __future__ import annotations

import numpy as np
import pytest

from ihvs.drivers.base import (
    Arm,
    Camera,
    ColorMode,
    Frame,
    LimitError,
    NotConnectedError,
    StaleFrameError,
)
from ihvs.drivers.limits import ArmLimits, Workspace, clip_velocity

LIMITS = ArmLimits(
    max_speed_m_s=0.05, max_acceleration_m_s2=0.25, move_speed=0.1, command_horizon_s=0.5,
    workspace=Workspace(min_m=(-0.2, 0.1, 0.05), max_m=(0.2, 0.35, 0.3)),
)
INSIDE = np.array([0.0, 0.25, 0.15, np.pi, 0, 0])


class RecordingArm(Arm):
    def __init__(self):
        super().__init__("test arm", LIMITS)
        self.sent, self.moves, self.stops = [], [], 0
        self.pose = INSIDE.copy()

    def _connect(self): pass
    def _disconnect(self): self._stop()
    def _health(self): return {}
    def _tcp_pose(self): return self.pose
    def _speed_l(self, velocity, acceleration): self.sent.append((velocity.copy(), acceleration))
    def _stop(self): self.stops += 1
    def _move_l(self, pose, speed, acceleration): self.moves.append((pose, speed, acceleration))


def test_commands_before_connect_raise_not_connected():
    arm = RecordingArm()
    with pytest.raises(NotConnectedError, match="not connected"):
        arm.speed_l([0.01, 0, 0, 0, 0, 0])
    with pytest.raises(NotConnectedError):
        arm.tcp_pose()
    arm.stop()  # stopping is always allowed and a no-op when disconnected
    assert arm.sent == [] and arm.stops == 0


def test_speed_is_clipped_and_the_sent_command_returned():
    with RecordingArm() as arm:
        command = arm.speed_l([0.3, 0.4, 0, 0, 0, 0], acceleration=5.0)
    assert np.linalg.norm(command.velocity[:3]) == pytest.approx(0.05)
    assert command.velocity[0] / command.velocity[1] == pytest.approx(0.75)  # direction kept
    assert command.acceleration == 0.25
    assert set(command.clipped_by) == {"speed", "acceleration"}
    assert np.array_equal(arm.sent[0][0], command.velocity)
    assert arm.stops == 1  # leaving the with block stopped the arm


def test_workspace_clip_stops_at_the_boundary_within_the_horizon():
    pose = INSIDE.copy()
    pose[0] = 0.199  # 1 mm inside +X
    command = clip_velocity([0.01, 0.0, 0.0, 0, 0, 0], None, pose, LIMITS)
    assert command.velocity[0] == pytest.approx(0.001 / 0.5)
    assert "workspace" in command.clipped_by
    pose[0] = 0.21  # outside: only motion back in is allowed
    assert clip_velocity([0.01, 0, 0, 0, 0, 0], None, pose, LIMITS).velocity[0] == 0.0
    assert clip_velocity([-0.01, 0, 0, 0, 0, 0], None, pose, LIMITS).velocity[0] == pytest.approx(-0.01)


@pytest.mark.parametrize("bad", [[np.nan, 0, 0, 0, 0, 0], [0.01, 0], [np.inf] * 6])
def test_malformed_velocity_is_refused_and_nothing_sent(bad):
    with RecordingArm() as arm:
        with pytest.raises(LimitError, match="nothing sent"):
            arm.speed_l(bad)
        assert arm.sent == []


def test_move_outside_the_workspace_is_refused():
    with RecordingArm() as arm:
        with pytest.raises(LimitError, match="outside the workspace box"):
            arm.move_l([0.0, 0.25, 0.01, np.pi, 0, 0])
        arm.move_l(INSIDE, speed=5.0)
    assert len(arm.moves) == 1 and arm.moves[0][1] == LIMITS.move_speed  # speed capped


class ScriptedCamera(Camera):
    def __init__(self, numbers):
        super().__init__("test camera", "SER1", ColorMode(64, 64, 30))
        self.numbers = list(numbers)

    def _connect(self): pass
    def _disconnect(self): pass
    def _health(self): return {}

    def _read(self, timeout_s):
        n = self.numbers.pop(0)
        return Frame(np.zeros((64, 64, 3), np.uint8), n / 30, n, self.serial)


def test_a_frame_not_newer_than_the_last_is_refused():
    with ScriptedCamera([1, 2, 2, 3, 1]) as camera:
        assert camera.read().frame_number == 1
        assert camera.read().frame_number == 2
        with pytest.raises(StaleFrameError, match="delivered frame 2 again"):
            camera.read()
        assert camera.read().frame_number == 3
        with pytest.raises(StaleFrameError):
            camera.read()
