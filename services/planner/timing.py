"""Time parameterisation: a planned joint path (STOMP's or OMPL's waypoints) becomes the fastest
trajectory along it within the speed preset's velocity and acceleration limits, with toppra
(TOPP-RA, Pham & Pham 2018), as waypoints *with velocities* on the curve robot_sim runs
(`shared.workcell.trajectory.JointCurve`).

- The path is toppra's cubic spline through the waypoints over s in [0, D] (D: the path's nominal
  uniform duration); from rest, through the path resampled evenly along its length, with s its
  length (`_length_param`): STOMP's waypoints are uniform in its seed's time, so they bunch where
  the seed starts and stops, and over the uniform s toppra's gridpoints then timed the same path
  8 % slower (tests/planner/test_timing.py; a start from a velocity keeps the uniform s: there the
  resampled path found no parameterisation from the arm's velocity more often). A motion that
  starts moving (it takes over a running one) clamps the spline's start derivative to the arm's
  velocity and asks toppra for path speed 1 there, so the trajectory starts at exactly the arm's
  velocity: continuous velocity, and the acceleration at the switch is within the limits like
  everywhere else. Every motion ends at rest.
- The waypoints sent are toppra's gridpoints: time, position and velocity q'(s) s' of each. The
  cubic Hermite between two of them is what runs; `JointCurve.peaks` gives its exact largest
  speed and acceleration, so the result is checked against the preset before it is returned. The
  plan is made within ``VELOCITY_SHARE`` / ``ACCEL_SHARE`` of the preset: the Hermite between
  gridpoints and the executor's blend of a start off the plan use the rest.
- Blended stages (``planner.blend_stages``, `parameterise_chain`): consecutive motions are timed as
  one path through every stage goal, which the arm passes without stopping (slowing where the path
  turns). The chain is parameterised by its length (per joint, in seconds at the preset's speed), so
  the stage paths' own rests at their ends leave no stationary point; each junction is a gridpoint,
  so its time is known exactly.
- When toppra finds no parameterisation from the arm's velocity (the path turns too sharply to
  brake in time), the motion is timed from rest instead and marked ``fallback``: the planner does
  not send such a motion (commit.py); it sends `takeover`'s instead where that is collision-free,
  else it retries.
- `Timing.takeover` (commit.py, for a first motion toppra marked ``fallback``; bench/planner.py
  measures it): ruckig's jerk-limited
  state-to-state motion from the arm's (q, dq, ddq) straight to a goal at rest, within the same
  shares of the preset and the stop's jerk limit (shared/workcell/arm.py `Limits.jerk`). It always
  starts from the arm's state (where toppra along a path finds none, it falls back), but it makes
  its own path: a caller must check that path for collisions like any planned one.
- A path whose waypoints repeat or bunch (a joint that waits in a re-plan) can make the spline over
  the uniform s swing so that toppra crawls past ``MAX_DURATION``: it is then timed again along the
  same path resampled evenly by length, as the chain is.
"""
from __future__ import annotations

import copy
import functools
import logging
from dataclasses import dataclass

import numpy as np
import ruckig
import toppra
import toppra.algorithm
import toppra.constraint
import toppra.solverwrapper

from shared.workcell import arm
from shared.workcell.arm import Limits
from shared.workcell.trajectory import JointCurve, limit_violation

log = logging.getLogger("handover.planner.timing")
logging.getLogger("toppra").setLevel(logging.ERROR)  # it logs every solve, and infeasible starts we handle
# toppra probes which solver packages are importable (importlib find_spec of qpoases and cvxpy) for
# every algorithm it builds, a tenth of a solve's cost here; that does not change while the process
# runs, so it is probed once (we always use its built-in seidel solver)
if hasattr(toppra.solverwrapper, "available_solvers"):
    toppra.solverwrapper.available_solvers = functools.lru_cache(maxsize=None)(toppra.solverwrapper.available_solvers)

VELOCITY_SHARE = 0.97
ACCEL_SHARE = 0.90
#: a start from a velocity whose Hermite overshoots (a sharp change of path speed in the first
#: gridpoints) is solved again within this share before it falls back to a start from rest
ACCEL_SHARE_RETRY = 0.70
#: how far the curve between gridpoints of a motion from a velocity may exceed the preset (it cannot
#: be slowed: its start velocity would change; from rest an overshoot is slowed away; the executor
#: accepts LIMIT_TOLERANCE = 2 %)
CHECK_TOLERANCE = 0.01
MOVING = 1e-6  # rad/s: a start velocity below this is rest
TINY = 1e-4  # rad: a path moving no joint farther than this is a step, not a path for toppra
MAX_DURATION = 60.0  # s: a longer result is a numerical failure, not a motion


@dataclass
class Timed:
    """A timed motion: times from 0, positions and velocities per waypoint."""

    times: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    fallback: bool = False

    @property
    def duration(self) -> float:
        return float(self.times[-1])


class Timing:
    """Times paths within one speed preset (toppra's constraints are built once: building them is
    most of a solve's cost)."""

    def __init__(self, limits: Limits, gridpoints: int = 32) -> None:
        self.limits = limits
        self.gridpoints = gridpoints
        self._v = limits.velocity * VELOCITY_SHARE
        self._accs = [toppra.constraint.JointAccelerationConstraint(np.stack([-a, a], axis=1))
                      for a in (limits.acceleration * ACCEL_SHARE, limits.acceleration * ACCEL_SHARE_RETRY)]
        self._vel = toppra.constraint.JointVelocityConstraint(np.stack([-self._v, self._v], axis=1))

    def _velocity_constraint(self, v: np.ndarray):
        # a copy of the one built with other limits: toppra's constructor formats its limits into a
        # description string, which costs a quarter of a moving start's solve; ``vlim`` is all that
        # compute_constraint_params reads
        vel = copy.copy(self._vel)
        vel.vlim = np.stack([-v, v], axis=1)
        return vel

    def parameterise(self, path: np.ndarray, v0: np.ndarray | None = None, nominal: float | None = None,
                     ss: np.ndarray | None = None) -> Timed:
        """The time-optimal trajectory along ``path`` (N, 7) from velocity ``v0`` (None: rest) to rest.
        The path parameter: ``ss`` per waypoint (e.g. the times of a trajectory already timed, whose
        rest is kept), else uniform over ``nominal`` (STOMP's uniform duration) or the path's length."""
        path = np.asarray(path, float)
        moving = v0 is not None and np.abs(v0).max() > MOVING
        if len(path) < 2 or np.abs(path - path[0]).max() < TINY:
            # (almost) nowhere to go: a minimum-jerk step to the goal from rest (toppra's solver is
            # ill-conditioned on a path of no length); from a velocity there is no such motion
            return self._step(path[0], path[-1], moving)
        if ss is None and not moving:
            # from rest: the path resampled evenly along its length (module docstring; a STOMP path
            # over its uniform times bunches its waypoints at both ends, where it starts and stops)
            path = self._even(path)
            ss = self._length_param(path)
        elif ss is None:
            ss = np.linspace(0.0, nominal if nominal else self._nominal(path), len(path))
        if moving:
            timed = self._solve(ss, path, np.asarray(v0, float), self._accs)
            if timed is not None:
                return timed
            log.debug("no parameterisation from the arm's velocity; timing from rest")
        timed = self._solve(ss, path, None, self._accs[:1])
        if timed is None:
            # the spline over these ss swings between waypoints that repeat or bunch (its curvature
            # forces a crawl past MAX_DURATION): the same path resampled evenly along its length
            even = self._even(path)
            if len(even) >= 2:
                timed = self._solve(self._length_param(even), even, None, self._accs[:1])
        if timed is None:  # (from rest toppra always finds one along a finite path; never fail silently)
            raise RuntimeError("toppra found no parameterisation from rest")
        timed.fallback = moving
        return timed

    def parameterise_chain(self, paths: list[np.ndarray], v0: np.ndarray | None = None) -> list[Timed]:
        """One time-optimal motion through the paths of consecutive stages (each starting where the
        one before ends), from ``v0`` to rest; split back into one `Timed` per stage (times from 0)."""
        if len(paths) == 1:
            return [self.parameterise(paths[0], v0)]
        pts, owner = [np.asarray(paths[0][:1], float)], [np.zeros(1, int)]
        for k, path in enumerate(paths):
            even = self._even(np.asarray(path, float))[1:]
            pts.append(even), owner.append(np.full(len(even), k))
        pts, owner = np.concatenate(pts), np.concatenate(owner)
        ss = self._length_param(pts)
        # the stage ends on the path: the last point of each stage (a stage with no length ends where it starts)
        ends = [float(ss[np.nonzero(owner <= k)[0][-1]]) for k in range(len(paths))]
        bounds = [0.0, *ends]
        per = self.gridpoints
        # denser towards each junction, where the path turns from one stage into the next
        u = 0.5 * (1 - np.cos(np.pi * np.linspace(0.0, 1.0, per)))
        grid = np.unique(np.concatenate([a * (1 - u) + b * u for a, b in zip(bounds, bounds[1:]) if b > a]
                                        + [np.array(bounds)]))
        grid = grid[np.concatenate([[True], np.diff(grid) > 1e-9])]
        grid[-1] = ss[-1]
        bounds = [float(grid[np.argmin(np.abs(grid - b))]) for b in bounds]
        moving = v0 is not None and np.abs(v0).max() > MOVING
        timed = None
        if moving:
            # in the chain's length parameter the path runs at about the preset's speed
            timed = self._solve(ss, pts, np.asarray(v0, float), self._accs, grid,
                                sd0=max(float(np.max(np.abs(v0) / self.limits.velocity)), 1e-3))
        if timed is None:
            timed = self._solve(ss, pts, None, self._accs[:1], grid)
            if timed is None:
                raise RuntimeError("toppra found no parameterisation from rest")
            timed.fallback = moving
        cut = [int(np.searchsorted(grid, b)) for b in bounds]
        out = []
        for a, b in zip(cut, cut[1:]):
            t = timed.times[a:b + 1]
            out.append(Timed(t - t[0], timed.q[a:b + 1].copy(), timed.dq[a:b + 1].copy(), timed.fallback))
        return out

    def takeover(self, q0: np.ndarray, v0: np.ndarray, goal: np.ndarray, a0: np.ndarray | None = None,
                 jerk_ramp_s: float | None = None) -> Timed | None:
        """ruckig's time-optimal jerk-limited motion from (q0, v0, a0) to ``goal`` at rest (module
        docstring), as waypoints with velocities at each of its phase switches and ``gridpoints`` more;
        None when ruckig finds none or it breaks the preset."""
        dof = len(q0)
        inp = ruckig.InputParameter(dof)
        inp.current_position, inp.current_velocity = list(q0), list(v0)
        inp.current_acceleration = [0.0] * dof if a0 is None else list(a0)
        inp.target_position, inp.target_velocity, inp.target_acceleration = list(goal), [0.0] * dof, [0.0] * dof
        vmax = np.maximum(self._v, np.abs(v0) * 1.005)  # (a faster arm is braked, not rejected)
        inp.max_velocity, inp.max_acceleration = list(vmax), list(self.limits.acceleration * ACCEL_SHARE)
        inp.max_jerk = list(arm.jerk_within_speed(self.limits.jerk(jerk_ramp_s) * ACCEL_SHARE, vmax, v0,
                                                  inp.current_acceleration))
        traj = ruckig.Trajectory(dof)
        if ruckig.Ruckig(dof).calculate(inp, traj) not in (ruckig.Result.Working, ruckig.Result.Finished):
            return None
        duration = float(traj.duration)
        if duration <= 0.0:
            return Timed(np.array([0.0]), np.asarray(goal, float)[None].copy(), np.zeros((1, dof)))
        # ruckig's profiles are cubic between their phase switches: with every switch a waypoint the
        # Hermite through them is ruckig's trajectory exactly (the rest spread evenly in time)
        switches = []
        for prof in traj.profiles[-1]:
            brake = float(prof.brake.duration)
            switches += [np.cumsum(prof.brake.t), brake + np.cumsum(prof.t)]
        times = np.unique(np.concatenate([np.linspace(0.0, duration, self.gridpoints), *switches]))
        times = times[(times > 0.0) & (times < duration)]
        keep = np.diff(np.concatenate([[0.0], times])) > 1e-6
        times = np.concatenate([[0.0], times[keep], [duration]])
        times = times[np.concatenate([np.diff(times) > 1e-6, [True]])]
        times[-1] = duration
        states = [traj.at_time(float(t)) for t in times]
        q = np.array([st[0] for st in states])
        dq = np.array([st[1] for st in states])
        q[0], dq[0], q[-1], dq[-1] = q0, v0, goal, 0.0
        timed = Timed(times, q, dq)
        return timed if self.violation(timed, CHECK_TOLERANCE) is None else None

    def _length_param(self, path: np.ndarray) -> np.ndarray:
        """Each waypoint's distance along the path: the time at full speed of its slowest joint."""
        return np.concatenate([[0.0], np.cumsum(np.max(np.abs(np.diff(path, axis=0)) / self.limits.velocity, axis=1))])

    def _even(self, path: np.ndarray) -> np.ndarray:
        """The path resampled at points evenly spaced along its length (a STOMP path bunches its
        waypoints where it comes to rest; through a junction that would be a stationary point)."""
        d = self._length_param(path)
        if d[-1] < 1e-9:
            return path[:1]
        n = max(2, min(len(path), int(np.ceil(d[-1] / 0.01)) + 1))  # a point per 10 ms at full speed at most
        at = np.linspace(0.0, d[-1], n)
        return np.stack([np.interp(at, d, path[:, j]) for j in range(path.shape[1])], axis=1)

    def _step(self, q0: np.ndarray, q1: np.ndarray, fallback: bool) -> Timed:
        d = np.abs(q1 - q0)
        if d.max() < 1e-12:
            return Timed(np.array([0.0]), q0[None].copy(), np.zeros((1, len(q0))), fallback)
        T = max(0.02, float(np.max(1.875 * d / self._v)), float(np.sqrt(np.max(5.774 * d / (ACCEL_SHARE * self.limits.acceleration)))))
        tau = np.linspace(0.0, 1.0, 9)
        s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
        ds = 30 * tau ** 2 * (1 - tau) ** 2 / T
        return Timed(tau * T, q0 + s[:, None] * (q1 - q0), ds[:, None] * (q1 - q0), fallback)

    def _nominal(self, path: np.ndarray) -> float:
        steps = np.abs(np.diff(path, axis=0)) / self.limits.velocity
        return max(1e-3, float(steps.max(axis=1).sum()))

    def _solve(self, ss: np.ndarray, path: np.ndarray, v0: np.ndarray | None, accs: list,
               grid: np.ndarray | None = None, sd0: float = 1.0) -> Timed | None:
        """toppra along the spline through ``path`` at ``ss`` within the first of the acceleration
        constraints ``accs`` that gives a trajectory; a start velocity v0 is q'(0) * sd0."""
        bc = ((1, v0 / sd0), "not-a-knot") if v0 is not None else "not-a-knot"
        spline = toppra.SplineInterpolator(ss, path, bc_type=bc)  # (the same for every acc tried)
        grid = np.linspace(ss[0], ss[-1], self.gridpoints) if grid is None else grid
        vel = self._vel
        if v0 is not None and np.any(np.abs(v0) > self._v):
            # the arm already moves faster than the share planned within (up to the preset): allow
            # its own speed, or toppra finds its start velocity infeasible
            vel = self._velocity_constraint(np.maximum(self._v, np.abs(v0) * (1 + CHECK_TOLERANCE / 2)))
        for acc in accs:
            timed = self._solve_within(spline, grid, path, v0, sd0, [vel, acc])
            if timed is not None:
                return timed
        return None

    def _solve_within(self, spline, grid: np.ndarray, path: np.ndarray, v0: np.ndarray | None, sd0: float,
                      constraints: list) -> Timed | None:
        algo = toppra.algorithm.TOPPRA(constraints, spline, gridpoints=grid, solver_wrapper="seidel")
        sd_start = sd0 if v0 is not None else 0.0
        try:
            _, sd, _ = algo.compute_parameterization(sd_start, 0.0)
        except Exception:  # toppra raises on some infeasible starts instead of returning None
            return None
        if sd is None or not np.all(np.isfinite(sd)):
            return None
        sd = np.maximum(sd, 0.0)
        mean = 0.5 * (sd[1:] + sd[:-1])
        if np.any(mean <= 0):
            return None
        times = np.concatenate([[0.0], np.cumsum(np.diff(grid) / mean)])
        if not times[-1] < MAX_DURATION:
            return None
        q = spline(grid)
        dq = spline(grid, 1) * sd[:, None]
        if v0 is not None:
            dq[0] = v0
        q[0], dq[-1] = path[0], 0.0
        q[-1] = path[-1]
        timed = Timed(times, q, dq)
        # from rest the curve keeps the preset itself (an overshoot is slowed away); from a velocity,
        # which cannot be slowed, it may exceed it by CHECK_TOLERANCE
        return timed if self.violation(timed, CHECK_TOLERANCE if v0 is not None else 0.0) is None \
            else self._slowed(timed, v0)

    def violation(self, timed: Timed, tolerance: float = 0.0) -> str | None:
        """Why the curve of ``timed`` breaks the preset, or None."""
        return limit_violation(JointCurve(timed.times, timed.q, timed.dq), self.limits.velocity,
                               self.limits.acceleration, tolerance)

    def _slowed(self, timed: Timed, v0: np.ndarray | None) -> Timed | None:
        """A trajectory whose Hermite between gridpoints overshoots the preset (rare, by a few %):
        from rest it is slowed down uniformly until it fits; from a velocity it cannot be (the start
        velocity would change), so the caller times it from rest."""
        if v0 is not None:
            return None
        curve = JointCurve(timed.times, timed.q, timed.dq)
        vel, acc = curve.peaks()
        k = max(1.0, float(np.max(vel / self.limits.velocity)),
                float(np.sqrt(np.max(acc / self.limits.acceleration)))) * 1.001
        return Timed(timed.times * k, timed.q, timed.dq / k)
