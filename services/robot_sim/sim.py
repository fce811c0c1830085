"""The simulator core (no Zenoh): the workcell, the person and the executor on one sim clock.

`Simulator.step(duration)` advances physics in lockstep and returns every message that fell due in
that interval (robot state at ``rates.robot_state_hz``, skeleton and object truth at
``rates.skeleton_hz``, camera frames at ``rates.camera_hz`` when cameras are on, trial events, a
clock). The Zenoh service (service.py) paces the same calls to the wall clock; batch studies call
them directly. Everything is deterministic given the reset seed, the placement requests and the
trajectories submitted (at the same sim times).

Events (TrialEvent.event): ``placement_start`` (request accepted), ``human_start`` (t0: the hand
starts moving), ``release`` (the cube leaves the hand), ``placement_done`` (the hand is back at
rest), ``left_ready`` (the arm leaves its ready pose), ``grasp`` (a cube is held between both pads
and lifted 1 cm off the table), ``returned_ready`` (back at the ready pose, at rest),
``robot_stopped`` (watchdog or stop request), ``sim_reset`` (`reset`: arm at ready, table clear).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from shared.workcell import arm, markers
from shared.runtime.config import Settings
from shared.contract.messages import CameraFrame, Clock, HumanSkeleton, ObjectTruth, RobotState, Trajectory, TrialEvent

from . import world as W
from .mjcf import CUBE_CA, CUBE_CT
from .robot_model import GRIPPER_FINGER_TRAVEL, KP, KV
from .executor import Executor, TrajectoryRejected
from .person import Person, PersonPose, PersonStyle, PlacementPlan

log = logging.getLogger("handover.robot_sim")

READY_TOL = 0.01  # rad: the arm is "at ready" when every joint is this close to READY_Q ...
READY_SPEED = 0.05  # rad/s: ... and (for returned_ready) slower than this
LIFT_HEIGHT = 0.01  # m: a held cube this far off the table counts as lifted
CAMERA_NAMES = ("base", "overhead")
#: events whose data carry ``min_distance_m``: the smallest distance so far in this placement between
#: the robot's collision geoms and the person's forearm and hand (sampled at the skeleton rate)
DISTANCE_EVENTS = ("release", "placement_done", "grasp", "returned_ready")
SAFETY_DISTMAX = 2.0  # m; distances beyond this are reported as this


@dataclass
class StepOutput:
    """What one `Simulator.step` produced, in time order per stream."""

    t: float
    clock: Clock
    robot_states: list[RobotState] = field(default_factory=list)
    skeletons: list[HumanSkeleton] = field(default_factory=list)
    objects: list[ObjectTruth] = field(default_factory=list)
    frames: list[CameraFrame] = field(default_factory=list)
    events: list[TrialEvent] = field(default_factory=list)


def _quat_z_to(direction: np.ndarray) -> np.ndarray:
    """Quaternion rotating +z onto ``direction``."""
    d = direction / max(np.linalg.norm(direction), 1e-12)
    q = np.zeros(4)
    mujoco.mju_quatZ2Vec(q, d)
    return q


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


class Simulator:
    """The lockstep simulator. Not thread-safe: one owner calls it (service.py serialises)."""

    def __init__(self, settings: Settings, cameras: bool | None = None,
                 camera_size: tuple[int, int] | None = None) -> None:
        self.settings = settings
        self.grid = settings.grid
        self.layout = W.layout_for(settings)
        self.model, self.ids = W.build_model(settings)
        self.data = mujoco.MjData(self.model)
        self.dt = float(self.model.opt.timestep)
        self.cameras_on = settings.sim.cameras if cameras is None else cameras
        self.rate = settings.sim.rate  # the realtime pacing factor the Clock reports (service sets it)
        w, h = camera_size or (settings.sim.camera_width, settings.sim.camera_height)
        self.renderers: dict[str, Any] = {}
        self._camera_size = (w, h)
        self.executor = Executor(arm.READY_Q, watchdog_s=settings.sim.watchdog_s)
        self.person = Person(self.grid, self.layout, 0)
        self.placement_id: int | None = None
        self.plan: PlacementPlan | None = None
        self.counters: dict[str, int] = {}
        self.reset(0)

    # ---- lifecycle ------------------------------------------------------------------------------
    def reset(self, seed: int = 0, keep_time: bool = False, participant_seed: int = 0,
              style: dict[str, Any] | None = None) -> None:
        """Arm at ready and at rest, gripper open, cubes parked, the person at rest.

        The clock restarts at 0 unless ``keep_time`` (the service keeps it running, so sim time
        never goes backwards on the bus). The participant of the trial sits down now, so that the
        person does not jump when the first placement starts.
        """
        person_style = PersonStyle.draw(participant_seed).with_overrides(style or {})
        m, d, ids = self.model, self.data, self.ids
        t_keep = float(d.time) if keep_time else 0.0
        mujoco.mj_resetData(m, d)
        d.time = t_keep
        d.qpos[ids.arm_qpos] = arm.READY_Q
        d.ctrl[ids.arm_act] = arm.READY_Q
        d.ctrl[ids.finger_act] = 0.0
        self.seed = seed
        self.executor.reset(arm.READY_Q, t_keep)
        self.cube_state = ["parked"] * W.N_CUBES
        for c in range(W.N_CUBES):
            self._set_kinematic(c, W.PARK + np.array([0.0, 0.1 * c, 0.0]), 0.0)
        self.person = Person(self.grid, self.layout, participant_seed, person_style)
        self.person_cube: int | None = None
        self.plan = None
        self.placement_id = None
        self._events: list[TrialEvent] = []
        self._emit("sim_reset", t_keep, data={"seed": seed})  # the planner drops its action state on it
        self._human_started = self._released = self._done = False
        self._at_ready = True
        self._grasped: int | None = None
        self._held: int | None = None
        self._robot_holding = False
        r = self.settings.rates  # streams tick on multiples of their period after the (re)start
        self._next = {"state": t_keep + 1.0 / r.robot_state_hz, "skeleton": t_keep + 1.0 / r.skeleton_hz,
                      "camera": t_keep + 1.0 / r.camera_hz}
        self._t_goal = t_keep
        self._frame_no = {n: 0 for n in CAMERA_NAMES}
        self._stopped_reported: str | None = None
        self.min_distance: float | None = None  # robot links vs the person's forearm/hand, this placement
        mujoco.mj_forward(m, d)
        self._apply_person(self.person.pose(t_keep))

    def close(self) -> None:
        for r in self.renderers.values():
            r.close()
        self.renderers.clear()

    @property
    def t(self) -> float:
        return float(self.data.time)

    # ---- requests -------------------------------------------------------------------------------
    def start_placement(self, cell: tuple[int, int] | list[int], participant_seed: int = 0, seed: int = 0,
                        style: dict[str, Any] | None = None, placement_id: int | None = None,
                        force: dict[str, Any] | None = None) -> PlacementPlan:
        """The person picks up a cube (hidden in the hand) and places it in ``cell``.

        Raises ValueError for a cell off the grid, a bad style or a placement already running.
        Resting cubes the robot does not hold are cleared from the table first.
        """
        cell = (int(cell[0]), int(cell[1]))
        if not self.grid.contains(*cell):
            raise ValueError(f"cell {list(cell)} is outside the {self.grid.n}x{self.grid.m} grid")
        if self.plan is not None and not self._done:
            raise ValueError(f"placement {self.placement_id} is still running (until t={self.plan.t_done:.2f})")
        base = PersonStyle.draw(participant_seed)
        person_style = base.with_overrides(style or {})
        t = self.t
        held = self._held
        for c in range(W.N_CUBES):
            if self.cube_state[c] == "free" and c != held:
                self._set_kinematic(c, W.PARK + np.array([0.0, 0.1 * c, 0.0]), 0.0)
                self.cube_state[c] = "parked"
        free = [c for c in range(W.N_CUBES) if self.cube_state[c] == "parked"]
        if not free:
            raise ValueError("no cube available (all are held)")
        if (participant_seed, person_style) != (self.person.participant_seed, self.person.style):
            self.person = Person(self.grid, self.layout, participant_seed, person_style)  # a new participant
        plan = self.person.plan(cell, t, seed, force=force)
        self.plan = plan
        self.placement_id = placement_id if placement_id is not None else (self.placement_id or 0) + 1
        self.person_cube = free[0]
        self.cube_state[self.person_cube] = "human"
        self._human_started = self._released = self._done = False
        self._grasped = None
        self.min_distance = None
        pos, yaw = self.person.cube_pose_in_hand(t)
        self._set_kinematic(self.person_cube, pos, yaw)
        self._emit("placement_start", t, source="robot_sim", data={
            "participant_seed": participant_seed, "seed": seed, "style": person_style.to_dict(),
            **plan.summary()})
        self._apply_person(self.person.pose(t))
        return plan

    def put_cube(self, xy: tuple[float, float], yaw: float = 0.0) -> int:
        """Put a parked cube on the table at ``xy`` (tests and scripted scenes; no person involved)."""
        free = [c for c in range(W.N_CUBES) if self.cube_state[c] == "parked"]
        if not free:
            raise ValueError("no parked cube left")
        c = free[0]
        self._free_cube(c, np.array([xy[0], xy[1], self.layout.table_z + markers.CUBE_SIZE / 2 + 0.0005]), yaw)
        mujoco.mj_kinematics(self.model, self.data)
        return c

    def submit_trajectory(self, traj: Trajectory) -> None:
        """Execute ``traj`` (preempting); raises `TrajectoryRejected` with the reason."""
        try:
            self.executor.submit(traj, self.t)
            self._inc("trajectories_accepted")
        except TrajectoryRejected as exc:
            self._inc("trajectories_rejected")
            self._emit("trajectory_rejected", self.t, data={"id": traj.id, "reason": str(exc)})
            raise

    def stop(self, reason: str = "requested") -> None:
        self.executor.stop(self.t, reason)

    def planner_alive(self) -> None:
        """Feed the watchdog (call on every planner message)."""
        self.executor.keepalive(self.t)

    # ---- stepping -------------------------------------------------------------------------------
    def step(self, duration: float | None = None, render: bool | None = None) -> StepOutput:
        """Advance ``duration`` sim seconds (default one robot-state period); return what fell due.

        Physics advances in whole timesteps; the remainder carries over to the next call, so calls of
        1/30 s stay on a 30 Hz clock on average (a call may then run 16 or 17 steps of 2 ms).
        """
        rates = self.settings.rates
        if duration is None:
            duration = 1.0 / rates.robot_state_hz
        self._t_goal += float(duration)
        n = max(0, int(round((self._t_goal - self.data.time) / self.dt)))
        render = self.cameras_on if render is None else render
        out = StepOutput(t=0.0, clock=Clock(t=0.0))
        m, d, ids, ex = self.model, self.data, self.ids, self.executor
        kv_over_kp = KV / KP
        # the references of the whole chunk in one vectorised call (inputs change only between calls)
        q_ref, dq_ref, grip = ex.tick_many(d.time + self.dt * np.arange(n))
        ctrl = q_ref + kv_over_kp * dq_ref
        fingers = (1.0 - grip) * GRIPPER_FINGER_TRAVEL
        arm_act, finger_act = ids.arm_act, ids.finger_act
        if ex.stopped_reason and ex.stopped_reason != self._stopped_reported:
            self._stopped_reported = ex.stopped_reason
            self._emit("robot_stopped", ex.stopped_at, data={"reason": ex.stopped_reason, "cause": ex.stopped_cause})
        elif not ex.stopped_reason:
            self._stopped_reported = None
        nxt = self._next
        state_dt, skel_dt, cam_dt = 1.0 / rates.robot_state_hz, 1.0 / rates.skeleton_hz, 1.0 / rates.camera_hz
        person_active = self.plan is not None and not self._done
        arm_q, arm_v = ids.arm_qpos, ids.arm_dof
        for i in range(n):
            d.ctrl[arm_act] = ctrl[i]
            d.ctrl[finger_act] = fingers[i]
            if person_active:
                self._person_events(d.time)
            mujoco.mj_step(m, d)
            t = d.time
            # the ready-pose monitor: cheap scalar test first, events on transitions
            dev = float(np.abs(d.qpos[arm_q] - arm.READY_Q).max())
            near = dev < READY_TOL
            if near != self._at_ready:
                self._ready_transition(t, near, float(np.abs(d.qvel[arm_v]).max()))
            if t + 1e-9 >= nxt["state"]:
                nxt["state"] += state_dt
                self._grasp_check(t)
                out.robot_states.append(self.robot_state())
            if t + 1e-9 >= nxt["skeleton"]:
                nxt["skeleton"] += skel_dt
                pose = self.person.pose(t)
                tracking = self.plan is not None
                self._apply_person(pose, kinematics=tracking)
                if tracking:
                    self._track_distance()
                out.skeletons.append(self._skeleton_msg(pose, t))
                out.objects.append(self.objects())
            if render and t + 1e-9 >= nxt["camera"]:
                nxt["camera"] += cam_dt
                out.frames.extend(self.render(name) for name in CAMERA_NAMES)
        out.t = self.t
        out.clock = Clock(t=self.t, mode=self.settings.sim.mode, rate=self.rate)
        out.events, self._events = self._events, []
        return out

    def run_until(self, t_end: float, chunk: float = 0.1) -> list[StepOutput]:
        outs = []
        while self.t < t_end - 1e-9:
            outs.append(self.step(min(chunk, t_end - self.t)))
        return outs

    # ---- outputs --------------------------------------------------------------------------------
    def robot_state(self) -> RobotState:
        d, ids, ex = self.data, self.ids, self.executor
        opening = float(np.clip(1.0 - d.qpos[ids.finger_qpos].sum() / (2 * GRIPPER_FINGER_TRAVEL), 0.0, 1.0))
        moving = ex.moving(self.t)
        return RobotState(
            t=self.t, q=d.qpos[ids.arm_qpos].copy(), dq=d.qvel[ids.arm_dof].copy(), gripper=opening,
            holding=self._robot_holding, trajectory_id=ex.trajectory_id if moving else None,
            at_ready=self._at_ready, stopped_reason=ex.stopped_reason)

    def skeleton(self) -> HumanSkeleton:
        return self._skeleton_msg(self.person.pose(self.t), self.t)

    def person_pose(self) -> PersonPose:
        return self.person.pose(self.t)

    def _skeleton_msg(self, pose: PersonPose, t: float) -> HumanSkeleton:
        return pose.skeleton(t, self.person.style.side, self.placement_id)

    def cube_pos(self, c: int) -> np.ndarray:
        a = self.ids.cube_qpos[c]
        return self.data.qpos[a:a + 3].copy()  # a free joint's position is the body's, always current

    def objects(self) -> ObjectTruth:
        active = [c for c in range(W.N_CUBES) if self.cube_state[c] != "parked"]
        return ObjectTruth(
            t=self.t, ids=[f"cube{c}" for c in active],
            pos=np.array([self.cube_pos(c) for c in active]).reshape(-1, 3),
            held_by_human=[self.cube_state[c] == "human" for c in active],
            held_by_robot=[self._robot_holding and self._held == c for c in active])

    def renderer(self, name: str):
        if name not in self.renderers:
            from .cameras import CameraRenderer
            w, h = self._camera_size
            self.renderers[name] = CameraRenderer(self.model, name, w, h)
        return self.renderers[name]

    def render(self, name: str, depth: bool = True) -> CameraFrame:
        """A CameraFrame of camera ``name`` ("base" or "overhead") now."""
        self._apply_person(self.person.pose(self.t))
        r = self.renderer(name)
        rgb, dep = r.render(self.data, depth=depth)
        if dep is None:
            dep = np.zeros(rgb.shape[:2], np.float32)
        self._frame_no[name] = self._frame_no.get(name, 0) + 1
        return CameraFrame(t=self.t, name=name, rgb=rgb, depth=dep, K=r.K, world_from_camera=r.pose(self.data),
                           frame=self._frame_no[name])

    def status(self) -> dict[str, Any]:
        ex = self.executor
        return {
            "t": self.t, "placement_id": self.placement_id,
            "placement": self.plan.summary() if self.plan else None,
            "person_phase": self.person.phase(self.t),
            "trajectory_id": ex.trajectory_id, "trajectory_kind": ex.kind, "stage": ex.stage,
            "stopped_reason": ex.stopped_reason, "at_ready": self._at_ready,
            "holding": self._robot_holding, "last_rejection": ex.last_rejection,
            "min_distance_m": self.min_distance,
            "cubes": {f"cube{c}": {"state": self.cube_state[c], "pos": [float(v) for v in self.cube_pos(c)]}
                      for c in range(W.N_CUBES)},
            "counters": dict(self.counters),
        }

    # ---- internals ------------------------------------------------------------------------------
    def _inc(self, name: str) -> None:
        self.counters[name] = self.counters.get(name, 0) + 1

    def _emit(self, event: str, t: float, source: str = "robot_sim", data: dict | None = None) -> None:
        data = dict(data or {})
        if event in DISTANCE_EVENTS and self.min_distance is not None:
            data["min_distance_m"] = round(float(self.min_distance), 5)
        self._events.append(TrialEvent(t=float(t), event=event, placement_id=self.placement_id,
                                       source=source, data=data))
        self._inc(f"event_{event}")

    def _track_distance(self) -> None:
        """Smallest signed distance between the robot's collision geoms and the person's forearm/hand."""
        m, d, ids = self.model, self.data, self.ids
        rg, pg = ids.robot_geoms, ids.person_arm_geoms
        # bounding-sphere lower bounds first; exact distances only for pairs that could still win
        centre = np.linalg.norm(d.geom_xpos[rg][:, None, :] - d.geom_xpos[pg][None, :, :], axis=2)
        lower = centre - m.geom_rbound[rg][:, None] - m.geom_rbound[pg][None, :]
        best = SAFETY_DISTMAX
        for flat in np.argsort(lower, axis=None):
            a, b = divmod(int(flat), len(pg))
            if lower[a, b] >= best:
                break
            dist = mujoco.mj_geomDistance(m, d, int(rg[a]), int(pg[b]), SAFETY_DISTMAX, None)
            if dist < best:
                best = dist
        if self.min_distance is None or best < self.min_distance:
            self.min_distance = float(best)

    def _set_kinematic(self, c: int, pos: np.ndarray, yaw: float) -> None:
        """Hold cube ``c`` still at a pose, without collisions or gravity (parked or in the hand)."""
        m, d, ids = self.model, self.data, self.ids
        a, v, g = ids.cube_qpos[c], ids.cube_dof[c], ids.cube_geoms[c]
        d.qpos[a:a + 3] = pos
        d.qpos[a + 3:a + 7] = _yaw_quat(yaw)
        d.qvel[v:v + 6] = 0.0
        m.body_gravcomp[ids.cube_bodies[c]] = 1.0
        m.geom_contype[g] = 0
        m.geom_conaffinity[g] = 0

    def _free_cube(self, c: int, pos: np.ndarray, yaw: float) -> None:
        m, ids = self.model, self.ids
        self._set_kinematic(c, pos, yaw)
        m.body_gravcomp[ids.cube_bodies[c]] = 0.0
        m.geom_contype[ids.cube_geoms[c]] = CUBE_CT
        m.geom_conaffinity[ids.cube_geoms[c]] = CUBE_CA
        self.cube_state[c] = "free"

    def _person_events(self, t: float) -> None:
        plan = self.plan
        if plan is None or self._done:
            return
        if not self._human_started and t >= plan.t_start:
            self._human_started = True
            self._emit("human_start", plan.t_start, data={"cell": list(plan.cell)})
        if not self._released and t >= plan.t_release:
            self._released = True
            c = self.person_cube
            if c is not None:
                self._free_cube(c, plan.cube_pos, plan.cube_yaw)
            self._emit("release", plan.t_release, data={
                "cell": list(plan.cell), "pos": [float(v) for v in plan.cube_pos],
                "cube": f"cube{c}"})
            self.person_cube = None
        if not self._done and t >= plan.t_done:
            self._done = True
            self._emit("placement_done", plan.t_done, data={"cell": list(plan.cell)})

    def _apply_person(self, pose: PersonPose, kinematics: bool = True) -> None:
        """Move the person's mocap bodies (and the held cube) to ``pose``; refresh kinematics for rendering."""
        d, mc = self.data, self.ids.mocap
        fwd = np.array([-1.0, 0.0, 0.0])

        def seg(name, a, b):
            i = mc[name]
            d.mocap_pos[i] = a
            d.mocap_quat[i] = _quat_z_to(b - a)

        i = mc["torso"]
        d.mocap_pos[i] = pose.hip
        z = pose.spine_dir
        x = fwd - np.dot(fwd, z) * z
        x /= np.linalg.norm(x)
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, np.column_stack([x, np.cross(z, x), z]).reshape(-1))
        d.mocap_quat[i] = q
        d.mocap_pos[mc["head"]] = pose.head_pos
        d.mocap_quat[mc["head"]] = pose.head_quat
        seg("active_upper", pose.shoulder, pose.elbow)
        seg("active_fore", pose.elbow, pose.palm)
        d.mocap_pos[mc["active_hand"]] = pose.palm
        d.mocap_quat[mc["active_hand"]] = _yaw_quat(pose.hand_yaw)
        seg("rest_upper", pose.rest_shoulder, pose.rest_elbow)
        seg("rest_fore", pose.rest_elbow, pose.rest_palm)
        fore = pose.rest_palm - pose.rest_elbow
        d.mocap_pos[mc["rest_hand"]] = pose.rest_palm
        d.mocap_quat[mc["rest_hand"]] = _yaw_quat(math.atan2(fore[1], fore[0]))
        if self.person_cube is not None and self.plan is not None:
            pos, yaw = self.person.cube_pose_in_hand(d.time)
            self._set_kinematic(self.person_cube, pos, yaw)
        if kinematics:
            mujoco.mj_kinematics(self.model, d)
            mujoco.mj_camlight(self.model, d)

    def _ready_transition(self, t: float, near: bool, speed: float) -> None:
        if self._at_ready and not near:
            self._at_ready = False
            self._emit("left_ready", t)
        elif not self._at_ready and near and speed < READY_SPEED:
            self._at_ready = True
            self._emit("returned_ready", t, data={"holding": self._robot_holding})

    def _grasp_check(self, t: float) -> None:
        """Held = both pads touch the same cube while the gripper is commanded closed."""
        d, ids = self.data, self.ids
        pad_l, pad_r = ids.pad_geoms
        touch: dict[int, set[int]] = {}
        on_table: set[int] = set()
        cube_of = {g: c for c, g in enumerate(ids.cube_geoms)}
        for k in range(d.ncon):
            con = d.contact[k]
            g1, g2 = int(con.geom1), int(con.geom2)
            for a, b in ((g1, g2), (g2, g1)):
                if a in cube_of:
                    c = cube_of[a]
                    if b == pad_l or b == pad_r:
                        touch.setdefault(c, set()).add(b)
                    elif b == ids.table_geom:
                        on_table.add(c)
        closed = self.executor.gripper_cmd < 0.5
        held = next((c for c, pads in touch.items() if len(pads) == 2 and self.cube_state[c] == "free"), None)
        self._held = held if closed else None
        self._robot_holding = self._held is not None
        if self._held is not None:
            bottom = self.cube_pos(self._held)[2] - markers.CUBE_SIZE / 2
            lifted = bottom > self.layout.table_z + LIFT_HEIGHT and self._held not in on_table
            if lifted and self._grasped != self._held:
                self._grasped = self._held
                self._emit("grasp", t, data={"cube": f"cube{self._held}",
                                             "pos": [float(v) for v in self.cube_pos(self._held)]})
        else:
            self._grasped = None if not closed else self._grasped
