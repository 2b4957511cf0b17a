"""Suction in the sim: an equality weld between the tool and a product, switched on only when
both pads touch that product and suction is on; switched off on release, or when the load on
the weld exceeds what the vacuum can hold (the product is torn off and counts as lost).
"""

from __future__ import annotations

import mujoco
import numpy as np

from ihvs.drivers.base import VacuumState
from ihvs.sim.scene import HELD_PRODUCT_BITS, PAD_TOUCH_M, PRODUCT_BITS, SceneIndex

# Two pads of 9 mm radius at ~78 kPa below atmosphere hold about 40 N; more tears the product off.
HOLD_FORCE_N = 40.0
GRIP_PRESSURE_KPA = -78.0  # relative to atmosphere, with an object sealing both pads
LEAK_PRESSURE_KPA = -4.0  # suction on, nothing on the pads
CHECK_EVERY_STEPS = 10


class Vacuum:
    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, index: SceneIndex, on_attach=lambda geom: None):
        self.model, self.data, self.index = model, data, index
        self.on_attach = on_attach  # told which product geom now belongs to the tool (or None)
        # Ground truth for evaluation: (time, "release" | "leak" | "torn_off", product) each time
        # a held product left the pads. Kept across resets.
        self.events: list[tuple[float, str, int]] = []
        self.reset()

    def reset(self) -> None:
        self.state = VacuumState.STANDBY
        self.attached: int | None = None
        self.lost = False
        self._count = 0
        self.on_attach(None)
        for weld in self.index.welds:
            self.data.eq_active[weld] = 0

    # --- commands --------------------------------------------------------------------------
    def suction_on(self) -> None:
        self.state = VacuumState.GRIPPING
        self.lost = False
        self._try_attach()

    def release(self, active: bool) -> None:
        self.state = VacuumState.ACTIVE_RELEASE if active else VacuumState.PASSIVE_RELEASE
        self._record("release")
        self.detach()
        self.lost = False

    # --- state -----------------------------------------------------------------------------
    @property
    def object_detected(self) -> bool:
        return self.state == VacuumState.GRIPPING and self.attached is not None

    @property
    def pressure_kpa(self) -> float:
        if self.state != VacuumState.GRIPPING:
            return 0.0
        return GRIP_PRESSURE_KPA if self.attached is not None else LEAK_PRESSURE_KPA

    def update(self) -> None:
        """Per physics step: attach on contact while sucking; tear off under overload."""
        if self.state != VacuumState.GRIPPING:
            return
        self._count += 1
        if self._count % CHECK_EVERY_STEPS:
            return
        if self.attached is None:
            if not self.lost:
                self._try_attach()
        elif self._weld_force() > HOLD_FORCE_N:
            self._record("torn_off")
            self.detach()
            self.lost = True

    def attach(self, product: int) -> None:
        """Weld ``product`` to the tool where it is now (no jump) and count it as gripped."""
        weld = self.index.welds[product]
        tool, body = self.index.tool_body, self.index.product_bodies[product]
        # relpose = pose of the product in the tool frame.
        r_tool = self.data.xmat[tool].reshape(3, 3)
        rel_pos = r_tool.T @ (self.data.xpos[body] - self.data.xpos[tool])
        rel_quat, neg = np.zeros(4), np.zeros(4)
        mujoco.mju_negQuat(neg, self.data.xquat[tool])
        mujoco.mju_mulQuat(rel_quat, neg, self.data.xquat[body])
        self.model.eq_data[weld, 0:3] = 0.0
        self.model.eq_data[weld, 3:6] = rel_pos
        self.model.eq_data[weld, 6:10] = rel_quat
        self.data.eq_active[weld] = 1
        geom = self.index.product_geoms[product]
        self.model.geom_contype[geom], self.model.geom_conaffinity[geom] = HELD_PRODUCT_BITS
        self.attached = product
        self.state = VacuumState.GRIPPING
        self.on_attach(self.index.product_geoms[product])

    def detach(self) -> None:
        if self.attached is not None:
            self.data.eq_active[self.index.welds[self.attached]] = 0
            geom = self.index.product_geoms[self.attached]
            self.model.geom_contype[geom], self.model.geom_conaffinity[geom] = PRODUCT_BITS
        self.attached = None
        self.on_attach(None)

    def drop(self) -> None:
        """The product falls off while suction stays on (a leak); for fault injection."""
        self._record("leak")
        self.detach()
        self.lost = True

    def _record(self, kind: str) -> None:
        if self.attached is not None:
            self.events.append((float(self.data.time), kind, self.attached))

    def touching_product(self) -> int | None:
        """The product both pads touch (closer than PAD_TOUCH_M), if any."""
        for product, geom in enumerate(self.index.product_geoms):
            if all(
                mujoco.mj_geomDistance(self.model, self.data, pad, geom, PAD_TOUCH_M, None) < PAD_TOUCH_M
                for pad in self.index.pad_geoms
            ):
                return product
        return None

    def _try_attach(self) -> None:
        product = self.touching_product()
        if product is not None:
            self.attach(product)

    def _weld_force(self) -> float:
        """The load that pulls the product off the pads: tension and shear, not compression
        (pressing a held product onto something pushes it into the pads, which suction takes)."""
        # Equality rows come first in the solver's arrays and only the active weld contributes;
        # its first three rows are the force in the world frame (negative z = hanging weight).
        if self.data.ne < 3:
            return 0.0
        force = self.data.efc_force[:3]
        axis = self.data.xmat[self.index.tool_body].reshape(3, 3)[:, 2]  # tool axis, away from the flange
        along = float(force @ axis)
        shear = float(np.linalg.norm(force - along * axis))
        return float(np.hypot(max(0.0, along), shear))
