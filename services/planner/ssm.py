"""Planning with the executor's speed and separation monitoring in mind (docs/safety.md).

robot_sim's safety layer scales the arm's speed so that its separation from the person's tracked
skeleton stays above S_p, and stops it (a protective stop) below S_p at rest, until the separation
is S_p at rest plus a resume margin again. It is the last word on the rate; this module only keeps
the planner from sending the arm where the layer would stop it. While the layer acts,
`RobotState` carries its figures (``safety_rest_m``, ``safety_resume_m``), and the planner needs
the same separation, to the same skeleton (`collision.separation`), from what perception reports:

- a waiting pose (the predictive goal; a definitive action's hover while the hand still covers the
  cube) keeps S_p at rest + the resume margin + `HOVER_BUFFER_M` from the person as perceived *and*
  from their hand placed at the cell it is going to (the heatmap's, or the detected cube's), so the
  arm is not stopped on a path through the hand and moves at full rate the moment the hand
  withdraws: of the usual pose and its shifts towards the robot and up that keep it, the one with
  the least way left to the pre-grasp (a predictive one also keeps the overhead camera's view of
  its cell: `view_gap`);
- the final approach (pre-grasp, grasp) starts only once its goals keep S_p at rest +
  `APPROACH_BUFFER_M` from the perceived person (`Stage.keep_clear`): the layer would not stop the arm
  there (a resting hand a little nearer than the resume margin must not hold the arm for good).

With SSM off (no ``safety_rest_m`` in the robot state) nothing here changes a plan.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from services.planner.collision import World, skeleton
from services.planner.kinematics import SPHERES, solve_ik, sphere_centres, tcp_pose
from services.planner.state import PolicyState
from shared.workcell.geometry import top_down_rotation
from shared.workcell.markers import CUBE_SIZE

HOVER_BUFFER_M = 0.03  # a waiting pose keeps this much more: the resting hand still moves a little
HOVER_STEP_M = 0.04  # the waiting poses tried: this far apart towards the robot and upwards
HOVER_BACK_STEPS = 8  # up to 0.28 m towards the robot
HOVER_UP_STEPS = 4  # up to 0.16 m above the usual pose
#: a waiting pose keeps its TCP at least this far (horizontally) from the robot's base axis: nearer, the
#: folded arm's wrist comes near the robot's head (measured in MuJoCo over every cell's candidates:
#: contact below 0.34 m, within 2 cm below 0.38 m), and so do the motions there
MIN_REACH_M = 0.40
#: a predictive waiting pose keeps its spheres this far from the overhead camera's ray to its cell's cube:
#: measured against the renderer and perception's detector on 1000 shifted traversal poses over every
#: cell, none that kept 0.02 m hid the cube (38 of the 814 the camera saw came nearer)
VIEW_CLEARANCE_M = 0.03
APPROACH_BUFFER_M = 0.02  # the final approach starts once its goals keep S_p at rest + this much


def placed_hand(points: Mapping[str, np.ndarray], at: np.ndarray) -> dict[str, np.ndarray]:
    """The perceived hand and forearm moved so that the palm is at ``at`` (where they will be when the
    person puts the cube there); empty without a palm."""
    palm = points.get("palm")
    if palm is None:
        return {}
    shift = np.asarray(at, float) - palm
    return {name: points[name] + shift for name in ("palm", "elbow") if name in points}


class SeparationGuard:
    """The separation the safety layer needs, and the poses that keep it (module docstring)."""

    def __init__(self, state: PolicyState, table_z: float, yaw: float, camera: np.ndarray | None = None) -> None:
        """``camera``: the overhead camera's position (shared/workcell/overhead.py), whose view of a
        cell a predictive waiting pose keeps; None: not checked."""
        self.s, self.table_z, self.yaw = state, table_z, yaw
        self.camera = None if camera is None else np.asarray(camera, float)

    def needed(self, resume: bool = True) -> float | None:
        """S_p at rest + the resume margin as the layer reports them (``resume`` False: +
        `APPROACH_BUFFER_M` instead); None when no layer acts (or it saw no person yet)."""
        r = self.s.robot
        if r is None or r.safety_rate is None or r.safety_rest_m is None:
            return None
        return r.safety_rest_m + ((r.safety_resume_m or 0.0) if resume else APPROACH_BUFFER_M)

    def hand_point(self, x: float, y: float) -> np.ndarray:
        """Where the palm is when the cube is put down at table point (x, y): about the cube's top."""
        return np.array([x, y, self.table_z + CUBE_SIZE])

    def skeletons(self, t: float, at: np.ndarray | None = None) -> list[World]:
        """The perceived person at sim time t, and their hand placed at ``at`` (if given)."""
        points = self.s.person.at(t)
        worlds = [skeleton(points)]
        if at is not None:
            worlds.append(skeleton(placed_hand(points, at)))
        return [w for w in worlds if w is not None]

    @staticmethod
    def separation(worlds: list[World], q: np.ndarray) -> np.ndarray:
        """The arm's separation (...,) at configurations q (..., 7) from the skeletons; inf with none."""
        q = np.asarray(q, float)
        out = np.full(q.shape[:-1], np.inf)
        for w in worlds:
            out = np.minimum(out, w.clearance(q))
        return out

    def clear(self, q: np.ndarray, t: float, resume: bool = True) -> bool:
        """Whether pose q keeps the separation the layer needs (`needed`) from the person now (always
        with no layer acting)."""
        check = self.check(t, resume)
        return check is None or check(q)

    def check(self, t: float, resume: bool = True):
        """A snapshot of `clear` at sim time t (for planning outside the lock); None with no layer acting."""
        need = self.needed(resume)
        if need is None:
            return None
        worlds = self.skeletons(t)
        return lambda q: float(self.separation(worlds, q)) >= need

    def view_gap(self, q: np.ndarray, point: np.ndarray) -> np.ndarray:
        """How far (m) the arm's spheres at configurations q (K, 7) keep from the overhead camera's ray
        to ``point`` (negative: the arm is on it); inf with no camera known."""
        if self.camera is None:
            return np.full(len(q), np.inf)
        ray = np.asarray(point, float) - self.camera
        length = float(np.linalg.norm(ray))
        ray = ray / length
        w = sphere_centres(q) - self.camera  # (K, S, 3)
        along = np.clip(w @ ray, 0.0, length)
        off = np.linalg.norm(w - along[..., None] * ray, axis=-1)
        return (off - SPHERES.radius).min(axis=-1)

    def hover(self, refs: np.ndarray | list[np.ndarray], t: float, at: np.ndarray, world: World,
              cost: Callable[[np.ndarray], float] | None = None, up_steps: int = HOVER_UP_STEPS,
              view: np.ndarray | None = None) -> np.ndarray | None:
        """The waiting pose for the reference poses ``refs`` (top-down; one pose, or several best
        first) at sim time t that keeps the needed separation + `HOVER_BUFFER_M` from the person and
        their hand placed at ``at``: a reference or one of its shifts (the TCP towards the robot and up
        to ``up_steps`` steps, at least `MIN_REACH_M` from its base), valid in ``world``; the farthest
        from the person found when none keeps it (the first reference when none is valid); None with
        no layer acting.

        Without ``cost`` the first reference that keeps it is taken, else the nearest shift of the
        first (rather back than up). With ``cost`` (q -> seconds: the way to the pre-grasp through
        the pose) the cheapest of the references and shifts that keep it: a shift upwards leaves the arm's joints
        nearer where they were, one towards the robot turns the shoulder (measured at [2, 2]: 0.2 m
        back made the pre-grasp stage 1.0 s instead of 0.6 s). ``view``: a point (the cell a
        predictive pose waits for) the overhead camera must keep seeing: a shift whose spheres come
        within `VIEW_CLEARANCE_M` of the camera's ray to it is not taken."""
        need = self.needed()
        if need is None:
            return None
        refs = [np.asarray(q, float) for q in (refs if isinstance(refs, list) else [refs])]
        worlds = self.skeletons(t, at)
        need += HOVER_BUFFER_M
        if cost is None:
            for q in refs:
                if float(self.separation(worlds, q)) >= need and world.is_valid(q):
                    return q
        back = -HOVER_STEP_M * np.arange(HOVER_BACK_STEPS)
        up = HOVER_STEP_M * np.arange(up_steps + 1)
        dx, dz = (a.ravel() for a in np.meshgrid(back, up))
        order = np.argsort(np.hypot(dx, 1.5 * dz), kind="stable")  # rather back than up (the camera)
        dx, dz = dx[order], dz[order]  # the reference itself first
        chosen = refs if cost is not None else refs[:1]
        shifts = np.stack([dx, np.zeros(len(dx)), dz], axis=1)
        targets = np.concatenate([tcp_pose(q)[1] + shifts for q in chosen])
        seeds = np.repeat(np.stack(chosen), len(shifts), axis=0)
        q, e = solve_ik(targets, top_down_rotation(self.yaw), seeds, nominal=seeds, iters=20)
        q[::len(shifts)] = chosen  # each reference as it is (no IK residual; always a candidate, below)
        reach = np.hypot(targets[:, 0], targets[:, 1])
        ok = (e < 1e-3) & (reach >= MIN_REACH_M)  # reached, as the definitive action's hovers (algorithms.py)
        if view is not None:
            ok &= self.view_gap(q, view) >= VIEW_CLEARANCE_M
        ok[::len(shifts)] = True
        sep = np.where(ok, self.separation(worlds, q), -np.inf)
        keeping = np.flatnonzero(sep >= need)
        if cost is not None:
            keeping = sorted(keeping, key=lambda k: cost(q[k]))
        for k in keeping:
            if world.is_valid(q[k]):
                return q[k]
        best = int(np.argmax(sep))
        return q[best] if np.isfinite(sep[best]) and world.is_valid(q[best]) else chosen[0]
