"""The project's own STOMP (Kalakrishnan et al. 2011), vectorised with NumPy over rollouts x timesteps.

What it does, and which complaint by users of the reference implementations (ros-industrial/stomp,
MoveIt's STOMP plugin, kalakris/stomp) each choice answers:
- finite-difference acceleration matrix A over the waypoints, R = A^T A restricted to the free
  (unpinned) waypoints; exploration noise sampled from N(0, R^-1) (scaled to a per-joint std);
- the smoothed update M = R^-1 with each column scaled so its maximum is 1/F (no jagged paths);
- per-timestep probabilities exp(-h * normalised cost) with h = 10 (MoveIt's 0.5 fails most problems);
- the first and last ``pin`` waypoints are pinned, so start, start velocity and goal never drift;
- joint limits are enforced by clamping the *positions* of every rollout and update;
- the best previous rollouts are reused and the noise-free trajectory is always a rollout;
- an update that does not lower the total cost is reverted;
- control costs are normalised once per problem (by the seed's), not every iteration (no jitter);
- the seed is evaluated first: a collision-free seed is returned as is, never optimised into collision;
- the clearance cost is continuous (a hinge on the signed clearance), never a binary collision flag,
  evaluated at waypoints and midpoints; the result is accepted only after a dense validity check.

Trajectories are timed uniformly over a duration chosen so no joint exceeds ``velocity_scale`` of
`shared.workcell.arm.MAX_VELOCITY` (the same limits the reactive mode uses).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from services.planner.collision import VALID_CLEARANCE, World
from services.planner.kinematics import LOWER, UPPER
from shared.workcell import arm


@dataclass
class StompConfig:
    n_waypoints: int = 32
    rollouts: int = 10
    reuse: int = 5
    max_iterations: int = 60
    time_budget_s: float | None = 0.25  # wall time; None: iterations only
    h: float = 10.0
    noise_std: tuple[float, ...] = (0.10, 0.10, 0.10, 0.10, 0.15, 0.15, 0.15)
    noise_decay: float = 0.97
    clearance_buffer: float = 0.04  # metres of clearance that still cost (pushes away before contact)
    smooth_weight: float = 0.5
    limit_margin: float = 0.05  # rad
    pin: int = 2  # waypoints pinned at each end (2: position and velocity)
    check_resolution: float = 0.02  # rad, dense validity check of the result
    velocity_scale: float = 1.0  # fraction of shared.workcell.arm.MAX_VELOCITY
    min_duration: float = 0.3  # s
    extra_iterations: int = 0  # keep optimising for smoothness this many iterations after valid


@dataclass
class StompResult:
    path: np.ndarray  # (N, 7)
    duration: float
    collision_free: bool
    iterations: int
    seed_valid: bool
    cost: float
    clearance: float
    wall_s: float = 0.0
    history: list[float] = field(default_factory=list)

    @property
    def times(self) -> np.ndarray:
        return np.linspace(0.0, self.duration, len(self.path))


def quintic_seed(q0: np.ndarray, qg: np.ndarray, n: int, duration: float, v0: np.ndarray | None = None) -> np.ndarray:
    """A quintic from (q0, v0, 0) to (qg, 0, 0) sampled at n uniform times over ``duration``."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    d = qg - q0
    v = np.zeros_like(q0) if v0 is None else np.asarray(v0, float) * duration
    # q(s) = q0 + v s + c3 s^3 + c4 s^4 + c5 s^5 with q(1)=qg, q'(1)=0, q''(1)=0, q''(0)=0
    c3 = 10 * d - 6 * v
    c4 = -15 * d + 8 * v
    c5 = 6 * d - 3 * v
    return q0 + v * s + c3 * s**3 + c4 * s**4 + c5 * s**5


def seed_duration(q0: np.ndarray, qg: np.ndarray, v0: np.ndarray | None, cfg: StompConfig, n: int) -> float:
    """Shortest duration at which the quintic seed respects the velocity limits."""
    vmax = cfg.velocity_scale * arm.MAX_VELOCITY
    duration = max(cfg.min_duration, 1.875 * float(np.max(np.abs(qg - q0) / vmax)))
    for _ in range(20):  # with a start velocity the peak is not 1.875 x average: iterate
        path = quintic_seed(q0, qg, n, duration, v0)
        need = required_duration(path, cfg.velocity_scale, cfg.min_duration)
        if need <= duration * 1.0001:
            return duration
        duration = need
    return duration


def required_duration(path: np.ndarray, velocity_scale: float = 1.0, min_duration: float = 0.0) -> float:
    """Duration for a uniformly timed path so no joint exceeds ``velocity_scale * MAX_VELOCITY``."""
    vmax = velocity_scale * arm.MAX_VELOCITY
    steps = np.abs(np.diff(path, axis=0))
    return max(min_duration, float(np.max(steps / vmax)) * (len(path) - 1)) if len(path) > 1 else min_duration


class Stomp:
    """STOMP for one arm; `solve` plans one start-goal problem in a `World`."""

    def __init__(self, cfg: StompConfig | None = None, seed: int = 0) -> None:
        self.cfg = cfg or StompConfig()
        self.rng = np.random.default_rng(seed)
        n, p = self.cfg.n_waypoints, self.cfg.pin
        self.free = np.arange(p, n - p)
        F = len(self.free)
        # second differences over the whole trajectory; columns of the free waypoints give R
        A = np.zeros((n - 2, n))
        for i in range(n - 2):
            A[i, i:i + 3] = (1.0, -2.0, 1.0)
        self.A = A
        Af = A[:, self.free]
        R = Af.T @ Af
        Rinv = np.linalg.inv(R)
        self.noise_chol = np.linalg.cholesky(Rinv / Rinv.max())
        self.M = Rinv / (Rinv.max(axis=0, keepdims=True) * F)

    # ---- costs ---------------------------------------------------------------------------------
    def _costs(self, world: World, paths: np.ndarray, ctrl_norm: float) -> tuple[np.ndarray, np.ndarray]:
        """Per-waypoint cost (B, N) and minimum clearance (B,) of trajectories (B, N, 7)."""
        cfg = self.cfg
        mids = 0.5 * (paths[:, 1:] + paths[:, :-1])
        pts = np.concatenate([paths, mids], axis=1)  # (B, 2N-1, 7)
        d = world.sphere_clearance_q(pts)  # (B, 2N-1, S)
        pc = np.maximum(0.0, cfg.clearance_buffer - d).sum(axis=-1) / cfg.clearance_buffer
        pc = pc + 10.0 * (d < 0).sum(axis=-1)  # being in contact costs more than being close
        n = paths.shape[1]
        wp, mp = pc[:, :n], pc[:, n:]
        cost = wp.copy()
        cost[:, 1:] += 0.5 * mp
        cost[:, :-1] += 0.5 * mp
        half = 0.5 * (UPPER - LOWER) - cfg.limit_margin
        mid = 0.5 * (UPPER + LOWER)
        cost += (np.maximum(0.0, np.abs(paths - mid) - half) / cfg.limit_margin).sum(axis=-1)
        acc = np.einsum("ij,bjk->bik", self.A, paths)
        ctrl = (acc**2).sum(axis=-1) / ctrl_norm  # (B, N-2), at waypoints 1..N-2
        cost[:, 1:-1] += cfg.smooth_weight * ctrl
        return cost, d.min(axis=(-1, -2))

    # ---- the optimiser -------------------------------------------------------------------------
    def solve(self, world: World, q0: np.ndarray, qg: np.ndarray, v0: np.ndarray | None = None,
              seed_path: np.ndarray | None = None) -> StompResult:
        cfg = self.cfg
        start = time.perf_counter()
        q0, qg = np.asarray(q0, float), np.asarray(qg, float)
        n = cfg.n_waypoints
        duration = seed_duration(q0, qg, v0, cfg, n)
        theta = quintic_seed(q0, qg, n, duration, v0) if seed_path is None else np.array(seed_path, float)
        theta = np.clip(theta, LOWER, UPPER)
        theta[0], theta[-1] = q0, qg
        seed_ctrl = float((np.einsum("ij,jk->ik", self.A, theta) ** 2).sum())
        # normalise the control cost once, so a straight short move is not amplified into jitter
        ctrl_norm = max(seed_ctrl, 1e-4 * (1.0 + float(np.sum((qg - q0) ** 2))) / n**3, 1e-9)

        cost, clear = self._costs(world, theta[None], ctrl_norm)
        cur_cost, cur_clear = float(cost.sum()), float(clear[0])
        history = [cur_cost]
        seed_valid = cur_clear >= VALID_CLEARANCE and world.path_valid(theta, cfg.check_resolution)
        if seed_valid:
            return self._result(theta, cfg, duration, True, 0, True, cur_cost, world, start, history)

        std = np.asarray(cfg.noise_std, float)
        free = self.free
        F = len(free)
        reuse_paths = np.zeros((0, n, 7))
        reuse_costs = np.zeros((0, n))
        valid_after = None
        it = 0
        for it in range(1, cfg.max_iterations + 1):
            z = self.rng.standard_normal((cfg.rollouts, F, 7))
            eps = np.einsum("ij,kjl->kil", self.noise_chol, z) * std * cfg.noise_decay ** (it - 1)
            noisy = np.repeat(theta[None], cfg.rollouts, axis=0)
            noisy[:, free] = np.clip(theta[free] + eps, LOWER, UPPER)
            batch = np.concatenate([theta[None], noisy])
            bcost, _ = self._costs(world, batch, ctrl_norm)
            all_paths = np.concatenate([batch, reuse_paths])
            all_costs = np.concatenate([bcost, reuse_costs])
            # per-timestep probabilities from the normalised cost of each rollout at that timestep
            S = all_costs[:, free]
            lo, hi = S.min(axis=0), S.max(axis=0)
            P = np.exp(-cfg.h * (S - lo) / np.maximum(hi - lo, 1e-10))
            P /= P.sum(axis=0)
            delta = np.einsum("kt,ktj->tj", P, all_paths[:, free] - theta[free])
            cand = theta.copy()
            cand[free] = np.clip(theta[free] + self.M @ delta, LOWER, UPPER)
            ccost, cclear = self._costs(world, cand[None], ctrl_norm)
            if float(ccost.sum()) < cur_cost:
                theta, cur_cost, cur_clear = cand, float(ccost.sum()), float(cclear[0])
            history.append(cur_cost)
            # keep the best rollouts of this iteration for the next one
            order = np.argsort(all_costs.sum(axis=1))[:cfg.reuse]
            reuse_paths, reuse_costs = all_paths[order], all_costs[order]
            if cur_clear >= VALID_CLEARANCE and valid_after is None and world.path_valid(theta, cfg.check_resolution):
                valid_after = it
            if valid_after is not None and it - valid_after >= cfg.extra_iterations:
                break
            if cfg.time_budget_s is not None and time.perf_counter() - start > cfg.time_budget_s:
                break
        ok = valid_after is not None and world.path_valid(theta, cfg.check_resolution)
        return self._result(theta, cfg, duration, ok, it, False, cur_cost, world, start, history)

    def _result(self, theta, cfg, duration, ok, it, seed_valid, cost, world, start, history) -> StompResult:
        duration = max(duration, required_duration(theta, cfg.velocity_scale, cfg.min_duration))
        return StompResult(theta, duration, bool(ok), it, seed_valid, cost,
                           world.path_clearance(theta, cfg.check_resolution), time.perf_counter() - start,
                           history)
