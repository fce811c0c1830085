"""Vectorised Sawyer kinematics for the planner: FK, collision spheres, top-down IK, the goal cache.

Forward kinematics is built from `shared.workcell.arm.CHAIN` (the same numbers robot_sim builds its MuJoCo
model from), vectorised with NumPy over any leading batch shape ``(..., 7)`` - e.g. rollouts x
timesteps x 7 in STOMP. The arm's collision geometry is a set of spheres placed along the capsules
of each link and of the gripper. IK is a batched damped least squares with a null-space pull
towards the ready posture, so all cells' goals lie in one arm configuration family and cell-to-cell
motions stay short in joint space.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.workcell import arm
from shared.workcell.geometry import normalised_quat, quat_to_mat, top_down_rotation
from shared.runtime.config import GridConfig
from shared.workcell.markers import CUBE_SIZE

DOF = arm.DOF
LOWER = arm.LOWER
UPPER = arm.UPPER


def _link_constants() -> tuple[np.ndarray, np.ndarray]:
    pos = np.array([link.pos for link in arm.CHAIN], dtype=float)
    rot = np.stack([quat_to_mat(normalised_quat(link.quat)) for link in arm.CHAIN])
    return pos, rot


_POS, _ROT = _link_constants()
_FLANGE_POS = np.array(arm.FLANGE_POS, dtype=float)
_FLANGE_ROT = quat_to_mat(normalised_quat(arm.FLANGE_QUAT))


def link_frames(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World poses of every link body after its joint: R (..., 7, 3, 3), p (..., 7, 3)."""
    q = np.asarray(q, dtype=float)
    batch = q.shape[:-1]
    c, s = np.cos(q), np.sin(q)
    R = np.broadcast_to(np.eye(3), batch + (3, 3))
    p = np.zeros(batch + (3,))
    Rs, ps = [], []
    for i in range(DOF):
        # parent -> body offset, then the joint's rotation about the body's +z
        p = p + R @ _POS[i]
        Rb = R @ _ROT[i]
        ci, si = c[..., i, None], s[..., i, None]
        col0 = Rb[..., :, 0] * ci + Rb[..., :, 1] * si
        col1 = -Rb[..., :, 0] * si + Rb[..., :, 1] * ci
        R = np.stack([col0, col1, Rb[..., :, 2]], axis=-1)
        Rs.append(R)
        ps.append(p)
    return np.stack(Rs, axis=-3), np.stack(ps, axis=-2)


def flange_pose(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose of the flange (Menagerie ``attachment_site``): R (..., 3, 3), p (..., 3)."""
    Rs, ps = link_frames(q)
    R6, p6 = Rs[..., -1, :, :], ps[..., -1, :]
    return R6 @ _FLANGE_ROT, p6 + np.einsum("...ij,j->...i", R6, _FLANGE_POS)


def tcp_pose(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose of the tool centre point between the finger pads (TCP_OFFSET along the flange's +z)."""
    R, p = flange_pose(q)
    return R, p + arm.TCP_OFFSET * R[..., :, 2]


# ---------------------------------------------------------------------------------------------
# collision spheres
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SphereModel:
    """Spheres covering the arm: centre ``local[k]`` in frame ``frame[k]`` (0..6 links, 7 flange)."""

    frame: np.ndarray  # int (S,)
    local: np.ndarray  # (S, 3)
    radius: np.ndarray  # (S,)
    on_base: np.ndarray  # bool (S,): spheres of the link mounted on the table (no table cost)


def _capsule_spheres(a, b, r: float, spacing: float) -> list[np.ndarray]:
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / (spacing * r))) + 1)
    return [a + (b - a) * t for t in np.linspace(0.0, 1.0, n)]


def build_sphere_model(spacing: float = 1.0) -> SphereModel:
    """Spheres every ``spacing * radius`` along each capsule (spacing 1 covers >= 0.87 r between)."""
    frames, local, radius = [], [], []
    for k, link in enumerate(arm.CHAIN):
        for a, b, r in link.capsules:
            for c in _capsule_spheres(a, b, r, spacing):
                frames.append(k), local.append(c), radius.append(r)
    a, b, r = arm.GRIPPER_CAPSULE
    for c in _capsule_spheres(a, b, r, spacing):
        frames.append(DOF), local.append(c), radius.append(r)
    frames_arr = np.array(frames)
    return SphereModel(frames_arr, np.array(local), np.array(radius), frames_arr == 0)


SPHERES = build_sphere_model()
_FRAME_GROUPS = [(k, np.flatnonzero(SPHERES.frame == k)) for k in range(DOF + 1)]


def sphere_centres(q: np.ndarray, model: SphereModel = SPHERES) -> np.ndarray:
    """World centres of the arm's collision spheres: (..., S, 3)."""
    Rs, ps = link_frames(q)
    R6 = Rs[..., -1, :, :]
    Rf = R6 @ _FLANGE_ROT
    pf = ps[..., -1, :] + R6 @ _FLANGE_POS
    groups = [(k, np.flatnonzero(model.frame == k)) for k in range(DOF + 1)] if model is not SPHERES \
        else _FRAME_GROUPS
    parts = []
    for k, idx in groups:
        if len(idx) == 0:
            continue
        R, p = (Rs[..., k, :, :], ps[..., k, :]) if k < DOF else (Rf, pf)
        # (..., 3, 3) @ (3, s) -> (..., 3, s) -> (..., s, 3)
        parts.append(np.swapaxes(R @ model.local[idx].T, -1, -2) + p[..., None, :])
    out = np.concatenate(parts, axis=-2)
    order = np.concatenate([idx for _, idx in groups])
    return out[..., np.argsort(order), :] if not np.all(order[:-1] <= order[1:]) else out


def _frames_soa(q: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Link frames in structure-of-arrays form for q (B, 7): per link R (3, 3, B) and p (3, B).

    NumPy is several times faster on (3, B) rows than on (B, 3) rows; STOMP's cost lives here.
    """
    c, s = np.cos(q.T), np.sin(q.T)  # (7, B)
    B = q.shape[0]
    R = np.broadcast_to(np.eye(3)[:, :, None], (3, 3, B))
    p = np.zeros((3, B))
    Rs, ps = [], []
    for i in range(DOF):
        p = p + np.einsum("ijb,j->ib", R, _POS[i])
        Rb = np.einsum("ijb,jk->ikb", R, _ROT[i])
        col0 = Rb[:, 0] * c[i] + Rb[:, 1] * s[i]
        col1 = Rb[:, 1] * c[i] - Rb[:, 0] * s[i]
        R = np.stack([col0, col1, Rb[:, 2]], axis=1)
        Rs.append(R)
        ps.append(p)
    R6 = Rs[-1]
    Rs.append(np.einsum("ijb,jk->ikb", R6, _FLANGE_ROT))
    ps.append(ps[-1] + np.einsum("ijb,j->ib", R6, _FLANGE_POS))
    return Rs, ps


def sphere_xyz(q: np.ndarray, model: SphereModel = SPHERES) -> np.ndarray:
    """Sphere centres in structure-of-arrays form: (3, B, S) for q (B, 7) (fast path for costs)."""
    Rs, ps = _frames_soa(q)
    parts = []
    for k in range(DOF + 1):
        idx = np.flatnonzero(model.frame == k) if model is not SPHERES else _FRAME_GROUPS[k][1]
        if len(idx):
            parts.append(np.tensordot(Rs[k], model.local[idx], axes=([1], [1])) + ps[k][:, :, None])
    out = np.concatenate(parts, axis=-1)
    order = np.concatenate([np.flatnonzero(model.frame == k) for k in range(DOF + 1)])
    return out if np.all(order == np.arange(len(order))) else out[..., np.argsort(order)]


# ---------------------------------------------------------------------------------------------
# inverse kinematics
# ---------------------------------------------------------------------------------------------
def _rot_error(R_des: np.ndarray, R: np.ndarray) -> np.ndarray:
    """World-frame rotation-vector-like error (..., 3) taking R to R_des (small-angle exact)."""
    E = R_des @ np.swapaxes(R, -1, -2)
    return 0.5 * np.stack([E[..., 2, 1] - E[..., 1, 2], E[..., 0, 2] - E[..., 2, 0],
                           E[..., 1, 0] - E[..., 0, 1]], axis=-1)


def tcp_jacobian(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Geometric Jacobian (..., 6, 7) of the TCP, with its pose (R, p)."""
    Rs, ps = link_frames(q)
    R6, p6 = Rs[..., -1, :, :], ps[..., -1, :]
    Rf = R6 @ _FLANGE_ROT
    pf = p6 + np.einsum("...ij,j->...i", R6, _FLANGE_POS)
    p_tcp = pf + arm.TCP_OFFSET * Rf[..., :, 2]
    z = Rs[..., :, :, 2]  # joint axes (..., 7, 3)
    Jp = np.cross(z, p_tcp[..., None, :] - ps)
    J = np.concatenate([np.swapaxes(Jp, -1, -2), np.swapaxes(z, -1, -2)], axis=-2)
    return J, Rf, p_tcp


def solve_ik(targets: np.ndarray, R_des: np.ndarray, seeds: np.ndarray, nominal: np.ndarray | None = None,
             iters: int = 60, damping: float = 1e-3, null_gain: float = 0.05,
             tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Batched damped-least-squares IK for TCP positions ``targets`` (B, 3) at orientations (B|1, 3, 3).

    Joint positions stay within limits (clamped each step); ``nominal`` (B|1, 7) is pulled towards in
    the null space during the first half of the iterations, the second half converges on the task
    alone (the pull would otherwise leave a residual near the edge of the workspace). Returns (q (B, 7), error (B,) = position error [m] + orientation error [rad]).
    """
    targets = np.atleast_2d(targets)
    q = np.array(np.broadcast_to(seeds, targets.shape[:-1] + (DOF,)), dtype=float)
    nominal = q.copy() if nominal is None else np.broadcast_to(nominal, q.shape)
    R_des = np.broadcast_to(R_des, targets.shape[:-1] + (3, 3))
    eye6, eye7 = np.eye(6), np.eye(DOF)
    margin = 1e-3
    for it in range(2 * iters):
        J, R, p = tcp_jacobian(q)
        err = np.concatenate([targets - p, _rot_error(R_des, R)], axis=-1)
        if it >= iters and np.max(np.abs(err)) < tol:
            break
        JJt = J @ np.swapaxes(J, -1, -2) + damping * eye6
        Jpinv = np.swapaxes(J, -1, -2) @ np.linalg.inv(JJt)
        step = np.einsum("...ij,...j->...i", Jpinv, err)
        null = eye7 - Jpinv @ J
        if it < iters:
            step = step + null_gain * np.einsum("...ij,...j->...i", null, nominal - q)
        # limit the step so the linearisation holds
        scale = np.minimum(1.0, 0.3 / (np.max(np.abs(step), axis=-1, keepdims=True) + 1e-12))
        q = np.clip(q + scale * step, LOWER + margin, UPPER - margin)
    _, R, p = tcp_jacobian(q)
    e = np.linalg.norm(targets - p, axis=-1) + np.linalg.norm(_rot_error(R_des, R), axis=-1)
    return q, e


def ready_yaw() -> float:
    """The yaw of the ready pose's flange x axis about vertical: goals keep it (no wrist spin)."""
    R, _ = flange_pose(arm.READY_Q)
    return float(np.arctan2(R[1, 0], R[0, 0]))


# ---------------------------------------------------------------------------------------------
# the per-cell goal cache
# ---------------------------------------------------------------------------------------------
GOAL_NAMES = ("traverse", "pregrasp", "grasp")
IK_TOL = 1e-4  # metres + radians


@dataclass
class GoalCache:
    """Joint goals for every cell: q[name] is (n, m, 7); ok[name] (n, m) where IK converged."""

    grid: GridConfig
    heights: dict[str, float]  # TCP height above the table per goal
    yaw: float
    q: dict[str, np.ndarray]
    ok: dict[str, np.ndarray]
    traverse_offset: tuple[float, float] = (0.0, 0.0)  # x offset of the traversal pose, near and far edge

    def goal(self, name: str, cell: tuple[int, int] | list[int]) -> np.ndarray:
        i, j = int(cell[0]), int(cell[1])
        return self.q[name][i, j]

    def tcp_target(self, name: str, x: float, y: float) -> np.ndarray:
        """Where the TCP goes for goal ``name`` of a cube at table point (x, y)."""
        if name == "traverse":
            x = x + traverse_dx(self.grid, self.traverse_offset, x)
        return np.array([x, y, self.grid.table_z + self.heights[name]])

    def solve_at(self, name: str, x: float, y: float, seed: np.ndarray) -> tuple[np.ndarray, bool]:
        """IK for goal ``name`` at an arbitrary table point (e.g. the detected cube), seeded."""
        q, e = solve_ik(self.tcp_target(name, x, y)[None], top_down_rotation(self.yaw), seed[None],
                        nominal=seed[None])
        return q[0], bool(e[0] < IK_TOL)


def goal_heights(traverse_height: float, pregrasp_clearance: float) -> dict[str, float]:
    """TCP heights above the table: traversal, pre-grasp (above the cube top), grasp (cube centre)."""
    return {"traverse": traverse_height, "pregrasp": CUBE_SIZE + pregrasp_clearance, "grasp": 0.5 * CUBE_SIZE}


def traverse_dx(grid: GridConfig, offset: tuple[float, float], x: float | np.ndarray) -> float | np.ndarray:
    """The traversal pose's x offset for a cube at x: linear from the grid's near to its far edge."""
    s = np.clip((np.asarray(x) - grid.x0) / (grid.n * grid.cell), 0.0, 1.0)
    return offset[0] + s * (offset[1] - offset[0])


def build_goal_cache(grid: GridConfig, traverse_height: float = 0.20, pregrasp_clearance: float = 0.05,
                     yaw: float | None = None, traverse_offset: tuple[float, float] = (0.0, 0.0)) -> GoalCache:
    """Solve every cell's three goals at once (batched IK), then repair misses from a neighbour."""
    yaw = ready_yaw() if yaw is None else yaw
    heights = goal_heights(traverse_height, pregrasp_clearance)
    R_des = top_down_rotation(yaw)
    centres = np.array([[grid.cell_center(i, j) for j in range(grid.m)] for i in range(grid.n)])  # (n, m, 2)
    qs, oks = {}, {}
    seed = arm.READY_Q
    for name in GOAL_NAMES:
        xy = centres.copy()
        if name == "traverse":
            xy[..., 0] += traverse_dx(grid, traverse_offset, centres[..., 0])
        z = np.full(xy.shape[:-1] + (1,), grid.table_z + heights[name])
        targets = np.concatenate([xy, z], axis=-1).reshape(-1, 3)
        q, e = solve_ik(targets, R_des, seed, nominal=arm.READY_Q)
        q, e = q.reshape(grid.n, grid.m, DOF), e.reshape(grid.n, grid.m)
        ok = e < IK_TOL
        # repair: reseed failed cells from a converged neighbour (batched, a few sweeps)
        tg = targets.reshape(grid.n, grid.m, 3)
        for _ in range(3):
            fix, seeds = [], []
            for i, j in np.argwhere(~ok):
                for a, b in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)):
                    if 0 <= a < grid.n and 0 <= b < grid.m and ok[a, b]:
                        fix.append((i, j)), seeds.append(q[a, b])
                        break
            if not fix:
                break
            idx = tuple(np.array(fix).T)
            qi, ei = solve_ik(tg[idx], R_des, np.array(seeds), nominal=np.array(seeds))
            q[idx], ok[idx] = qi, ei < IK_TOL
            if not (ei < IK_TOL).any():
                break
        qs[name], oks[name] = q, ok
        seed = q.reshape(-1, DOF)  # the next goal starts from this one (they differ only in height)
    return GoalCache(grid, heights, yaw, qs, oks, tuple(traverse_offset))
