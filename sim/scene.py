"""Builds the cell's MuJoCo model: ``assets/scene.xml`` (UR3e on a table) plus, from the configs,
the vacuum tool with two pads, both cameras, the box and the products with their labels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from ihvs.config import Label, ProductConfig
from ihvs.sim.config import CameraMount, SimCameraConfig, SimWorldConfig
from ihvs.sim.labels import TEXTURE_PX, label_texture

ASSETS = Path(__file__).parent / "assets"
ARM_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
# The tool (EPick body and pad holders) below the flange, and the pads below it: the TCP is the
# pads' contact plane.
TOOL_BODY_LENGTH_M = 0.075
# Tool frame = flange frame. With the tool pointing down, tool axes map to base axes by this
# rotation (x stays, y and z flip): R_base_from_tool = diag(1, -1, -1).
TOOL_DOWN_R = np.diag([1.0, -1.0, -1.0])
# A product this close to a pad counts as touching it (suction seals over a small gap).
PAD_TOUCH_M = 0.0015
PARK_XY = (0.0, -0.45)  # products not in play wait here, out of every camera's view
LABEL_MATERIAL, FOREIGN_MATERIAL = "label", "label_foreign"
FOREIGN_SEED_OFFSET = 7919

GROUP_VISUAL, GROUP_COLLISION = 1, 3
# Stiffer than MuJoCo's default contact (0.02 s): cardboard on cardboard under the arm's push
# should give a fraction of a millimetre, not several.
CONTACT_SOLREF = [0.005, 1.0]
# Collision bits. MuJoCo collides two geoms when (contype1 & conaffinity2) or (contype2 &
# conaffinity1). Pads touch products, box and table; a held product touches everything except
# the pads holding it (the weld, not a contact, carries it); a parked product touches nothing.
PAD_BITS = (2, 3)
PRODUCT_BITS = (1, 3)
HELD_PRODUCT_BITS = (4, 1)
PARKED_BITS = (0, 0)


@dataclass
class SceneIndex:
    """Ids and addresses into the compiled model, so the world never looks names up per step."""

    arm_qpos: np.ndarray
    arm_dof: np.ndarray
    arm_actuators: np.ndarray
    joint_range: np.ndarray
    tcp_site: int
    tool_body: int
    pad_geoms: tuple[int, int]
    cameras: dict[str, int]
    box_body: int = -1
    product_bodies: list[int] = field(default_factory=list)
    product_geoms: list[int] = field(default_factory=list)
    product_qpos: list[int] = field(default_factory=list)
    product_dof: list[int] = field(default_factory=list)
    welds: list[int] = field(default_factory=list)
    key_light: int = -1
    tcp_offset_m: float = 0.0  # flange to TCP along the tool axis
    materials: dict[str, int] = field(default_factory=dict)  # product label materials by name


def _camera_axes(mount: CameraMount, tcp_in_tool: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera position and xyaxes in the tool frame from a mount given in base axes (tool down)."""
    pos = np.array(mount.pos_mm) / 1000.0
    forward = np.array(mount.look_at_mm) / 1000.0 - pos
    forward /= np.linalg.norm(forward)
    # Image "up" is +Y for a camera looking (nearly) straight down, +Z otherwise.
    up = np.array([0.0, 1.0, 0.0]) if abs(forward[2]) > 0.9 else np.array([0.0, 0.0, 1.0])
    x_axis = np.cross(forward, up)
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(x_axis, forward)
    if mount.roll_deg:
        roll = np.radians(mount.roll_deg)
        x_axis, y_axis = (x_axis * np.cos(roll) - y_axis * np.sin(roll), y_axis * np.cos(roll) + x_axis * np.sin(roll))
    to_tool = TOOL_DOWN_R.T
    return tcp_in_tool + to_tool @ pos, np.concatenate([to_tool @ x_axis, to_tool @ y_axis])


def _add_tool(spec: mujoco.MjSpec, world: SimWorldConfig) -> float:
    tool_cfg = world.tool
    flange = spec.body("flange")
    tool = flange.add_body(name="tool", gravcomp=1)
    tool.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.035, TOOL_BODY_LENGTH_M / 2, 0], pos=[0, 0, TOOL_BODY_LENGTH_M / 2],
        contype=0, conaffinity=0, group=GROUP_VISUAL, rgba=[0.15, 0.15, 0.17, 1], density=0,
    )
    spacing = tool_cfg.pad_spacing_mm / 1000.0
    pad_r, pad_h = tool_cfg.pad_radius_mm / 1000.0, tool_cfg.pad_height_mm / 1000.0
    tool.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.012, spacing / 2 + pad_r, 0.006], pos=[0, 0, TOOL_BODY_LENGTH_M - 0.006],
        contype=0, conaffinity=0, group=GROUP_VISUAL, rgba=[0.2, 0.2, 0.22, 1], density=0,
    )
    tcp_z = TOOL_BODY_LENGTH_M + pad_h
    for i, side in enumerate((-1, 1)):
        tool.add_geom(
            name=f"pad{i}", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[pad_r, pad_h / 2, 0],
            pos=[0, side * spacing / 2, TOOL_BODY_LENGTH_M + pad_h / 2], rgba=[0.1, 0.1, 0.1, 1],
            friction=[1.0, 0.02, 0.001], density=0, solref=CONTACT_SOLREF, contype=PAD_BITS[0], conaffinity=PAD_BITS[1],
        )
    tool.mass, tool.ipos, tool.inertia, tool.explicitinertial = 0.65, [0, 0, 0.04], [5e-4, 5e-4, 3e-4], True
    tool.add_site(name="tcp", pos=[0, 0, tcp_z], size=[0.004, 0, 0], group=GROUP_VISUAL)
    tcp_in_tool = np.array([0.0, 0.0, tcp_z])
    for role, mount in (("hand", tool_cfg.hand_camera), ("inhand", tool_cfg.inhand_camera)):
        pos, xyaxes = _camera_axes(mount, tcp_in_tool)
        camera = tool.add_camera(name=f"{role}_camera", pos=pos.tolist(), fovy=mount.fovy_deg)
        camera.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
        camera.alt.xyaxes = xyaxes.tolist()
        # A small housing (visual) so the camera shows in overview renders; never collides.
        tool.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.021, 0.0115, 0.01], pos=pos.tolist(),
            contype=0, conaffinity=0, group=GROUP_VISUAL + 1, rgba=[0.25, 0.25, 0.27, 1], density=0,
        )
    return tcp_z


def _add_box(spec: mujoco.MjSpec, product: ProductConfig, colour) -> None:
    box = product.box
    pitch = product.pitch_m
    inner_x = box.slots * pitch
    inner_y = (product.size.length_mm + box.clearance_mm) / 1000.0
    wall, floor = box.wall_thickness_mm / 1000.0, box.floor_thickness_mm / 1000.0
    height = box.wall_height_mm / 1000.0
    cx = box.slot0_xy_m[0] + (box.slots - 1) / 2 * pitch
    cy = box.slot0_xy_m[1]
    body = spec.worldbody.add_body(name="box", pos=[cx, cy, box.table_z_m])
    rgba = [c / 255 for c in colour] + [1]
    common = dict(type=mujoco.mjtGeom.mjGEOM_BOX, rgba=rgba, friction=[0.6, 0.01, 0.001], solref=CONTACT_SOLREF)
    body.add_geom(name="box_floor", size=[inner_x / 2 + wall, inner_y / 2 + wall, floor / 2], pos=[0, 0, floor / 2], **common)
    for name, size, pos in (
        ("box_wall_xneg", [wall / 2, inner_y / 2 + wall, height / 2], [-(inner_x + wall) / 2, 0, height / 2]),
        ("box_wall_xpos", [wall / 2, inner_y / 2 + wall, height / 2], [(inner_x + wall) / 2, 0, height / 2]),
        ("box_wall_yneg", [inner_x / 2, wall / 2, height / 2], [0, -(inner_y + wall) / 2, height / 2]),
        ("box_wall_ypos", [inner_x / 2, wall / 2, height / 2], [0, (inner_y + wall) / 2, height / 2]),
    ):
        body.add_geom(name=name, size=size, pos=pos, **common)


def foreign_label(label: Label) -> Label:
    """The label of another product of the same line: same colours, another print. A held
    product wearing it is the 'wrong product in the hand' the OOD guard must notice."""
    return label.model_copy(update={"pattern_seed": label.pattern_seed + FOREIGN_SEED_OFFSET})


def _add_label_material(spec: mujoco.MjSpec, name: str, label: np.ndarray) -> None:
    texture = spec.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, width=TEXTURE_PX, height=TEXTURE_PX, nchannel=3)
    texture.data = label.tobytes()
    material = spec.add_material(name=name, specular=0.1, shininess=0.2)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = name


def _add_products(spec: mujoco.MjSpec, product: ProductConfig, label: np.ndarray) -> None:
    _add_label_material(spec, "label", label)
    # Drawn without the world's generator, so that adding it changes no other draw of a seed.
    _add_label_material(spec, FOREIGN_MATERIAL, label_texture(foreign_label(product.label)))
    half = [product.size.width_mm / 2000.0, product.size.length_mm / 2000.0, product.size.height_mm / 2000.0]
    for i in range(product.box.slots):
        body = spec.worldbody.add_body(name=f"product{i}", pos=[PARK_XY[0] + 0.12 * i, PARK_XY[1], half[2]])
        body.add_freejoint(name=f"product{i}")
        body.add_geom(
            name=f"product{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=half, material="label",
            mass=product.mass_kg, friction=[0.6, 0.01, 0.001], solref=CONTACT_SOLREF,
            contype=PRODUCT_BITS[0], conaffinity=PRODUCT_BITS[1],
        )
        spec.add_equality(
            name=f"vacuum{i}", type=mujoco.mjtEq.mjEQ_WELD, name1="tool", name2=f"product{i}",
            objtype=mujoco.mjtObj.mjOBJ_BODY, active=False, solref=[0.004, 1.0],
        )
    supply = spec.worldbody.add_body(name="supply_mat", pos=[*product.supply.xy_m, product.supply.surface_z_m])
    supply.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX, size=[half[0] + 0.015, half[1] + 0.015, 0.0005], pos=[0, 0, -0.0004],
        contype=0, conaffinity=0, rgba=[0.2, 0.35, 0.25, 1], group=GROUP_VISUAL,
    )


def build_model(
    world: SimWorldConfig,
    product: ProductConfig | None,
    cameras: dict[str, SimCameraConfig],
    rng: np.random.Generator,
) -> tuple[mujoco.MjModel, SceneIndex]:
    spec = mujoco.MjSpec.from_file(str(ASSETS / "scene.xml"))
    width = max(c.width for c in cameras.values())
    height = max(c.height for c in cameras.values())
    spec.visual.global_.offwidth = max(width, 64)
    spec.visual.global_.offheight = max(height, 64)
    tcp_z = _add_tool(spec, world)

    variation = world.variation
    light = spec.light("key")
    if variation.light_intensity > 0:
        scale = 1 + rng.uniform(-variation.light_intensity, variation.light_intensity)
        light.diffuse = (np.array(light.diffuse) * scale).tolist()
    if variation.light_direction_deg > 0:
        tilt = np.radians(rng.uniform(0, variation.light_direction_deg))
        azimuth = rng.uniform(0, 2 * np.pi)
        light.dir = [np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), -np.cos(tilt)]

    if product is not None:
        _add_box(spec, product, product.box.color_rgb)
        _add_products(spec, product, label_texture(product.label, variation.label_color_jitter, rng))

    model = spec.compile()
    index = SceneIndex(
        arm_qpos=np.array([model.jnt_qposadr[model.joint(j).id] for j in ARM_JOINTS]),
        arm_dof=np.array([model.jnt_dofadr[model.joint(j).id] for j in ARM_JOINTS]),
        arm_actuators=np.array([model.actuator(j).id for j in ARM_JOINTS]),
        joint_range=np.array([model.jnt_range[model.joint(j).id] for j in ARM_JOINTS]),
        tcp_site=model.site("tcp").id,
        tool_body=model.body("tool").id,
        pad_geoms=(model.geom("pad0").id, model.geom("pad1").id),
        cameras={role: model.camera(f"{role}_camera").id for role in ("hand", "inhand")},
        key_light=model.light("key").id,
        tcp_offset_m=tcp_z,
    )
    if product is not None:
        index.box_body = model.body("box").id
        for i in range(product.box.slots):
            joint = model.joint(f"product{i}").id
            index.product_bodies.append(model.body(f"product{i}").id)
            index.product_geoms.append(model.geom(f"product{i}").id)
            index.product_qpos.append(int(model.jnt_qposadr[joint]))
            index.product_dof.append(int(model.jnt_dofadr[joint]))
            index.welds.append(model.equality(f"vacuum{i}").id)
        index.materials = {name: model.material(name).id for name in (LABEL_MATERIAL, FOREIGN_MATERIAL)}
    return model, index
