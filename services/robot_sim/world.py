"""The MuJoCo workcell, built in code with MjSpec: table grid, cubes, cameras, plus the robot and the person.

Nothing is read from disk. This module places things (`Layout`, from the grid), assembles the whole
spec (`build_spec`: options, the material palette, table and grid, cubes, cameras) from the robot's
part (robot_model.py) and the person's (person_model.py), and resolves the compiled model's indices
once (`WorldIds`). Collision classes: mjcf.py.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from shared.workcell import arm, markers
from shared.runtime.config import Settings

from services.robot_sim.mjcf import BOX, CUBE_CA, CUBE_CT, PLANE, TABLE_CA, TABLE_CT, geom, material
from services.robot_sim.person_model import ARM_GEOMS, BODY_GEOMS, add_person
from services.robot_sim.robot_model import GRIPPER_BODIES, ROBOT_BODIES, add_robot
from shared.workcell.geometry import look_at_quat
from shared.workcell.overhead import OVERHEAD_HEIGHT_M, overhead_camera_pos

N_CUBES = 3
PARK = np.array([1.8, 0.0, -0.5])  # where unused cubes wait (out of every camera's view)
CAMERA_NAMES = ("base", "overhead")


def park_pos(c: int) -> np.ndarray:
    """Where cube ``c`` waits while unused."""
    return PARK + np.array([0.0, 0.1 * c, 0.0])


@dataclass(frozen=True)
class Layout:
    """Where the table, the seat and the cameras are, derived from the grid."""

    table_x: tuple[float, float]
    table_y: tuple[float, float]
    table_z: float
    seat_x: float  # x of the person's torso centre line
    base_cam_pos: tuple[float, float, float]
    base_cam_target: tuple[float, float, float]
    overhead_pos: tuple[float, float, float]
    overhead_fovy: float


def layout_for(settings: Settings) -> Layout:
    g = settings.grid
    x_far = g.x0 + g.n * g.cell
    half_w = 0.5 * g.m * g.cell
    seat_x = x_far + 0.32
    # the overhead camera sees the whole grid plus a margin: image x along world -y, 4:3 aspect
    aspect = settings.sim.camera_width / settings.sim.camera_height
    height = OVERHEAD_HEIGHT_M
    need_v = 0.5 * g.n * g.cell + 0.08
    need_h = half_w + 0.08
    fovy = 2 * np.degrees(np.arctan(max(need_v, need_h / aspect) / height))
    return Layout(
        table_x=(0.22, seat_x - 0.12),
        table_y=(g.y_center - half_w - 0.25, g.y_center + half_w + 0.25),
        table_z=g.table_z,
        seat_x=seat_x,
        # on the robot's base column, beside the arm, so the arm at ready does not block the view
        base_cam_pos=(0.05, g.y_center - half_w - 0.05, g.table_z + 0.60),
        base_cam_target=(seat_x - 0.25, g.y_center, g.table_z + 0.18),
        overhead_pos=tuple(float(v) for v in overhead_camera_pos(g)),
        overhead_fovy=float(min(fovy, 120.0)),
    )


@dataclass
class WorldIds:
    """Indices into the compiled model, resolved once."""

    arm_qpos: np.ndarray
    arm_dof: np.ndarray
    arm_act: np.ndarray
    finger_qpos: np.ndarray
    finger_dof: np.ndarray
    finger_act: np.ndarray
    flange_site: int
    tcp_site: int
    gripper_body: int
    pad_geoms: tuple[int, int]
    robot_geoms: np.ndarray
    robot_bodies: np.ndarray
    table_geom: int
    cube_bodies: list[int]
    cube_geoms: list[int]
    cube_qpos: list[int]
    cube_dof: list[int]
    person_arm_geoms: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # forearm + hand (safety)
    person_body_geoms: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # collision bodies (contact)
    mocap: dict[str, int] = field(default_factory=dict)  # person segment -> mocap index
    cameras: dict[str, int] = field(default_factory=dict)


def build_spec(settings: Settings) -> mujoco.MjSpec:
    """The whole workcell as an MjSpec (compile with ``spec.compile()``)."""
    g = settings.grid
    lay = layout_for(settings)
    spec = mujoco.MjSpec()
    spec.modelname = "handover_workcell"
    spec.compiler.degree = False  # every angle here is in radians
    spec.option.timestep = settings.sim.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 5.0  # stiffer friction: firm grasps of a light cube
    spec.visual.global_.offwidth = max(1920, settings.sim.camera_width)
    spec.visual.global_.offheight = max(1080, settings.sim.camera_height)
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    spec.visual.quality.shadowsize = 0
    # no multisampling and coarser spheres/capsules: several times faster on Mesa's llvmpipe
    spec.visual.quality.offsamples = 0
    spec.visual.quality.numslices = 16
    spec.visual.quality.numstacks = 8

    # the palette of the whole scene in one place: perception tells things apart by colour
    material(spec, "table", markers.TABLE_RGBA, specular=0.0)
    material(spec, "grid", (0.33, 0.33, 0.36, 1.0), specular=0.0)
    material(spec, "floor", (0.55, 0.55, 0.5, 1.0), specular=0.0)
    material(spec, "cube", markers.CUBE_RGBA, emission=0.3, specular=0.0)
    material(spec, "robot", (0.62, 0.62, 0.64, 1.0))  # grey, not Sawyer red: keeps clear of the marker hues
    material(spec, "robot_dark", (0.15, 0.15, 0.15, 1.0))
    material(spec, "gripper", (0.3, 0.3, 0.32, 1.0))
    # skin and gloves stay clear of the cube's wood colour (perception finds the cube by colour)
    material(spec, "skin", (0.90, 0.72, 0.70, 1.0), specular=0.0)
    material(spec, "glove", (0.22, 0.24, 0.30, 1.0), specular=0.0)
    material(spec, "cloth", (0.35, 0.40, 0.50, 1.0), specular=0.0)
    for name, rgba in markers.MARKER_RGBA.items():
        material(spec, f"marker_{name}", rgba, emission=1.0, specular=0.0)

    wb = spec.worldbody
    light = wb.add_light()
    light.name = "top"
    light.pos = [0.6, 0.0, lay.table_z + 2.5]
    light.dir = [0.0, 0.0, -1.0]
    light.castshadow = False
    light.diffuse = [0.6, 0.6, 0.6]

    geom(wb, name="floor", type=PLANE, size=[4, 4, 0.1], pos=[0.6, 0, lay.table_z - 0.75],
         material="floor", contype=0, conaffinity=0)
    # ---- table and grid ----
    tx, ty = lay.table_x, lay.table_y
    geom(wb, name="table", type=BOX, material="table",
         size=[(tx[1] - tx[0]) / 2, (ty[1] - ty[0]) / 2, 0.02],
         pos=[(tx[0] + tx[1]) / 2, (ty[0] + ty[1]) / 2, lay.table_z - 0.02],
         contype=TABLE_CT, conaffinity=TABLE_CA, friction=[0.8, 0.01, 0.001])
    y_lo = g.y_center - 0.5 * g.m * g.cell
    line = 0.004  # wide enough to show at 320x240 without multisampling
    for i in range(g.n + 1):
        x = g.x0 + i * g.cell
        geom(wb, name=f"grid_x{i}", type=BOX, material="grid", size=[line / 2, g.m * g.cell / 2, 0.0002],
             pos=[x, g.y_center, lay.table_z + 0.0002], contype=0, conaffinity=0)
    for j in range(g.m + 1):
        y = y_lo + j * g.cell
        geom(wb, name=f"grid_y{j}", type=BOX, material="grid", size=[g.n * g.cell / 2, line / 2, 0.0002],
             pos=[g.x0 + g.n * g.cell / 2, y, lay.table_z + 0.0002], contype=0, conaffinity=0)

    add_robot(spec, lay)

    # ---- cubes ----
    s = markers.CUBE_SIZE
    for c in range(N_CUBES):
        body = wb.add_body(name=f"cube{c}", pos=list(park_pos(c)))
        body.add_freejoint(name=f"cube{c}_free")
        geom(body, name=f"cube{c}_geom", type=BOX, size=[s / 2] * 3, material="cube",
             mass=600.0 * s ** 3, contype=CUBE_CT, conaffinity=CUBE_CA, condim=4,
             friction=[1.0, 0.01, 0.001], solref=[0.004, 1.0])

    add_person(spec, lay)

    # ---- cameras ----
    cam = wb.add_camera(name="base", pos=list(lay.base_cam_pos),
                        quat=list(look_at_quat(lay.base_cam_pos, lay.base_cam_target)))
    cam.fovy = 70.0
    over = wb.add_camera(name="overhead", pos=list(lay.overhead_pos),
                         quat=list(look_at_quat(lay.overhead_pos, (lay.overhead_pos[0], lay.overhead_pos[1], 0.0))))
    over.fovy = lay.overhead_fovy
    return spec


def build_model(settings: Settings) -> tuple[mujoco.MjModel, WorldIds]:
    spec = build_spec(settings)
    for a, b in self_collision_pairs(spec.compile()):
        spec.add_pair(geomname1=a, geomname2=b)
    model = spec.compile()
    return model, resolve_ids(model)


#: robot geoms closer than this at the ready pose are not a self-collision pair (they touch by design)
SELF_PAIR_CLEARANCE = 0.01


def self_collision_pairs(model: mujoco.MjModel) -> list[tuple[str, str]]:
    """The arm's self-collision pairs: collision geoms of robot bodies that are neither the same body
    nor parent and child nor both of the gripper, and at least ``SELF_PAIR_CLEARANCE`` apart at the ready pose (as a
    robot description's "adjacent" and "default" collisions are disabled). MuJoCo then makes their
    contacts itself, at every step; the referee reports them."""
    ids = resolve_ids(model)
    data = mujoco.MjData(model)
    data.qpos[ids.arm_qpos] = arm.READY_Q
    mujoco.mj_kinematics(model, data)
    body, parent = model.geom_bodyid, model.body_parentid
    gripper = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in GRIPPER_BODIES}
    out = []
    geoms = [int(g) for g in ids.robot_geoms]
    for k, a in enumerate(geoms):
        for b in geoms[k + 1:]:
            ba, bb = body[a], body[b]
            if ba == bb or parent[ba] == bb or parent[bb] == ba or {ba, bb} <= gripper:
                continue
            if mujoco.mj_geomDistance(model, data, a, b, 1.0, None) < SELF_PAIR_CLEARANCE:
                continue
            out.append((mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, a),
                        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, b)))
    return out


def resolve_ids(model: mujoco.MjModel) -> WorldIds:
    def jid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

    def gid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

    def bid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)

    def aid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)

    arm_j = [jid(n) for n in arm.JOINT_NAMES]
    fing_j = [jid("finger_l"), jid("finger_r")]
    robot_bodies = [bid(n) for n in ROBOT_BODIES]
    robot_geoms = np.array([g for g in range(model.ngeom) if model.geom_bodyid[g] in robot_bodies
                            and model.geom_contype[g] != 0])
    mocap = {}
    for b in range(model.nbody):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or ""
        if name.startswith("person_"):
            mocap[name[len("person_"):]] = int(model.body_mocapid[b])
    cubes = [bid(f"cube{c}") for c in range(N_CUBES)]
    cube_j = [jid(f"cube{c}_free") for c in range(N_CUBES)]
    return WorldIds(
        arm_qpos=np.array([model.jnt_qposadr[j] for j in arm_j]),
        arm_dof=np.array([model.jnt_dofadr[j] for j in arm_j]),
        arm_act=np.array([aid(f"a{k}") for k in range(arm.DOF)]),
        finger_qpos=np.array([model.jnt_qposadr[j] for j in fing_j]),
        finger_dof=np.array([model.jnt_dofadr[j] for j in fing_j]),
        finger_act=np.array([aid("finger_l"), aid("finger_r")]),
        flange_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "flange"),
        tcp_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tcp"),
        gripper_body=bid("gripper"),
        pad_geoms=(gid("pad_l"), gid("pad_r")),
        robot_geoms=robot_geoms,
        robot_bodies=np.array(robot_bodies),
        table_geom=gid("table"),
        cube_bodies=cubes,
        cube_geoms=[gid(f"cube{c}_geom") for c in range(N_CUBES)],
        cube_qpos=[int(model.jnt_qposadr[j]) for j in cube_j],
        cube_dof=[int(model.jnt_dofadr[j]) for j in cube_j],
        person_arm_geoms=np.array([gid(n) for n in ARM_GEOMS]),
        person_body_geoms=np.array([gid(n) for n in BODY_GEOMS]),
        mocap=mocap,
        cameras={n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, n) for n in CAMERA_NAMES},
    )
