"""The MuJoCo workcell, built in code with MjSpec: Sawyer arm + gripper, table grid, cubes, person, cameras.

Nothing is read from disk. The arm's kinematic chain, joint limits and collision capsules come from
shared/workcell/arm.py (one source with the planner); masses and inertias are the Menagerie Sawyer's
(``reference/sawyer/sawyer.xml``, Apache-2.0). The gripper is the project's own parallel-jaw gripper
whose tool centre point (site ``tcp``) lies `shared.workcell.arm.TCP_OFFSET` along the flange's +z axis.

Collision classes (contype / conaffinity bits): robot geoms (1 / 2) touch the table and cubes but not
each other; table (2 / 1) and cubes (2 / 3) touch the robot, and cubes touch the table and each other;
the person's geoms never collide (the safety metric is computed from the skeleton, not from contacts).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from shared.workcell import arm, markers
from shared.workcell.geometry import normalised_quat
from shared.runtime.config import Settings

# masses/inertias of the Menagerie model: (mass, pos, quat, diaginertia) per body
_INERTIALS = {
    "base": (2.0687, (-0.0006241, -2.8025e-05, 0.065404), (1, 0, 0, 0), (0.0067599, 0.0067877, 0.0074031)),
    "right_l0": (5.3213, (0.0243645, 0.0109688, 0.143631), (0.894821, 0.0089945, -0.17028, 0.412576),
                 (0.0651599, 0.0510954, 0.0186221)),
    "head": (1.5795, (0.00532226, -2.65473e-05, 0.1021), (0.999993, 7.08384e-05, -0.00359812, -0.000626267),
             (0.0118334, 0.00827097, 0.00496582)),
    "right_l1": (4.505, (-0.0030849, -0.026811, 0.092521), (0.424888, 0.891987, 0.132364, -0.0794294),
                 (0.0224339, 0.0221624, 0.00970971)),
    "right_l2": (1.745, (-0.00016044, -0.014967, 0.13582), (0.707831, -0.0524761, 0.0516006, 0.702537),
                 (0.0257928, 0.025506, 0.00292516)),
    "right_l3": (2.5097, (-0.0048135, -0.0281, -0.084154), (0.902999, 0.385391, -0.0880901, 0.168247),
                 (0.0102404, 0.0096997, 0.00369622)),
    "right_l4": (1.1136, (-0.00188917, 0.00689948, 0.134095), (0.803247, 0.031244, -0.0298409, 0.594077),
                 (0.0136555, 0.0135498, 0.00127385)),
    "right_l5": (1.5625, (0.0061133, -0.023697, 0.076416), (0.404076, 0.9135, 0.0473125, 0.00158335),
                 (0.00474131, 0.00422857, 0.00190672)),
    "right_l6": (0.3292, (-8.0726e-06, 0.0085838, -0.0049566), (0.479044, 0.515636, -0.513069, 0.491321),
                 (0.000360268, 0.000311078, 0.000214984)),
}

#: PD gains of the joint servos (N m/rad, N m s/rad). kp are the Menagerie values (800 / 500);
#: kv is ours (the Menagerie's -80/-50 plus armature 1 is very sluggish); armature models the rotor
#: inertia behind the harmonic drives.
KP = np.array([800.0, 800.0, 800.0, 800.0, 500.0, 500.0, 500.0])
KV = np.array([60.0, 60.0, 40.0, 40.0, 12.0, 12.0, 8.0])
ARMATURE = np.array([0.5, 0.5, 0.3, 0.3, 0.1, 0.1, 0.1])
FRICTIONLOSS = np.array([0.3, 0.3, 0.3, 0.3, 0.1, 0.1, 0.1])

# ---- gripper (the project's own), in the flange frame: +z out of the flange -------------------
GRIPPER_FINGER_TRAVEL = arm.GRIPPER_MAX_OPENING / 2  # each finger slides this far inward
GRIPPER_FORCE = 15.0  # N per finger (position servo force limit)
GRIPPER_KP = 600.0
FINGER_HALF = (0.006, 0.011, 0.035)  # half sizes of a finger box (x thickness, y width, z length)
FINGER_TIP_Z = arm.TCP_OFFSET + markers.CUBE_SIZE / 2 - 0.003  # tips 3 mm above the table at grasp

# ---- the person -------------------------------------------------------------------------------
UPPER_ARM = 0.30  # shoulder to elbow, metres (adult mean ~0.30-0.33)
FOREARM = 0.33  # elbow to palm centre
LIMB_RADIUS = 0.016  # thinner than the 2 cm markers so the markers show
HEAD_RADIUS = markers.HEAD_RADIUS
HAND_HALF = (0.045, 0.040, 0.008)  # the hand, a plate above the held cube
#: the plate's centre sits below the palm keypoint (= the palm marker's centre), so the marker shows
#: from the side as well as from above
HAND_PLATE_Z = -0.012
#: the held cube's centre in the hand frame (z up): its top touches the hand plate's underside
CUBE_IN_HAND = np.array([0.0, 0.0, HAND_PLATE_Z - HAND_HALF[2] - markers.CUBE_SIZE / 2])
N_CUBES = 3
PARK = np.array([1.8, 0.0, -0.5])  # where unused cubes wait (out of every camera's view)

ROBOT_CT, ROBOT_CA = 1, 2
TABLE_CT, TABLE_CA = 2, 1
CUBE_CT, CUBE_CA = 2, 3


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
    cx = g.x0 + 0.5 * g.n * g.cell
    # the overhead camera sees the whole grid plus a margin: image x along world -y, 4:3 aspect
    aspect = settings.sim.camera_width / settings.sim.camera_height
    height = 1.2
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
        overhead_pos=(cx, g.y_center, g.table_z + height),
        overhead_fovy=float(min(fovy, 120.0)),
    )


def look_at_quat(pos, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Quaternion (w x y z) of a MuJoCo camera at ``pos`` looking at ``target`` (camera -z forward)."""
    f = np.asarray(target, float) - np.asarray(pos, float)
    f /= np.linalg.norm(f)
    up = np.asarray(up, float)
    if abs(np.dot(f, up)) > 0.99:
        up = np.array([-1.0, 0.0, 0.0])  # looking straight down: image up is world -x... see below
    x = np.cross(f, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    mat = np.column_stack([x, y, -f])
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, mat.reshape(-1))
    return q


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
    mocap: dict[str, int] = field(default_factory=dict)  # person segment -> mocap index
    cameras: dict[str, int] = field(default_factory=dict)


def _mat(spec: mujoco.MjSpec, name: str, rgba, emission: float = 0.0, specular: float = 0.2):
    m = spec.add_material(name=name)
    m.rgba = list(rgba)
    m.emission = emission
    m.specular = specular
    m.shininess = 0.1
    m.reflectance = 0.0
    return name


def _geom(body, **kw):
    g = body.add_geom()
    for k, v in kw.items():
        setattr(g, k, v)
    return g


CAPSULE = mujoco.mjtGeom.mjGEOM_CAPSULE
BOX = mujoco.mjtGeom.mjGEOM_BOX
SPHERE = mujoco.mjtGeom.mjGEOM_SPHERE
CYLINDER = mujoco.mjtGeom.mjGEOM_CYLINDER
PLANE = mujoco.mjtGeom.mjGEOM_PLANE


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

    _mat(spec, "table", markers.TABLE_RGBA, specular=0.0)
    _mat(spec, "grid", (0.33, 0.33, 0.36, 1.0), specular=0.0)
    _mat(spec, "floor", (0.55, 0.55, 0.5, 1.0), specular=0.0)
    _mat(spec, "cube", markers.CUBE_RGBA, emission=0.3, specular=0.0)
    _mat(spec, "robot", (0.62, 0.62, 0.64, 1.0))  # grey, not Sawyer red: keeps clear of the marker hues
    _mat(spec, "robot_dark", (0.15, 0.15, 0.15, 1.0))
    _mat(spec, "gripper", (0.3, 0.3, 0.32, 1.0))
    # skin and gloves stay clear of the cube's wood colour (perception finds the cube by colour)
    _mat(spec, "skin", (0.90, 0.72, 0.70, 1.0), specular=0.0)
    _mat(spec, "glove", (0.22, 0.24, 0.30, 1.0), specular=0.0)
    _mat(spec, "cloth", (0.35, 0.40, 0.50, 1.0), specular=0.0)
    for name, rgba in markers.MARKER_RGBA.items():
        _mat(spec, f"marker_{name}", rgba, emission=1.0, specular=0.0)

    wb = spec.worldbody
    light = wb.add_light()
    light.name = "top"
    light.pos = [0.6, 0.0, lay.table_z + 2.5]
    light.dir = [0.0, 0.0, -1.0]
    light.castshadow = False
    light.diffuse = [0.6, 0.6, 0.6]

    _geom(wb, name="floor", type=PLANE, size=[4, 4, 0.1], pos=[0.6, 0, lay.table_z - 0.75],
          material="floor", contype=0, conaffinity=0)
    # ---- table and grid ----
    tx, ty = lay.table_x, lay.table_y
    _geom(wb, name="table", type=BOX, material="table",
          size=[(tx[1] - tx[0]) / 2, (ty[1] - ty[0]) / 2, 0.02],
          pos=[(tx[0] + tx[1]) / 2, (ty[0] + ty[1]) / 2, lay.table_z - 0.02],
          contype=TABLE_CT, conaffinity=TABLE_CA, friction=[0.8, 0.01, 0.001])
    y_lo = g.y_center - 0.5 * g.m * g.cell
    line = 0.004  # wide enough to show at 320x240 without multisampling
    for i in range(g.n + 1):
        x = g.x0 + i * g.cell
        _geom(wb, name=f"grid_x{i}", type=BOX, material="grid", size=[line / 2, g.m * g.cell / 2, 0.0002],
              pos=[x, g.y_center, lay.table_z + 0.0002], contype=0, conaffinity=0)
    for j in range(g.m + 1):
        y = y_lo + j * g.cell
        _geom(wb, name=f"grid_y{j}", type=BOX, material="grid", size=[g.n * g.cell / 2, line / 2, 0.0002],
              pos=[g.x0 + g.n * g.cell / 2, y, lay.table_z + 0.0002], contype=0, conaffinity=0)

    # ---- arm ----
    _geom(wb, name="pedestal", type=CYLINDER, size=[0.12, (lay.table_z + 0.75) / 2, 0],
          pos=[0, 0, (lay.table_z - 0.75) / 2 if lay.table_z > -0.75 else -0.375], material="robot_dark",
          contype=0, conaffinity=0)
    base = wb.add_body(name="base")
    _set_inertial(base, "base")
    _geom(base, name="base_geom", type=CYLINDER, size=[0.09, 0.04, 0], pos=[0, 0, 0.04],
          material="robot_dark", contype=0, conaffinity=0)
    parent = base
    for k, link in enumerate(arm.CHAIN):
        body = parent.add_body(name=link.name, pos=list(link.pos), quat=list(normalised_quat(link.quat)))
        body.gravcomp = 1.0
        _set_inertial(body, link.name)
        j = body.add_joint(name=link.joint, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1],
                           range=[link.lower, link.upper])
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        j.armature = float(ARMATURE[k])
        j.damping = [0.1, 0.0, 0.0]
        j.frictionloss = float(FRICTIONLOSS[k])
        for c, (p0, p1, r) in enumerate(link.capsules):
            _geom(body, name=f"{link.name}_c{c}", type=CAPSULE, fromto=[*p0, *p1], size=[r, 0, 0],
                  material="robot", contype=ROBOT_CT, conaffinity=ROBOT_CA)
        if link.name == "right_l0":
            head = body.add_body(name="head", pos=[0, 0, 0.2965])
            _set_inertial(head, "head")
            _geom(head, name="head_c0", type=CAPSULE, fromto=[-0.005, 0, 0.02, -0.005, 0, 0.205],
                  size=[0.04, 0, 0], material="robot_dark", contype=ROBOT_CT, conaffinity=ROBOT_CA)
            _geom(head, name="head_screen", type=BOX, pos=[0.025, 0, 0.1], size=[0.01, 0.13, 0.08],
                  material="robot_dark", contype=ROBOT_CT, conaffinity=ROBOT_CA)
        parent = body
    l6 = parent
    site = l6.add_site(name="flange", pos=list(arm.FLANGE_POS), quat=list(arm.FLANGE_QUAT))
    site.size = [0.005, 0.005, 0.005]
    _build_gripper(l6)

    for k, link in enumerate(arm.CHAIN):
        a = spec.add_actuator(name=f"a{k}", target=link.joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        a.gainprm[0] = KP[k]
        a.biasprm[0:3] = [0.0, -KP[k], -KV[k]]
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = [-link.max_effort, link.max_effort]
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE  # ctrl carries q_ref + kv/kp * dq_ref
    for side in ("l", "r"):
        a = spec.add_actuator(name=f"finger_{side}", target=f"finger_{side}", trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        a.gainprm[0] = GRIPPER_KP
        a.biasprm[0:3] = [0.0, -GRIPPER_KP, -8.0]
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = [-GRIPPER_FORCE, GRIPPER_FORCE]
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.ctrlrange = [0.0, GRIPPER_FINGER_TRAVEL]
    ex = spec.add_exclude()
    ex.bodyname1, ex.bodyname2 = "base", "right_l0"

    # ---- cubes ----
    s = markers.CUBE_SIZE
    for c in range(N_CUBES):
        body = wb.add_body(name=f"cube{c}", pos=list(PARK + np.array([0.0, 0.1 * c, 0.0])))
        body.add_freejoint(name=f"cube{c}_free")
        _geom(body, name=f"cube{c}_geom", type=BOX, size=[s / 2] * 3, material="cube",
              mass=600.0 * s ** 3, contype=CUBE_CT, conaffinity=CUBE_CA, condim=4,
              friction=[1.0, 0.01, 0.001], solref=[0.004, 1.0])

    _build_person(spec, lay)

    # ---- cameras ----
    cam = wb.add_camera(name="base", pos=list(lay.base_cam_pos),
                        quat=list(look_at_quat(lay.base_cam_pos, lay.base_cam_target)))
    cam.fovy = 70.0
    over = wb.add_camera(name="overhead", pos=list(lay.overhead_pos),
                         quat=list(look_at_quat(lay.overhead_pos, (lay.overhead_pos[0], lay.overhead_pos[1], 0.0))))
    over.fovy = lay.overhead_fovy
    return spec


def _set_inertial(body, name: str) -> None:
    mass, ipos, iquat, diag = _INERTIALS[name]
    body.mass = mass
    body.ipos = list(ipos)
    body.iquat = list(normalised_quat(iquat))
    body.inertia = list(diag)
    body.explicitinertial = True


def _build_gripper(l6) -> None:
    grip = l6.add_body(name="gripper", pos=list(arm.FLANGE_POS), quat=list(arm.FLANGE_QUAT))
    grip.gravcomp = 1.0
    grip.mass = 0.6
    grip.ipos = [0, 0, 0.04]
    grip.inertia = [6e-4, 6e-4, 4e-4]
    grip.explicitinertial = True
    _geom(grip, name="gripper_housing", type=CYLINDER, size=[0.04, 0.03, 0], pos=[0, 0, 0.03],
          material="gripper", contype=ROBOT_CT, conaffinity=ROBOT_CA)
    _geom(grip, name="gripper_palm", type=BOX, size=[arm.GRIPPER_MAX_OPENING / 2 + 0.014, 0.014, 0.01],
          pos=[0, 0, 0.07], material="gripper", contype=ROBOT_CT, conaffinity=ROBOT_CA)
    tcp = grip.add_site(name="tcp", pos=[0, 0, arm.TCP_OFFSET])
    tcp.size = [0.004, 0.004, 0.004]
    fz = FINGER_TIP_Z - FINGER_HALF[2]
    for side, sign in (("l", 1.0), ("r", -1.0)):
        f = grip.add_body(name=f"finger_{side}", pos=[sign * (arm.GRIPPER_MAX_OPENING / 2 + FINGER_HALF[0]), 0, 0])
        f.gravcomp = 1.0
        f.mass = 0.05
        f.inertia = [2e-5, 2e-5, 5e-6]
        f.ipos = [0, 0, fz]
        f.explicitinertial = True
        j = f.add_joint(name=f"finger_{side}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[-sign, 0, 0],
                        range=[0.0, GRIPPER_FINGER_TRAVEL])
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        j.damping = [2.0, 0.0, 0.0]
        j.armature = 0.01
        _geom(f, name=f"pad_{side}", type=BOX, size=list(FINGER_HALF), pos=[0, 0, fz], material="robot_dark",
              contype=ROBOT_CT, conaffinity=ROBOT_CA, condim=4, friction=[1.5, 0.02, 0.001],
              solref=[0.004, 1.0], priority=1)


def _build_person(spec: mujoco.MjSpec, lay: Layout) -> None:
    """Mocap bodies for the person's segments; `person.PersonPose` drives them each step."""
    wb = spec.worldbody
    no = dict(contype=0, conaffinity=0)

    def mocap(name):
        b = wb.add_body(name=f"person_{name}", pos=[lay.seat_x, 0, lay.table_z], mocap=True)
        return b

    torso = mocap("torso")  # frame: origin at the hip centre, z up the spine, x forward (towards -world x)
    _geom(torso, name="torso", type=BOX, size=[0.10, 0.17, 0.26], pos=[0, 0, 0.26], material="cloth", **no)
    _geom(torso, name="neck", type=CAPSULE, fromto=[0, 0, 0.50, 0, 0, 0.68], size=[0.045, 0, 0], material="skin", **no)
    head = mocap("head")  # frame: origin at the head centre, +x the head normal
    _geom(head, name="head", type=SPHERE, size=[HEAD_RADIUS, 0, 0], material="skin", **no)
    r = markers.MARKER_RADIUS
    # the person's own left/right: with +x forward and +z up, the person's left is +y
    for name, pos in markers.FACE_MODEL.items():
        _geom(head, name=f"marker_{name}", type=SPHERE, size=[markers.FACE_MARKER_RADIUS, 0, 0], pos=list(pos),
              material=f"marker_{name}", **no)
    # active arm (markers) and resting arm (no markers); each segment's frame has z along the segment
    for arm_name, with_markers in (("active", True), ("rest", False)):
        upper = mocap(f"{arm_name}_upper")
        _geom(upper, name=f"{arm_name}_upper", type=CAPSULE, fromto=[0, 0, 0, 0, 0, UPPER_ARM],
              size=[LIMB_RADIUS, 0, 0], material="cloth", **no)
        fore = mocap(f"{arm_name}_fore")
        _geom(fore, name=f"{arm_name}_fore", type=CAPSULE, fromto=[0, 0, 0, 0, 0, FOREARM - HAND_HALF[0]],
              size=[LIMB_RADIUS * 0.9, 0, 0], material="glove", **no)
        hand = mocap(f"{arm_name}_hand")  # frame: origin at the palm keypoint, z up, x along the hand
        _geom(hand, name=f"{arm_name}_hand", type=BOX, size=list(HAND_HALF), pos=[0, 0, HAND_PLATE_Z],
              material="glove", **no)
        if with_markers:
            _geom(upper, name="marker_shoulder", type=SPHERE, size=[r, 0, 0], material="marker_shoulder", **no)
            _geom(upper, name="marker_elbow", type=SPHERE, size=[r, 0, 0], pos=[0, 0, UPPER_ARM],
                  material="marker_elbow", **no)
            _geom(hand, name="marker_palm", type=SPHERE, size=[r, 0, 0], material="marker_palm", **no)
            # fingers curled round the held cube hide it from every camera until release
            w = 0.004
            ch = markers.CUBE_SIZE / 2 + 0.003
            zc = HAND_PLATE_Z - HAND_HALF[2] - ch + 0.002
            for k, (px, py, sx, sy) in enumerate((
                    (ch + w, 0, w, ch + 2 * w), (-ch - w, 0, w, ch + 2 * w),
                    (0, ch + w, ch, w), (0, -ch - w, ch, w))):
                _geom(hand, name=f"finger_shell{k}", type=BOX, size=[sx, sy, ch - 0.002], pos=[px, py, zc],
                      material="glove", **no)


def build_model(settings: Settings) -> tuple[mujoco.MjModel, WorldIds]:
    model = build_spec(settings).compile()
    return model, resolve_ids(model)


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
    robot_bodies = [bid(n) for n in ("base", "head", *[l.name for l in arm.CHAIN], "gripper", "finger_l", "finger_r")]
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
        person_arm_geoms=np.array([gid(n) for n in ("active_fore", "active_hand",
                                                    *(f"finger_shell{k}" for k in range(4)))]),
        mocap=mocap,
        cameras={n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, n) for n in ("base", "overhead")},
    )
