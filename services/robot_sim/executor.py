"""Joint trajectory execution: validation, preemption with continuous blending, watchdog, gripper.

The executor turns the planner's time-stamped joint trajectories into a reference (q_ref, dq_ref)
for the joint servos at every physics step. Rules:

- A trajectory is validated before anything runs: positions within the URDF joint limits
  (shared/arm.py LOWER/UPPER), waypoint-to-waypoint (finite difference) speeds within the URDF velocity
  limits (MAX_VELOCITY) times ``1 + VELOCITY_TOLERANCE``, a finite end time not in the past, and a
  start no farther than ``MAX_START_GAP`` rad from the current reference. A violation rejects it with
  the reason; the running motion is untouched.
- The trajectory is a piecewise cubic Hermite curve through its waypoints (central-difference
  velocities clipped to the limits, zero velocity at both ends); before ``times[0]`` it holds
  ``q[0]``, after ``times[-1]`` it holds ``q[-1]``.
- Preemption: a new trajectory takes over from the current reference. The difference in position
  and velocity between the old reference and the new curve at that instant decays to zero with a
  cubic Hermite offset over a blend time that keeps the offset's speed within half the joint limits,
  so the reference is continuous in position and velocity (C1).
- Watchdog / stop: when no planner message came for ``watchdog_s`` of sim time while a motion runs,
  or on a stop request, each joint decelerates at ``DECEL`` rad/s^2 to rest and holds.
- Gripper: each waypoint carries an opening command (1 open, 0 closed) that applies from its time.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared import arm
from shared.schemas import Trajectory

VELOCITY_TOLERANCE = 0.02
MAX_START_GAP = 0.5  # rad
POSITION_TOLERANCE = 1e-6
DECEL = np.array([3.0, 3.0, 4.0, 4.0, 8.0, 8.0, 8.0])  # rad/s^2, watchdog / stop deceleration
MIN_BLEND = 0.10  # s


class TrajectoryRejected(ValueError):
    """A trajectory that breaks a limit; the message says which and where."""


def validate(traj: Trajectory, t_now: float, q_ref: np.ndarray | None = None) -> None:
    """Raise `TrajectoryRejected` with the reason when ``traj`` must not run."""
    q = np.asarray(traj.q, float)
    times = np.asarray(traj.times, float)
    if q.ndim != 2 or q.shape[1] != arm.DOF or q.shape[0] != times.shape[0] or q.shape[0] < 1:
        raise TrajectoryRejected(f"q has shape {q.shape}, expected ({times.shape[0]}, {arm.DOF})")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(times))):
        raise TrajectoryRejected("non-finite values")
    if times.shape[0] > 1 and not np.all(np.diff(times) > 0):
        raise TrajectoryRejected("times must be strictly increasing")
    if times[-1] < t_now - 1e-9:
        raise TrajectoryRejected(f"ends at t={times[-1]:.3f}, before now (t={t_now:.3f})")
    low = q < arm.LOWER - POSITION_TOLERANCE
    high = q > arm.UPPER + POSITION_TOLERANCE
    if low.any() or high.any():
        k, j = np.argwhere(low | high)[0]
        lim = arm.LOWER[j] if low[k, j] else arm.UPPER[j]
        raise TrajectoryRejected(
            f"joint {arm.JOINT_NAMES[j]} position {q[k, j]:.4f} rad at waypoint {k} is beyond its limit "
            f"{lim:.4f} rad")
    if q.shape[0] > 1:
        v = np.abs(np.diff(q, axis=0)) / np.diff(times)[:, None]
        over = v > arm.MAX_VELOCITY * (1 + VELOCITY_TOLERANCE)
        if over.any():
            k, j = np.argwhere(over)[0]
            raise TrajectoryRejected(
                f"joint {arm.JOINT_NAMES[j]} speed {v[k, j]:.3f} rad/s between waypoints {k} and {k + 1} "
                f"exceeds its limit {arm.MAX_VELOCITY[j]:.3f} rad/s")
    if q_ref is not None:
        start = _Curve(times, q).eval(max(t_now, times[0]))[0]
        gap = float(np.max(np.abs(start - q_ref)))
        if gap > MAX_START_GAP:
            raise TrajectoryRejected(
                f"starts {gap:.3f} rad from the current state (limit {MAX_START_GAP} rad): plan from the "
                f"robot state")


class _Curve:
    """Piecewise cubic Hermite curve through waypoints; zero velocity at both ends."""

    def __init__(self, times: np.ndarray, q: np.ndarray) -> None:
        self.t = np.asarray(times, float)
        self.q = np.asarray(q, float)
        n = len(self.t)
        v = np.zeros_like(self.q)
        if n > 2:
            v[1:-1] = (self.q[2:] - self.q[:-2]) / (self.t[2:] - self.t[:-2])[:, None]
            v = np.clip(v, -arm.MAX_VELOCITY, arm.MAX_VELOCITY)
            # keep a waypoint that is a local extremum at rest (no overshoot)
            d0 = self.q[1:-1] - self.q[:-2]
            d1 = self.q[2:] - self.q[1:-1]
            v[1:-1][d0 * d1 <= 0] = 0.0
        self.v = v

    @property
    def t_end(self) -> float:
        return float(self.t[-1])

    def eval(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        tt = self.t
        if t <= tt[0]:
            return self.q[0].copy(), np.zeros(arm.DOF)
        if t >= tt[-1]:
            return self.q[-1].copy(), np.zeros(arm.DOF)
        k = int(np.searchsorted(tt, t, side="right")) - 1
        h = tt[k + 1] - tt[k]
        s = (t - tt[k]) / h
        s2, s3 = s * s, s * s * s
        p0, p1, m0, m1 = self.q[k], self.q[k + 1], self.v[k] * h, self.v[k + 1] * h
        pos = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * m1
        vel = ((6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * p1 + (3 * s2 - 2 * s) * m1) / h
        return pos, vel


@dataclass
class _Blend:
    t0: float
    duration: float
    e0: np.ndarray
    ev0: np.ndarray

    def eval(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        tau = (t - self.t0) / self.duration
        if tau >= 1.0:
            return np.zeros(arm.DOF), np.zeros(arm.DOF)
        tau = max(tau, 0.0)
        T = self.duration
        h00, h10 = 2 * tau ** 3 - 3 * tau ** 2 + 1, tau ** 3 - 2 * tau ** 2 + tau
        d00, d10 = 6 * tau ** 2 - 6 * tau, 3 * tau ** 2 - 4 * tau + 1
        return self.e0 * h00 + self.ev0 * T * h10, (self.e0 * d00 + self.ev0 * T * d10) / T


def blend_duration(e0: np.ndarray, ev0: np.ndarray) -> float:
    """A blend long enough that the decaying offset stays within half the joint speed limits."""
    vmax = 0.5 * arm.MAX_VELOCITY
    # the Hermite offset's peak speed is at most 1.5|e0|/T + |ev0|
    need = 1.5 * np.abs(e0) / np.maximum(vmax - np.minimum(np.abs(ev0), 0.9 * vmax), 1e-3)
    # and the initial velocity offset must die out at a bounded deceleration
    need = np.maximum(need, 2.0 * np.abs(ev0) / DECEL)
    return float(max(MIN_BLEND, need.max()))


class _Decel:
    """Decelerate every joint from (q0, v0) at DECEL to rest, then hold."""

    def __init__(self, t0: float, q0: np.ndarray, v0: np.ndarray) -> None:
        self.t0, self.q0, self.v0 = t0, q0.copy(), v0.copy()
        self.t_stop = np.abs(v0) / DECEL
        self.t_end = t0 + float(self.t_stop.max(initial=0.0))

    def eval(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        dt = np.minimum(max(t - self.t0, 0.0), self.t_stop)
        a = -np.sign(self.v0) * DECEL
        return self.q0 + self.v0 * dt + 0.5 * a * dt * dt, self.v0 + a * dt


class Executor:
    """Holds the running motion and answers the reference at any sim time."""

    def __init__(self, q0: np.ndarray, watchdog_s: float = 1.0) -> None:
        self.watchdog_s = watchdog_s
        self.reset(q0)

    def reset(self, q0: np.ndarray, t: float = 0.0) -> None:
        self._hold = np.asarray(q0, float).copy()
        self._curve: _Curve | None = None
        self._blend: _Blend | None = None
        self._decel: _Decel | None = None
        self._grip_times = np.zeros(0)
        self._grip_vals = np.zeros(0)
        self.gripper_cmd = 1.0
        self.trajectory_id: str | None = None
        self.kind: str | None = None
        self.stage: str = ""
        self.goal_cell: list[int] | None = None
        self.stopped_reason: str | None = None
        self.last_keepalive = t
        self.accepted = 0
        self.rejected = 0
        self.last_rejection: str | None = None

    # ---- commands ---------------------------------------------------------------------------
    def submit(self, traj: Trajectory, t: float) -> None:
        """Run ``traj`` from now on (preempting), or raise `TrajectoryRejected`."""
        self.last_keepalive = t
        if traj.kind == "stop":
            self.stop(t, f"stop trajectory {traj.id}")
            return
        q_now, v_now = self.reference(t)
        try:
            validate(traj, t, q_now)
        except TrajectoryRejected as exc:
            self.rejected += 1
            self.last_rejection = f"{traj.id}: {exc}"
            raise
        curve = _Curve(traj.times, traj.q)
        q_new, v_new = curve.eval(t)
        e0, ev0 = q_now - q_new, v_now - v_new
        self._blend = _Blend(t, blend_duration(e0, ev0), e0, ev0) if (np.abs(e0).max() > 1e-9 or np.abs(ev0).max() > 1e-9) else None
        self._curve = curve
        self._decel = None
        self._grip_times = np.asarray(traj.times, float)
        self._grip_vals = np.asarray(traj.gripper, float)
        self.trajectory_id, self.kind, self.stage, self.goal_cell = traj.id, traj.kind, traj.stage, traj.goal_cell
        self.stopped_reason = None
        self.accepted += 1

    def stop(self, t: float, reason: str) -> None:
        """Decelerate to rest now and hold there (the gripper keeps its state)."""
        q, v = self.reference(t)
        self._decel = _Decel(t, q, v)
        self._curve = None
        self._blend = None
        self._grip_times = np.zeros(0)
        self.stopped_reason = reason
        self.trajectory_id = None

    def keepalive(self, t: float) -> None:
        """The planner is alive (any of its messages arrived)."""
        self.last_keepalive = t

    # ---- evaluation -------------------------------------------------------------------------
    @property
    def t_end(self) -> float:
        end = -np.inf
        if self._curve is not None:
            end = self._curve.t_end
        if self._blend is not None:
            end = max(end, self._blend.t0 + self._blend.duration)
        if self._decel is not None:
            end = max(end, self._decel.t_end)
        return float(end)

    def moving(self, t: float) -> bool:
        return t < self.t_end

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if self._decel is not None:
            return self._decel.eval(t)
        if self._curve is None:
            return self._hold.copy(), np.zeros(arm.DOF)
        q, v = self._curve.eval(t)
        if self._blend is not None:
            bq, bv = self._blend.eval(t)
            q, v = q + bq, v + bv
        return q, v

    def tick(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Reference and gripper command at ``t``; runs the watchdog. Call once per control step."""
        if (self._curve is not None and self.moving(t) and t - self.last_keepalive > self.watchdog_s):
            self.stop(t, f"watchdog: no planner message for {t - self.last_keepalive:.2f} s mid-motion")
        if self._curve is not None and not self.moving(t) and self.trajectory_id is not None:
            self._hold = self._curve.eval(t)[0]
        if len(self._grip_times):
            k = int(np.searchsorted(self._grip_times, t, side="right")) - 1
            if k >= 0:
                self.gripper_cmd = float(self._grip_vals[k])
        q, v = self.reference(t)
        return np.clip(q, arm.LOWER, arm.UPPER), v, self.gripper_cmd

    def finished(self, t: float) -> bool:
        return not self.moving(t)


def joint_move(q0: np.ndarray, q1: np.ndarray, t0: float, speed: float = 0.5, n: int = 30,
               gripper: float | tuple[float, float] = 1.0, traj_id: str = "move", kind: str = "return",
               stage: str = "") -> Trajectory:
    """A minimum-jerk joint-space move from q0 to q1 at ``speed`` x the joint speed limits.

    Its waypoints respect the limits by construction (the peak minimum-jerk speed is 1.875 x the mean).
    ``gripper`` is one command for every waypoint, or (start, end) switching at the last waypoint.
    """
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    dist = np.abs(q1 - q0)
    duration = max(0.2, float(np.max(1.875 * dist / (speed * arm.MAX_VELOCITY))))
    tau = np.linspace(0.0, 1.0, n)
    s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
    q = q0 + s[:, None] * (q1 - q0)
    g = np.full(n, gripper if isinstance(gripper, float | int) else gripper[0], float)
    if not isinstance(gripper, float | int):
        g[-1] = gripper[1]
    return Trajectory(t=t0, id=traj_id, kind=kind, times=t0 + tau * duration, q=q, gripper=g, stage=stage)
