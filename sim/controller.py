"""Emulation of the UR controller's Cartesian modes, run at every physics step (500 Hz).

The controller keeps a reference TCP pose that moves either at the last commanded velocity
(speedL: ramped at the commanded acceleration, held until replaced or stopped) or along a
straight segment with a trapezoidal speed profile (moveL). Joint references follow from damped
least squares on the TCP Jacobian, clipped to the UR3e's joint speeds and ranges, and are tracked
by stiff joint servos; so reach, singularities, joint limits and contacts are physical. When the
TCP lags its reference by more than the deviation limit (a product pressed onto a wall, a joint
at its limit) the controller trips a protective stop, as the UR's safety system would.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from ihvs.sim.scene import SceneIndex

# UR3e joint speed limits (data sheet): 180 deg/s base, shoulder, elbow; 360 deg/s wrists.
JOINT_SPEED_LIMIT = np.radians([180, 180, 180, 360, 360, 360])
DAMPING = 0.01  # damped least squares lambda: bounded joint speeds near singularities
TRACKING_GAIN = 40.0  # 1/s, pulls the TCP onto its reference (tracking error decays in ~25 ms)
STOP_DECELERATION = 10.0  # m/s^2, ur_rtde's speedStop default
IDLE_TRACK_EVERY = 5  # steps between tracking corrections while standing still
FORCE_CHECK_EVERY = 4  # steps between force-limit checks (125 Hz)
JACOBIAN_EVERY = 2  # steps between Jacobian refreshes; the DLS mapping itself runs every step


class CartesianController:
    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, index: SceneIndex, deviation_limit: float, force_limit: float):
        self.model, self.data, self.index = model, data, index
        self.deviation_limit = deviation_limit
        self.force_limit = force_limit
        self._wrench = np.zeros(6)
        self._tool_mask = np.zeros(model.ngeom, dtype=bool)
        self.set_held_geom(None)
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._quat = np.zeros(4)
        self._quat_err = np.zeros(4)
        self._neg = np.zeros(4)
        self._err = np.zeros(6)
        self._err_rot = np.zeros(3)
        self._twist = np.zeros(6)
        self._jac = np.zeros((6, 6))
        self._gram = np.zeros((6, 6))
        self._y = np.zeros(6)
        self._qd = np.zeros(6)
        self._inv_speed_limit = 1.0 / JOINT_SPEED_LIMIT
        self._scaled = np.zeros(6)
        self._step_pos = np.zeros(3)
        self._jac_age = JACOBIAN_EVERY  # refresh on the first tracking step
        # Views into MjData's fixed buffers: valid for the data's lifetime, cheaper than indexing.
        self._tcp_pos = data.site_xpos[index.tcp_site]
        self._tcp_mat = data.site_xmat[index.tcp_site]
        self._arm_ctrl = data.ctrl[:6]
        self._q_lo, self._q_hi = index.joint_range[:, 0].copy(), index.joint_range[:, 1].copy()
        if not np.array_equal(index.arm_actuators, np.arange(6)):
            raise ValueError("the arm's servos must be the model's first six actuators")
        # The joint servos lag a moving reference by (kv + damping) / kp seconds of motion; the
        # controller leads its reference by as much, as a velocity feed-forward would.
        act = index.arm_actuators
        kp = model.actuator_gainprm[act, 0]
        kv = -model.actuator_biasprm[act, 2]
        self._lead_s = (kv + model.dof_damping[index.arm_dof]) / kp
        if not np.array_equal(index.arm_dof, np.arange(6)):
            raise ValueError("the arm's joints must be the model's first six degrees of freedom")
        self.protective_stop = False
        self._idle_steps = 0
        self._steps = 0
        self.hold()

    # --- state -----------------------------------------------------------------------------
    def hold(self) -> None:
        """Adopt the current pose as reference and stand still (after a reset or a stop)."""
        self._jac_age = JACOBIAN_EVERY
        self.ref_pos = self.data.site_xpos[self.index.tcp_site].copy()
        self.ref_quat = self._site_quat()
        self.q_ref = self.data.qpos[self.index.arm_qpos].copy()
        self.velocity = np.zeros(6)  # current (ramped) reference twist
        self.target = np.zeros(6)  # commanded twist
        self.acceleration = STOP_DECELERATION
        self.segment: _Segment | None = None
        self._commanded = False  # a speed command, or the ramp down after one, is in progress
        self._ramping = False  # the reference twist is still changing towards the command
        self._rotating = False
        self.data.ctrl[self.index.arm_actuators] = self.q_ref

    def trip(self) -> None:
        """Enter protective stop now (the safety system's decision, or an injected fault)."""
        self.protective_stop = True
        self.hold_after_trip()

    def clear_protective_stop(self) -> None:
        self.protective_stop = False
        self.hold()

    # --- commands --------------------------------------------------------------------------
    def speed(self, twist: np.ndarray, acceleration: float) -> None:
        self.segment = None
        self.target = np.asarray(twist, dtype=float).copy()
        self.acceleration = acceleration
        self._commanded = True
        self._ramping = True

    def stop(self, deceleration: float = STOP_DECELERATION) -> None:
        self.segment = None
        self.target = np.zeros(6)
        self.acceleration = deceleration
        self._commanded = bool(np.any(self.velocity))
        self._ramping = self._commanded

    def move(self, pose: np.ndarray, speed: float, acceleration: float) -> None:
        quat = np.zeros(4)
        mujoco.mju_axisAngle2Quat(quat, *_axis_angle(pose[3:]))
        self.segment = _Segment(self.ref_pos.copy(), self.ref_quat.copy(), np.asarray(pose[:3], float), quat, speed, acceleration)
        self.target = np.zeros(6)
        self.velocity = np.zeros(6)
        self._commanded = self._ramping = self._rotating = False

    @property
    def moving(self) -> bool:
        return self.segment is not None or self._commanded

    # --- the 500 Hz update -----------------------------------------------------------------
    def update(self, dt: float) -> None:
        if self.protective_stop:
            return
        self._steps += 1
        if self._steps % FORCE_CHECK_EVERY == 0 and self.contact_force() > self.force_limit:
            self.trip()
            return
        if self.segment is None and not self._commanded:
            # Standing still the servos hold q_ref; correcting the small sag under load every few
            # steps (with the same gain per second) keeps the TCP on its reference for less.
            self._idle_steps += 1
            if self._idle_steps % IDLE_TRACK_EVERY == 0:
                self._track(dt * IDLE_TRACK_EVERY)
            return
        if self.segment is not None:
            pos, quat, twist, done = self.segment.sample(dt)
            self.ref_pos, self.ref_quat = pos, quat
            if done:
                self.segment = None
                twist = np.zeros(6)
            self.velocity = twist
        else:
            if self._ramping:
                self._ramp(dt)
            np.multiply(self.velocity[:3], dt, out=self._step_pos)
            self.ref_pos += self._step_pos
            if self._rotating:
                self.ref_quat = _rotate_world(self.ref_quat, self.velocity[3:] * dt)
        self._track(dt)

    def _ramp(self, dt: float) -> None:
        step = self.acceleration * dt
        for part in (slice(0, 3), slice(3, 6)):
            delta = self.target[part] - self.velocity[part]
            norm = np.linalg.norm(delta)
            self.velocity[part] = self.target[part] if norm <= step else self.velocity[part] + delta * (step / norm)
        self._rotating = bool(self.velocity[3:].any())
        if np.array_equal(self.velocity, self.target):
            self._ramping = False
            if not self.target.any():
                self._commanded = False  # ramped down to standstill

    def _track(self, dt: float) -> None:
        # Written with preallocated arrays, cached views and MuJoCo's small-matrix routines: this
        # runs 500 times per simulated second and Python/numpy call overhead dominates it.
        data, index = self.data, self.index
        err = self._err
        np.subtract(self.ref_pos, self._tcp_pos, out=err[:3])
        if err[0] * err[0] + err[1] * err[1] + err[2] * err[2] > self.deviation_limit**2:
            self.trip()
            return
        mujoco.mju_mat2Quat(self._quat, self._tcp_mat)
        mujoco.mju_negQuat(self._neg, self._quat)
        mujoco.mju_mulQuat(self._quat_err, self.ref_quat, self._neg)
        mujoco.mju_quat2Vel(self._err_rot, self._quat_err, 1.0)
        err[3:] = self._err_rot
        twist = self._twist
        np.multiply(err, TRACKING_GAIN, out=twist)
        twist += self.velocity
        jac, gram = self._jac, self._gram
        self._jac_age += 1
        if self._jac_age >= JACOBIAN_EVERY or dt > self.model.opt.timestep:
            # The arm moves ~20 um per step here: refreshing the Jacobian (and the factored
            # damped Gram matrix) every other step changes the mapping by a few ppm.
            self._jac_age = 0
            mujoco.mj_jacSite(self.model, data, self._jacp, self._jacr, index.tcp_site)
            jac[:3] = self._jacp[:, :6]
            jac[3:] = self._jacr[:, :6]
            np.dot(jac, jac.T, out=gram)
            gram.flat[::7] += DAMPING**2
            mujoco.mju_cholFactor(gram, 0.0)
        mujoco.mju_cholSolve(self._y, gram, twist)
        qd = self._qd
        np.dot(jac.T, self._y, out=qd)
        scaled = self._scaled
        np.abs(qd, out=scaled)
        scaled *= self._inv_speed_limit
        ratio = scaled.max()
        if ratio > 1.0:
            qd /= ratio
        q_ref = self.q_ref
        np.multiply(qd, dt, out=scaled)
        q_ref += scaled
        np.minimum(q_ref, self._q_hi, out=q_ref)
        np.maximum(q_ref, self._q_lo, out=q_ref)
        np.multiply(qd, self._lead_s, out=self._arm_ctrl)
        self._arm_ctrl += q_ref

    def set_held_geom(self, geom: int | None) -> None:
        """A held product becomes part of the tool for the force limit."""
        self._tool_mask[:] = False
        self._tool_mask[list(self.index.pad_geoms)] = True
        if geom is not None:
            self._tool_mask[geom] = True

    def contact_force(self) -> float:
        """Magnitude of the contact force between the tool (pads, held product) and the rest."""
        data = self.data
        if data.ncon == 0:
            return 0.0
        geoms = data.contact.geom[: data.ncon]
        mask = self._tool_mask
        hits = np.flatnonzero(mask[geoms[:, 0]] ^ mask[geoms[:, 1]])
        if hits.size == 0:
            return 0.0
        total = np.zeros(3)
        for i in hits:
            mujoco.mj_contactForce(self.model, data, int(i), self._wrench)
            total += data.contact.frame[i].reshape(3, 3).T @ self._wrench[:3]
        return float(np.linalg.norm(total))

    def hold_after_trip(self) -> None:
        """Protective stop: brake where the arm is and hold there until cleared."""
        self.q_ref = self.data.qpos[self.index.arm_qpos].copy()
        self.data.ctrl[self.index.arm_actuators] = self.q_ref
        self.velocity = np.zeros(6)
        self.target = np.zeros(6)
        self.segment = None
        self._commanded = self._ramping = self._rotating = False

    def _site_quat(self) -> np.ndarray:
        mujoco.mju_mat2Quat(self._quat, self.data.site_xmat[self.index.tcp_site])
        return self._quat.copy()


class _Segment:
    """A straight line with a trapezoidal speed profile, orientation slerped along it."""

    def __init__(self, p0, q0, p1, q1, speed: float, acceleration: float):
        self.p0, self.q0, self.q1 = p0, q0, q1
        delta = p1 - p0
        self.length = float(np.linalg.norm(delta))
        self.direction = delta / self.length if self.length > 0 else np.zeros(3)
        self.speed, self.acc = speed, acceleration
        self.t = 0.0
        ramp = speed / acceleration
        if self.length < speed * ramp:  # never reaches full speed: triangular profile
            ramp = math.sqrt(self.length / acceleration)
            self.speed = acceleration * ramp
        self.ramp = ramp
        self.duration = max(2 * ramp + (self.length - self.speed * ramp) / self.speed if self.speed > 0 else 0.0, 1e-9)
        dq = np.zeros(3)
        neg = np.zeros(4)
        mujoco.mju_negQuat(neg, q0)
        err = np.zeros(4)
        mujoco.mju_mulQuat(err, q1, neg)
        mujoco.mju_quat2Vel(dq, err, 1.0)
        self.rotation = dq  # total rotation as a rotation vector
        self.p1 = p1

    def _distance(self, t: float) -> tuple[float, float]:
        a, v, r, T = self.acc, self.speed, self.ramp, self.duration
        if t <= 0:
            return 0.0, 0.0
        if t >= T:
            return self.length, 0.0
        if t < r:
            return 0.5 * a * t * t, a * t
        if t > T - r:
            left = T - t
            return self.length - 0.5 * a * left * left, a * left
        return 0.5 * a * r * r + v * (t - r), v

    def sample(self, dt: float):
        self.t += dt
        s, v = self._distance(self.t)
        fraction = s / self.length if self.length > 0 else min(self.t / self.duration, 1.0)
        pos = self.p0 + self.direction * s
        quat = _rotate_world(self.q0, self.rotation * fraction)
        twist = np.concatenate([self.direction * v, self.rotation * (v / self.length if self.length > 0 else 0.0)])
        done = self.t >= self.duration
        if done:
            pos = self.p1.copy()
            quat = self.q1.copy()
        return pos, quat, twist, done


def _rotate_world(quat: np.ndarray, rotation_vector: np.ndarray) -> np.ndarray:
    """``quat`` turned by a rotation vector given in the base frame (as UR twists are)."""
    axis, angle = _axis_angle(rotation_vector)
    turn, out = np.zeros(4), np.zeros(4)
    mujoco.mju_axisAngle2Quat(turn, axis, angle)
    mujoco.mju_mulQuat(out, turn, quat)
    return out


def _axis_angle(rotation_vector) -> tuple[np.ndarray, float]:
    rv = np.asarray(rotation_vector, dtype=float)
    angle = float(np.linalg.norm(rv))
    if angle < 1e-12:
        return np.array([1.0, 0.0, 0.0]), 0.0
    return rv / angle, angle
