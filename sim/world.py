"""The simulated cell: physics, the emulated arm controller, suction, cameras, scenes, and the
ground truth that evaluation (never control) may read.

Time advances only when something waits: the clock's ``sleep_until``, a blocking move, a camera
waiting for its next frame, the gripper waiting for vacuum. A run is therefore deterministic
and faster than real time, and ``now()`` never goes backwards (scene resets keep the time).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import mujoco
import numpy as np

from ihvs.config import CellConfig, ProductConfig, pose
from ihvs.sim.controller import CartesianController
from ihvs.sim.faults import WATCHDOG_S, FaultInjector
from ihvs.sim.scene import FOREIGN_MATERIAL, LABEL_MATERIAL, PARK_XY, PARKED_BITS, PRODUCT_BITS, build_model
from ihvs.sim.vacuum import Vacuum

HOME_LIFT_M = 0.05  # home: this far above the servo height over slot 1
SETTLE_S = 0.1  # physics time a reset lets resting products settle
FEED_CHECK_S = 0.25  # how often the supply feeder looks whether the supply spot is free
FAULT_CHECK_STEPS = 10  # timed faults are looked at 50 times a simulated second


@dataclass(frozen=True)
class Placement:
    """Where a product ended up relative to a slot (ground truth, for evaluation)."""

    product: int
    slot: int
    error_xy_mm: tuple[float, float]
    height_above_floor_mm: float
    tilt_deg: float
    touching: tuple[str, ...]
    yaw_deg: float = 0.0  # turned about the vertical, against the slot's axes

    @property
    def error_mm(self) -> float:
        return float(math.hypot(*self.error_xy_mm))


class SimWorld:
    def __init__(self, cell: CellConfig, product: ProductConfig | None):
        self.cell = cell
        self.product = product
        self.config = cell.sim_world
        self.rng = np.random.default_rng(self.config.seed)
        self.camera_configs = {"hand": cell.cameras.hand, "inhand": cell.cameras.inhand}
        self.model, self.index = build_model(self.config, product, self.camera_configs, self.rng)
        self.data = mujoco.MjData(self.model)
        self.home_q = self.model.key("home").qpos[self.index.arm_qpos].copy()
        self.dt = float(self.model.opt.timestep)
        self.controller = CartesianController(
            self.model, self.data, self.index, cell.arm.protective_stop_deviation_m, cell.arm.protective_stop_force_n
        )
        self.vacuum = Vacuum(self.model, self.data, self.index, on_attach=self._held_geom_changed)
        self.faults = FaultInjector(self.config.faults)
        self._renderers: dict[str, mujoco.Renderer] = {}
        self._step_hooks: list[tuple[int, Callable[[], None]]] = []
        self._steps = 0
        self._supply_queue: list[int] = []
        self._next_feed_check = 0.0
        self._box_offset = np.zeros(2)
        self._wall_start: float | None = None
        self._sim_start = 0.0
        scene = self.config.scene
        self.reset_scene(filled=scene.filled if product else 0, held=scene.held and product is not None, held_offset_mm=scene.held_offset_mm)

    def _held_geom_changed(self, geom: int | None) -> None:
        self.controller.set_held_geom(geom)

    # --- time --------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return float(self.data.time)

    def add_step_hook(self, every_steps: int, hook: Callable[[], None]) -> None:
        """Run ``hook`` every ``every_steps`` physics steps (device monitors, fault injection)."""
        self._step_hooks.append((max(1, every_steps), hook))

    def step(self) -> None:
        self.controller.update(self.dt)
        self.vacuum.update()
        mujoco.mj_step(self.model, self.data)
        self._steps += 1
        if self.faults.active and self._steps % FAULT_CHECK_STEPS == 0:
            self._inject_timed_faults()
        for every, hook in self._step_hooks:
            if self._steps % every == 0:
                hook()
        if self.product is not None and self.data.time >= self._next_feed_check:
            self._next_feed_check = self.data.time + FEED_CHECK_S
            self._feed_supply()

    def _inject_timed_faults(self) -> None:
        for kind in self.faults.timed_faults(self.data.time):
            if kind == "vacuum_loss":
                self.vacuum.drop()
            elif kind == "protective_stop":
                self.controller.trip()
        lost = self.faults.connection_lost_at
        if lost is not None and self.data.time >= lost + WATCHDOG_S and self.controller.moving:
            self.controller.stop()  # the controller's watchdog: the client fell silent

    def advance_to(self, t: float) -> None:
        """Step physics until simulated time reaches ``t`` (to within half a step)."""
        while self.data.time < t - 0.5 * self.dt:
            self.step()
        if self.config.realtime:
            self._pace()

    def advance_until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Step until ``done()`` or ``timeout_s`` of simulated time passed; True if done."""
        end = self.data.time + timeout_s
        while not done():
            if self.data.time >= end:
                return False
            self.step()
        if self.config.realtime:
            self._pace()
        return True

    def wall_time(self) -> float:
        """Realtime mode: the wall clock on the simulated time base (anchored at first use)."""
        if self._wall_start is None:
            self._wall_start, self._sim_start = time.perf_counter(), self.data.time
        return self._sim_start + (time.perf_counter() - self._wall_start)

    def _pace(self) -> None:
        """Hold simulated time back to the wall clock (realtime mode, for timing benchmarks)."""
        ahead = self.data.time - self.wall_time()
        if ahead > 0:
            time.sleep(ahead)

    # --- arm state -----------------------------------------------------------------------------
    def tcp_pose(self) -> np.ndarray:
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[self.index.tcp_site])
        return np.concatenate([self.data.site_xpos[self.index.tcp_site], _rotation_vector(quat)])

    def tcp_velocity(self) -> np.ndarray:
        velocity = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self.index.tcp_site, velocity, 0)
        return np.concatenate([velocity[3:], velocity[:3]])

    # --- cameras -------------------------------------------------------------------------------
    def render(self, role: str) -> np.ndarray:
        renderer = self._renderers.get(role)
        if renderer is None:
            cfg = self.camera_configs[role]
            renderer = self._renderers[role] = mujoco.Renderer(self.model, cfg.height, cfg.width)
        renderer.update_scene(self.data, camera=self.index.cameras[role])
        image = renderer.render()
        noise = self.config.variation.camera_noise_std
        if noise > 0:
            image = np.clip(image + self.rng.normal(0.0, noise, image.shape), 0, 255).astype(np.uint8)
        return image

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()

    # --- scenes --------------------------------------------------------------------------------
    def reset_scene(
        self, filled: int = 1, held: bool = False, held_offset_mm: float = 0.0, tcp_xy=None,
        next_yaw_deg: float = 0.0, box_offset_mm=None, next_foreign: bool = False,
    ) -> None:
        """Reset to: the first ``filled`` slots filled; then either the next product held with
        ``held_offset_mm`` suction offset above its slot (TCP at ``tcp_xy``, default: the pose
        that places it centred) or waiting at the supply, the arm at home above the box.

        Abnormal scenes, for the out-of-distribution guard. The next product (held, or the one
        waiting at the supply) is turned by ``next_yaw_deg`` about the vertical (held: about the
        suction point, a bad grip; at the supply: about its centre, so the pick makes the bad
        grip), and with ``next_foreign`` wears another product's label (the wrong product).
        ``box_offset_mm=(dx, dy)`` puts the box and what is in it that far off its configured
        pose, instead of the variation's random draw."""
        product = self.product
        now = self.data.time
        mujoco.mj_resetData(self.model, self.data)
        self.data.time = now
        self.vacuum.reset()
        if product is not None:
            slots = product.box.slots
            if not 0 <= filled <= slots or (held and filled >= slots):
                raise ValueError(f"scene with {filled} filled slots (held={held}) does not fit a {slots}-slot box")
            self._place_box(box_offset_mm)
            self._set_labels(filled if next_foreign else None)
            for i in range(slots):
                self._park(i)
            for i in range(filled):
                self._put_product(i, self.slot_xy(i))
            self._supply_queue = list(range(filled + (1 if held else 0), slots))
            if not held:
                self._feed_supply(force=True, yaw_deg=next_yaw_deg)
        if held:
            slot = self.slot_xy(filled)
            offset = held_offset_mm / 1000.0
            xy = np.array(tcp_xy, float) if tcp_xy is not None else slot + (0.0, offset)
            target = pose(xy, product.servo_z_m)
        elif product is not None:
            target = pose(self.slot_xy(1) if product.box.slots > 1 else self.slot_xy(0), product.servo_z_m + HOME_LIFT_M)
        else:
            target = pose((0.0, 0.3), 0.2)
        self.data.qpos[self.index.arm_qpos] = self.solve_ik(target)
        mujoco.mj_forward(self.model, self.data)
        if held:
            tcp = self.data.site_xpos[self.index.tcp_site]
            yaw = math.radians(next_yaw_deg)
            # The product's centre sits ``offset`` from the suction point along its long axis,
            # which the yaw turns about the vertical through the suction point.
            along = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
            centre = tcp - offset * along - np.array([0.0, 0.0, product.size.height_mm / 2000.0])
            self._set_product_pose(filled, centre, quat=_yaw_quat(yaw))
            mujoco.mj_forward(self.model, self.data)
            self.vacuum.attach(filled)
        self.controller.protective_stop = False
        self.controller.hold()
        self.advance_to(self.data.time + SETTLE_S)
        self.controller.hold()

    def solve_ik(self, target: np.ndarray, q0: np.ndarray | None = None) -> np.ndarray:
        """Joint angles putting the TCP at ``target`` (for scene setup; raises if unreachable)."""
        data = mujoco.MjData(self.model)
        q = np.array(self.home_q if q0 is None else q0, dtype=float)
        want_quat = np.zeros(4)
        axis = np.asarray(target[3:], float)
        angle = float(np.linalg.norm(axis))
        mujoco.mju_axisAngle2Quat(want_quat, axis / angle if angle else np.array([1.0, 0, 0]), angle)
        jacp, jacr = np.zeros((3, self.model.nv)), np.zeros((3, self.model.nv))
        quat, neg, err_q, err_r = np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(3)
        index = self.index
        for _ in range(200):
            data.qpos[index.arm_qpos] = q
            mujoco.mj_kinematics(self.model, data)
            mujoco.mj_comPos(self.model, data)
            err_p = target[:3] - data.site_xpos[index.tcp_site]
            mujoco.mju_mat2Quat(quat, data.site_xmat[index.tcp_site])
            mujoco.mju_negQuat(neg, quat)
            mujoco.mju_mulQuat(err_q, want_quat, neg)
            mujoco.mju_quat2Vel(err_r, err_q, 1.0)
            error = np.concatenate([err_p, err_r])
            if np.linalg.norm(error) < 1e-9:
                return q
            mujoco.mj_jacSite(self.model, data, jacp, jacr, index.tcp_site)
            jac = np.vstack([jacp[:, index.arm_dof], jacr[:, index.arm_dof]])
            q = q + jac.T @ np.linalg.solve(jac @ jac.T + 1e-6 * np.eye(6), error)
        raise ValueError(f"no joint solution reaches TCP pose {np.round(target, 4).tolist()}")

    def _place_box(self, offset_mm=None) -> None:
        spread = self.config.variation.box_offset_mm / 1000.0
        if offset_mm is not None:
            self._box_offset = np.asarray(offset_mm, dtype=float).reshape(2) / 1000.0
        else:
            self._box_offset = self.rng.uniform(-spread, spread, 2) if spread > 0 else np.zeros(2)
        box = self.product.box
        centre = np.array(box.slot0_xy_m) + ((box.slots - 1) / 2 * self.product.pitch_m, 0.0)
        self.model.body_pos[self.index.box_body][:2] = centre + self._box_offset
        self.model.body_pos[self.model.body("supply_mat").id][:2] = self.product.supply.xy_m

    def _set_labels(self, foreign: int | None) -> None:
        """Every product wears its own label, except ``foreign``, which wears another product's."""
        materials = self.index.materials
        for i, geom in enumerate(self.index.product_geoms):
            self.model.geom_matid[geom] = materials[FOREIGN_MATERIAL if i == foreign else LABEL_MATERIAL]

    def _set_product_pose(self, i: int, centre, quat=(1.0, 0.0, 0.0, 0.0), parked: bool = False) -> None:
        # A parked product floats out of the way with collisions and gravity off, so that it
        # costs the solver nothing; it becomes physical again when put anywhere else.
        geom, body = self.index.product_geoms[i], self.index.product_bodies[i]
        self.model.geom_contype[geom], self.model.geom_conaffinity[geom] = PARKED_BITS if parked else PRODUCT_BITS
        self.model.body_gravcomp[body] = 1.0 if parked else 0.0
        adr, dof = self.index.product_qpos[i], self.index.product_dof[i]
        self.data.qpos[adr : adr + 3] = centre
        self.data.qpos[adr + 3 : adr + 7] = quat
        self.data.qvel[dof : dof + 6] = 0.0

    def _put_product(self, i: int, xy, surface_z: float | None = None, parked: bool = False, yaw_deg: float = 0.0) -> None:
        z = self.product.floor_z_m if surface_z is None else surface_z
        quat = _yaw_quat(math.radians(yaw_deg))
        self._set_product_pose(i, (xy[0], xy[1], z + self.product.size.height_mm / 2000.0), quat=quat, parked=parked)

    def _park(self, i: int) -> None:
        self._put_product(i, (PARK_XY[0] + 0.12 * (i - 2), PARK_XY[1]), surface_z=0.0, parked=True)

    def _feed_supply(self, force: bool = False, yaw_deg: float = 0.0) -> None:
        """Put the next waiting product on the supply spot once it is free (the operator's or the
        conveyor's job on the real cell)."""
        if not self._supply_queue:
            return
        supply = np.array(self.product.supply.xy_m)
        reach = 0.5 * self.product.size.length_mm / 1000.0 + 0.02
        for body in self.index.product_bodies:
            if np.linalg.norm(self.data.xpos[body][:2] - supply) < reach:
                return
        i = self._supply_queue.pop(0)
        self._put_product(i, supply, surface_z=self.product.supply.surface_z_m, yaw_deg=yaw_deg)
        if not force:
            mujoco.mj_forward(self.model, self.data)

    # --- ground truth (evaluation only) --------------------------------------------------------
    def slot_xy(self, k: int) -> np.ndarray:
        """True centre of slot ``k`` (the configured one plus any box offset variation)."""
        return self.product.slot_xy(k) + self._box_offset

    def product_pose(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        body = self.index.product_bodies[i]
        return self.data.xpos[body].copy(), self.data.xquat[body].copy()

    def held_product(self) -> int | None:
        return self.vacuum.attached

    def suction_offset_mm(self) -> float | None:
        """How far the TCP sits from the held product's centre along its long axis."""
        i = self.vacuum.attached
        if i is None:
            return None
        body = self.index.product_bodies[i]
        long_axis = self.data.xmat[body].reshape(3, 3)[:, 1]
        return float((self.data.site_xpos[self.index.tcp_site] - self.data.xpos[body]) @ long_axis * 1000.0)

    def placement(self, i: int, slot: int) -> Placement:
        centre, _ = self.product_pose(i)
        body = self.index.product_bodies[i]
        up = self.data.xmat[body].reshape(3, 3)[:, 2]
        bottom = centre[2] - self.product.size.height_mm / 2000.0
        geom = self.index.product_geoms[i]
        touching = set()
        for g1, g2 in self.data.contact.geom[: self.data.ncon]:
            if geom in (g1, g2):
                other = g2 if g1 == geom else g1
                name = self.model.geom(other).name
                if name != "box_floor" and name.startswith(("box_", "product")):
                    touching.add(name)
        error = (centre[:2] - self.slot_xy(slot)) * 1000.0
        axes = self.data.xmat[body].reshape(3, 3)
        return Placement(
            product=i, slot=slot, error_xy_mm=(float(error[0]), float(error[1])),
            height_above_floor_mm=float((bottom - self.product.floor_z_m) * 1000.0),
            tilt_deg=float(np.degrees(np.arccos(np.clip(up[2], -1, 1)))), touching=tuple(sorted(touching)),
            yaw_deg=float(np.degrees(math.atan2(axes[1, 0], axes[0, 0]))),
        )


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def _rotation_vector(quat: np.ndarray) -> np.ndarray:
    w = float(np.clip(quat[0], -1.0, 1.0))
    angle = 2.0 * math.acos(abs(w))
    s = math.sqrt(max(1.0 - w * w, 0.0))
    if s < 1e-9:
        return np.zeros(3)
    axis = quat[1:] / s * (1.0 if w >= 0 else -1.0)
    return axis * angle

